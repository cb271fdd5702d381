"""Model predictive control of the double well with every model class.

One interface for every controller: ``make_controller(kind, target, c_max)`` returns a
:class:`~ekm_lite.mpc._controller.Controller`, a callable that reads past positions (T + 1, 1) and
forces (T, 1) and returns the next force, a float in [-c_max, c_max]; :func:`run_closed_loop` runs
it on the true double well for one of the :data:`TASKS`.

    >>> from ekm_lite.mpc import TASKS, make_controller, run_closed_loop
    >>> ctrl = make_controller("nmpc", target=1.0, c_max=1.0)
    >>> result = run_closed_loop(ctrl, TASKS["A"])     # doctest: +SKIP
    >>> result.success, round(result.cost, 2)          # doctest: +SKIP
    (True, 89.12)

Kinds: "nmpc" (the true model, CasADi + IPOPT: the reference), "koopman" (a condensed QP
solved by OSQP), "convex" and "extended" (IPOPT on the trained ICNN, with the program's
derivatives in numpy), and ``make_controller("convex", solver="ccp")`` (the penalty
convex-concave procedure, whose ``programs`` attribute also gives the convex relaxation).
Every controller plans with the one tracking cost a task charges (``Controller.cost``,
``Task.cost``). The submodules are private: everything a user needs is reachable from the
names below.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ekm_lite.mpc._controller import Controller
from ekm_lite.mpc._tasks import TASKS as _TASKS
from ekm_lite.mpc._tasks import run_closed_loop

if TYPE_CHECKING:
    from ekm_lite.models.base import LiftedModel

# The shipped model (system, kind) each learned controller uses by default. The koopman QP is
# cheap at any size; the ICNN controllers use compact models trained with rest starts (see
# their cards).
_DEFAULT_MODELS = {"koopman": ("double_well", "koopman"),
                   "convex": ("double_well_control", "convex"),
                   "extended": ("double_well_control", "extended")}
# The controller class for each (kind, solver), the kind's default solver first, given as
# "module:ClassName": the modules are imported on first use (their solvers are optional
# dependencies).
_CONTROLLERS = {("nmpc", "ipopt"): "ekm_lite.mpc._nmpc:NonlinearMPC",
                ("koopman", "osqp"): "ekm_lite.mpc._koopman_qp:KoopmanMPC",
                ("convex", "ipopt"): "ekm_lite.mpc._icnn_mpc:ConvexMPC",
                ("convex", "ccp"): "ekm_lite.mpc._ccp:CCPMPC",
                ("extended", "ipopt"): "ekm_lite.mpc._icnn_mpc:ExtendedMPC"}
_KINDS = tuple(dict.fromkeys(kind for kind, _ in _CONTROLLERS))


def make_controller(kind: str, target: float = 1.0, c_max: float = 1.0,
                    model: LiftedModel | None = None, solver: str | None = None,
                    **options) -> Controller:
    """A controller of the double well.

    Every controller reads the velocity the cost charges from ``velocity="head"`` (the
    model's velocity output; the NMPC knows the true one) or ``"difference"`` (differences of
    consecutive predicted positions), and plans ``horizon`` steps ahead. Its ``plan`` (a dict
    with the planned ``forces`` and predicted ``positions``), ``status``, ``cost`` (the
    tracking cost it minimizes) and ``state(y_hist, u_hist)`` (the state it plans from: the
    model's lift for a learned controller) show what it did.

    Args:
        kind: "nmpc", "koopman", "convex" or "extended".
        target: the position to bring the particle to rest at.
        c_max: the force bound.
        model: the learned model (default: the shipped compact one for the kind; "nmpc" uses
            the true double well).
        solver: "ipopt" (the default, all kinds but "koopman"), "osqp" ("koopman") or "ccp"
            ("convex": the penalty convex-concave procedure, slow, a teaching controller).
        **options: for "nmpc": ``horizon`` (60), ``max_iter``; for "koopman": ``horizon``
            (60), ``velocity``; for "convex" (``horizon`` 40) and "extended" (60):
            ``velocity``, ``max_iter`` (IPOPT iterations per warm-started step),
            ``cold_max_iter`` (for the first plan), ``ipopt`` (extra IPOPT options),
            ``max_violation`` (of the model's equations, for a plan that stopped at
            ``max_iter``). With ``solver="ccp"``: ``horizon`` (20), ``state_weights`` (plan
            with the monotone cost ``sum_k w . z_k`` instead) and the CCP's ``tau``,
            ``growth``, ``tau_max``, ``rounds``, ``tol``.

    Raises:
        ValueError: an unknown kind or solver, a model of the wrong class, or ``c_max``
            outside the model's training box.

    Example:
        >>> ctrl = make_controller("nmpc", target=0.0, c_max=1.0, horizon=20)
        >>> u = ctrl([[-1.0], [-1.0]], [[0.0]])   # positions x_0, x_1; force u_0
        >>> ctrl.status, abs(u) <= 1.0, ctrl.plan["forces"].shape
        ('solved', True, (20,))
    """
    if kind not in _KINDS:
        raise ValueError(f"unknown controller kind {kind!r}; choose from {_KINDS}")
    known = [s for k, s in _CONTROLLERS if k == kind]
    solver = known[0] if solver is None else solver
    if (kind, solver) not in _CONTROLLERS:
        raise ValueError(f"the {kind!r} controller has no solver {solver!r}; choose from "
                         f"{known}")
    module, name = _CONTROLLERS[kind, solver].split(":")
    controller = getattr(importlib.import_module(module), name)
    if kind == "nmpc":
        return controller(target, c_max, **options)
    if model is None:
        from ekm_lite.pretrained import load_pretrained

        model = load_pretrained(*_DEFAULT_MODELS[kind])
    if model.kind != kind:
        raise ValueError(f"a {kind!r} controller needs a {kind!r} model, got {model.kind!r}")
    return controller(model, target, c_max, **options)


#: The closed-loop tasks by name (a dict of ``Task``): A (well to well) and B (hilltop), at the
#: force bounds 1 (``"A"``, ``"B"``), 5 (``"A5"``, ``"B5"``) and 0.5 (``"A05"``).
TASKS = _TASKS

__all__ = ["TASKS", "make_controller", "run_closed_loop"]
