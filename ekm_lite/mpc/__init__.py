"""Model predictive control of the double well with every model class.

One interface for every controller: ``make_controller(kind, target, c_max)`` returns a callable
that reads past positions (T + 1, 1) and forces (T, 1) and returns the next force, a float in
[-c_max, c_max]; :func:`run_closed_loop` runs it on the true double well.

    >>> from ekm_lite.mpc import TASKS, make_controller, run_closed_loop
    >>> ctrl = make_controller("nmpc", target=1.0, c_max=1.0)
    >>> result = run_closed_loop(ctrl, TASKS["A"])     # doctest: +SKIP
    >>> result.success, round(result.cost, 2)          # doctest: +SKIP
    (True, 89.12)

Kinds: "nmpc" (the true model, CasADi + IPOPT: the reference), "koopman" (a condensed QP,
written in cvxpy, solved by OSQP), "convex" and "extended" (IPOPT on the trained ICNN, with the
program's derivatives in numpy; see :mod:`ekm_lite.mpc.ccp` for the convex-programming
view). Every controller is built on :class:`~ekm_lite.mpc.base.Controller` and plans with the
one tracking cost of :mod:`ekm_lite.mpc.cost`.
"""

from __future__ import annotations

import importlib

from ekm_lite.mpc.base import Controller, limit_threads
from ekm_lite.mpc.tasks import TASKS, ClosedLoop, Task, run_closed_loop, stage_costs

#: The controller kinds :func:`make_controller` builds.
KINDS = ("nmpc", "koopman", "convex", "extended")
#: The shipped model (system, kind) each learned controller uses by default. The koopman QP
#: is cheap at any size; the ICNN controllers use compact models trained with rest starts (see
#: their cards).
DEFAULT_MODELS = {"koopman": ("double_well", "koopman"),
                  "convex": ("double_well_control", "convex"),
                  "extended": ("double_well_control", "extended")}
#: The controller class :func:`make_controller` builds for each (kind, solver), given as
#: ``"module:ClassName"``; the modules are imported on first use (their solvers are optional
#: dependencies).
CONTROLLERS = {("nmpc", "ipopt"): "ekm_lite.mpc.nmpc:NonlinearMPC",
               ("koopman", "qp"): "ekm_lite.mpc.linear:KoopmanMPC",
               ("convex", "ipopt"): "ekm_lite.mpc.convex:ConvexMPC",
               ("convex", "ccp"): "ekm_lite.mpc.ccp:CCPMPC",
               ("extended", "ipopt"): "ekm_lite.mpc.convex:ExtendedMPC"}


def make_controller(kind: str, target: float = 1.0, c_max: float = 1.0, model=None,
                    **options) -> Controller:
    """A controller of the double well.

    Args:
        kind: "nmpc", "koopman", "convex" or "extended".
        target: the position to bring the particle to rest at.
        c_max: the force bound.
        model: the learned model (default: the shipped one in :data:`DEFAULT_MODELS`).
        **options: passed to the controller (``horizon``, ``velocity``, ...);
            ``solver="ccp"`` makes the convex controller solve each step by the penalty
            convex-concave procedure (:mod:`ekm_lite.mpc.ccp`) instead of IPOPT; the koopman
            controller's ``solver`` ("OSQP" or "CLARABEL") picks its QP solver.

    Raises:
        ValueError: an unknown kind or solver, or a model of the wrong class.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown controller kind {kind!r}; choose from {KINDS}")
    solver = "qp" if kind == "koopman" else options.pop("solver", "ipopt")
    if (kind, solver) not in CONTROLLERS:
        known = sorted(s for k, s in CONTROLLERS if k == kind)
        raise ValueError(f"the {kind!r} controller has no solver {solver!r}; choose from "
                         f"{known}")
    module, name = CONTROLLERS[kind, solver].split(":")
    controller = getattr(importlib.import_module(module), name)
    if kind == "nmpc":
        return controller(target, c_max, **options)
    if model is None:
        from ekm_lite.pretrained import load_pretrained

        model = load_pretrained(*DEFAULT_MODELS[kind])
    if model.kind != kind:
        raise ValueError(f"a {kind!r} controller needs a {kind!r} model, got {model.kind!r}")
    return controller(model, target, c_max, **options)


__all__ = ["CONTROLLERS", "DEFAULT_MODELS", "KINDS", "TASKS", "ClosedLoop", "Controller",
           "Task", "limit_threads", "make_controller", "run_closed_loop", "stage_costs"]
