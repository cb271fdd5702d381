"""MPC of the quadruped's COM height, in closed loop on PyBullet (issue 34, item 4).

Every controller is a callable ``(y_hist (T + 1, 35), u_hist (T, 12)) -> u (12,)`` in [-1, 1]
with ``history`` and ``reset()``, the double well's convention, built on its machinery
(``ekm_lite.mpc._controller``). The traditional model's controller is the double well's
``KoopmanMPC`` (the condensed OSQP QP, solved globally) tracking a time-varying COM reference
instead of a fixed target. The Convex and Extended models' controllers solve the exact,
non-convex program by single shooting (``ekm_lite.mpc._shooting``): the 12 x N controls are the
only unknowns, a projected Gauss-Newton method moves them inside the box [-1, 1], and the
Jacobians run back through the ICNN and, for the Extended model, through the control map's
encoder. The double well's IPOPT program, with the lifted states as unknowns too, takes about
a second per step on the quadruped's 128 lifted coordinates; this one takes tens of
milliseconds. The cost over the horizon N is ::

    J = sum_{k=1..N} q (com_k - ref_k)^2 + r_u sum_{k=0..N-1} |u_k|^2 ,

with com_k = z_k[0] * head_scale[0] + head_mean[0] read off the lifted state (the shipped
models observe y in their first 35 coordinates). Call k plans for ``reference[k + 1:]``.

    >>> from ekm_lite.mpc.quadruped import TASKS, make_controller, run_quadruped_loop
    >>> reference = TASKS["sinusoid"].reference(start=0.2, horizon=10)
    >>> ctrl = make_controller("extended", reference)            # doctest: +SKIP
    >>> run = run_quadruped_loop(ctrl, TASKS["sinusoid"], seed=2)  # doctest: +SKIP
    >>> round(run.rms_cm, 1), run.tipped                          # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import ArrayLike

from ekm_lite._checks import as_float_array
from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._controller import (
    LearnedController,
    SolveError,
    _threadpools,
    control_affine,
    limit_threads,
)
from ekm_lite.mpc._koopman_qp import KoopmanMPC
from ekm_lite.mpc._quadruped_tasks import TASKS as _TASKS
from ekm_lite.mpc._quadruped_tasks import (
    SimulatorMPC,
    ZeroControl,
    run_quadruped_loop,
)
from ekm_lite.mpc._shooting import ShootingProgram
from ekm_lite.mpc._tracking import TrackingCost

#: The COM-height tasks by name (a dict of ``QuadrupedTask``): ``"steps"`` (the start height,
#: then 0.18 m, then 0.14 m) and ``"sinusoid"`` (0.17 m +- 0.02 m, a 3 s period), 120 steps each.
TASKS = _TASKS

__all__ = ["TASKS", "make_controller", "run_quadruped_loop"]

_N_Y, _N_U, _DT = 35, 12, 0.075
_Q_COM, _R_U = 1e4, 1e-2  # per m^2 of COM error (1 per cm^2) and per ``|u|^2``
_KINDS = ("koopman", "convex", "extended", "shooting")
_BASELINES = ("zero", "simulator")  # model-free


def _check_reference(reference: ArrayLike, horizon: int) -> np.ndarray:
    """``reference`` as a finite 1-D float64 array of at least ``horizon + 1`` heights.

    Raises:
        ValueError: not 1-D, NaN / inf, or too short for one plan.

    Example:
        >>> _check_reference([0.17] * 11, horizon=10).shape
        (11,)
    """
    ref = as_float_array("reference", reference, 1)  # (L,)
    if ref.shape[0] < horizon + 1:
        raise ValueError(f"reference too short: {ref.shape[0]} heights, a plan of horizon "
                         f"{horizon} needs at least {horizon + 1} (the loop plus the horizon)")
    return ref


class _Quadruped(LearnedController):
    """What every quadruped controller shares: the call convention, the reference, the cost.

    Sits between a double-well controller class and ``LearnedController`` in the MRO
    (``class _QuadKoopman(KoopmanMPC, _Quadruped)``), so the double-well class's ``__init__``
    reaches this one with the reference as its ``target``.

    Attributes:
        reference: (L,) the COM heights in m; call k plans for ``reference[k + 1:k + 1 + N]``.
        window: (N,) the heights the last call planned for.
        calls: how many calls since :meth:`reset`.
    """

    model_kinds = ("koopman", "convex", "extended")

    def __init__(self, model: LiftedModel, target, c_max: float = 1.0, horizon: int = 10,
                 velocity: str = "difference", well=None):
        if model.kind not in self.model_kinds:
            raise ValueError(f"{type(self).__name__} needs a model of kind "
                             f"{' or '.join(map(repr, self.model_kinds))}, got {model.kind!r}")
        if model.config.observed_head < 1 or model.config.head[0] != "com_height":
            raise ValueError("the model must observe the COM height as its first lifted "
                             f"coordinate, got head {model.config.head[:1]} observed "
                             f"{model.config.observed_head}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.model = model.eval()
        self.history, self.horizon, self.c_max = model.history, int(horizon), 1.0
        self.reference = _check_reference(target, self.horizon)  # (L,)
        self.target = self.reference
        self.scale = control_affine(model, 1.0)
        self.C = np.zeros((1, model.config.n_z))  # com = C z + d
        self.C[0, 0] = float(model.head_scale[0])
        self.d = np.array([float(model.head_mean[0])])
        q, r_u = getattr(self, "_weights", (_Q_COM, _R_U))
        # target 0 and no velocity weight: the reference enters through the residual offset
        self.cost = TrackingCost(0.0, "difference", _DT, q_x=q, q_v=0.0, r_u=r_u)
        _threadpools.cache_clear()
        self.reset()

    def reset(self) -> None:
        """Rewind to call 0 of the reference and forget warm starts."""
        super().reset()
        self.calls = 0
        self.window = self.reference[1:1 + self.horizon]

    def reference_offset(self) -> np.ndarray:
        """(2 N,) the cost's residual offset of the current window: -sqrt(q) ref, then zeros."""
        return np.r_[-np.sqrt(self.cost.q_x) * self.window, np.zeros(self.horizon)]

    def __call__(self, y_hist: ArrayLike, u_hist: ArrayLike) -> np.ndarray:
        T, k, N = self.history, self.calls, self.horizon
        y_hist = as_float_array("y_hist", y_hist, 2, _N_Y)  # (T+1, 35)
        u_hist = as_float_array("u_hist", u_hist, 2, _N_U)  # (T, 12)
        if y_hist.shape[0] != T + 1 or u_hist.shape[0] != T:
            raise ValueError(f"{self.kind} controller reads T = {T}: y_hist must be "
                             f"({T + 1}, {_N_Y}) and u_hist ({T}, {_N_U}), got {y_hist.shape} "
                             f"and {u_hist.shape}")
        if k + 1 + N > self.reference.shape[0]:
            raise ValueError(f"reference too short: call {k} plans for reference[{k + 1}:"
                             f"{k + 1 + N}], it has {self.reference.shape[0]} heights")
        self.window = self.reference[k + 1:k + 1 + N]  # (N,)
        with limit_threads():
            u = self.solve(y_hist, u_hist)  # (12,)
        self.calls += 1
        if np.any(np.abs(u) > 1 + 1e-6):
            self.clipped += 1
        return np.clip(u, -1.0, 1.0)

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """The plan's first controls (12,), or the previous plan's next on a ``SolveError``;
        a new plan records the reference window it was made for."""
        u = super().solve(y_hist, u_hist)
        if not self.status.startswith("failed"):
            self.plan["reference"] = self.window.copy()
        return u

    def _control(self, value) -> np.ndarray:
        """A plan's controls as the controller returns them: (12,) floats (zeros from 0)."""
        return np.broadcast_to(np.asarray(value, dtype=float), (_N_U,)).copy()

    def com(self, Z: np.ndarray) -> np.ndarray:
        """(..., ) COM heights of lifted states Z (..., n_z)."""
        return Z @ self.C[0] + self.d[0]


