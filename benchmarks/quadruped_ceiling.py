"""The quadruped's ceiling by joint speed: the true simulator, joints off by delta, vs the run.

    python benchmarks/quadruped_ceiling.py                # 6 speeds x 20 windows
    python benchmarks/quadruped_ceiling.py --speeds 2.5 10 --windows 10
    python benchmarks/quadruped_ceiling.py --windows 400 --workers 2 \
        --json book/data/quadruped_ceiling.json

For each hip and knee speed at |u| = 1 (``Quadruped(joint_speed=...)``), held-out windows of
seed 1 carry the simulator's saved state (``Quadruped.ceiling_windows``), and
``OracleQuadruped`` restarts the true simulator from each with its 12 joint angles off by
+- delta. Prints a markdown table: steps within 1, 2 and 5 cm of the run's COM height (median /
q25) for each delta, holding the last height at 2 cm, the COM 5-95% band and the std of its
one-step change over the windows' steps, and the flips (upright -> upside down) in those steps.

Time: one speed at the defaults (20 windows of 120 steps, two deltas) simulates about 7,400
steps, 18 s on one core of a busy 2-core x86 machine (about 400 steps/s; 10 windows: 8 to 11
s), so the default sweep of six speeds takes about 2 minutes and 400 windows about 6 minutes a
speed. With ``--json`` the rows and the command are stored (atomically).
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
from ekm_lite.systems import Quadruped
from ekm_lite.tables import markdown_table

EPS = (0.01, 0.02, 0.05)  # meters


def ceiling(speed: float, n_windows: int, horizon: int, deltas: list[float], seed: int) -> list:
    """The rows of one joint speed: one per delta (runs in a worker process)."""
    start = time.perf_counter()
    windows = Quadruped(joint_speed=speed, deterministic_pairs=True).ceiling_windows(
        n_windows, horizon, seed=seed)
    truth = windows.head[..., :1]  # (B, n, 1)
    com = np.concatenate([windows.y_hist[..., 0], windows.head[..., 0]], axis=1)  # (B, T+1+n)
    hold = valid_horizon(predict_windows(HoldLast(0, "com_height"), windows), truth, 0.02)
    tipped = windows.tipped  # (B, T+1+n)
    common = {
        "joint_speed": speed, "windows": len(windows), "horizon": horizon,
        "hold_last_2cm": horizon_stats(hold),
        "com_5_95": np.percentile(com, [5, 95]).tolist(),
        "com_step_std": float(np.diff(com, axis=1).std()),
        "flips": int(np.sum(~tipped[:, :-1] & tipped[:, 1:])), "steps": tipped[:, 1:].size,
    }
    rows = []
    for delta in deltas:
        prediction = predict_windows(OracleQuadruped(windows, delta), windows)  # (B, n, 1)
        rows.append({**common, "delta": delta, "ceiling": {
            e: horizon_stats(valid_horizon(prediction, truth, e)) for e in EPS}})
    for row in rows:
        row["seconds"] = time.perf_counter() - start  # of the whole speed
    return rows


def table(rows: list[dict]) -> str:
    header = ["joint speed (rad/s)", "delta (rad)",
              *(f"{100 * e:g} cm: median / q25" for e in EPS), "hold-last, 2 cm: median / q25",
              "COM 5-95% (m)", "one-step COM change std (cm)", "flips / steps", "seconds"]
    body = []
    for r in rows:
        lo, hi = r["com_5_95"]
        body.append([f"{r['joint_speed']:g}", f"{r['delta']:g}",
                     *(f"{r['ceiling'][e]['median']:.0f} / {r['ceiling'][e]['q25']:.0f}"
                       for e in EPS),
                     f"{r['hold_last_2cm']['median']:.0f} / {r['hold_last_2cm']['q25']:.0f}",
                     f"{lo:.2f}-{hi:.2f}", f"{100 * r['com_step_std']:.1f}",
                     f"{r['flips']} / {r['steps']:,}", f"{r['seconds']:.0f}"])
    return markdown_table(header, body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", type=float, nargs="+", default=[2, 2.5, 3, 4, 5, 10])
    parser.add_argument("--deltas", type=float, nargs="+", default=[1e-4, 1e-2])
    parser.add_argument("--windows", type=int, default=20)
    parser.add_argument("--horizon", type=int, default=120)
    parser.add_argument("--seed", type=int, default=1, help="held-out data seed (not 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes, one speed each")
    parser.add_argument("--json", type=Path, help="also store the rows and the command here")
    args = parser.parse_args()

    jobs = [(s, args.windows, args.horizon, args.deltas, args.seed) for s in args.speeds]
    if args.workers > 1:
        context = multiprocessing.get_context("spawn")  # fresh interpreters, one client each
        with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            rows = [r for job in [pool.submit(ceiling, *j) for j in jobs] for r in job.result()]
    else:
        rows = [r for j in jobs for r in ceiling(*j)]
    text = table(rows)
    print(f"# quadruped ceiling: true simulator from the saved state, joints off by delta; "
          f"{args.windows} windows of {args.horizon} steps (seed {args.seed})\n\n{text}")
    if args.json:
        store(args.json, {"rows": rows, "table": text}, workers=args.workers)


if __name__ == "__main__":
    main()
