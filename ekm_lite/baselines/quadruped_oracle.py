"""The quadruped's physical ceiling: the true simulator from the true state, joints off by delta.

A model of the COM height sees observations, never PyBullet's full state (contacts, solver
caches), and contacts amplify any error in the state it infers. Restarting the true simulator
from a window's saved state with its joint angles off by delta, and driving it with the
window's future controls, tells how long a horizon such precision can buy at best: read every
learned model against these rows. With delta = 0 the restart is the run itself, bit for bit.

With ``every_step`` the joints are knocked off by delta again before every predicted step: a
predictor with perfect physics that makes a state error at each step, as a learned model does.
Its one-step COM error, set beside its horizon, tells how precise each step must be to hold a
horizon (``benchmarks/quadruped_noise.py``).
"""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import check_predict_inputs
from ekm_lite.systems.quadruped import OBSERVATIONS, SavedWindows


class OracleQuadruped:
    """The true quadruped from each window's saved state, its 12 joint angles off by +- delta.

    Follows the ``predict(y_hist, u_hist, u_future)`` convention with history 0: a window is
    recognized by its last observation y_T, which must be one of the windows it was built with
    (any subset or order of them, as :func:`ekm_lite.evaluate.predict_windows` passes them).
    Each window's signs are drawn from ``(seed, its index in windows)``, so they do not depend
    on the batch. Cost: one simulated step per predicted step (about 400 steps/s on one core).

    Args:
        windows: windows with saved states, from
            :meth:`~ekm_lite.systems.Quadruped.ceiling_windows`.
        delta: radians added to each actuated joint angle, with a random sign (0: the run).
        seed: seed of the signs.
        every_step: add fresh +- delta offsets before every predicted step, not only before
            the first.

    Raises:
        ValueError: delta < 0 or not finite; TypeError: windows without saved states.

    Example (skipped by the doctests, which also run without pybullet):
        >>> from ekm_lite.systems import Quadruped
        >>> from ekm_lite.evaluate import predict_windows
        >>> sim = Quadruped(deterministic_pairs=True)
        >>> windows = sim.ceiling_windows(n_windows=2, horizon=3)  # doctest: +SKIP
        >>> predict_windows(OracleQuadruped(windows, 1e-2), windows).shape  # doctest: +SKIP
        (2, 3, 1)
    """

    history = 0
    outputs = ("com_height",)

    def __init__(self, windows: SavedWindows, delta: float = 0.0, seed: int = 0,
                 every_step: bool = False):
        if not isinstance(windows, SavedWindows) or len(windows.states) != len(windows):
            raise TypeError("OracleQuadruped needs windows that carry their saved simulator "
                            "states: Quadruped().ceiling_windows(...)")
        if not (np.isfinite(delta) and delta >= 0):
            raise ValueError(f"delta must be finite and >= 0, got {delta}")
        self.windows, self.delta, self.seed = windows, float(delta), seed
        self.every_step = bool(every_step)
        last = windows.y_hist[:, -1].astype(np.float32)  # (B, n_y): how a window is recognized
        self._index = {row.tobytes(): i for i, row in enumerate(last)}
        if len(self._index) != len(windows):
            raise ValueError("two windows share their last observation; cannot tell them apart")

    def offsets(self, index: int, n_steps: int = 1) -> np.ndarray:
        """The joint-angle offsets of window ``index``, +- delta each: (12,), or with
        ``every_step`` (n_steps, 12), one row before each predicted step (the first row is the
        (12,) offsets of the start-only oracle)."""
        rng = np.random.default_rng([self.seed, index])
        signs = rng.choice([-1.0, 1.0], size=(n_steps if self.every_step else 1, 12))
        return self.delta * (signs if self.every_step else signs[0])

    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """COM heights at steps T+1..T+n: (B, 1, 35), (B, 0, 12), (B, n, 12) -> (B, n, 1).

        Raises:
            ValueError: bad shapes or controls, or a window whose y_T matches no saved state.
        """
        y_hist, _, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, 0, len(OBSERVATIONS), 12, (-1.0, 1.0))
        rows = []
        for b, y_last in enumerate(y_hist[:, -1].astype(np.float32)):  # (n_y,) each
            i = self._index.get(y_last.tobytes())
            if i is None:
                raise ValueError(f"window {b} is none of the oracle's windows (its last "
                                 "observation matches no saved state)")
            run = self.windows.system.simulate_from(self.windows.states[i], u_future[b],
                                                    self.offsets(i, len(u_future[b])))
            rows.append(run.com[1:])  # (n,)
        return np.stack(rows)[..., None]  # (B, n, 1)

    def __repr__(self):
        every = ", every step" if self.every_step else ""
        return f"OracleQuadruped(delta={self.delta:g}{every}, {len(self.windows)} windows)"
