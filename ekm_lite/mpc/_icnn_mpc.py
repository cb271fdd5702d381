"""MPC over convex lifted dynamics: the Convex and the Extended Koopman model.

The plan is over lifted states z_1..z_N and transformed controls v_0..v_{N-1} with the
equality z_{k+1} = g(z_k, v_k), g the trained ICNN, solved by IPOPT from the previous plan
shifted by one step; the program and its derivatives are evaluated in numpy
(``ekm_lite.mpc._nlp``). For the Convex Koopman model v is the normalized force; for the
Extended Koopman model v = h_z(u) (see :class:`ExtendedMPC`).

Equality with a convex function is not a convex constraint, so IPOPT finds a local optimum.
``ekm_lite.mpc._ccp`` solves the same problem as a sequence of convex programs and shows
when the convex relaxation z_{k+1} >= g(z_k, v_k) is tight.
"""

from __future__ import annotations

import numpy as np
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._controller import LearnedController, SolveError, casadi
from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.mpc._nlp import LiftedProgram, ipopt_solver
from ekm_lite.systems.double_well import DoubleWell


class ConvexMPC(LearnedController):
    """MPC with a trained Convex Koopman model, solved by IPOPT.

    Args:
        model: a convex model (``load_pretrained("double_well_control", "convex")``).
        target, c_max: the task.
        horizon: N (the swing over the barrier needs about 40).
        velocity: "head" (the model's supervised v) or "difference" ((x_k - x_{k-1}) / dt).
        max_iter: IPOPT iterations per warm-started MPC step.
        cold_max_iter: IPOPT iterations for the first solve after :meth:`reset`, which has no
            previous plan and starts from a rollout under zero force, far from the optimum.
        ipopt: extra CasADi / IPOPT options (e.g. ``{"ipopt.tol": 1e-10}``).
        max_violation: a plan that stopped at ``max_iter`` is used if it violates the model's
            equations by at most this much (counted in ``unconverged``); otherwise the
            controller falls back to the shifted previous plan.
        well: the controlled system (its dt enters the difference velocity).

    Attributes:
        plan: ``forces`` (N,), ``positions`` (N,), ``lifted`` (N, n_z), ``v`` (N, n_u).
    """

    kind = "convex"
    model_kinds = ("convex",)

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 40, velocity: str = "head", max_iter: int = 100,
                 cold_max_iter: int = 500, ipopt: dict | None = None,
                 max_violation: float = 1e-3, well: DoubleWell | None = None):
        super().__init__(model, target, c_max, horizon, velocity, well)
        casadi()  # a clear ImportError before any work
        self.max_violation = max_violation
        N, n_z, n_u = horizon, model.config.n_z, model.config.n_u
        self._sizes = (N, n_z, n_u)
        self._program = LiftedProgram(AffineNet.from_icnn(model.dynamics.icnn),
                                      self._decoder_net(), N, self.C, self.d, self.cost,
                                      self.scale)
        self._lbw, self._ubw, self._lbg, self._ubg = self._bounds()
        self._solvers, self._callbacks = {}, []  # warm and cold starts: only max_iter differs
        for start, iterations in (("warm", max_iter), ("cold", cold_max_iter)):
            opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                    "ipopt.max_iter": iterations, **(ipopt or {})}
            self._solvers[start], keep = ipopt_solver(self._program, opts)
            self._callbacks += keep  # CasADi holds no reference to them

    # ---- what the extended controller changes -------------------------------------------
    def _decoder_net(self) -> AffineNet | None:
        """The control map's decoder in the program (None: the control is v itself)."""
        return None

    def _bounds(self):
        """Bounds on w = [Z, V] and on the constraints: for this model a box on v."""
        N, n_z, n_u = self._sizes
        a, c = self.scale
        v_lo = np.broadcast_to(a * -self.c_max + c, (N, n_u))
        v_hi = np.broadcast_to(a * self.c_max + c, (N, n_u))
        inf = np.full(n_z * N, np.inf)
        return (np.r_[-inf, v_lo.ravel()], np.r_[inf, v_hi.ravel()], np.zeros(n_z * N),
                np.zeros(n_z * N))

    def _encode(self, zs: np.ndarray, u: np.ndarray) -> np.ndarray:
        """v of physical forces u (N, n_u) at lifted states zs (N, n_z): here normalized u."""
        a, c = self.scale
        return a * u + c

    # ---- one MPC step -------------------------------------------------------------------
    def reset(self) -> None:
        super().reset()
        self.unconverged = 0

    def _initial(self, z0: np.ndarray) -> tuple[np.ndarray, str]:
        """The starting point of IPOPT and which solver runs: warm (the shifted previous
        solution) or cold (:meth:`_cold_start`)."""
        shifted = self.warm_start()
        if shifted is not None:
            Z, V = shifted
            return np.r_[Z.ravel(), V.ravel()], "warm"
        return self._cold_start(z0), "cold"

    def _cold_start(self, z0: np.ndarray) -> np.ndarray:
        """Without a previous plan: the cheapest of a few force sequences rolled out through
        the model, under the program's own cost. The candidates are rest, a full push either
        way, and a full push that switches sign once, every 5 steps (a swing); all controls
        move together."""
        N, n_z, n_u = self._sizes
        patterns = [np.zeros(N), np.full(N, self.c_max), np.full(N, -self.c_max)]
        for k in range(5, N, 5):
            for sign in (1.0, -1.0):
                swing = np.full(N, sign * self.c_max)
                swing[k:] = -sign * self.c_max
                patterns.append(swing)
        U = np.repeat(np.stack(patterns)[:, :, None], n_u, 2)  # (P, N, n_u) physical forces
        with torch.no_grad():
            Z = self.model.rollout_lifted(
                torch.as_tensor(np.repeat(z0[None], len(U), 0), dtype=torch.float32),
                torch.as_tensor(U, dtype=torch.float32)).double().numpy()  # (P, N, n_z)
        best, best_cost = None, np.inf
        for Z_p, U_p in zip(Z, U, strict=True):
            V_p = self._encode(np.concatenate([z0[None], Z_p[:-1]]), U_p)
            w = np.r_[Z_p.ravel(), V_p.ravel()]
            cost = self._program.cost(w, z0) if np.all(np.isfinite(w)) else np.inf
            if best is None or cost < best_cost:
                best, best_cost = w, cost
        return best

    def optimize(self, z0: np.ndarray) -> dict:
        N, n_z, n_u = self._sizes
        guess, start = self._initial(z0)
        if not np.all(np.isfinite(guess)):
            raise SolveError("the model's rollout from this state is not finite")
        solver = self._solvers[start]
        self._program.z0 = z0  # the program's parameter, read by its callbacks
        sol = solver(x0=guess, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(w)):
            raise SolveError(stats["return_status"])
        violation = float(np.max(np.abs(self._program.constraints(w, z0)[: n_z * N])))
        Z, V = w[: n_z * N].reshape(N, n_z), w[n_z * N:].reshape(N, n_u)
        self.keep(Z, V)  # the next step starts here, converged or not
        plan = {"forces": self._program.forces(w, z0)[:, 0], "positions":
                self._program.positions(w), "lifted": Z, "v": V, "lifted0": z0,
                "iterations": stats["iter_count"], "violation": violation}
        if stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            return plan
        if violation <= self.max_violation:  # feasible but not optimal: still a valid plan
            self.unconverged += 1
            return {**plan, "status": f"not converged ({stats['return_status']}); plan used"}
        raise SolveError(f"{stats['return_status']}, model equations violated by "
                         f"{violation:.1e}")


