"""The convex-programming view of Convex Koopman MPC: the relaxation and the penalty CCP.

With z_{k+1} = g(z_k, v_k), g convex, the planning problem has a convex cost but a non-convex
constraint set (an equality with a convex function). Two convex programs bracket it:

* the **relaxation** replaces the equality by z_{k+1} >= g(z_k, v_k), a convex set. Its optimum
  is a lower bound on the true one, and it is the true optimum whenever it is *tight*
  (z_{k+1} = g at the solution). That holds when the cost is non-decreasing in every lifted
  coordinate it charges and the dynamics are non-decreasing in z (pushing a state up never
  helps). A tracking cost such as (x - target)^2 is not monotone, so the solver lifts
  unobserved coordinates above g wherever that lowers the cost: the slack of
  :meth:`ConvexPrograms.relaxation` (:attr:`ConvexPlan.slack`) measures by how much.
  :meth:`CCPMPC.monotone_copy` builds dynamics for which a monotone cost makes it tight.
* the **penalty convex-concave procedure** (Lipp & Boyd, 2016) keeps z_{k+1} >= g and replaces
  z_{k+1} <= g by z_{k+1} <= g(x^i) + J(x^i)(x - x^i) + s, the linearization at the current
  iterate (which under-estimates the convex g, so the constraint is a restriction), with
  slack s >= 0 charged tau * sum(s), tau growing each round. Each round is a convex program;
  the sequence converges to a local optimum of the original problem. It is not a global
  method: "globally optimal" holds for each convex subproblem, not for the whole.

Both are built once in cvxpy with parameters (DPP) and solved with Clarabel. The controller
``make_controller("convex", solver="ccp")`` (:class:`CCPMPC`) runs the CCP every step; its
``programs`` attribute is the :class:`ConvexPrograms` object, the relaxation included.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._controller import (
    LearnedController,
    SolveError,
    control_affine,
    cvxpy,
    limit_threads,
    output_map,
)
from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.mpc._tracking import TrackingCost


def icnn_cvxpy(net: AffineNet, x):
    """An ICNN's graph as a DCP-convex cvxpy expression of an affine expression ``x`` (n_in,).

    softplus becomes ``cp.logistic`` and ReLU ``cp.pos``; every layer reads the earlier hidden
    layers through non-negative weights, so ``z_next >= icnn_cvxpy(net, x)`` is a valid convex
    constraint.

    Example:
        >>> import cvxpy as cp
        >>> from ekm_lite.nets import ICNN
        >>> x = cp.Variable(3)
        >>> icnn_cvxpy(AffineNet.from_icnn(ICNN(3, 2, width=4)), x).is_convex()
        True
    """
    cp = cvxpy()
    if net.activation not in ("softplus", "relu"):
        raise ValueError(f"an ICNN has a convex activation, got {net.activation!r}")
    act = cp.logistic if net.activation == "softplus" else cp.pos
    n_in, hidden = net.layers[0][0].shape[1], []

    def affine(A: np.ndarray, b: np.ndarray):  # A [x, s_1, .., s_l] + b, block by block
        expr, start = A[:, :n_in] @ x + b, n_in
        for s in hidden:
            expr, start = expr + A[:, start:start + s.shape[0]] @ s, start + s.shape[0]
        return expr

    for A, b in net.layers:
        hidden.append(act(affine(A, b)))
    return affine(*net.out)


@dataclass
class ConvexPlan:
    """A plan from a convex program.

    Attributes:
        forces: (N,) physical forces.
        lifted: (N, n_z) the program's lifted states z_1..z_N.
        rolled: (N, n_z) the lifted states the model gives for those forces (g rolled out).
        cost: the cost of the rolled-out states and the forces (what the plan really costs
            under the model).
        program_cost: the optimal value of the (last) convex program.
        slack: (N, n_z) z_{k+1} - g(z_k, v_k) of the program's states (>= 0).
        rounds: convex solves (1 for the relaxation).
    """

    forces: np.ndarray
    lifted: np.ndarray
    rolled: np.ndarray
    cost: float
    program_cost: float
    slack: np.ndarray
    rounds: int


class ConvexPrograms:
    """The relaxation and the penalty CCP for a Convex Koopman model (normalized v = a u + c).

    Args:
        model: a :class:`~ekm_lite.models.convex.ConvexKoopmanModel`.
        target, c_max: the task (the tracking cost of ``ekm_lite.mpc._tracking.TrackingCost``
            with the model's velocity head).
        horizon: N.
        state_weights: optional (n_z,) positive weights w: the cost becomes
            ``sum_k w . z_k + R |u_k|^2`` instead of the tracking cost. It is non-decreasing in
            every lifted state, so with dynamics non-decreasing in z
            (:meth:`CCPMPC.monotone_copy`) the relaxation is tight: the case where its optimum
            is the global one.

    Example:
        >>> from ekm_lite.mpc import make_controller
        >>> ctrl = make_controller("convex", 0.0, 1.0, solver="ccp")   # doctest: +SKIP
        >>> z0 = ctrl.state(np.full((3, 1), -1.0), np.zeros((2, 1)))   # doctest: +SKIP
        >>> plan = ctrl.programs.relaxation(z0)                        # doctest: +SKIP
        >>> plan.slack.max()   # how loose the relaxation is  # doctest: +SKIP
    """

    def __init__(self, model: LiftedModel, target: float, c_max: float, horizon: int = 20,
                 state_weights: np.ndarray | None = None):
        if model.kind != "convex":
            raise ValueError(f"ConvexPrograms needs a convex model, got {model.kind!r}")
        cp = cvxpy()
        self.model, self.N, self.target, self.c_max = model, horizon, target, c_max
        self.last_status: str | None = None  # the solver's status of the latest program
        n_z, n_u, N = model.config.n_z, model.config.n_u, horizon
        self._a, self._c = control_affine(model, c_max)  # normalized = a u + c
        self.C, self.d = output_map(model, "head")
        self.tracking = TrackingCost(target)
        P, base, _ = self.tracking.residual_map(N)  # no difference velocity: D = 0
        self._g = AffineNet.from_icnn(model.dynamics.icnn)  # float64 g, Jacobians, cvxpy
        self.z0 = cp.Parameter(n_z)
        self.Z, self.V = cp.Variable((N, n_z)), cp.Variable((N, n_u))
        self.S = cp.Variable((N, n_z), nonneg=True)
        self.tau = cp.Parameter(nonneg=True)
        # the linearization of g at step k: Jz z_k + Jv v_k + b (z_0 is known: its term is in b)
        self.Jz = [cp.Parameter((n_z, n_z)) for _ in range(N)]
        self.Jv = [cp.Parameter((n_z, n_u)) for _ in range(N)]
        self.b = [cp.Parameter(n_z) for _ in range(N)]
        prev = [self.z0] + [self.Z[k] for k in range(N - 1)]
        inputs = [cp.hstack([prev[k], self.V[k]]) for k in range(N)]
        above = [icnn_cvxpy(self._g, x) <= self.Z[k] for k, x in enumerate(inputs)]
        below = [self.Z[k] <= (self.Jz[k] @ self.Z[k - 1] if k else 0) + self.Jv[k] @ self.V[k]
                 + self.b[k] + self.S[k] for k in range(N)]
        box = [cp.abs((self.V - self._c) / self._a) <= c_max]
        Y = self.Z @ self.C.T + self.d  # (N, 2): x and v of every lifted state
        self.state_weights = None
        if state_weights is not None:
            self.state_weights = np.asarray(state_weights, float)
            if self.state_weights.shape != (n_z,) or not np.all(self.state_weights > 0):
                raise ValueError(f"state_weights must be ({n_z},) and positive")
            state_cost = cp.sum(self.Z @ self.state_weights)
        else:
            state_cost = cp.sum_squares(P @ cp.vec(Y, order="C") + base)
        cost = state_cost + self.tracking.r_u * cp.sum_squares((self.V - self._c) / self._a)
        self.cost = cost
        self._relaxed = cp.Problem(cp.Minimize(cost), above + box)
        self._ccp = cp.Problem(cp.Minimize(cost + self.tau * cp.sum(self.S)),
                               above + below + box)
        if not (self._relaxed.is_dpp() and self._ccp.is_dpp()):  # pragma: no cover
            raise RuntimeError("the convex programs are not DPP")

    # ------------------------------------------------------------------ helpers
    def rollout(self, z0: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Lifted states (N, n_z) under normalized controls V (N, n_u), float64."""
        z, out = z0, []
        for v in V:
            z = self._g(np.r_[z, v][None])[0]
            out.append(z)
        return np.array(out)

    def plan_cost(self, Z: np.ndarray, V: np.ndarray) -> float:
        """The program's cost of lifted states Z (N, n_z) and normalized controls V."""
        u = (V - self._c) / self._a
        if self.state_weights is not None:
            return float(np.sum(Z @ self.state_weights) + self.tracking.r_u * np.sum(u**2))
        return float(self.tracking.stage(Z @ self.C.T + self.d, u).sum())

    def _jacobians(self, X: np.ndarray) -> np.ndarray:
        return self._g.linearize(X).jacobian  # (N, n_z, n_z + n_u)

    def _solve(self, problem) -> None:
        with limit_threads(), warnings.catch_warnings():
            # an inaccurate solve is accepted and reported in ``status``, not printed
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver="CLARABEL")
        self.last_status = problem.status  # "optimal" or "optimal_inaccurate"
        if problem.status not in ("optimal", "optimal_inaccurate"):
            raise SolveError(f"convex program failed: {problem.status}")

    def _plan(self, z0: np.ndarray, program_cost: float, rounds: int) -> ConvexPlan:
        Z, V = np.asarray(self.Z.value), np.asarray(self.V.value)
        rolled = self.rollout(z0, V)
        prev = np.concatenate([z0[None], Z[:-1]])
        slack = Z - self._g(np.concatenate([prev, V], 1))
        return ConvexPlan((V[:, 0] - self._c[0]) / self._a[0], Z, rolled,
                          self.plan_cost(rolled, V), program_cost, slack, rounds)

    # ------------------------------------------------------------------ the two programs
    def relaxation(self, z0: np.ndarray) -> ConvexPlan:
        """Solve min cost s.t. z_{k+1} >= g(z_k, v_k) once: a lower bound, tight or not."""
        self.z0.value = np.asarray(z0, float)
        self._solve(self._relaxed)
        return self._plan(self.z0.value, float(self._relaxed.value), 1)

    def ccp(self, z0: np.ndarray, V0: np.ndarray | None = None, tau: float = 1.0,
            growth: float = 2.0, tau_max: float = 1e5, rounds: int = 60,
            tol: float = 1e-7) -> ConvexPlan:
        """The penalty convex-concave procedure from controls V0 (default: zero force).

        Stops when the slack and the change of the program's value are below ``tol``; the
        returned plan's ``rolled`` states satisfy z_{k+1} = g(z_k, v_k) exactly, and its
        ``cost`` is the cost of those states.
        """
        z0 = np.asarray(z0, float)
        self.z0.value = z0
        n_u = self.V.shape[1]
        V = np.broadcast_to(self._c, (self.N, n_u)).copy() if V0 is None else np.asarray(V0)
        Z = self.rollout(z0, V)
        last = np.inf
        for i in range(1, rounds + 1):
            X = np.concatenate([np.concatenate([z0[None], Z[:-1]]), V], 1)  # (N, n_z + n_u)
            G = self._g(X)
            n_z = z0.shape[0]
            for k, J in enumerate(self._jacobians(X)):
                self.Jz[k].value, self.Jv[k].value = J[:, :n_z], J[:, n_z:]
                # g(X_k) + J (x - X_k); at k = 0 the z-part is the known z_0 = X_0's
                self.b[k].value = G[k] - (J[:, n_z:] @ X[k, n_z:] if k == 0 else J @ X[k])
            self.tau.value = tau
            self._solve(self._ccp)
            done = i
            Z, V = np.asarray(self.Z.value), np.asarray(self.V.value)
            value = float(self._ccp.value)
            if np.asarray(self.S.value).max() < tol and abs(last - value) < tol * max(
                    1.0, abs(value)):
                break
            last, tau = value, min(tau * growth, tau_max)
        return self._plan(z0, value, done)


