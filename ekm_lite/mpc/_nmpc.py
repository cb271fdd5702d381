"""The reference controller: nonlinear MPC on the true double well (CasADi + IPOPT).

Multiple shooting over the exact discrete map (the paper's ten Euler substeps per step), so
the only approximation is the finite horizon N. The state is recovered from the same history
a learned controller sees (:meth:`.DoubleWell.recover_state` solves the known one-step map for
the velocity). Each step starts IPOPT from the previous plan shifted by one step.
"""

from __future__ import annotations

import numpy as np

from ekm_lite.mpc._controller import Controller, SolveError, casadi
from ekm_lite.systems.double_well import DoubleWell, _euler_substep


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
        super().__init__(target, c_max, history=1, horizon=horizon, well=well)
        ca = casadi()
        well, N = self.well, self.horizon
        h = well.dt / well.substeps
        decay = well.decay ** (1.0 / well.substeps)
        X, U, x0 = ca.SX.sym("X", 2, N + 1), ca.SX.sym("U", 1, N), ca.SX.sym("x0", 2)
        gaps = [X[:, 0] - x0]
        for k in range(N):
            x, v = X[0, k], X[1, k]
            for _ in range(well.substeps):
                x, v = _euler_substep(x, v, U[0, k], h, decay)
            gaps.append(ca.vertcat(x, v) - X[:, k + 1])  # multiple shooting: the exact map
        P, base, _ = self.cost.residual_map(N)  # outputs: the true (x, v) at steps 1..N
        r = ca.mtimes(ca.sparsify(ca.DM(P)), ca.vec(X[:, 1:])) + base
        objective = ca.sumsqr(r) + self.cost.r_u * ca.sumsqr(U)
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": max_iter}
        self._solver = ca.nlpsol("nmpc", "ipopt", {"x": w, "p": x0, "f": objective,
                                                   "g": ca.vertcat(*gaps)}, opts)
        inf = np.inf
        self._lbw = np.r_[np.full(2 * (N + 1), -inf), np.full(N, -c_max)]
        self._ubw = np.r_[np.full(2 * (N + 1), inf), np.full(N, c_max)]
        self._n_g = 2 * (N + 1)

    def state(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """[x_T, v_T] recovered from the history with the exact map."""
        return self.well.recover_state(y_hist[None], u_hist[None])[0]

    def optimize(self, state: np.ndarray) -> dict:
        N = self.horizon
        shifted = self.warm_start()
        if shifted is None:  # a cold start: rest at the current state, no force
            X, U = np.repeat(state[None], N + 1, 0), np.zeros((N, 1))
        else:  # the previous plan shifted by one step, starting from the state now
            X, U = shifted
            X[0] = state
        w0 = np.r_[X.ravel(), U.ravel()]
        sol = self._solver(x0=w0, p=state, lbx=self._lbw, ubx=self._ubw,
                           lbg=np.zeros(self._n_g), ubg=np.zeros(self._n_g))
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        if not stats["success"] or not np.all(np.isfinite(w)):
            raise SolveError(stats["return_status"])
        X, U = w[: 2 * (N + 1)].reshape(N + 1, 2), w[2 * (N + 1):].reshape(N, 1)
        self.keep(X, U)
        return {"forces": U[:, 0].copy(), "positions": X[1:, 0].copy(),
                "velocities": X[1:, 1].copy()}
