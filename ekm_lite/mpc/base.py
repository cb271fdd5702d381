"""What every controller shares: the call convention, input checks, clipping and fallback.

A controller is called with the history a real one would have, positions y_0..y_T (T + 1, 1)
and past forces u_0..u_{T-1} (T, 1), and returns the next force as a float inside
[-c_max, c_max]. Subclasses implement :meth:`.Controller.solve`; when a solve fails they fall
back to the next force of their previous plan and say so in :attr:`.Controller.status`.
"""

from __future__ import annotations

import contextlib
import functools
import importlib

import numpy as np
import torch

from ekm_lite._checks import as_float_array


def _optional(module: str, extra: str = "mpc"):
    try:
        return importlib.import_module(module)
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(f"ekm_lite.mpc needs the optional dependency {module!r}: "
                          f"pip install 'ekm_lite[{extra}]'") from err


def casadi():
    """The casadi module, or a clear ImportError."""
    return _optional("casadi")


def cvxpy():
    """The cvxpy module, or a clear ImportError."""
    return _optional("cvxpy")


@functools.cache
def _threadpools():
    """threadpoolctl's view of the loaded BLAS / OpenMP libraries (a scan takes about 5 ms).

    Cached between solves; every new controller clears it, so libraries its construction loaded
    (scipy's BLAS, say) are limited too.
    """
    return _optional("threadpoolctl").ThreadpoolController()


@contextlib.contextmanager
def limit_threads(n: int = 1):
    """Run a solve on ``n`` BLAS / OpenMP / torch threads, whatever the caller set.

    On a 2-core machine, multithreaded BLAS slowed small solves several times over, so every
    controller times itself under the same limit.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with _threadpools().limit(limits=n):
            yield
    finally:
        torch.set_num_threads(before)


class Controller:
    """Base class of the MPC controllers.

    Attributes:
        target, c_max: the task.
        history: T, the number of past forces the controller reads.
        plan: the last plan (a dict of arrays: ``forces`` and predicted ``positions``, ...).
        status: "solved", or what went wrong in the last solve.
        clipped: how many returned forces were clipped to the bound since :meth:`reset`.
        fallbacks: how many steps used the shifted previous plan since :meth:`reset`.
    """

    kind = "base"

    def __init__(self, target: float, c_max: float, history: int):
        if not (np.isfinite(target) and np.isfinite(c_max) and c_max > 0):
            raise ValueError(f"need a finite target and c_max > 0, got {target}, {c_max}")
        self.target, self.c_max, self.history = float(target), float(c_max), int(history)
        _threadpools.cache_clear()  # rescan at the first solve: construction may load BLAS
        self.reset()

    def reset(self) -> None:
        """Forget warm starts and counters (call before each closed loop)."""
        self.plan: dict | None = None
        self.status = "not solved"
        self.clipped = 0
        self.fallbacks = 0
        self._shift = 0

    def __call__(self, y_hist, u_hist) -> float:
        T = self.history
        y_hist = as_float_array("y_hist", y_hist, 2, 1)
        u_hist = as_float_array("u_hist", u_hist, 2, 1)
        if y_hist.shape[0] != T + 1 or u_hist.shape[0] != T:
            raise ValueError(f"{self.kind} controller reads T = {T}: y_hist must be "
                             f"({T + 1}, 1) and u_hist ({T}, 1), got {y_hist.shape} and "
                             f"{u_hist.shape}")
        with limit_threads():  # the whole step, the lift included, on one thread
            u = self.solve(y_hist, u_hist)
        if self.status == "solved":
            self._shift = 0
        if abs(u) > self.c_max * (1 + 1e-6):  # beyond a solver's bound tolerance
            self.clipped += 1
        return float(np.clip(u, -self.c_max, self.c_max))

    def solve(self, y_hist: np.ndarray, u_hist: np.ndarray) -> float:
        """The next force from checked (T + 1, 1) positions and (T, 1) forces; sets ``status``.

        Subclasses implement it; calling the controller checks the inputs, limits the threads
        and clips the result to the bound.
        """
        raise NotImplementedError

    def fallback(self) -> float:
        """The next force of the previous plan (0 if there is none); counts the fallback."""
        self.fallbacks += 1
        self._shift += 1
        if self.plan is None or self._shift >= len(self.plan["forces"]):
            return 0.0
        return float(self.plan["forces"][self._shift])
