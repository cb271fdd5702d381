"""Valid horizons of the COM-height predictions on held-out quadruped windows.

    python benchmarks/quadruped_horizon.py
    python benchmarks/quadruped_horizon.py --oracle   # with the ceiling rows (~6 more minutes)
    python benchmarks/quadruped_horizon.py --oracle --json book/data/quadruped_horizon.json

Prints a markdown table (median / mean / quartiles at 1, 2 and 5 cm, over 400 non-overlapping
held-out windows of 120 steps from data seed 1; training data is seed 0): hold the last height,
EDMDc (DMDc on delay embeddings), and the three shipped neural models, then the training time
of each shipped model. Needs the 500,000-step training data (``ekm-lite data quadruped``).

With ``--oracle`` the table starts with the ceiling (``OracleQuadruped``: the true simulator
from each window's saved state, joint angles off by 1e-4 and 1e-2 rad), and every row is scored
on ``Quadruped(deterministic_pairs=True).ceiling_windows``: windows laid out as the cards' ones
but simulated with sorted contact pairs, so not the cards' windows. Simulating them and the
oracle takes about 150,000 steps, about 6 minutes on one core. With ``--json`` the table, the
rows' statistics, every row's horizon on every window, each window's last observed COM height
and the command are stored (atomically) for chapter 6.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch
from _record import store

from ekm_lite.baselines import EDMDc, HoldLast, Identity, OracleQuadruped, TimeDelay
from ekm_lite.cli import DATA_CHAINS, SYSTEMS
from ekm_lite.evaluate import quadruped_windows, window_horizons
from ekm_lite.metrics import format_table, horizon_stats
from ekm_lite.pretrained import LABELS, load_pretrained, shipped, training_table
from ekm_lite.systems import Quadruped
from ekm_lite.tables import markdown_table

EPS = (0.01, 0.02, 0.05)  # the cards keep 1 and 2 cm; 5 cm shows the coarser picture
DELTAS = (1e-4, 1e-2)  # the oracle's joint-angle errors (rad)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=400)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--oracle", action="store_true", help="add the ceiling rows")
    parser.add_argument("--json", type=Path, help="also store the table and the command here")
    args = parser.parse_args()

    torch.set_num_threads(2)
    predictors = {}
    if args.oracle:
        windows = Quadruped(deterministic_pairs=True).ceiling_windows(args.windows, 120)
        for delta in DELTAS:
            predictors[f"oracle: true simulator, joint angles off by {delta:g} rad"] = (
                OracleQuadruped(windows, delta))
    else:
        windows = quadruped_windows(n_windows=args.windows)
    data = SYSTEMS["quadruped"].data(500_000, args.workers, DATA_CHAINS)  # the EDMD fits' data
    predictors["hold the last COM height"] = HoldLast(0, "com_height")
    fit_times = {}
    for T in (1, 2):
        name = f"EDMDc, DMDc on {T} delays + past controls"
        start = time.perf_counter()
        predictors[name] = EDMDc(Identity(), TimeDelay(T)).fit(data)
        fit_times[name] = time.perf_counter() - start
    kinds = shipped("quadruped")
    for kind in kinds:
        predictors[LABELS[kind]] = load_pretrained("quadruped", kind)

    start = time.perf_counter()
    per_window = window_horizons(predictors, windows, EPS)  # name -> eps -> (n_windows,)
    table = {name: {e: horizon_stats(h) for e, h in row.items()}
             for name, row in per_window.items()}
    elapsed = time.perf_counter() - start
    kind = "ceiling windows, sorted contact pairs" if args.oracle else "seed 1"
    print(f"# quadruped COM-height valid horizon (eps in meters), {len(windows)} held-out "
          f"windows of {windows.head.shape[1]} steps ({kind})\n")
    text = format_table(table)
    print(text)
    print("\n" + markdown_table(["fitted predictor", "fit time (s)"],
                                 [[name, f"{s:.1f}"] for name, s in fit_times.items()]))
    if kinds:
        print("\n" + training_table("quadruped"))
    if args.json:
        rows = {name: {f"{e:g}": stats for e, stats in row.items()} for name, row in table.items()}
        horizons = {name: {f"{e:g}": [int(v) for v in h] for e, h in row.items()}
                    for name, row in per_window.items()}
        last_com = [round(float(v), 5) for v in windows.y_hist[:, -1, 0]]  # metres
        store(args.json, {"windows": len(windows), "kind": kind, "table": text, "rows": rows,
                          "horizons": horizons, "last_com": last_com}, workers=args.workers)
    print(f"\nprediction of all rows: {elapsed:.0f} s; {platform.processor() or platform.machine()}"
          f", torch {torch.__version__}, {torch.get_num_threads()} threads")


if __name__ == "__main__":
    main()
