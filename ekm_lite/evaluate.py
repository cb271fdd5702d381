"""Held-out windows and horizon statistics for any predictor of the ``predict`` convention.

Every predictor is judged on the same future steps: the windows are cut with a history long
enough for all of them (``max_history``), and a predictor with a shorter history T sees only the
last T + 1 observations and T controls of each window.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ekm_lite.data import _EVAL_SEED, _WINDOWS_PER_CHAIN, Windows, _heldout_layout, _make_windows
from ekm_lite.metrics import HorizonTable, _horizon_stats, valid_horizon
from ekm_lite.systems.double_well import DoubleWell
from ekm_lite.systems.quadruped import Quadruped

_SIMULATORS = {"double_well": DoubleWell, "quadruped": Quadruped}


def heldout_windows(system="double_well", n_windows: int | None = None,
                    horizon: int | None = None, max_history: int | None = None,
                    seed: int = _EVAL_SEED) -> Windows:
    """Non-overlapping held-out windows from trajectories of seed ``seed``.

    Each simulated run of the held-out data holds 20 windows of ``max_history + horizon + 1``
    observations; no observation is shared between two windows. Left out, the sizes are those
    the system's cards are scored on: for the double well 1,000 windows of 200 steps, for the
    quadruped 400 windows of 120 steps (cached after the first call); history 8.

    Args:
        system: ``"double_well"``, ``"quadruped"``, or a simulator with the
            ``dataset(n_steps, n_chains, seed, progress)`` method (for example
            ``Quadruped(joint_speed=2.5)`` or ``_RestStarts()``; sizes default to the
            quadruped's for a ``Quadruped``, else to the double well's).
        n_windows: number of windows (a multiple of 20).
        horizon: predicted steps per window.
        max_history: the longest history any predictor evaluated on them may use.
        seed: data seed; never the training seed 0.

    Example:
        >>> heldout_windows(n_windows=20, horizon=30).head.shape  # the double well: x and v
        (20, 30, 2)
    """
    if isinstance(system, str):
        if system not in _SIMULATORS:
            raise ValueError(f"unknown system {system!r}: {sorted(_SIMULATORS)} or a simulator")
        name, simulator = system, _SIMULATORS[system]()
    elif hasattr(system, "dataset"):
        name, simulator = ("quadruped" if isinstance(system, Quadruped) else "double_well",
                           system)
    else:
        raise TypeError(f"system must be 'double_well', 'quadruped' or a simulator, got "
                        f"{system!r} (the number of windows is the keyword n_windows)")
    layout = _heldout_layout(name, n_windows, horizon, max_history, seed)
    if layout.n_windows % _WINDOWS_PER_CHAIN:
        raise ValueError(f"n_windows must be a multiple of {_WINDOWS_PER_CHAIN}, got "
                         f"{layout.n_windows}")
    data = simulator.dataset(n_steps=layout.n_chains * layout.chain_length,
                             n_chains=layout.n_chains, seed=layout.seed, progress=False)
    return _make_windows(data, history=layout.max_history, horizon=layout.horizon)


def horizons(predictor, windows: Windows, eps) -> np.ndarray:
    """Per-window valid horizons of ``predictor`` at tolerance ``eps``: (B,) ints.

    With a sequence of tolerances, (len(eps), B): row i at ``eps[i]``, all from one prediction
    (a rollout of every window, the costly part).

    Example:
        >>> from ekm_lite.baselines import OracleDoubleWell
        >>> w = heldout_windows(n_windows=20, horizon=30)
        >>> horizons(OracleDoubleWell(0.0), w, 0.1).shape, horizons(OracleDoubleWell(0.0), w,
        ...                                                          [0.1, 0.2]).shape
        ((20,), (2, 20))
    """
    prediction = windows.predict(predictor)
    truth = windows.head[..., : prediction.shape[-1]]
    if np.ndim(eps) == 0:
        return valid_horizon(prediction, truth, eps)
    return np.stack([valid_horizon(prediction, truth, e) for e in eps])


def horizon_table(predictors: dict, windows: Windows, eps: Iterable[float] = (0.1, 0.2)
                  ) -> HorizonTable:
    """``table[name][eps] = _horizon_stats`` for every predictor (one prediction each).

    The table prints as markdown (``print(table)``; a notebook renders it); ``table | other``
    joins two tables.
    """
    eps = tuple(eps)
    return HorizonTable({name: {e: _horizon_stats(h) for e, h in
                                zip(eps, horizons(p, windows, eps), strict=True)}
                         for name, p in predictors.items()})
