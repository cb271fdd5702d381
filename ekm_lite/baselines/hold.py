"""The simplest predictor: the last observed value of an output, held for every future step."""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import check_predict_inputs


class HoldLast:
    """Predict that an observed quantity stays where it was last seen.

    A floor every model must clear: for the quadruped's COM height, which moves slowly within a
    band of about 0.2 m, holding the last height is right for a few steps.

    Args:
        column: which observation column is the output (the quadruped: 0, the COM height).
        name: the output's name.

    Example:
        >>> import numpy as np
        >>> hold = HoldLast(column=0, name="com_height")
        >>> hold.predict(np.ones((2, 1, 3)), np.zeros((2, 0, 1)), np.zeros((2, 4, 1))).shape
        (2, 4, 1)
    """

    history = 0

    def __init__(self, column: int = 0, name: str = "y0"):
        self.column = column
        self.outputs = (name,)

    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """(B, 1, n_y), (B, 0, n_u), (B, n, n_u) -> (B, n, 1), float64."""
        n_y, n_u = np.shape(y_hist)[-1], np.shape(u_future)[-1]
        if not 0 <= self.column < n_y:
            raise ValueError(f"column {self.column} is not one of the {n_y} observations")
        y_hist, _, u_future = check_predict_inputs(y_hist, u_hist, u_future, 0, n_y, n_u)
        last = y_hist[:, -1, self.column]  # (B,)
        return np.repeat(last[:, None, None], u_future.shape[1], axis=1)
