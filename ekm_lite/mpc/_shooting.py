"""Condensed MPC on an ICNN model: the controls are the only unknowns (single shooting).

Internal to :mod:`ekm_lite.mpc.quadruped`. The double well's ICNN controllers
(``ekm_lite.mpc._icnn_mpc``) hand IPOPT the lifted states and the controls as unknowns and the
model as equality constraints. For the quadruped (a 128-dimensional lifted state, 12 controls)
that program spends about a second per warm solve in IPOPT's linear algebra. Here the
unknowns are the N physical controls U in the box [-1, 1]^12, the lifted states are a rollout
of them, and the cost is a sum of squares ::

    J(U) = sum_{k=1..N} q (com_k(U) - ref_k)^2 + r_u sum_{k=0..N-1} |u_k|^2 ,

minimized by a projected Gauss-Newton method (Bertsekas 1982: a Newton step on the controls
not held at a bound, a backtracking search along its projection onto the box) from the
previous plan shifted by one step. The Jacobian d com_k / d u_j comes from one
backward pass through the horizon that carries the adjoints of all N outputs at once
(:meth:`~ekm_lite.mpc._derivatives.AffineNet.vjp`). For the Extended model a step is
z' = g(z, h_z(u)), the ICNN g of the control map's encoder output: the box is on u, so the
plan needs no decoder and is exactly the model's prediction. Like IPOPT on the exact program,
the method finds a local optimum.
"""

from __future__ import annotations

import numpy as np

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._controller import SolveError, control_affine
from ekm_lite.mpc._derivatives import AffineNet


