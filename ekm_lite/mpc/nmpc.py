"""The reference controller: nonlinear MPC on the true double well (CasADi + IPOPT).

Multiple shooting over the exact discrete map (the paper's ten Euler substeps per step), so
the only approximation is the finite horizon N. The state is recovered from the same history
a learned controller sees (:meth:`.DoubleWell.recover_state` solves the known one-step map for
the velocity). Each step starts IPOPT from the previous plan shifted by one step.
"""

from __future__ import annotations

import numpy as np

from ekm_lite.mpc.base import Controller, casadi
from ekm_lite.mpc.tasks import Q_V, Q_X, R_U
from ekm_lite.systems.double_well import DoubleWell, _substep


class NonlinearMPC(Controller):
    """Nonlinear MPC with the exact model: the ceiling learned controllers are read against.

    Args:
        target: position to bring the particle to rest at.
        c_max: force bound.
        horizon: N steps of 0.1 s (60 reaches the offline optimum on every task).
        well: the true system.
        max_iter: IPOPT iterations per solve.

    Example:
        >>> ctrl = NonlinearMPC(target=1.0, c_max=1.0, horizon=20)
        >>> ctrl.reset()
        >>> u = ctrl(np.full((2, 1), -1.0), np.zeros((1, 1)))
        >>> abs(u) <= 1.0
        True
    """

    kind = "nmpc"

    def __init__(self, target: float = 1.0, c_max: float = 1.0, horizon: int = 60,
                 well: DoubleWell | None = None, max_iter: int = 200):
        super().__init__(target, c_max, history=1)
        ca = casadi()
        self.well = well or DoubleWell()
        self.horizon = N = horizon
        h = self.well.dt / self.well.substeps
        decay = self.well.decay ** (1.0 / self.well.substeps)
        X, U, x0 = ca.SX.sym("X", 2, N + 1), ca.SX.sym("U", 1, N), ca.SX.sym("x0", 2)
        gaps, cost = [X[:, 0] - x0], 0
        for k in range(N):
            x, v = X[0, k], X[1, k]
            for _ in range(self.well.substeps):
                x, v = _substep(x, v, U[0, k], h, decay)
            gaps.append(ca.vertcat(x, v) - X[:, k + 1])  # multiple shooting: the exact map
            cost += Q_X * (X[0, k + 1] - target) ** 2 + Q_V * X[1, k + 1] ** 2 + R_U * U[0, k] ** 2
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": max_iter}
        self._solver = ca.nlpsol("nmpc", "ipopt", {"x": w, "p": x0, "f": cost,
                                                   "g": ca.vertcat(*gaps)}, opts)
        inf = np.inf
        self._lbw = np.r_[np.full(2 * (N + 1), -inf), np.full(N, -c_max)]
        self._ubw = np.r_[np.full(2 * (N + 1), inf), np.full(N, c_max)]
        self._n_g = 2 * (N + 1)

    def reset(self) -> None:
        super().reset()
        self._guess = None

    def state(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """[x_T, v_T] recovered from the history with the exact map."""
        return self.well.recover_state(y_hist[None], u_hist[None])[0]

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> float:
        state = self.state(y_hist, u_hist)
        N = self.horizon
        if self._guess is None:  # a cold start: rest at the current state, no force
            X, U = np.repeat(state[:, None], N + 1, 1), np.zeros((1, N))
        else:  # the previous plan shifted by one step, its last step repeated
            X, U = self._guess
            X = np.concatenate([state[:, None], X[:, 2:], X[:, -1:]], 1)
            U = np.concatenate([U[:, 1:], U[:, -1:]], 1)
        w0 = np.r_[X.T.ravel(), U.ravel()]
        sol = self._solver(x0=w0, p=state, lbx=self._lbw, ubx=self._ubw,
                           lbg=np.zeros(self._n_g), ubg=np.zeros(self._n_g))
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        if not stats["success"] or not np.all(np.isfinite(w)):
            self.status = "failed: " + stats["return_status"]
            return self.fallback()
        self.status = "solved"
        X, U = w[: 2 * (N + 1)].reshape(N + 1, 2).T, w[2 * (N + 1):].reshape(1, N)
        self._guess = (X, U)
        self.plan = {"forces": U[0].copy(), "positions": X[0, 1:].copy(),
                     "velocities": X[1, 1:].copy()}
        return float(U[0, 0])
