"""How precise must each step be? The true simulator, its state knocked off at every step.

    python benchmarks/quadruped_noise.py                  # 40 windows, ~2 minutes on 2 cores
    python benchmarks/quadruped_noise.py --windows 400 --workers 2 \
        --json book/data/quadruped_noise.json             # ~15 minutes on 2 cores

The ceiling (``OracleQuadruped``) errs once, at the start. A learned model errs at every step.
Here the true simulator restarts from each held-out window's saved state (seed 1, windows of
120 steps, ``Quadruped.ceiling_windows``) and its 12 joint angles are knocked off by +- delta
before every step (``OracleQuadruped(..., every_step=True)``): a predictor with perfect physics
whose state is as wrong after each step as delta makes it. For each delta the table gives the
one-step COM height error it makes (median / 90th percentile, cm) and its horizon within 1, 2
and 5 cm (median / q25), beside the shipped Extended model and holding the last height on the
same windows. Reading a model's one-step error off this table says what horizon a model that
errs like it, but otherwise knows the physics, could hold. With ``--json`` the rows and the
command are stored (atomically) for chapter 6.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from _record import store

from ekm_lite.baselines import HoldLast, OracleQuadruped
from ekm_lite.evaluate import predict_windows
from ekm_lite.metrics import horizon_stats, valid_horizon
from ekm_lite.pretrained import load_pretrained
from ekm_lite.systems import Quadruped
from ekm_lite.tables import markdown_table

EPS = (0.01, 0.02, 0.05)  # meters


def knocked(windows, delta: float) -> tuple[np.ndarray, float]:
    """COM predictions (B, n, 1) of the every-step oracle and the seconds they took (runs in
    a worker process)."""
    start = time.perf_counter()
    prediction = predict_windows(OracleQuadruped(windows, delta, every_step=True), windows)
    return prediction, time.perf_counter() - start


def row(name: str, prediction: np.ndarray, truth: np.ndarray, seconds: float) -> dict:
    """One row: the one-step COM error (cm) and the horizons of one predictor."""
    first = 100 * np.abs(prediction[:, 0, 0] - truth[:, 0, 0])  # (B,) cm
    return {"predictor": name, "one_step_cm": {"median": float(np.median(first)),
                                               "p90": float(np.percentile(first, 90))},
            "horizon": {f"{e:g}": horizon_stats(valid_horizon(prediction, truth, e))
                        for e in EPS}, "seconds": seconds}


def table(rows: list[dict]) -> str:
    header = ["predictor", "one-step COM error (cm): median / p90",
              *(f"{100 * e:g} cm: median / q25" for e in EPS), "seconds"]
    body = [[r["predictor"], f"{r['one_step_cm']['median']:.2f} / {r['one_step_cm']['p90']:.2f}",
             *(f"{r['horizon'][f'{e:g}']['median']:.0f} / {r['horizon'][f'{e:g}']['q25']:.0f}"
               for e in EPS), f"{r['seconds']:.0f}"] for r in rows]
    return markdown_table(header, body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--deltas", type=float, nargs="+", default=[1e-3, 3e-3, 1e-2, 3e-2])
    parser.add_argument("--windows", type=int, default=40)
    parser.add_argument("--horizon", type=int, default=120)
    parser.add_argument("--workers", type=int, default=2, help="processes, one delta each")
    parser.add_argument("--json", type=Path, help="also store the rows and the command here")
    args = parser.parse_args()

    start = time.perf_counter()
    windows = Quadruped(deterministic_pairs=True).ceiling_windows(args.windows, args.horizon)
    made = time.perf_counter() - start
    truth = windows.head[..., :1]  # (B, n, 1)
    context = multiprocessing.get_context("spawn")  # fresh interpreters, one client each
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        jobs = [(d, pool.submit(knocked, windows, d)) for d in args.deltas]
        rows = []
        for delta, job in jobs:
            prediction, seconds = job.result()
            rows.append(row(f"true simulator, joints off by {delta:g} rad at every step",
                            prediction, truth, seconds))
    for name, predictor in [("Extended Koopman (shipped)", load_pretrained("quadruped",
                                                                          "extended")),
                            ("hold the last COM height", HoldLast(0, "com_height"))]:
        t0 = time.perf_counter()
        rows.append(row(name, predict_windows(predictor, windows), truth,
                        time.perf_counter() - t0))
    text = table(rows)
    print(f"# quadruped: the true simulator with a state error at every step; {len(windows)} "
          f"windows of {args.horizon} steps (seed 1; windows simulated in {made:.0f} s; "
          f"{args.workers} oracle rows at a time)\n\n{text}")
    if args.json:
        store(args.json, {"rows": rows, "table": text, "windows": len(windows),
                          "horizon": args.horizon}, workers=args.workers)


if __name__ == "__main__":
    main()
