"""What limits a predictor: its lift or its dynamics.

A model that leaves the truth after k steps either starts from the wrong lifted state (the lift
misreads the history) or steps it forward wrongly (the lifted dynamics). Three measurements
tell them apart:

- the error at every predicted step (median and quartiles over the windows): a smooth growth
  from a step-0 offset points at the lift, a jump after the trained rollout length at the
  dynamics leaving the region training visited;
- the lift's step-0 error in each head quantity, against the true state at time T;
- the horizon of the *true* simulator started from the head quantities the lift reads off the
  history: what exact dynamics could do from that read-out. A model far below it is limited by
  its dynamics; a model near it, by its lift. (A model whose dynamics use more of its lifted
  state than the head can exceed it: then the row is a lower bound on what the lift knows.)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ekm_lite.data import Windows
from ekm_lite.metrics import _horizon_stats, valid_horizon


@dataclass(frozen=True)
class Diagnosis:
    """The three measurements of :func:`ekm_lite.diagnose` for one predictor.

    Attributes:
        error_q25, error_median, error_q75: (n,) quartiles over the windows of the largest
            absolute output error at each predicted step.
        lift_error: head quantity -> {"median", "p90"} of ``|lifted - true|`` at time T (empty for
            a predictor without a lift).
        horizon: eps -> horizon statistics of the predictor itself.
        simulator_horizon: eps -> horizon statistics of the true simulator started from the
            lifted state (empty for a predictor without a lift).
    """

    error_q25: np.ndarray
    error_median: np.ndarray
    error_q75: np.ndarray
    lift_error: dict[str, dict[str, float]]
    horizon: dict[float, dict[str, float]]
    simulator_horizon: dict[float, dict[str, float]]

    def row(self, eps: float = 0.1, steps: Iterable[int] = (10, 30, 60)) -> dict[str, float]:
        """One flat row for a table: lift errors, horizons, the median error at some steps."""
        row: dict[str, float] = {}
        for quantity, e in self.lift_error.items():
            row[f"lift {quantity} median"] = e["median"]
            row[f"lift {quantity} p90"] = e["p90"]
        row["horizon"] = self.horizon[eps]["median"]
        row["simulator from lift"] = (self.simulator_horizon[eps]["median"]
                                      if self.simulator_horizon else float("nan"))
        for k in steps:
            row[f"error at {k}"] = float(self.error_median[k - 1])
        return row


def _lifted_head(predictor, y_hist: np.ndarray, u_hist: np.ndarray
                ) -> tuple[tuple[str, ...], np.ndarray] | None:
    """The head quantities a predictor reads off its history at time T: (names, (B, n_head)).

    A lifted model gives ``head(lift(...))``; an oracle its ``state``; anything else None.
    ``y_hist`` and ``u_hist`` may be longer than the predictor's history (the end is used).
    """
    T = predictor.history
    y, u = y_hist[:, y_hist.shape[1] - T - 1:], u_hist[:, u_hist.shape[1] - T:]
    if hasattr(predictor, "lift") and hasattr(predictor, "head"):
        import torch

        param = next(predictor.parameters())
        t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=param.device)  # noqa: E731
        with torch.no_grad():
            head = predictor.head(predictor.lift(t(y), t(u)))
        return tuple(predictor.config.head), head.double().cpu().numpy()
    if hasattr(predictor, "state") and hasattr(predictor, "state_names"):
        return tuple(predictor.state_names), np.asarray(predictor.state(y, u), np.float64)
    return None


def diagnose(predictor, windows: Windows, eps: Iterable[float] = (0.1, 0.2),
             system=None) -> Diagnosis:
    """What limits a double-well predictor: its lift or its dynamics (see the module doc).

    Args:
        predictor: anything with ``predict`` and ``history`` (the project's convention).
        windows: held-out double-well windows (:func:`ekm_lite.heldout_windows`).
        eps: the horizon tolerances.
        system: the :class:`~ekm_lite.systems.DoubleWell` the windows came from (default:
            the paper's).

    Returns:
        A :class:`~ekm_lite.diagnose.Diagnosis` of the three measurements; the true (x, v) at
        time T is recovered exactly from each window's history, and the true simulator is run
        from the (x, v) the lift reads off.

    Example:
        >>> from ekm_lite.baselines import OracleDoubleWell
        >>> from ekm_lite.evaluate import heldout_windows
        >>> w = heldout_windows(n_windows=20, horizon=30)
        >>> d = diagnose(OracleDoubleWell(0.01), w, eps=(0.1,))
        >>> round(d.lift_error["v"]["median"], 6)
        0.01
    """
    from ekm_lite.systems.double_well import DoubleWell

    system = DoubleWell() if system is None else system
    eps, names = tuple(eps), ("x", "v")
    true_state = system.recover_state(windows.y_hist, windows.u_hist)  # (B, 2): x_T, v_T
    prediction = windows.predict(predictor)  # (B, n, n_out)
    truth = windows.head[..., : prediction.shape[-1]]
    error = np.abs(prediction - truth).max(-1)  # (B, n)
    error = np.where(np.isfinite(error), error, np.inf)
    q25, median, q75 = np.percentile(error, [25, 50, 75], axis=0)
    lift_error, simulator_horizon = {}, {}
    read = _lifted_head(predictor, windows.y_hist, windows.u_hist)
    if read is not None:
        lifted_names, lifted = read
        start = np.array(true_state, np.float64)  # (B, 2), the lift's read-out put in below
        for j, name in enumerate(lifted_names):
            if name in names:
                e = np.abs(lifted[:, j] - start[:, names.index(name)])
                lift_error[name] = {"median": float(np.median(e)),
                                    "p90": float(np.percentile(e, 90))}
                start[:, names.index(name)] = lifted[:, j]
        if all(n in lifted_names for n in names):
            rerun = system.simulate(start, windows.u_future)[:, 1:, :1]  # (B, n, 1)
            simulator_horizon = {e: _horizon_stats(valid_horizon(rerun, truth, e)) for e in eps}
    return Diagnosis(q25, median, q75, lift_error,
                     {e: _horizon_stats(valid_horizon(prediction, truth, e)) for e in eps},
                     simulator_horizon)
