"""The physical ceiling: the exact simulator, started from an imperfect velocity.

Any predictor that sees only positions must infer the velocity from the history, and on a
chaotic-looking forced double well a small velocity error grows until the prediction leaves
the truth. Running the true simulator from the exactly recovered state with the velocity off by
a known amount tells how long a horizon that precision can buy at best: read every learned
model against these rows.
"""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import check_predict_inputs
from ekm_lite.systems.double_well import DoubleWell


class OracleDoubleWell:
    """The true double well from the state at time T, with a controlled velocity error.

    Args:
        velocity_error: magnitude of the velocity perturbation; each window gets +- this value
            with a random sign (0 for the exact state).
        finite_difference: estimate the velocity as (x_T - x_{T-1}) / dt instead of recovering
            it exactly (``velocity_error`` is then ignored).
        seed: seed of the random signs.
    """

    outputs = ("x",)
    state_names = ("x", "v")  # the columns of :meth:`state`

    def __init__(self, velocity_error: float = 0.0, finite_difference: bool = False,
                 seed: int = 0, system: DoubleWell | None = None, history: int = 1):
        if velocity_error < 0:
            raise ValueError(f"velocity_error must be >= 0, got {velocity_error}")
        self.velocity_error, self.finite_difference, self.seed = (
            velocity_error, finite_difference, seed)
        self.system = DoubleWell() if system is None else system
        self.history = history

    def state(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """The (perturbed) state at time T that the prediction starts from: (B, 2)."""
        if self.finite_difference:
            v = (y_hist[:, -1, 0] - y_hist[:, -2, 0]) / self.system.dt
            return np.stack([y_hist[:, -1, 0], v], -1)
        state = self.system.recover_state(y_hist, u_hist)
        signs = np.random.default_rng(self.seed).choice([-1.0, 1.0], size=len(state))
        state[:, 1] += self.velocity_error * signs
        return state

    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """Positions at steps T+1..T+n: (B, n, 1) float64."""
        y_hist, u_hist, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, self.history, 1, 1,
            (-self.system.u_max, self.system.u_max))
        return self.system.simulate(self.state(y_hist, u_hist), u_future)[:, 1:, :1]

    def __repr__(self):
        kind = "finite difference" if self.finite_difference else f"dv={self.velocity_error:g}"
        return f"OracleDoubleWell({kind})"
