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
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc.base import Controller, cvxpy, limit_threads
from ekm_lite.mpc.tasks import Q_V, Q_X, R_U


class LinearMPC:
    """min sum_k |W (y_k - r)|^2 + R |u_k|^2 (+ z_N' P z_N) over |u_k| <= u_max, linear model.

    Args:
        A, B, b: lifted dynamics z' = A z + B u + b, shapes (n, n), (n, m), (n,).
        C, d: outputs y = C z + d, shapes (p, n), (p,).
        weights: (p,) weights of the squared output errors.
        reference: (p,) output reference r.
        r_weight: weight R of the squared forces.
        u_max: force bound (a scalar or (m,)).
        horizon: N.
        terminal: optional (n, n) PSD matrix P of a terminal cost z_N' P z_N.
        solver: a cvxpy QP solver name ("CLARABEL", "OSQP").

    Example:
        >>> mpc = LinearMPC(np.eye(1), np.ones((1, 1)), np.zeros(1), np.eye(1), np.zeros(1),
        ...                 weights=np.ones(1), reference=np.ones(1), r_weight=0.01,
        ...                 u_max=0.5, horizon=5)
        >>> U = mpc.solve(np.zeros(1))
        >>> float(U[0, 0])   # push as hard as allowed towards the reference
        0.5
    """

    def __init__(self, A, B, b, C, d, weights, reference, r_weight: float, u_max,
                 horizon: int, terminal=None, solver: str = "CLARABEL"):
        cp = cvxpy()
        A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
        b, d = np.asarray(b, float), np.asarray(d, float)
        n, m, p, N = A.shape[0], B.shape[1], C.shape[0], horizon
        if A.shape != (n, n) or B.shape[0] != n or b.shape != (n,) or C.shape[1] != n:
            raise ValueError(f"inconsistent shapes: A {A.shape}, B {B.shape}, b {b.shape}, "
                             f"C {C.shape}")
        self.A, self.B, self.b, self.C, self.d, self.N = A, B, b, C, d, N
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
        self.U = cp.Variable((N, m))
        self.free = cp.Parameter((N, p))  # outputs at 1..N under zero force
        u_flat = cp.vec(self.U, order="C")
        Y = self.free + cp.reshape(G.reshape(N * p, N * m) @ u_flat, (N, p), order="C")
        w = np.sqrt(np.asarray(weights, float))
        cost = cp.sum_squares(cp.multiply(Y - np.asarray(reference, float)[None], w[None]))
        cost += r_weight * cp.sum_squares(self.U)
        if terminal is not None:
            self.free_z = cp.Parameter(n)
            L = np.linalg.cholesky(np.asarray(terminal, float) + 1e-12 * np.eye(n))
            cost += cp.sum_squares(L.T @ (self.free_z + Gz.reshape(n, N * m) @ u_flat))
        else:
            self.free_z = None
        self.problem = cp.Problem(cp.Minimize(cost), [cp.abs(self.U) <= u_max])
        if not self.problem.is_dpp():  # pragma: no cover - a construction error
            raise RuntimeError("the condensed QP is not DPP")
        self.solver = solver

    def free_response(self, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (N, p) at steps 1..N and z_N under zero force from z0."""
        z = self._powers[1:] @ z0 + self._drift[1:]  # (N, n)
        return z @ self.C.T + self.d, z[-1]

    def solve(self, z0: np.ndarray) -> np.ndarray:
        """The optimal forces (N, m) from lifted state z0.

        Raises:
            RuntimeError: the solver did not return an optimal solution.
        """
        free, z_N = self.free_response(np.asarray(z0, float))
        self.free.value = free
        if self.free_z is not None:
            self.free_z.value = z_N
        self.problem.solve(solver=self.solver)
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.U.value is None:
            raise RuntimeError(f"QP solve failed: {self.problem.status}")
        return np.asarray(self.U.value)

    def outputs(self, z0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted outputs (N, p) at steps 1..N under forces U (N, m)."""
        z, out = np.asarray(z0, float), []
        for u in U:
            z = self.A @ z + self.B @ u + self.b
            out.append(self.C @ z + self.d)
        return np.array(out)


def lift(model: LiftedModel, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
    """z_T of one history (T+1, n_y), (T, n_u), float64."""
    with torch.no_grad():
        z = model.lift(torch.as_tensor(y_hist[None], dtype=torch.float32),
                       torch.as_tensor(u_hist[None], dtype=torch.float32))
    return z[0].double().numpy()


def force_scaling(model: LiftedModel, c_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(a, c) with normalized control = a u + c for physical forces u of the model's box.

    Raises:
        ValueError: ``c_max`` leaves the box of controls the model was trained on.
    """
    lo, hi = (t.double().numpy() for t in (model.u_low, model.u_high))
    if c_max > np.min(np.abs(np.r_[lo, hi])) + 1e-9:
        raise ValueError(f"c_max {c_max} leaves the model's training box [{lo}, {hi}]")
    return 2 / (hi - lo), -(hi + lo) / (hi - lo)


def output_map(model: LiftedModel, velocity: str, dt: float = 0.1):
    """C, d of the outputs (x, v) the cost charges, as rows on the lifted state.

    ``velocity="head"`` reads v from the model's supervised velocity head; ``"difference"``
    uses (x_k - x_{k-1}) / dt of predicted positions (returned as ``None``: the caller forms
    it from consecutive x rows).
    """
    names = model.config.head
    if velocity not in ("head", "difference"):
        raise ValueError(f"velocity must be 'head' or 'difference', got {velocity!r}")
    if velocity == "head" and "v" not in names:
        raise ValueError(f"the model's head {names} has no velocity: use velocity='difference'")
    rows = [names.index("x")] + ([names.index("v")] if velocity == "head" else [])
    n_z = model.config.n_z
    C = np.zeros((len(rows), n_z))
    scale, mean = model.head_scale.double().numpy(), model.head_mean.double().numpy()
    for i, r in enumerate(rows):
        C[i, r] = scale[r]
    return C, mean[rows]


class KoopmanMPC(Controller):
    """MPC with a trained traditional Koopman model: one QP per step.

    Args:
        model: a :class:`~ekm_lite.models.KoopmanModel` (``load_pretrained("double_well",
            "koopman")``).
        target, c_max: the task.
        horizon: N.
        velocity: "head" (the model's v) or "difference" (differences of predicted x).
        solver: a cvxpy QP solver ("CLARABEL" or "OSQP").
    """

    kind = "koopman"

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 60, velocity: str = "head", solver: str = "CLARABEL"):
        if model.kind != "koopman":
            raise ValueError(f"KoopmanMPC needs a linear (koopman) model, got {model.kind!r}")
        super().__init__(target, c_max, history=model.history)
        self.model, self.horizon, self.velocity = model.eval(), horizon, velocity
        a, c = force_scaling(model, c_max)  # physical force u -> normalized a u + c
        A = model.A.weight.double().detach().numpy()
        Bn = model.B.weight.double().detach().numpy()
        b = model.B.bias.double().detach().numpy() + Bn @ c
        B = Bn * a[None]
        C, d = output_map(model, velocity)
        weights, reference = np.array([Q_X, Q_V]), np.array([target, 0.0])
        if velocity == "difference":  # C holds only the position row
            self._qp = _DifferenceQP(A, B, b, C, d, target, c_max, horizon, solver=solver)
        else:
            self._qp = LinearMPC(A, B, b, C, d, weights, reference, R_U, c_max, horizon,
                                 solver=solver)
        self.A, self.B, self.b = A, B, b

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> float:
        z0 = lift(self.model, y_hist, u_hist)
        try:
            with limit_threads():
                U = self._qp.solve(z0)
        except RuntimeError as err:
            self.status = f"failed: {err}"
            return self.fallback()
        self.status = "solved"
        out = self._qp.outputs(z0, U)
        self.plan = {"forces": U[:, 0].copy(), "positions": out[:, 0].copy(),
                     "lifted0": z0}
        return float(U[0, 0])


class _DifferenceQP(LinearMPC):
    """The condensed QP with v_k = (x_k - x_{k-1}) / dt of predicted positions."""

    def __init__(self, A, B, b, C, d, target: float, c_max: float, horizon: int,
                 dt: float = 0.1, solver: str = "CLARABEL"):
        cp = cvxpy()
        super().__init__(A, B, b, C, d, np.ones(1), np.array([target]), R_U, c_max, horizon,
                         solver=solver)
        N = horizon
        G = np.zeros((N, N))
        for k in range(N):
            for j in range(k + 1):
                G[k, j] = (C @ self._powers[k - j] @ B)[0, 0]
        self.x_last = cp.Parameter()  # the current position x_0
        X = self.free[:, 0] + G @ self.U[:, 0]
        V = (X - cp.hstack([cp.reshape(self.x_last, (1,), order="C"), X[:-1]])) / dt
        cost = Q_X * cp.sum_squares(X - target) + Q_V * cp.sum_squares(V)
        cost += R_U * cp.sum_squares(self.U)
        self.problem = cp.Problem(cp.Minimize(cost), [cp.abs(self.U) <= c_max])

    def solve(self, z0: np.ndarray) -> np.ndarray:
        self.x_last.value = float((self.C @ z0 + self.d)[0])
        return super().solve(z0)