class _QuadKoopman(KoopmanMPC, _Quadruped):
    """The condensed QP on z' = A z + B u + b, the box [-1, 1]^12."""

    def __init__(self, model: LiftedModel, reference, horizon: int = 10):
        super().__init__(model, reference, 1.0, horizon)

    def optimize(self, z0: np.ndarray) -> dict:
        U = self.qp.solve(z0, shift=self.reference_offset())  # (N, 12)
        return {"forces": U, "positions": self.qp.outputs(z0, U)[:, 0], "lifted0": z0}


class _QuadShooting(_Quadruped):
    """The Convex or Extended model's condensed program (``ekm_lite.mpc._shooting``): a
    projected Gauss-Newton method over the 12 x N controls, warm-started from the previous
    plan.

    Args:
        model, reference, horizon: as for every quadruped controller.
        max_iterations: Gauss-Newton iterations per warm-started call.
        cold_max_iterations: the same for the first call after :meth:`reset`, which starts
            from zero controls.

    Attributes:
        iterations: the iterations of every call since :meth:`reset`.
    """

    model_kinds = ("convex", "extended")

    def __init__(self, model: LiftedModel, reference, horizon: int = 10,
                 max_iterations: int = 10, cold_max_iterations: int = 30):
        if int(max_iterations) < 1 or int(cold_max_iterations) < 1:
            raise ValueError(f"max_iterations and cold_max_iterations must be >= 1, got "
                             f"{max_iterations} and {cold_max_iterations}")
        self.max_iterations = int(max_iterations)
        self.cold_max_iterations = int(cold_max_iterations)
        super().__init__(model, reference, 1.0, horizon)
        self.kind = model.kind
        self._program = ShootingProgram(model, self.horizon, self.C, self.d, self.cost.q_x,
                                        self.cost.r_u)
        self.iterations: list[int] = []

    def reset(self) -> None:
        super().reset()
        self.iterations = []

    def optimize(self, z0: np.ndarray) -> dict:
        warm = self.warm_start()
        U0, budget = ((warm[0], self.max_iterations) if warm is not None else
                      (np.zeros((self.horizon, _N_U)), self.cold_max_iterations))
        U, com, iterations = self._program.solve(z0, self.window, U0, budget)
        self.iterations.append(iterations)
        self.keep(U)
        return {"forces": U, "positions": com, "lifted0": z0}


