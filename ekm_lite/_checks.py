"""Input checks shared by the whole package.

Every public function that takes arrays from a user runs them through these helpers, so a bad
input fails early with a ValueError that names the argument and the problem, instead of deep
inside numpy or torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

import numpy as np


def optional_import(module: str, extra: str):
    """Import an optional dependency, or raise an ImportError that says how to install it.

    Args:
        module: the module's import name (``"casadi"``).
        extra: the ``ekm_lite`` extra that installs it (``"mpc"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(f"ekm_lite needs the optional dependency {module!r} here: "
                          f"pip install 'ekm_lite[{extra}]'") from err


def as_float_array(name: str, value, ndim: int, last: int | None = None) -> np.ndarray:
    """Return ``value`` as a float64 array of ``ndim`` dimensions, checked for shape and finiteness.

    Args:
        name: the argument's name, used in error messages.
        value: anything ``np.asarray`` accepts.
        ndim: the required number of dimensions.
        last: the required size of the last axis, or None for any size.

    Raises:
        ValueError: wrong number of dimensions, wrong last axis, or NaN / inf entries.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}: {err}") from None
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {array.shape}")
    if last is not None and array.shape[-1] != last:
        raise ValueError(f"{name} must have last dimension {last}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
        raise ValueError(f"{name} contains {bad} NaN or inf entries")
    return array


def check_batch(names: Sequence[str], arrays: Sequence[np.ndarray]) -> int:
    """Check that all arrays share their first (batch) dimension and return it."""
    sizes = [a.shape[0] for a in arrays]
    if len(set(sizes)) != 1:
        listing = ", ".join(f"{n}: {s}" for n, s in zip(names, sizes, strict=True))
        raise ValueError(f"batch sizes differ ({listing})")
    return sizes[0]


def check_bounds(name: str, array: np.ndarray, low, high, tol: float = 1e-9,
                 context: str = "") -> None:
    """Raise ValueError if any entry of ``array`` lies outside ``[low, high]`` (up to ``tol``).

    ``low`` and ``high`` are scalars or per-column bounds (broadcast along the last axis);
    ``context`` is appended to the message (for example which box the bounds are).
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if array.size and (np.any(array < low - tol) or np.any(array > high + tol)):
        raise ValueError(
            f"{name} must lie in [{_fmt(low)}, {_fmt(high)}]{context}, got values in "
            f"[{array.min():g}, {array.max():g}]"
        )


def _fmt(bound: np.ndarray) -> str:
    flat = np.unique(bound)
    return f"{flat[0]:g}" if flat.size == 1 else str(bound.tolist())


def check_predict_inputs(
    y_hist,
    u_hist,
    u_future,
    history: int,
    n_y: int,
    n_u: int,
    u_bounds: tuple | None = None,
    bounds_context: str = "",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate the three arrays of the ``predict`` convention and return them as float64.

    Shapes: ``y_hist`` (B, T+1, n_y), ``u_hist`` (B, T, n_u), ``u_future`` (B, n, n_u);
    ``u_bounds`` = (low, high), scalars or per control (see :func:`check_bounds`).
    """
    y_hist = as_float_array("y_hist", y_hist, 3, n_y)
    u_hist = as_float_array("u_hist", u_hist, 3, n_u)
    u_future = as_float_array("u_future", u_future, 3, n_u)
    check_batch(("y_hist", "u_hist", "u_future"), (y_hist, u_hist, u_future))
    if y_hist.shape[1] != history + 1:
        raise ValueError(
            f"y_hist must hold history + 1 = {history + 1} observations, got {y_hist.shape[1]}"
        )
    if u_hist.shape[1] != history:
        raise ValueError(f"u_hist must hold history = {history} controls, got {u_hist.shape[1]}")
    if u_future.shape[1] < 1:
        raise ValueError("u_future must hold at least one control")
    if u_bounds is not None:
        check_bounds("u_hist", u_hist, *u_bounds, context=bounds_context)
        check_bounds("u_future", u_future, *u_bounds, context=bounds_context)
    return y_hist, u_hist, u_future


def check_chains(n_steps: int, n_chains: int) -> int:
    """The steps of each chain of a dataset of ``n_steps`` in ``n_chains`` equal chains.

    Raises:
        ValueError: not a positive multiple.
    """
    if n_steps <= 0 or n_chains <= 0 or n_steps % n_chains:
        raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of n_chains "
                         f"({n_chains})")
    return n_steps // n_chains
