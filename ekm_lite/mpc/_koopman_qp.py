"""Traditional Koopman MPC: a condensed quadratic program, set up once in OSQP.

With linear lifted dynamics z' = A z + B u + b and outputs y = C z + d, every predicted output
over the horizon is affine in the forces: Y = F(z_0) + G U, with G constant (the Markov
parameters) and the free response F(z_0) the only thing that changes between MPC steps. The
program is a box-constrained convex QP whose Hessian is constant, so OSQP factors it once and
each step only updates the linear term and warm starts; its solution is the global optimum
*for the linear model*.
"""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import optional_import
from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._controller import LearnedController, SolveError
from ekm_lite.mpc._tracking import TrackingCost
from ekm_lite.systems.double_well import DoubleWell


class LinearMPC:
    """Linear model: the tracking cost over the horizon (+ z_N' P z_N), ``|u_k| <= u_max``.

    The cost's residuals (:meth:`~ekm_lite.mpc._tracking.TrackingCost.residual_map`) are affine
    in the stacked forces u = vec(U), ``M u + m(z0)``, with M constant and m(z0) the residuals
    of the free response, so the program is the box-constrained QP
    ``min_u |M u + m(z0)|^2 + r_u |u|^2  s.t.  |u| <= u_max``, i.e. ``1/2 u' H u + q' u`` with
    ``H = 2 (M'M + r_u I)`` and ``q = 2 M' m(z0)``.

    Args:
        A, B, b: lifted dynamics z' = A z + B u + b, shapes (n, n), (n, m), (n,).
        C, d: outputs y = C z + d the cost reads, shapes (p, n), (p,): positions first, then
            (with the cost's ``velocity="head"``) velocities; p = ``cost.n_outputs``.
        cost: the tracking cost.
        u_max: force bound (a scalar or (m,)).
        horizon: N.
        terminal: optional (n, n) PSD matrix P of a terminal cost z_N' P z_N.

    Attributes:
        M, hessian: the residual map on the forces and H (dense), constant.
        bound: (N m,) the bound on vec(U).

    Example:
        >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])  # (x, v)
        >>> mpc = LinearMPC(A, B, np.zeros(2), np.eye(2), np.zeros(2),
        ...                 TrackingCost(target=10.0), u_max=0.5, horizon=5)
        >>> U = mpc.solve(np.zeros(2))
        >>> round(float(U[0, 0]), 6)   # push as hard as allowed towards the target
        0.5
    """

    def __init__(self, A, B, b, C, d, cost: TrackingCost, u_max, horizon: int,
                 terminal=None):
        A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
        b, d = np.asarray(b, float), np.asarray(d, float)
        n, m, p, N = A.shape[0], B.shape[1], C.shape[0], horizon
        if A.shape != (n, n) or B.shape[0] != n or b.shape != (n,) or C.shape[1] != n:
            raise ValueError(f"inconsistent shapes: A {A.shape}, B {B.shape}, b {b.shape}, "
                             f"C {C.shape}")
        if p != cost.n_outputs or d.shape != (p,):
            raise ValueError(f"the cost reads {cost.n_outputs} outputs per step, C and d give "
                             f"{C.shape} and {d.shape}")
        self.A, self.B, self.b, self.C, self.d, self.N, self.m = A, B, b, C, d, N, m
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
        # the constant drift of b: drift[k] = sum_{j<k} A^j b, (N+1, n)
        self._drift = np.cumsum(np.concatenate([np.zeros((1, n)), self._powers[:-1] @ b]), 0)
        self._G = G.reshape(N * p, N * m)
        self._P, self._base, self._D = cost.residual_map(N)
        self._n_pos = self._D.shape[1]
        M = self._P @ self._G
        self._L = None
        if terminal is not None:  # z_N' P z_N = |L' z_N|^2
            self._L = np.linalg.cholesky(np.asarray(terminal, float) + 1e-12 * np.eye(n))
            M = np.vstack([M, self._L.T @ Gz.reshape(n, N * m)])
        self.M = M
        self.hessian = 2 * (M.T @ M + cost.r_u * np.eye(N * m))
        self.bound = np.tile(np.broadcast_to(np.asarray(u_max, float), (m,)), N)
        self._osqp = None

    def free_response(self, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (N, p) at steps 1..N and z_N under zero force from z0."""
        z = self._powers[1:] @ z0 + self._drift[1:]  # (N, n)
        return z @ self.C.T + self.d, z[-1]

    def residual_offset(self, z0: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
        """m(z0): the cost's residuals under zero force, plus ``shift`` (the residuals' change
        for a reference other than the cost's target) where given."""
        free, z_N = self.free_response(z0)
        x_now = (self.C @ z0 + self.d)[: self._n_pos]
        r = self._P @ free.ravel() + self._base + self._D @ x_now
        if shift is not None:
            r = r + shift
        return r if self._L is None else np.r_[r, self._L.T @ z_N]

    def gradient(self, z0: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
        """q(z0) = 2 M' m(z0), the QP's linear term."""
        return 2 * self.M.T @ self.residual_offset(np.asarray(z0, float), shift)

    def solve(self, z0: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
        """The optimal forces (N, m) from lifted state z0.

        Args:
            z0: the lifted state now, (n,).
            shift: added to the cost's state residuals (one number each): a reference that
                varies over the horizon, as the quadruped's COM tasks (``None``: the cost's
                own target).

        Raises:
            SolveError: OSQP did not return a solution.
        """
        q = self.gradient(z0, shift)
        if self._osqp is None:  # set up once; later solves update q and warm start
            osqp, sparse = optional_import("osqp", "mpc"), optional_import("scipy.sparse", "mpc")
            self._osqp = osqp.OSQP()
            self._osqp.setup(sparse.csc_matrix(np.triu(self.hessian)), q,
                             sparse.eye(q.shape[0], format="csc"), -self.bound, self.bound,
                             verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=False,
                             max_iter=50000)  # polishing prints to stdout
        else:
            self._osqp.update(q=q)
        result = self._osqp.solve(raise_error=False)  # a failure is reported below
        if result.info.status not in ("solved", "solved inaccurate") or result.x is None:
            raise SolveError(f"QP solve failed: OSQP {result.info.status}")
        # OSQP meets the box to its tolerance (1e-9): the plan is put exactly inside it
        return np.clip(result.x, -self.bound, self.bound).reshape(self.N, self.m)

    def outputs(self, z0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted outputs (N, p) at steps 1..N under forces U (N, m)."""
        free, _ = self.free_response(np.asarray(z0, float))
        return free + (self._G @ np.asarray(U, float).ravel()).reshape(free.shape)


class KoopmanMPC(LearnedController):
    """MPC with a trained traditional Koopman model: one QP per step.

    Args:
        model: a :class:`~ekm_lite.models.koopman.KoopmanModel` (``load_pretrained("double_well",
            "koopman")``).
        target, c_max: the task.
        horizon: N.
        velocity: "head" (the model's v) or "difference" (differences of predicted x).
        well: the controlled system (its dt enters the difference velocity).

    Attributes:
        A, B, b: the model's dynamics on physical forces, z' = A z + B u + b.
        qp: the :class:`LinearMPC` solved each step.
    """

    kind = "koopman"
    model_kinds = ("koopman",)

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 60, velocity: str = "head", well: DoubleWell | None = None):
        super().__init__(model, target, c_max, horizon, velocity, well)
        a, c = self.scale  # physical force u -> normalized a u + c
        A = model.A.weight.double().detach().numpy()
        Bn = model.B.weight.double().detach().numpy()
        self.A, self.B = A, Bn * a[None]
        self.b = model.B.bias.double().detach().numpy() + Bn @ c
        self.qp = LinearMPC(self.A, self.B, self.b, self.C, self.d, self.cost, c_max, horizon)

    def optimize(self, z0: np.ndarray) -> dict:
        U = self.qp.solve(z0)
        out = self.qp.outputs(z0, U)
        return {"forces": U[:, 0].copy(), "positions": out[:, 0].copy(), "lifted0": z0}