class ShootingProgram:
    """The condensed least-squares program of one model, horizon and cost.

    Args:
        model: a "convex" model (z' = g(z, u)) or an "extended" one (z' = g(z, h_z(u))).
        horizon: N.
        C, d: the tracked output is ``C @ z + d`` (one row: the COM height).
        q, r_u: the weights of the squared tracking error and of ``|u|^2``.

    Example:
        >>> from ekm_lite.models import make_model
        >>> model = make_model("extended", "small", n_y=1, n_u=2)
        >>> program = ShootingProgram(model, 3, np.eye(1, model.config.n_z), np.zeros(1))
        >>> r, J = program.residuals(np.zeros(model.config.n_z), np.zeros((3, 2)), np.ones(3))
        >>> r.shape, J.shape
        ((9,), (9, 6))
    """

    def __init__(self, model: LiftedModel, horizon: int, C: np.ndarray, d: np.ndarray,
                 q: float = 1.0, r_u: float = 0.0):
        if model.kind not in ("convex", "extended"):
            raise ValueError(f"a shooting program needs a convex or extended model, got "
                             f"{model.kind!r}")
        self.N, self.n_z, self.n_u = int(horizon), model.config.n_z, model.config.n_u
        self.g = AffineNet.from_icnn(model.dynamics.icnn)
        self.h = (AffineNet.from_residual_mlp(model.control_map.encoder)
                  if model.kind == "extended" else None)
        self.a, self.c = control_affine(model, 1.0)  # normalized u = a u + c: (n_u,) each
        self.C, self.d = np.asarray(C, float)[0], float(np.asarray(d, float)[0])  # (n_z,)
        self.q, self.r_u = float(q), float(r_u)

    def rollout(self, z0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, list]:
        """Lifted states (N, n_z) after z0 (n_z,) under controls U (N, n_u), and the tape
        of activation slopes the backward pass needs."""
        z, Z, tape = z0[None], [], []  # (1, n_z)
        for u in U:
            un = (self.a * u + self.c)[None]  # (1, n_u)
            enc = None
            if self.h is not None:
                out, enc = self.h.forward(np.concatenate([z, un], -1))
                un = un + out  # v = h_z(u) = u + encoder([z, u]): (1, n_u)
            z, slopes = self.g.forward(np.concatenate([z, un], -1))  # (1, n_z)
            Z.append(z[0])
            tape.append((enc, slopes))
        return np.array(Z), tape

    def com_jacobian(self, tape: list) -> np.ndarray:
        """d out_k / d u_j (N, N, n_u) for the outputs k = 1..N and controls j = 0..N-1."""
        N, n_z = self.N, self.n_z
        adj = np.zeros((N, n_z))  # d out_k / d z_{j+1}, row k - 1
        jac = np.zeros((N, N, self.n_u))
        for j in range(N - 1, -1, -1):
            adj[j] += self.C  # out_{j+1} = C z_{j+1} + d
            enc, slopes = tape[j]
            rows = adj[j:]  # only outputs after step j depend on u_j
            x = self.g.vjp(slopes, rows)  # (N - j, n_z + n_u): through g([z_j, v_j])
            adj_z, adj_v = x[:, :n_z], x[:, n_z:]
            if enc is not None:  # v = un + encoder([z, un])
                e = self.h.vjp(enc, adj_v)
                adj_z, adj_v = adj_z + e[:, :n_z], adj_v + e[:, n_z:]
            jac[j:, j] = adj_v * self.a
            adj[j:] = adj_z
        return jac

    def residuals(self, z0: np.ndarray, U: np.ndarray, reference: np.ndarray,
                  jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The residuals r (N + N n_u,) with J(U) = |r|^2 and (unless ``jacobian`` is False)
        their Jacobian (N + N n_u, N n_u)."""
        N, n_u = self.N, self.n_u
        Z, tape = self.rollout(z0, U)
        out = Z @ self.C + self.d  # (N,)
        r = np.r_[np.sqrt(self.q) * (out - reference), np.sqrt(self.r_u) * U.ravel()]
        if not jacobian:
            return r, None
        J = np.vstack([np.sqrt(self.q) * self.com_jacobian(tape).reshape(N, N * n_u),
                       np.sqrt(self.r_u) * np.eye(N * n_u)])
        return r, J

    def solve(self, z0: np.ndarray, reference: np.ndarray, U0: np.ndarray,
              max_iterations: int, rtol: float = 1e-3, atol: float = 1e-4
              ) -> tuple[np.ndarray, np.ndarray, int]:
        """A local minimizer U (N, n_u) of J in the box [-1, 1] from U0, its outputs (N,)
        and the Gauss-Newton iterations it took: at most ``max_iterations``, fewer once an
        iteration lowers J by at most ``rtol J + atol`` (J is 1 for 1 cm of COM error at
        one step with the quadruped's weights).

        Raises:
            SolveError: the rollout or the cost is not finite.
        """
        x = np.clip(U0, -1.0, 1.0).ravel()  # (N n_u,)
        shape = (self.N, self.n_u)
        with np.errstate(over="raise", invalid="raise"):
            try:
                r, J = self.residuals(z0, x.reshape(shape), reference)
                cost, iterations = r @ r, 0
                while iterations < max_iterations:
                    iterations += 1
                    g, H = J.T @ r, J.T @ J  # half the gradient and the Gauss-Newton Hessian
                    held = ((x <= -1.0) & (g > 0)) | ((x >= 1.0) & (g < 0))
                    free = ~held
                    step = np.zeros_like(x)
                    step[free] = -np.linalg.solve(H[np.ix_(free, free)], g[free])
                    for _ in range(10):  # backtracking along the projected step
                        trial = np.clip(x + step, -1.0, 1.0)
                        r_trial, _ = self.residuals(z0, trial.reshape(shape), reference, False)
                        if r_trial @ r_trial <= cost - 1e-4 * (g @ (x - trial)):
                            break
                        step = step / 2
                    else:
                        break  # no decrease along the step: a local minimum to our precision
                    x, previous = trial, cost
                    r, J = self.residuals(z0, x.reshape(shape), reference)
                    cost = r @ r
                    if previous - cost <= rtol * cost + atol:
                        break
            except (FloatingPointError, np.linalg.LinAlgError) as err:
                raise SolveError(f"the rollout left the finite numbers: {err}") from err
        U = x.reshape(shape)
        Z, _ = self.rollout(z0, U)
        return U, Z @ self.C + self.d, iterations