class ExtendedMPC(ConvexMPC):
    """MPC with a trained Extended Koopman model, solved by IPOPT.

    The plan is over v = h_z(u); the applied force is the decoder's u = h_z^{-1}(v), and the
    task's bound is the nonlinear constraint ``|h_z^{-1}(v_k)| <= c_max`` (a state-dependent
    set in v, narrower than the v-box the model was trained on). Arguments as for
    :class:`ConvexMPC`, with ``model`` an extended model
    (``load_pretrained("double_well_control", "extended")``) whose control map is the
    paper's autoencoder, and a default horizon of 60.
    """

    kind = "extended"
    model_kinds = ("extended",)

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 60, **options):
        if model.kind == "extended" and not hasattr(model.control_map, "decoder"):
            raise ValueError("ExtendedMPC writes the paper's autoencoder control map into its "
                             "program; this model's control_map is "
                             f"{type(model.control_map).__name__}, which it does not support")
        super().__init__(model, target, c_max, horizon, **options)

    def _decoder_net(self) -> AffineNet:
        return AffineNet.from_residual_mlp(self.model.control_map.decoder)

    def _bounds(self):
        """v within the training box; the applied force h_z^{-1}(v) within the task's bound."""
        N, n_z, n_u = self._sizes
        inf = np.full(n_z * N, np.inf)
        return (np.r_[-inf, -np.ones(N * n_u)], np.r_[inf, np.ones(N * n_u)],
                np.r_[np.zeros(n_z * N), np.full(n_u * N, -self.c_max)],
                np.r_[np.zeros(n_z * N), np.full(n_u * N, self.c_max)])

    def _encode(self, zs: np.ndarray, u: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.model.control_map.encode(
                torch.as_tensor(zs, dtype=torch.float32),
                torch.as_tensor(super()._encode(zs, u), dtype=torch.float32)).double().numpy()

