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
program's derivatives in numpy: :mod:`ekm_lite.mpc.nlp`; see :mod:`ekm_lite.mpc.ccp` for
the convex-programming view).
"""

from __future__ import annotations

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
            convex-concave procedure (:mod:`ekm_lite.mpc.ccp`) instead of IPOPT.

    Raises:
        ValueError: an unknown kind, or a model of the wrong class.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown controller kind {kind!r}; choose from {KINDS}")
    if kind == "nmpc":
        from ekm_lite.mpc.nmpc import NonlinearMPC

        return NonlinearMPC(target, c_max, **options)
    if model is None:
        from ekm_lite.pretrained import load_pretrained

        model = load_pretrained(*DEFAULT_MODELS[kind])
    if model.kind != kind:
        raise ValueError(f"a {kind!r} controller needs a {kind!r} model, got {model.kind!r}")
    if kind == "koopman":
        from ekm_lite.mpc.linear import KoopmanMPC

        return KoopmanMPC(model, target, c_max, **options)
    if options.pop("solver", "ipopt") == "ccp":
        if kind != "convex":
            raise ValueError("solver='ccp' is implemented for the convex controller only")
        from ekm_lite.mpc.ccp import CCPMPC

        return CCPMPC(model, target, c_max, **options)
    from ekm_lite.mpc.convex import ConvexMPC

    return ConvexMPC(model, target, c_max, **options)


__all__ = ["DEFAULT_MODELS", "KINDS", "TASKS", "ClosedLoop", "Controller", "Task",
           "limit_threads", "make_controller", "run_closed_loop", "stage_costs"]
