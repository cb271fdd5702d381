"""The control tasks on the true double well and the closed loop that judges a controller.

A task starts the particle at rest at x = -1 (the history a controller sees: T + 1 positions of
-1 and T zero forces) and asks it to bring the particle to rest at ``target`` with forces
``|u| <= c_max`` over 150 steps of 0.1 s. The closed-loop cost is ::

    J = sum_{k=1..150} [(x_k - target)^2 + 0.1 v_k^2] + sum_{k=0..149} 0.01 u_k^2

and a run succeeds when ``|x - target| < 0.05`` and ``|v| < 0.05`` on each of its last 10 steps.
``Task.cost`` is that cost (the tracking cost every controller plans with, on the true states).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ekm_lite._checks import check_bounds
from ekm_lite.mpc._tracking import TrackingCost
from ekm_lite.systems.double_well import DoubleWell


@dataclass(frozen=True)
class Task:
    """One closed-loop task on the double well.

    Attributes:
        name: a short label.
        target: the position to bring the particle to rest at.
        c_max: the force bound.
        steps: closed-loop steps of 0.1 s.
        x0: the start position (at rest).
        best_cost: the best open-loop cost over the whole run found offline on the true map,
            for reference only.

    Example:
        >>> task = Task("test", target=1.0, c_max=1.0)
        >>> task.cost.q_x, task.cost.q_v, task.cost.r_u   # the weights of J
        (1.0, 0.1, 0.01)
        >>> states = np.array([[-1.0, 0.0], [0.0, 1.0]])  # [x, v] at steps 0 and 1
        >>> float(task.cost.stage(states[1:], [0.5]).sum())   # (0 - 1)^2 + 0.1 + 0.01 / 4
        1.1025
    """

    name: str
    target: float
    c_max: float
    steps: int = 150
    x0: float = -1.0
    best_cost: float | None = None

    @property
    def cost(self) -> TrackingCost:
        """The closed-loop cost J. ``cost.stage(states[1:], forces)`` is the cost of each step
        k = 0..N-1, ``r_u u_k^2`` plus the state cost at k + 1, for true states (N + 1, 2)
        [x, v] from the start; ``cost.q_x``, ``cost.q_v``, ``cost.r_u`` are its weights."""
        return TrackingCost(self.target)


#: The closed-loop tasks by name, A (well to well) and B (hilltop) at several force bounds.
TASKS = {
    "A": Task("A: well to well, |u| <= 1", 1.0, 1.0, best_cost=89.12),
    "B": Task("B: hilltop, |u| <= 1", 0.0, 1.0, best_cost=17.60),
    "A5": Task("A: well to well, |u| <= 5", 1.0, 5.0, best_cost=24.76),
    "B5": Task("B: hilltop, |u| <= 5", 0.0, 5.0, best_cost=5.139),
    "A05": Task("A: well to well, |u| <= 0.5", 1.0, 0.5, best_cost=205.44),
}


@dataclass
class ClosedLoop:
    """What one closed loop did.

    Attributes:
        states: (steps + 1, 2) true [x, v].
        forces: (steps,) applied forces.
        solve_times: (steps,) seconds the controller took for each force.
        cost: the closed-loop cost J.
        success: at rest at the target (``|x - target|``, ``|v| < 0.05``) on the last 10 steps.
        arrival: first step from which the particle stays in that box to the end (None if not).
        clipped: how many returned forces the controller reported clipped to the bound.
    """

    task: Task
    states: np.ndarray
    forces: np.ndarray
    solve_times: np.ndarray
    cost: float
    success: bool
    arrival: int | None
    clipped: int = 0
    plans: list = field(default_factory=list, repr=False)


def in_box(states: np.ndarray, target: float, tol: float = 0.05) -> np.ndarray:
    """(N,) whether each state is at rest at the target."""
    return (np.abs(states[:, 0] - target) < tol) & (np.abs(states[:, 1]) < tol)


def run_closed_loop(controller: Callable[[np.ndarray, np.ndarray], float], task: Task,
                    steps: int | None = None, well: DoubleWell | None = None,
                    keep_plans: bool = False) -> ClosedLoop:
    """Run ``controller`` on the true double well for one task, through
    :class:`~ekm_lite.envs.DoubleWellEnv`.

    The controller sees only past positions and forces: at step k it gets the positions
    x_{k-T}..x_k (T + 1, 1) and forces u_{k-T}..u_{k-1} (T, 1), where T = ``controller.history``
    and the times before the start repeat the initial rest.

    Args:
        controller: a callable ``(y_hist, u_hist) -> float`` with ``history`` and ``reset()``.
        task: the task.
        steps: override the task's number of steps (short runs in tests and chapters).
        well: the true system (default: the paper's double well).
        keep_plans: store a copy of ``controller.plan`` after every step.

    Raises:
        ValueError: a controller returned a non-finite force or one outside +-c_max.

    Example:
        >>> class Push:   # any callable with ``history`` and ``reset()`` is a controller
        ...     history = 1
        ...     def reset(self): pass
        ...     def __call__(self, y_hist, u_hist): return 1.0
        >>> run = run_closed_loop(Push(), Task("push", target=1.0, c_max=1.0), steps=3)
        >>> run.states.shape, run.success
        ((4, 2), False)
    """
    from ekm_lite.envs import DoubleWellEnv  # gymnasium, imported when a loop runs

    well = well or DoubleWell()
    steps = task.steps if steps is None else steps
    env = DoubleWellEnv(c_max=task.c_max, target=task.target, state0=(task.x0, 0.0),
                        max_steps=None, well=well)
    _, info = env.reset()
    T = controller.history
    controller.reset()
    x_hist = [task.x0] * (T + 1)
    u_hist = [0.0] * T
    states = np.zeros((steps + 1, 2))
    states[0] = info["state"]
    forces, times, plans = np.zeros(steps), np.zeros(steps), []
    for k in range(steps):
        start = time.perf_counter()
        u = controller(np.array(x_hist[-(T + 1):])[:, None], np.array(u_hist[-T:] if T else [])
                       .reshape(T, 1))
        times[k] = time.perf_counter() - start
        if not np.isfinite(u):
            raise ValueError(f"controller returned the non-finite force {u!r} at step {k}")
        check_bounds(f"the force at step {k}", np.array([u], dtype=float), -task.c_max,
                     task.c_max, context=" (the task's bound +-c_max)")
        obs, _, _, _, info = env.step(float(u))  # the env clips within 1e-9 of the bound
        forces[k], states[k + 1] = info["force"], info["state"]
        x_hist.append(float(obs[0]))
        u_hist.append(forces[k])
        if keep_plans:
            plans.append(getattr(controller, "plan", None))
    ok = in_box(states[1:], task.target)
    success = bool(steps >= 10 and ok[-10:].all())
    arrival = None
    if ok[-1]:
        outside = np.flatnonzero(~ok)
        arrival = int(outside[-1] + 2) if len(outside) else 1
    cost = float(task.cost.stage(states[1:], forces).sum())
    return ClosedLoop(task, states, forces, times, cost, success, arrival,
                      int(getattr(controller, "clipped", 0)), plans)
