"""The valid prediction horizon and its statistics: arrays in, numbers out.

The paper judges each model by eye on one trajectory ("predicts out to about 90 timesteps").
Here the same idea is made a number per window and summarized over many held-out windows::

    horizon(window) = the number of leading predicted steps whose absolute error is <= eps,

0 if the very first prediction misses and the window length if none does. With several
predicted outputs a step counts as valid only if every output is within eps; a NaN or inf
prediction (a model that diverged) is a miss.
"""

from __future__ import annotations

import numpy as np

from ekm_lite._checks import as_float_array


def valid_horizon(prediction, truth, eps: float) -> np.ndarray:
    """Per-window valid prediction horizon.

    Args:
        prediction: (B, n) or (B, n, n_out) predicted outputs.
        truth: the true outputs, same shape as ``prediction``.
        eps: error tolerance in the outputs' units (> 0).

    Returns:
        For each window, the count of leading steps with ``|error| <= eps``, as a (B,) int
        array.

    Example:
        >>> valid_horizon([[0.0, 0.05, 0.3, 0.0]], [[0.0, 0.0, 0.0, 0.0]], eps=0.1)
        array([2])
    """
    prediction = _outputs_last(prediction)  # NaN / inf allowed: a diverged step is a miss
    if prediction.ndim != 3:
        raise ValueError(f"prediction must be (B, n) or (B, n, n_out), got {prediction.shape}")
    truth = as_float_array("truth", _outputs_last(truth), 3)
    if truth.shape != prediction.shape:
        raise ValueError(f"prediction {prediction.shape} and truth {truth.shape} differ in shape")
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    ok = np.all(np.abs(prediction - truth) <= eps, axis=-1)  # (B, n)
    first_miss = np.argmin(ok, axis=1)  # index of the first False (0 if all True)
    return np.where(ok.all(axis=1), ok.shape[1], first_miss).astype(int)


def _horizon_stats(horizons) -> dict[str, float]:
    """Median, mean, quartiles and count of per-window horizons.

    Returns:
        dict with keys ``median``, ``mean``, ``q25``, ``q75``, ``n``.
    """
    h = np.asarray(horizons, dtype=np.float64).ravel()
    if h.size == 0:
        raise ValueError("horizon_stats needs at least one horizon")
    q25, median, q75 = np.percentile(h, [25, 50, 75])
    return {"median": float(median), "mean": float(h.mean()), "q25": float(q25),
            "q75": float(q75), "n": int(h.size)}


class HorizonTable(dict):
    """Horizon statistics of several predictors: ``table[name][eps] = _horizon_stats(...)``.

    A dict that prints as a markdown table (``print(table)``; a notebook renders it).
    """

    def __str__(self) -> str:
        from ekm_lite.tables import markdown_table

        eps_values = sorted({e for by_eps in self.values() for e in by_eps})
        header = ["predictor"] + [f"eps {e:g}: median / mean / q25-q75" for e in eps_values]
        body = []
        for name, by_eps in self.items():
            cells = []
            for e in eps_values:
                s = by_eps.get(e)
                cells.append("" if s is None else f"{s['median']:.1f} / {s['mean']:.1f} / "
                                                  f"{s['q25']:.0f}-{s['q75']:.0f}")
            body.append([name, *cells])
        return markdown_table(header, body)

    def _repr_markdown_(self) -> str:
        return str(self)

    def __or__(self, other: dict) -> HorizonTable:
        return HorizonTable({**self, **other})


def _outputs_last(a) -> np.ndarray:
    """(B, n) -> (B, n, 1); anything else unchanged."""
    a = np.asarray(a, dtype=np.float64)
    return a[..., None] if a.ndim == 2 else a

