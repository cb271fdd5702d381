"""MPC over convex lifted dynamics: the Convex and the Extended Koopman model.

The plan is over lifted states z_1..z_N and transformed controls v_0..v_{N-1} with the
equality z_{k+1} = g(z_k, v_k), g the trained ICNN, solved by IPOPT from the previous plan
shifted by one step; the program and its derivatives are evaluated in numpy
(:mod:`ekm_lite.mpc.nlp`). For the Convex Koopman model v is the normalized force;
for the Extended Koopman model v = h_z(u), the applied force is u = h_z^{-1}(v) (the decoder),
and the force bound becomes the nonlinear constraint ``|h_z^{-1}(v)| <= c_max``: a task's bound
is a state-dependent set in v, narrower than the v-box the model was trained on.

Equality with a convex function is not a convex constraint, so IPOPT finds a local optimum.
:mod:`ekm_lite.mpc.ccp` solves the same problem as a sequence of convex programs and shows
when the convex relaxation z_{k+1} >= g(z_k, v_k) is tight.
"""

from __future__ import annotations

import numpy as np
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc.base import Controller, casadi
from ekm_lite.mpc.derivatives import AffineNet
from ekm_lite.mpc.export import icnn_casadi, icnn_weights, mlp_casadi
from ekm_lite.mpc.linear import force_scaling, lift, output_map
from ekm_lite.mpc.nlp import LiftedProgram, ipopt_solver
from ekm_lite.mpc.tasks import Q_V, Q_X, R_U


class ConvexMPC(Controller):
    """MPC with a trained Convex or Extended Koopman model, solved by IPOPT.

    Args:
        model: a convex or extended model (``load_pretrained("double_well", "extended")``).
        target, c_max: the task.
        horizon: N (the swing over the barrier needs about 40).
        velocity: "head" (the model's supervised v) or "difference" ((x_k - x_{k-1}) / dt).
        max_iter: IPOPT iterations per warm-started MPC step.
        cold_max_iter: IPOPT iterations for the first solve after :meth:`reset`, which has no
            previous plan and starts from a rollout under zero force, far from the optimum.
        dt: the system's timestep (for ``velocity="difference"``).
        ipopt: extra CasADi / IPOPT options (e.g. ``{"ipopt.hessian_approximation":
            "limited-memory"}``).
        symbolic: "SX" or "MX" for the networks written into CasADi (``derivatives="casadi"``
            only; default: SX for small ones).
        max_violation: a plan that stopped at ``max_iter`` is used if it violates the model's
            equations by at most this much (counted in ``unconverged``); otherwise the
            controller falls back to the shifted previous plan.
        derivatives: "numpy" (the program and its per-step derivative blocks evaluated in
            numpy, :mod:`ekm_lite.mpc.nlp`: fast) or "casadi" (the networks written into
            CasADi, automatic sparse derivatives: the slow, independent reference).

    Attributes:
        plan: ``forces`` (N,), ``positions`` (N,), ``lifted`` (N, n_z), ``v`` (N, n_u).
    """

    kind = "convex"

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 40, velocity: str = "head", max_iter: int = 100,
                 cold_max_iter: int = 500,
                 dt: float = 0.1, ipopt: dict | None = None, symbolic: str | None = None,
                 derivatives: str = "numpy", max_violation: float = 1e-3):
        if model.kind not in ("convex", "extended"):
            raise ValueError(f"ConvexMPC needs a convex or extended model, got {model.kind!r}")
        if model.kind == "extended" and not hasattr(model.control_map, "decoder"):
            raise ValueError("ConvexMPC writes the paper's autoencoder control map into its "
                             "program; this model's control_map is "
                             f"{type(model.control_map).__name__}, which it does not support")
        super().__init__(target, c_max, history=model.history)
        self.kind = model.kind
        casadi()  # a clear ImportError before any work
        self.model, self.horizon, self.velocity = model.eval(), horizon, velocity
        self.max_violation = max_violation
        N, n_z, n_u = horizon, model.config.n_z, model.config.n_u
        self._a, self._c = force_scaling(model, c_max)  # normalized = a u + c
        C, d = output_map(model, velocity)

        if derivatives not in ("numpy", "casadi"):
            raise ValueError(f"derivatives must be 'numpy' or 'casadi', got {derivatives!r}")
        extended, self._derivatives = model.kind == "extended", derivatives
        self._program = LiftedProgram(
            AffineNet.from_icnn(model.dynamics.icnn),
            AffineNet.from_residual_mlp(model.control_map.decoder) if extended else None,
            N, C, d, target, (self._a, self._c), velocity, dt)
        v_lo, v_hi = -np.ones((N, n_u)), np.ones((N, n_u))
        lbg, ubg = np.zeros(n_z * N), np.zeros(n_z * N)
        if extended:  # the applied force h_z^{-1}(v) within the task's bound
            lbg, ubg = np.r_[lbg, np.full(n_u * N, -c_max)], np.r_[ubg, np.full(n_u * N, c_max)]
        else:  # the bound is a box on v
            v_lo = np.broadcast_to(self._a * -c_max + self._c, (N, n_u))
            v_hi = np.broadcast_to(self._a * c_max + self._c, (N, n_u))
        self._lbw = np.r_[np.full(n_z * N, -np.inf), v_lo.ravel()]
        self._ubw = np.r_[np.full(n_z * N, np.inf), v_hi.ravel()]
        self._lbg, self._ubg = lbg, ubg
        self._solvers, self._callbacks = {}, []  # warm and cold starts: only max_iter differs
        for start, iterations in (("warm", max_iter), ("cold", cold_max_iter)):
            opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                    "ipopt.max_iter": iterations, **(ipopt or {})}
            if derivatives == "numpy":
                self._solvers[start], keep = ipopt_solver(self._program, opts)
                self._callbacks += keep  # CasADi holds no reference to them
            else:
                self._solvers[start] = _casadi_solver(model, N, C, d, target, velocity, dt,
                                                      self._a, self._c, symbolic, opts)
        self._solver = self._solvers["warm"]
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
        start = "cold" if self._guess is None else "warm"
        self._solver = self._solvers[start]
        guess = self._initial(z0)
        if not np.all(np.isfinite(guess)):
            self.status = "failed: the model's rollout from this state is not finite"
            return self.fallback()
        self._program.z0 = z0  # the numpy program reads it; the CasADi one takes it as p
        parameter = {"p": z0} if self._derivatives == "casadi" else {}
        sol = self._solver(x0=guess, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg,
                           ubg=self._ubg, **parameter)
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(w)):
            self.status = "failed: " + stats["return_status"]
            return self.fallback()
        violation = float(np.max(np.abs(self._program.constraints(w, z0)[: n_z * N])))
        U, X = self._program.forces(w, z0)[:, 0], self._program.positions(w)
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
        self.plan = {"forces": U, "positions": X, "lifted": Z, "v": V,
                     "lifted0": z0, "iterations": stats["iter_count"], "violation": violation}
        return float(U[0])


