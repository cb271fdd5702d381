"""What every controller shares: the call convention, the state, warm starts and fallback.

A controller is called with the history a real one would have, positions y_0..y_T (T + 1, 1)
and past forces u_0..u_{T-1} (T, 1), and returns the next force as a float inside
[-c_max, c_max]. :class:`Controller` owns everything around the optimization: the input
checks, the thread limit, the state estimate (:meth:`~ekm_lite.mpc.Controller.state`: the
model's lift for a learned controller), the previous solution shifted by one step as the next
warm start, the plan, and the fallback to the previous plan when a solve fails. A controller
file holds only its own program: :meth:`~ekm_lite.mpc.Controller.optimize` maps a state to a
plan, or raises ``SolveError``. The cost it plans with is ``Controller.cost``, the
tracking cost (``ekm_lite.mpc._tracking``) with the controlled system's timestep.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import torch
from numpy.typing import ArrayLike

from ekm_lite._checks import as_float_array, check_bounds, optional_import
from ekm_lite._threads import torch_threads
from ekm_lite.models.base import LiftedModel
from ekm_lite.mpc._tracking import VELOCITIES, TrackingCost
from ekm_lite.systems.double_well import DoubleWell


def casadi():
    """The casadi module, or a clear ImportError."""
    return optional_import("casadi", "mpc")


def cvxpy():
    """The cvxpy module, or a clear ImportError."""
    return optional_import("cvxpy", "mpc")


@functools.cache
def _threadpools():
    """threadpoolctl's view of the loaded BLAS / OpenMP libraries, cached between solves (every
    new controller clears it, so libraries its construction loaded are limited too)."""
    return optional_import("threadpoolctl", "mpc").ThreadpoolController()


@contextlib.contextmanager
def limit_threads(n: int = 1):
    """Run a solve on ``n`` BLAS / OpenMP / torch threads, whatever the caller set."""
    with torch_threads(n), _threadpools().limit(limits=n):
        yield


class SolveError(RuntimeError):
    """A solve gave no usable plan; the controller falls back to its previous one."""


class Controller:
    """Base class of the MPC controllers.

    Subclasses implement :meth:`optimize` and :meth:`state` (the learned controllers plan on
    the model's lifted state); a controller too simple for a plan may override :meth:`solve`
    instead. :func:`~ekm_lite.mpc.make_controller` builds the shipped ones.

    Args:
        target, c_max: the task.
        history: T, the number of past forces the controller reads.
        horizon: N, the steps it plans ahead.
        velocity: the cost's velocity source, "head" (the model's velocity output) or
            "difference" (differences of consecutive predicted positions over ``dt``).
        well: the controlled system (default: the paper's double well); its ``dt`` is the
            cost's.

    Attributes:
        cost: the tracking cost the plans minimize, the closed loop's (``Task.cost``) with
            this controller's velocity source and timestep: ``q_x``, ``q_v``, ``r_u``,
            ``target``, ``stage(Y, forces, x_now)``.
        plan: the last plan (a dict of arrays: ``forces`` and predicted ``positions``, ...).
        status: "solved", or what went wrong in the last solve.
        clipped: how many returned forces were clipped to the bound since :meth:`reset`.
        fallbacks: how many steps used the shifted previous plan since :meth:`reset`.
    """

    kind = "base"

    def __init__(self, target: float, c_max: float, history: int, horizon: int = 1,
                 velocity: str = "head", well: DoubleWell | None = None):
        if not (np.isfinite(target) and np.isfinite(c_max) and c_max > 0):
            raise ValueError(f"need a finite target and c_max > 0, got {target}, {c_max}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.target, self.c_max, self.history = float(target), float(c_max), int(history)
        self.horizon = int(horizon)
        self.well = well or DoubleWell()
        self.cost = TrackingCost(self.target, velocity, self.well.dt)
        _threadpools.cache_clear()  # rescan at the first solve: construction may load BLAS
        self.reset()

    @property
    def velocity(self) -> str:
        """The cost's velocity source, "head" or "difference"."""
        return self.cost.velocity

    def reset(self) -> None:
        """Forget warm starts and counters (call before each closed loop)."""
        self.plan: dict | None = None
        self.status = "not solved"
        self.clipped = 0
        self.fallbacks = 0
        self._shift = 0
        self._solution: tuple | None = None

    def __call__(self, y_hist: ArrayLike, u_hist: ArrayLike) -> float:
        T = self.history
        y_hist = as_float_array("y_hist", y_hist, 2, 1)
        u_hist = as_float_array("u_hist", u_hist, 2, 1)
        if y_hist.shape[0] != T + 1 or u_hist.shape[0] != T:
            raise ValueError(f"{self.kind} controller reads T = {T}: y_hist must be "
                             f"({T + 1}, 1) and u_hist ({T}, 1), got {y_hist.shape} and "
                             f"{u_hist.shape}")
        with limit_threads():  # the whole step, the lift included, on one thread
            u = self.solve(y_hist, u_hist)
        if abs(u) > self.c_max * (1 + 1e-6):  # beyond a solver's bound tolerance
            self.clipped += 1
        return float(np.clip(u, -self.c_max, self.c_max))

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> float:
        """The next force from checked (T + 1, 1) positions and (T, 1) forces; sets ``status``.

        Estimates the state, optimizes a plan from it and returns the plan's first force; if
        :meth:`optimize` raises ``SolveError``, returns the previous plan's next force.
        """
        state = self.state(y_hist, u_hist)
        try:
            plan = self.optimize(state)
        except SolveError as err:
            self.status = f"failed: {err}"
            return self.fallback()
        self.status = plan.pop("status", "solved")
        self.plan, self._shift = plan, 0
        return self._control(plan["forces"][0])

    def _control(self, value) -> float:
        """A plan's control as this controller returns it: one force, a float."""
        return float(value)

    def state(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """The state the plan starts from, estimated from the history."""
        raise NotImplementedError

    def optimize(self, state: np.ndarray) -> dict:
        """A plan from ``state``: a dict with ``forces`` (N,) and whatever else it predicts.

        A plan may carry a ``status`` (default "solved") that says how it was reached.
        Subclasses store what the next step should start from with
        :meth:`keep`.

        Raises:
            SolveError: no usable plan.
        """
        raise NotImplementedError

    def keep(self, *arrays: np.ndarray) -> None:
        """Store a solution (arrays over the horizon, time first) to warm start the next step."""
        self._solution = arrays

    def warm_start(self) -> tuple | None:
        """The kept solution shifted by one step, its last step repeated (None after reset)."""
        if self._solution is None:
            return None
        return tuple(np.concatenate([a[1:], a[-1:]]) for a in self._solution)

    def fallback(self) -> float:
        """The next force of the previous plan (0 if there is none); counts the fallback."""
        self.fallbacks += 1
        self._shift += 1
        if self.plan is None or self._shift >= len(self.plan["forces"]):
            return self._control(0.0)
        return self._control(self.plan["forces"][self._shift])


class LearnedController(Controller):
    """A controller that plans on a learned model's lifted state.

    Args:
        model: the trained model, of one of the class's ``model_kinds``.
        target, c_max, horizon, velocity, well: as for :class:`Controller`.

    Attributes:
        model: the model, in eval mode.
        scale: (a, c) with ``model.normalize_u(u) = a u + c`` (:func:`control_affine`).
        C, d: the rows of the lifted state giving the outputs the cost reads
            (:func:`output_map`).

    Raises:
        ValueError: a model of another kind, or ``c_max`` outside its training box.
    """

    model_kinds: tuple[str, ...] = ()

    def __init__(self, model: LiftedModel, target: float, c_max: float, horizon: int,
                 velocity: str = "head", well: DoubleWell | None = None):
        if model.kind not in self.model_kinds:
            raise ValueError(f"{type(self).__name__} needs a model of kind "
                             f"{' or '.join(map(repr, self.model_kinds))}, got {model.kind!r}")
        self.model = model.eval()
        self.scale = control_affine(model, c_max)
        self.C, self.d = output_map(model, velocity)
        super().__init__(target, c_max, model.history, horizon, velocity, well)

    def state(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """z_T, the model's lift of one history (T + 1, n_y), (T, n_u), as float64."""
        with torch.no_grad():
            z = self.model.lift(torch.as_tensor(y_hist[None], dtype=torch.float32),
                                torch.as_tensor(u_hist[None], dtype=torch.float32))
        return z[0].double().numpy()


def control_affine(model: LiftedModel, c_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(a, c) with ``model.normalize_u(u) = a u + c``, for forces ``|u| <= c_max``.

    The model's normalization is affine, so its own method read at u = 0 and u = 1 (in
    float64) gives the coefficients every program writes it with.

    Raises:
        ValueError: ``+-c_max`` leaves the box of controls the model was trained on.
    """
    low, high = model.u_bounds
    n_u = low.shape[0]
    check_bounds("the force bound +-c_max", np.array([[-c_max] * n_u, [c_max] * n_u]),
                 low, high, context=" (the model's training box)")
    with torch.no_grad():
        zero = torch.zeros(n_u, dtype=torch.float64)
        offset = model.normalize_u(zero)
        scale = model.normalize_u(zero + 1) - offset
    return scale.numpy(), offset.numpy()


def output_map(model: LiftedModel, velocity: str) -> tuple[np.ndarray, np.ndarray]:
    """C, d of the outputs the tracking cost reads, as rows on the lifted state.

    ``velocity="head"``: (x, v), v from the model's supervised velocity head;
    ``"difference"``: x alone (the cost differences consecutive positions).

    Raises:
        ValueError: an unknown velocity source, or a head without the quantities it needs.
    """
    names = model.config.head
    if velocity not in VELOCITIES:
        raise ValueError(f"velocity must be one of {VELOCITIES}, got {velocity!r}")
    if "x" not in names:
        raise ValueError(f"the model's head {names} has no position x to track")
    if velocity == "head" and "v" not in names:
        raise ValueError(f"the model's head {names} has no velocity: use velocity='difference'")
    rows = [names.index("x")] + ([names.index("v")] if velocity == "head" else [])
    C = np.zeros((len(rows), model.config.n_z))
    scale, mean = model.head_scale.double().numpy(), model.head_mean.double().numpy()
    for i, r in enumerate(rows):
        C[i, r] = scale[r]
    return C, mean[rows]