class _RandomShooting(_Quadruped):
    """The crude planner: the cheapest of ``samples`` uniform random control sequences,
    rolled out through the model, gives its first control; re-planned every step."""

    kind = "shooting"

    def __init__(self, model: LiftedModel, reference, horizon: int = 10, samples: int = 512,
                 seed: int = 0):
        self.samples, self.seed = int(samples), int(seed)
        super().__init__(model, reference, 1.0, horizon)

    def reset(self) -> None:
        super().reset()
        self._rng = np.random.default_rng(self.seed)

    def optimize(self, z0: np.ndarray) -> dict:
        U = self._rng.uniform(-1, 1, (self.samples, self.horizon, _N_U))  # (S, N, 12)
        with torch.no_grad():
            Z = self.model.rollout_lifted(
                torch.as_tensor(np.repeat(z0[None], self.samples, 0), dtype=torch.float32),
                torch.as_tensor(U, dtype=torch.float32)).double().numpy()  # (S, N, n_z)
        com = self.com(Z)  # (S, N)
        cost = self.cost.q_x * ((com - self.window) ** 2).sum(1) + self.cost.r_u * (
            U ** 2).sum((1, 2))  # (S,)
        if not np.any(np.isfinite(cost)):
            raise SolveError("no finite rollout")
        best = int(np.nanargmin(cost))
        return {"forces": U[best], "positions": com[best], "lifted0": z0}


_CLASSES = {"koopman": _QuadKoopman, "convex": _QuadShooting, "extended": _QuadShooting,
            "shooting": _RandomShooting}


def make_controller(kind: str, reference: ArrayLike, model: LiftedModel | None = None,
                    q: float = _Q_COM, r_u: float = _R_U, **options
                    ) -> LearnedController | ZeroControl | SimulatorMPC:
    """A controller of the quadruped's COM height (and the two baselines).

    Args:
        kind: "koopman" (OSQP QP), "convex" or "extended" (Gauss-Newton on the ICNN and,
            for "extended", the control map), "shooting" (512 random sequences through
            ``model``, the crude baseline), or the two model-free baselines: "zero" (every
            control 0) and "simulator" (the cross-entropy method on the true simulator, the
            reference; it plans in the loop's env, so run it through ``run_quadruped_loop``).
        reference: (L,) COM heights in m, one per step, L >= steps + horizon; call k plans
            for ``reference[k + 1:]``.
        model: the learned model (default ``load_pretrained("quadruped", kind)``; the
            shooting baseline defaults to the extended one).
        q, r_u: the cost's weights, per m^2 of COM error and per ``|u|^2``.
        **options: ``horizon`` (10); for "convex" and "extended" ``max_iterations`` (10
            warm-started) and ``cold_max_iterations`` (30, the first call); for
            "shooting" ``samples`` (512) and ``seed``; for "simulator" ``horizon`` (6),
            ``samples`` (16), ``elites`` (4), ``iterations`` (2), ``sigma`` and ``seed``.

    Raises:
        ValueError: an unknown kind, a bad reference (too short, NaN, not 1-D), or a model
            of the wrong kind.

    Example:
        >>> ctrl = make_controller("koopman", np.full(20, 0.17))
        >>> u = ctrl(np.full((2, 35), 0.1), np.zeros((1, 12)))
        >>> u.shape, bool(np.all(np.abs(u) <= 1)), ctrl.plan["reference"].shape
        ((12,), True, (10,))
    """
    if kind not in _KINDS + _BASELINES:
        raise ValueError(f"unknown controller kind {kind!r}; choose from {_KINDS + _BASELINES}")
    if kind in _BASELINES and model is not None:
        raise ValueError(f"the {kind!r} baseline uses no model; leave model=None")
    if kind == "simulator":
        return SimulatorMPC(reference, q=q, r_u=r_u, **options)  # checks its own horizon
    _check_reference(reference, int(options.get("horizon", 10)))
    if kind == "zero":
        return ZeroControl()
    if model is None:
        from ekm_lite import load_pretrained

        model = load_pretrained("quadruped", "extended" if kind == "shooting" else kind)
    if kind != "shooting" and model.kind != kind:
        raise ValueError(f"a {kind!r} controller needs a {kind!r} model, got {model.kind!r}")
    options.setdefault("horizon", 10)
    cls = _CLASSES[kind]
    controller = cls.__new__(cls)
    controller._weights = (float(q), float(r_u))  # read by _Quadruped.__init__
    controller.__init__(model, reference, **options)
    return controller