def _casadi_solver(model, N, C, d, target, velocity, dt, a, c, symbolic, opts):
    """IPOPT on the networks written into CasADi, with CasADi's automatic derivatives."""
    ca = casadi()
    n_z, n_u = model.config.n_z, model.config.n_u
    # SX (scalar graphs) is fastest for small networks; MX keeps big ones as matrix ops
    sym = getattr(ca, symbolic or ("SX" if n_z * model.config.icnn_width <= 4096 else "MX"))
    z, v = sym.sym("z", n_z), sym.sym("v", n_u)
    cse = {"cse": True}  # common subexpressions: dense layers expand to scalar graphs
    g = ca.Function("g", [z, v], [icnn_casadi(icnn_weights(model.dynamics.icnn),
                                              ca.vertcat(z, v))], cse)
    Z, V, z0 = ca.MX.sym("Z", n_z, N), ca.MX.sym("V", n_u, N), ca.MX.sym("z0", n_z)
    Z_prev = ca.horzcat(z0, Z[:, :-1])
    constraints = [ca.vec(Z - g.map(N)(Z_prev, V))]
    U_n = V
    if model.kind == "extended":  # the decoder h_z^{-1}(v), normalized units
        dec = ca.Function("dec", [z, v], [v + mlp_casadi(model.control_map.decoder,
                                                         ca.vertcat(z, v))], cse)
        U_n = dec.map(N)(Z_prev, V)
    U = (U_n - c[:, None]) / a[:, None]  # physical forces (n_u, N)
    if model.kind == "extended":
        constraints.append(ca.vec(U))
    Y = ca.mtimes(ca.DM(C), Z) + d  # (x, [v]) at steps 1..N
    if velocity == "head":
        vel = Y[1, :]
    else:
        x_now = ca.mtimes(ca.DM(C[:1]), z0) + d[0]
        vel = (Y[0, :] - ca.horzcat(x_now, Y[0, :-1])) / dt
    cost = Q_X * ca.sumsqr(Y[0, :] - target) + Q_V * ca.sumsqr(vel) + R_U * ca.sumsqr(U)
    w = ca.vertcat(ca.vec(Z), ca.vec(V))
    return ca.nlpsol("ekm_mpc", "ipopt", {"x": w, "p": z0, "f": cost,
                                          "g": ca.vertcat(*constraints)}, opts)