class CCPMPC(LearnedController):
    """Convex Koopman MPC solved by the penalty CCP each step (slow: a teaching controller).

    Each step starts the procedure from the previous plan's controls, shifted by one step.

    Args:
        model: a convex model (``load_pretrained("double_well_control", "convex")``).
        target, c_max: the task.
        horizon: N.
        state_weights: plan with the monotone cost ``sum_k w . z_k + R |u_k|^2`` instead of
            the tracking cost (see :class:`ConvexPrograms`).
        **ccp_options: passed to :meth:`ConvexPrograms.ccp` (``tau``, ``growth``, ``rounds``..).

    Attributes:
        programs: the :class:`ConvexPrograms` of the model, the task and the horizon: the
            relaxation (``programs.relaxation(z0)``) and the CCP.
    """

    kind = "convex"
    model_kinds = ("convex",)

    def __init__(self, model: LiftedModel, target: float = 1.0, c_max: float = 1.0,
                 horizon: int = 20, state_weights: np.ndarray | None = None, **ccp_options):
        super().__init__(model, target, c_max, horizon)
        self.programs = ConvexPrograms(model, target, c_max, horizon, state_weights)
        self.ccp_options = ccp_options

    def monotone_copy(self, contraction: float = 0.9) -> LiftedModel:
        """A copy of the controller's model whose ICNN is non-decreasing in the lifted state.

        The ICNN's hidden-to-hidden weights are already non-negative and softplus is
        increasing, so making every weight that reads z non-negative (``|W|`` on the z
        columns) makes each output non-decreasing in each z coordinate. Those columns are then
        scaled so that dg/dz, a non-negative matrix, has infinity norm at most ``contraction``
        everywhere (a bound that uses act' <= 1), so rollouts stay bounded. A teaching device
        for the tight relaxation, not a trained model: its predictions are not the original's.
        """
        out = copy.deepcopy(self.model)
        n_z = out.config.n_z
        icnn = out.dynamics.icnn
        with torch.no_grad():
            for layer in [*icnn.W, icnn.W_out]:
                layer.weight[:, :n_z] = layer.weight[:, :n_z].abs()
            net = AffineNet.from_icnn(icnn)
            bound = np.vstack([np.eye(n_z), np.zeros((net.layers[0][0].shape[1] - n_z, n_z))])
            for A, _ in net.layers:  # |d acts / dz| <= bound, entrywise
                bound = np.vstack([bound, np.abs(A) @ bound])
            norm = np.abs(net.out[0] @ bound).sum(1).max()  # each term is linear in the z columns
            for layer in [*icnn.W, icnn.W_out]:
                layer.weight[:, :n_z] *= contraction / norm
        return out.eval()

    def optimize(self, z0: np.ndarray) -> dict:
        shifted = self.warm_start()
        plan = self.programs.ccp(z0, None if shifted is None else shifted[0],
                                 **self.ccp_options)
        a, c = self.scale
        self.keep(a * plan.forces[:, None] + c)
        x = plan.rolled @ self.programs.C[0] + self.programs.d[0]
        return {"forces": plan.forces, "positions": x, "lifted0": z0, "rounds": plan.rounds,
                "cost": plan.cost}
