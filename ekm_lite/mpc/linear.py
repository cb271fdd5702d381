"""Traditional Koopman MPC: a condensed quadratic program, built once in cvxpy.

With linear lifted dynamics z' = A z + B u + b and outputs y = C z + d, every predicted output
over the horizon is affine in the forces: Y = F(z_0) + G U, with G constant (the Markov
parameters) and the free response F(z_0) the only thing that changes between MPC steps. The
program is therefore built once with F as a cvxpy ``Parameter`` (DPP, so cvxpy compiles it
once) and re-solved each step; it is a convex QP, so its solution is the global optimum *for
the linear model*.
"""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import optional_import
from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc.base import LearnedController, SolveError, cvxpy
from ekm_lite.mpc.cost import TrackingCost
from ekm_lite.systems.double_well import DoubleWell


class LinearMPC:
    """Linear model: the tracking cost over the horizon (+ z_N' P z_N), ``|u_k| <= u_max``.

    The cost's residuals (:meth:`~ekm_lite.mpc.cost.TrackingCost.residual_map`) are affine in
    the stacked forces u = vec(U), ``M u + m(z0)``, with M constant and m(z0) the residuals of
    the free response, so the program is the box-constrained QP  min u' (M'M + R I) u + 2 m' M u.
    It is written once in cvxpy with m as a DPP ``Parameter`` (``problem``, the readable
    definition, solved when ``direct=False``); by default each step hands the same matrices
    straight to OSQP, set up once and warm started, which skips cvxpy's per-solve
    canonicalization (about 8 ms here).

    Args:
        A, B, b: lifted dynamics z' = A z + B u + b, shapes (n, n), (n, m), (n,).
        C, d: outputs y = C z + d the cost reads, shapes (p, n), (p,): positions first, then
            (with the cost's ``velocity="head"``) velocities; p = ``cost.n_outputs``.
        cost: the tracking cost.
        u_max: force bound (a scalar or (m,)).
        horizon: N.
        terminal: optional (n, n) PSD matrix P of a terminal cost z_N' P z_N.
        solver: "OSQP" or "CLARABEL" (a cvxpy solver name when ``direct=False``).
        direct: solve with OSQP on the condensed matrices (True) or through cvxpy (False).

    Example:
        >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])  # (x, v)
        >>> mpc = LinearMPC(A, B, np.zeros(2), np.eye(2), np.zeros(2),
        ...                 TrackingCost(target=10.0), u_max=0.5, horizon=5)
        >>> U = mpc.solve(np.zeros(2))
        >>> round(float(U[0, 0]), 6)   # push as hard as allowed towards the target
        0.5
    """

    def __init__(self, A, B, b, C, d, cost: TrackingCost, u_max, horizon: int,
                 terminal=None, solver: str = "OSQP", direct: bool = True):
        A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
        b, d = np.asarray(b, float), np.asarray(d, float)
        n, m, p, N = A.shape[0], B.shape[1], C.shape[0], horizon
        if A.shape != (n, n) or B.shape[0] != n or b.shape != (n,) or C.shape[1] != n:
            raise ValueError(f"inconsistent shapes: A {A.shape}, B {B.shape}, b {b.shape}, "
                             f"C {C.shape}")
        if p != cost.n_outputs or d.shape != (p,):
            raise ValueError(f"the cost reads {cost.n_outputs} outputs per step, C and d give "
                             f"{C.shape} and {d.shape}")
        if solver not in ("OSQP", "CLARABEL"):
            raise ValueError(f"solver must be 'OSQP' or 'CLARABEL', got {solver!r}")
        self.A, self.B, self.b, self.C, self.d, self.N = A, B, b, C, d, N
        self.cost = cost
        # powers A^k, k = 0..N, and the Markov parameters C A^(k-1-j) B
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        self._powers = np.stack(powers)  # (N+1, n, n)
        G = np.zeros((N, p, N, m))  # output k+1 as a function of force j
        Gz = np.zeros((n, N, m))  # z_N as a function of force j
        for k in range(N):
            for j in range(k + 1):
                G[k, :, j] = C @ powers[k - j] @ B
        for j in range(N):
            Gz[:, j] = powers[N - 1 - j] @ B
        # the constant drift of b: sum_{j<k} A^j b
        drift = np.cumsum(np.concatenate([np.zeros((1, n)), self._powers[:-1] @ b]), 0)
        self._drift = drift  # (N+1, n): drift[k] = sum_{j<k} A^j b
        self._G = G.reshape(N * p, N * m)
        self._P, self._base, self._D = cost.residual_map(N)
        self._n_pos = self._D.shape[1]
        M = self._P @ self._G
        self._L = None
        if terminal is not None:  # z_N' P z_N = |L' z_N|^2
            self._L = np.linalg.cholesky(np.asarray(terminal, float) + 1e-12 * np.eye(n))
            M = np.vstack([M, self._L.T @ Gz.reshape(n, N * m)])
        self._setup(M, cost.r_u, np.broadcast_to(np.asarray(u_max, float), (m,)), solver,
                    direct)

    def _setup(self, M: np.ndarray, r_weight: float, u_max: np.ndarray, solver: str,
               direct: bool) -> None:
        """Build the cvxpy program and the direct solver for residuals M u + m(z0)."""
        cp = cvxpy()
        N, m = self.N, u_max.shape[0]
        self._M, self._r = M, r_weight
        self.U = cp.Variable((N, m))
        self.offset = cp.Parameter(M.shape[0])  # m(z0), the free response's residuals
        u_flat = cp.vec(self.U, order="C")
        cost = cp.sum_squares(M @ u_flat + self.offset) + r_weight * cp.sum_squares(self.U)
        self.problem = cp.Problem(cp.Minimize(cost), [cp.abs(self.U) <= u_max[None]])
        if not self.problem.is_dpp():  # pragma: no cover - a construction error
            raise RuntimeError("the condensed QP is not DPP")
        self.solver, self.direct = solver, direct
        self._osqp = None
        if direct:
            import scipy.sparse as sparse

            hessian = 2 * (M.T @ M + r_weight * np.eye(N * m))
            self._hessian = sparse.csc_matrix(np.triu(hessian))
            self._bound = np.tile(u_max, N)

    def free_response(self, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (N, p) at steps 1..N and z_N under zero force from z0."""
        z = self._powers[1:] @ z0 + self._drift[1:]  # (N, n)
        return z @ self.C.T + self.d, z[-1]

    def residual_offset(self, z0: np.ndarray) -> np.ndarray:
        """m(z0): the cost's residuals under zero force."""
        free, z_N = self.free_response(z0)
        x_now = (self.C @ z0 + self.d)[: self._n_pos]
        r = self._P @ free.ravel() + self._base + self._D @ x_now
        return r if self._L is None else np.r_[r, self._L.T @ z_N]

    def solve(self, z0: np.ndarray) -> np.ndarray:
        """The optimal forces (N, m) from lifted state z0.

        Raises:
            SolveError: the solver did not return an optimal solution.
        """
        offset = self.residual_offset(np.asarray(z0, float))
        N, m = self.U.shape
        if not self.direct:
            self.offset.value = offset
            self.problem.solve(solver=self.solver)
            if self.problem.status not in ("optimal", "optimal_inaccurate") or (
                    self.U.value is None):
                raise SolveError(f"QP solve failed: {self.problem.status}")
            return np.asarray(self.U.value)
        q = 2 * self._M.T @ offset
        if self.solver == "CLARABEL":
            return self._clarabel(q).reshape(N, m)
        if self._osqp is None:  # set up once; later solves update q and warm start
            import scipy.sparse as sparse

            osqp = optional_import("osqp", "mpc")
            self._osqp = osqp.OSQP()
            self._osqp.setup(self._hessian, q, sparse.eye(N * m, format="csc"), -self._bound,
                             self._bound, verbose=False, eps_abs=1e-9, eps_rel=1e-9,
                             polishing=False, max_iter=50000)  # polishing prints to stdout
        else:
            self._osqp.update(q=q)
        result = self._osqp.solve(raise_error=False)  # a failure is reported below
        if result.info.status not in ("solved", "solved inaccurate") or result.x is None:
            raise SolveError(f"QP solve failed: OSQP {result.info.status}")
        return np.clip(result.x, -self._bound, self._bound).reshape(N, m)

    def _clarabel(self, q: np.ndarray) -> np.ndarray:
        import scipy.sparse as sparse

        clarabel = optional_import("clarabel", "mpc")
        n = q.shape[0]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        A = sparse.vstack([sparse.eye(n), -sparse.eye(n)]).tocsc()
        sol = clarabel.DefaultSolver(self._hessian, q, A, np.r_[self._bound, self._bound],
                                     [clarabel.NonnegativeConeT(2 * n)], settings).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            raise SolveError(f"QP solve failed: Clarabel {sol.status}")
        return np.asarray(sol.x)

    def outputs(self, z0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted outputs (N, p) at steps 1..N under forces U (N, m)."""
        free, _ = self.free_response(np.asarray(z0, float))
        return free + (self._G @ np.asarray(U, float).ravel()).reshape(free.shape)


class KoopmanMPC(LearnedController):
    """MPC with a trained traditional Koopman model: one QP per step.

    Args:
        model: a :class:`~ekm_lite.models.KoopmanModel` (``load_pretrained("double_well",
            "koopman")``).
        target, c_max: the task.
        horizon: N.
        velocity: "head" (the model's v) or "difference" (differences of predicted x).
        solver: "OSQP" or "CLARABEL".
        direct: call the solver on the condensed matrices (fast) instead of through cvxpy.
        well: the controlled system (its dt enters the difference velocity).
    """

    kind = "koopman"
    model_kinds = ("koopman",)

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 60, velocity: str = "head", solver: str = "OSQP",
                 direct: bool = True, well: DoubleWell | None = None):
        super().__init__(model, target, c_max, horizon, velocity, well)
        a, c = self.scale  # physical force u -> normalized a u + c
        A = model.A.weight.double().detach().numpy()
        Bn = model.B.weight.double().detach().numpy()
        self.A, self.B = A, Bn * a[None]
        self.b = model.B.bias.double().detach().numpy() + Bn @ c
        self._qp = LinearMPC(self.A, self.B, self.b, self.C, self.d, self.cost, c_max,
                             horizon, solver=solver, direct=direct)

    def optimize(self, z0: np.ndarray) -> dict:
        U = self._qp.solve(z0)
        out = self._qp.outputs(z0, U)
        return {"forces": U[:, 0].copy(), "positions": out[:, 0].copy(), "lifted0": z0}
