"""MPC over convex lifted dynamics: the Convex and the Extended Koopman model.

The plan is over lifted states z_1..z_N and transformed controls v_0..v_{N-1} with the
equality z_{k+1} = g(z_k, v_k), g the trained ICNN written into CasADi, solved by IPOPT from
the previous plan shifted by one step. For the Convex Koopman model v is the normalized force;
for the Extended Koopman model v = h_z(u), the applied force is u = h_z^{-1}(v) (the decoder),
and the force bound becomes the nonlinear constraint |h_z^{-1}(v)| <= c_max: a task's bound
is a state-dependent set in v, narrower than the v-box the model was trained on.

Equality with a convex function is not a convex constraint, so IPOPT finds a local optimum.
:mod:`ekm_lite.mpc.ccp` solves the same problem as a sequence of convex programs and shows
when the convex relaxation z_{k+1} >= g(z_k, v_k) is tight.
"""

from __future__ import annotations

import numpy as np
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc.base import Controller, casadi, limit_threads
from ekm_lite.mpc.export import icnn_casadi, icnn_weights, mlp_casadi
from ekm_lite.mpc.linear import force_scaling, lift, output_map
from ekm_lite.mpc.tasks import Q_V, Q_X, R_U


class ConvexMPC(Controller):
    """MPC with a trained Convex or Extended Koopman model, solved by IPOPT.

    Args:
        model: a convex or extended model (``load_pretrained("double_well", "extended")``).
        target, c_max: the task.
        horizon: N (the swing over the barrier needs about 40).
        velocity: "head" (the model's supervised v) or "difference" ((x_k - x_{k-1}) / dt).
        max_iter: IPOPT iterations per MPC step.
        dt: the system's timestep (for ``velocity="difference"``).
        ipopt: extra CasADi / IPOPT options (e.g. ``{"ipopt.hessian_approximation":
            "limited-memory"}``).
        symbolic: "SX" or "MX" for the exported networks (default: SX for small ones).
        max_violation: a plan that stopped at ``max_iter`` is used if it violates the model's
            equations by at most this much (counted in ``unconverged``); otherwise the
            controller falls back to the shifted previous plan.
        derivatives: "blocks" (assembled from per-step Jacobians and Hessians, fast; needs
            ``velocity="head"``) or "casadi" (CasADi's automatic sparse derivatives).

    Attributes:
        plan: ``forces`` (N,), ``positions`` (N,), ``lifted`` (N, n_z), ``v`` (N, n_u).
    """

    kind = "convex"

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 40, velocity: str = "head", max_iter: int = 100,
                 dt: float = 0.1, ipopt: dict | None = None, symbolic: str | None = None,
                 derivatives: str = "blocks", max_violation: float = 1e-3):
        if model.kind not in ("convex", "extended"):
            raise ValueError(f"ConvexMPC needs a convex or extended model, got {model.kind!r}")
        super().__init__(target, c_max, history=model.history)
        self.kind = model.kind
        ca = casadi()
        self.model, self.horizon, self.velocity = model.eval(), horizon, velocity
        self.max_violation = max_violation
        N, n_z, n_u = horizon, model.config.n_z, model.config.n_u
        self._a, self._c = force_scaling(model, c_max)  # normalized = a u + c
        C, d = output_map(model, velocity)

        # SX (scalar graphs) is fastest for small networks; MX keeps big ones as matrix ops
        sym = getattr(ca, symbolic or ("SX" if n_z * model.config.icnn_width <= 4096 else "MX"))
        z, v = sym.sym("z", n_z), sym.sym("v", n_u)
        cse = {"cse": True}  # common subexpressions: dense layers expand to scalar graphs
        g = ca.Function("g", [z, v], [icnn_casadi(icnn_weights(model.dynamics.icnn),
                                                  ca.vertcat(z, v))], cse)
        extended = model.kind == "extended"
        if extended:  # the decoder h_z^{-1}(v), normalized units
            dec = ca.Function("dec", [z, v], [v + mlp_casadi(model.control_map.decoder,
                                                             ca.vertcat(z, v))], cse)
        Z, V, z0 = ca.MX.sym("Z", n_z, N), ca.MX.sym("V", n_u, N), ca.MX.sym("z0", n_z)
        Z_prev = ca.horzcat(z0, Z[:, :-1])
        gaps = Z - g.map(N)(Z_prev, V)
        U_n = dec.map(N)(Z_prev, V) if extended else V  # normalized forces
        U = (U_n - self._c[:, None]) / self._a[:, None]  # physical forces (n_u, N)
        Y = ca.mtimes(ca.DM(C), Z) + d  # (x, [v]) at steps 1..N
        if velocity == "head":
            vel = Y[1, :]
        else:
            x_now = ca.mtimes(ca.DM(C[:1]), z0) + d[0]
            vel = (Y[0, :] - ca.horzcat(x_now, Y[0, :-1])) / dt
        cost = (Q_X * ca.sumsqr(Y[0, :] - target) + Q_V * ca.sumsqr(vel)
                + R_U * ca.sumsqr(U))
        w = ca.vertcat(ca.vec(Z), ca.vec(V))
        constraints = [ca.vec(gaps)]
        lbg, ubg = [np.zeros(n_z * N)], [np.zeros(n_z * N)]
        v_lo, v_hi = -np.ones((n_u, N)), np.ones((n_u, N))
        if extended:  # the applied force h_z^{-1}(v) within the task's bound
            constraints.append(ca.vec(U))
            lbg.append(np.full(n_u * N, -c_max))
            ubg.append(np.full(n_u * N, c_max))
        else:  # the bound is a box on v
            v_lo = np.broadcast_to((self._a * -c_max + self._c)[:, None], (n_u, N))
            v_hi = np.broadcast_to((self._a * c_max + self._c)[:, None], (n_u, N))
        self._lbw = np.r_[np.full(n_z * N, -np.inf), v_lo.T.ravel()]
        self._ubw = np.r_[np.full(n_z * N, np.inf), v_hi.T.ravel()]
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": max_iter}
        if derivatives not in ("blocks", "casadi"):
            raise ValueError(f"derivatives must be 'blocks' or 'casadi', got {derivatives!r}")
        if derivatives == "blocks" and velocity == "head":  # per-step blocks: much faster
            opts.update(_block_derivatives(
                g, dec if extended else None, w, z0, Z, V, ca.vertcat(*constraints), C, d,
                target, self._a, self._c))
        opts.update(ipopt or {})
        self._solver = ca.nlpsol("ekm_mpc", "ipopt", {"x": w, "p": z0, "f": cost,
                                                      "g": ca.vertcat(*constraints)}, opts)
        self._outputs = ca.Function("outputs", [w, z0], [U, Y[0, :]])
        self._sizes = (N, n_z, n_u)

    def reset(self) -> None:
        super().reset()
        self._guess = None
        self.unconverged = 0

    def _initial(self, z0: np.ndarray) -> np.ndarray:
        N, n_z, n_u = self._sizes
        if self._guess is not None:  # shift the previous plan, repeat its last step
            Z, V = self._guess
            Z = np.concatenate([Z[1:], Z[-1:]])
            V = np.concatenate([V[1:], V[-1:]])
        else:  # roll the model out under zero force
            with torch.no_grad():
                u = torch.zeros(1, N, n_u)
                Z = self.model.rollout_lifted(torch.as_tensor(z0[None], dtype=torch.float32),
                                              u)[0].double().numpy()
            zs = np.concatenate([z0[None], Z[:-1]])
            V = self._encode(zs, np.zeros((N, n_u)))
        return np.r_[Z.ravel(), V.ravel()]

    def _encode(self, zs: np.ndarray, u: np.ndarray) -> np.ndarray:
        """v = h_z(u) of physical forces (N, n_u) at lifted states (N, n_z)."""
        u_n = self._a * u + self._c
        if self.model.kind != "extended":
            return u_n
        with torch.no_grad():
            return self.model.control_map.encode(
                torch.as_tensor(zs, dtype=torch.float32),
                torch.as_tensor(u_n, dtype=torch.float32)).double().numpy()

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> float:
        N, n_z, n_u = self._sizes
        z0 = lift(self.model, y_hist, u_hist)
        guess = self._initial(z0)
        if not np.all(np.isfinite(guess)):
            self.status = "failed: the model's rollout from this state is not finite"
            return self.fallback()
        with limit_threads():
            sol = self._solver(x0=guess, p=z0, lbx=self._lbw, ubx=self._ubw,
                               lbg=self._lbg, ubg=self._ubg)
            stats = self._solver.stats()
            w = np.asarray(sol["x"]).ravel()
            if not np.all(np.isfinite(w)):
                self.status = "failed: " + stats["return_status"]
                return self.fallback()
            U, X = (np.asarray(a) for a in self._outputs(w, z0))
            violation = float(np.max(np.abs(np.asarray(sol["g"]).ravel()[: n_z * N])))
        Z, V = w[: n_z * N].reshape(N, n_z), w[n_z * N:].reshape(N, n_u)
        self._guess = (Z, V)  # the next step starts here, converged or not
        if stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            self.status = "solved"
        elif violation <= self.max_violation:  # feasible but not optimal: still a valid plan
            self.status = f"not converged ({stats['return_status']}); plan used"
            self.unconverged += 1
        else:
            self.status = (f"failed: {stats['return_status']}, model equations violated by "
                           f"{violation:.1e}")
            return self.fallback()
        self.plan = {"forces": U[0].copy(), "positions": X[0].copy(), "lifted": Z, "v": V,
                     "lifted0": z0, "iterations": stats["iter_count"], "violation": violation}
        return float(U[0, 0])


