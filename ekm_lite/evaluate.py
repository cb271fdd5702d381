"""Held-out windows and horizon statistics for any predictor of the ``predict`` convention.

Every predictor is judged on the same future steps: the windows are cut with a history long
enough for all of them (``max_history``), and a predictor with a shorter history T sees only the
last T + 1 observations and T controls of each window.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ekm_lite.data import Windows, make_windows
from ekm_lite.metrics import horizon_stats, valid_horizon
from ekm_lite.systems.double_well import DoubleWell

EVAL_SEED = 1  # the double-well training data uses seed 0; evaluation never does
WINDOWS_PER_CHAIN = 20


def heldout_windows(n_windows: int = 1000, horizon: int = 200, max_history: int = 8,
                    seed: int = EVAL_SEED, system=None) -> Windows:
    """Non-overlapping held-out windows from trajectories of seed ``seed``.

    Each chain of the held-out data holds ``WINDOWS_PER_CHAIN`` windows of
    ``max_history + horizon`` steps; no observation is shared between two windows.

    Args:
        n_windows: number of windows (a multiple of 20).
        horizon: predicted steps per window (the paper's Figure 2 shows 120; we score 200).
        max_history: the longest history any predictor evaluated on them may use.
        seed: data seed; never the training seed 0.
        system: a simulator with the ``dataset(n_steps, n_chains, seed, progress)`` method
            (default: the paper's ``DoubleWell``; for the quadruped see
            :func:`quadruped_windows`).
    """
    if n_windows % WINDOWS_PER_CHAIN:
        raise ValueError(f"n_windows must be a multiple of {WINDOWS_PER_CHAIN}, got {n_windows}")
    if seed == 0:
        raise ValueError("seed 0 generates the training data; held-out windows need another seed")
    system = DoubleWell() if system is None else system
    n_chains = n_windows // WINDOWS_PER_CHAIN
    length = WINDOWS_PER_CHAIN * (max_history + horizon + 1)
    data = system.dataset(n_steps=n_chains * length, n_chains=n_chains, seed=seed,
                          progress=False)
    return make_windows(data, history=max_history, horizon=horizon)


def predict_windows(predictor, windows: Windows) -> np.ndarray:
    """Run ``predictor.predict`` on windows cut for a longer history: (B, n, n_out)."""
    T, H = predictor.history, windows.u_hist.shape[1]
    if T > H:
        raise ValueError(f"predictor needs history {T}, the windows hold only {H}")
    return predictor.predict(windows.y_hist[:, H - T:], windows.u_hist[:, H - T:],
                             windows.u_future)


def horizons(predictor, windows: Windows, eps: float) -> np.ndarray:
    """Per-window valid horizons of ``predictor`` at tolerance ``eps``: (B,) ints."""
    prediction = predict_windows(predictor, windows)
    return valid_horizon(prediction, windows.head[..., : prediction.shape[-1]], eps)


def window_horizons(predictors: dict, windows: Windows, eps: Iterable[float] = (0.1, 0.2)
                    ) -> dict[str, dict[float, np.ndarray]]:
    """``horizons[name][eps]``: every predictor's valid horizon on every window, a (B,) int
    array (one prediction each)."""
    per_window = {}  # not "horizons": that is the one-predictor function above
    for name, predictor in predictors.items():
        prediction = predict_windows(predictor, windows)
        truth = windows.head[..., : prediction.shape[-1]]
        per_window[name] = {e: valid_horizon(prediction, truth, e) for e in eps}
    return per_window


def horizon_table(predictors: dict, windows: Windows, eps: Iterable[float] = (0.1, 0.2)
                  ) -> dict[str, dict[float, dict[str, float]]]:
    """``table[name][eps] = horizon_stats`` for every predictor (one prediction each)."""
    return {name: {e: horizon_stats(h) for e, h in row.items()}
            for name, row in window_horizons(predictors, windows, eps).items()}


def quadruped_windows(n_windows: int = 400, horizon: int = 120, max_history: int = 8,
                      seed: int = EVAL_SEED) -> Windows:
    """Held-out quadruped windows: 120 steps (the paper's Figure 3), 400 by default.

    51,600 simulated steps (about two minutes on two cores, cached after the first call).
    """
    from ekm_lite.systems.quadruped import Quadruped

    return heldout_windows(n_windows, horizon, max_history, seed, Quadruped())