def _block_derivatives(g, dec, w, z0, Z, V, constraints, C, d, target, a, c) -> dict:
    """IPOPT's constraint Jacobian and Lagrangian Hessian, assembled from per-step blocks.

    Every constraint of step k touches only (z_k, v_k, z_{k+1}), so both matrices are made of
    small dense blocks: the Jacobian and Hessian of the step's networks, evaluated in one
    ``map`` over the horizon. CasADi's automatic sparse derivatives of the whole program find
    the same matrices but take tens of times longer here (many directional passes through the
    mapped network). Only for ``velocity="head"``: the cost is then separable per lifted state.
    """
    ca = casadi()
    n_z, N = Z.shape
    n_u = V.shape[0]
    n_x = n_z + n_u
    z, v = ca.SX.sym("z", n_z), ca.SX.sym("v", n_u)
    lam, mu, sigma = ca.SX.sym("lam", n_z), ca.SX.sym("mu", n_u), ca.SX.sym("sigma")
    x = ca.vertcat(z, v)
    gz = g(z, v)
    # the stage cost charged on a lifted state (its head x and v), and the force cost
    head = ca.mtimes(ca.DM(C), z) + d  # (x, v) of the lifted state
    state_cost = Q_X * (head[0] - target) ** 2 + Q_V * head[1] ** 2
    if dec is not None:
        force = (dec(z, v) - c) / a
        lagrangian = -ca.dot(lam, gz) + ca.dot(mu, force) + sigma * (
            R_U * ca.sumsqr(force) + state_cost)
        blocks_J = ca.vertcat(ca.jacobian(gz, x), ca.jacobian(force, x))
    else:
        force = (v - c) / a
        lagrangian = -ca.dot(lam, gz) + sigma * (R_U * ca.sumsqr(force) + state_cost)
        blocks_J = ca.jacobian(gz, x)
    n_rows = blocks_J.shape[0]
    cse = {"cse": True}
    step_J = ca.Function("step_J", [z, v], [blocks_J], cse)
    step_H = ca.Function("step_H", [z, v, lam, mu, sigma], [ca.hessian(lagrangian, x)[0]], cse)

    Z_prev = ca.horzcat(z0, Z[:, :-1])
    z_col = lambda k: (k - 1) * n_z + np.arange(n_z)  # noqa: E731  columns of z_k, k >= 1
    v_col = lambda k: n_z * N + k * n_u + np.arange(n_u)  # noqa: E731

    # ---- Jacobian of [gaps; forces]: -dg/d(z_k, v_k) and I on z_{k+1}; d force/d(z_k, v_k)
    JB = step_J.map(N)(Z_prev, V)  # (n_rows, N * n_x): block k in columns k*n_x ...
    rows, cols, src = [], [], []
    for k in range(N):
        cols_k = np.r_[z_col(k) if k else np.full(n_z, -1), v_col(k)]
        for i in range(n_rows):
            row = k * n_z + i if i < n_z else n_z * N + k * n_u + (i - n_z)
            for j in range(n_x):
                if cols_k[j] < 0:
                    continue
                rows.append(row)
                cols.append(cols_k[j])
                src.append((k * n_x + j) * n_rows + i)
    sign = np.ones(N * n_x * n_rows)
    sign_blocks = sign.reshape(N * n_x, n_rows)
    sign_blocks[:, :n_z] = -1.0  # gaps = z_{k+1} - g(z_k, v_k)
    n_vals = N * n_x * n_rows
    for k in range(N):  # the identity on z_{k+1}
        rows += list(k * n_z + np.arange(n_z))
        cols += list(k * n_z + np.arange(n_z))
        src += list(n_vals + k * n_z + np.arange(n_z))
    values = ca.vertcat(ca.vec(JB) * ca.DM(sign), ca.DM.ones(n_z * N))
    J = _sparse(values, rows, cols, src, constraints.shape[0], w.shape[0])

    # ---- upper triangle of the Lagrangian's Hessian: one block per (z_k, v_k), plus z_N
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", constraints.shape[0])
    Lam = ca.reshape(lam_g[: n_z * N], n_z, N)
    Mu = ca.reshape(lam_g[n_z * N:], n_u, N) if dec is not None else ca.MX.zeros(n_u, N)
    HB = step_H.map(N)(Z_prev, V, Lam, Mu, ca.repmat(lam_f, 1, N))  # (n_x, N * n_x)
    rows, cols, src = [], [], []
    for k in range(N):
        idx = np.r_[z_col(k) if k else np.full(n_z, -1), v_col(k)]
        for i in range(n_x):
            for j in range(n_x):
                if idx[i] < 0 or idx[j] < 0 or idx[i] > idx[j]:
                    continue
                rows.append(idx[i])
                cols.append(idx[j])
                src.append((k * n_x + j) * n_x + i)
    n_vals = N * n_x * n_x
    terminal = np.zeros(n_z)  # the state cost on z_N (it is in no block)
    terminal[np.flatnonzero(C[0])[0]] += 2 * Q_X * C[0].max() ** 2
    terminal[np.flatnonzero(C[1])[0]] += 2 * Q_V * C[1].max() ** 2
    nz_terminal = np.flatnonzero(terminal)
    rows += list(z_col(N)[nz_terminal])
    cols += list(z_col(N)[nz_terminal])
    src += list(n_vals + np.arange(len(nz_terminal)))
    values = ca.vertcat(ca.vec(HB), lam_f * ca.DM(terminal[nz_terminal]))
    H = _sparse(values, rows, cols, src, w.shape[0], w.shape[0])
    return {"jac_g": ca.Function("nlp_jac_g", [w, z0], [constraints, J]),
            "hess_lag": ca.Function("nlp_hess_l", [w, z0, lam_f, lam_g], [H])}


def _sparse(values, rows, cols, src, n_rows: int, n_cols: int):
    """An MX sparse matrix whose entry (rows[t], cols[t]) is values[src[t]]."""
    ca = casadi()
    rows, cols, src = (np.asarray(a, dtype=np.int64) for a in (rows, cols, src))
    order = np.lexsort((rows, cols))  # column-major, as CasADi stores nonzeros
    colind = np.r_[0, np.cumsum(np.bincount(cols, minlength=n_cols))]
    sparsity = ca.Sparsity(n_rows, n_cols, colind.tolist(), rows[order].tolist())
    return ca.MX(sparsity, values[src[order].tolist()])
