"""Valid horizons of the COM-height predictions on held-out quadruped windows.

    python benchmarks/quadruped_horizon.py

Prints a markdown table (median / mean / quartiles at 1, 2 and 5 cm, over 400 non-overlapping
held-out windows of 120 steps from data seed 1; training data is seed 0): hold the last height,
EDMDc (DMDc on delay embeddings), and the three shipped neural models, then the training time
of each shipped model. Needs the 500,000-step training data (``ekm-lite data quadruped``).
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from ekm_lite.baselines import EDMDc, HoldLast, Identity, TimeDelay
from ekm_lite.cli import SYSTEMS
from ekm_lite.evaluate import horizon_table, quadruped_windows
from ekm_lite.metrics import format_table
from ekm_lite.pretrained import LABELS, load_pretrained, shipped, training_table
from ekm_lite.tables import markdown_table

EPS = (0.01, 0.02, 0.05)  # the cards keep 1 and 2 cm; 5 cm shows the coarser picture


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=400)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    torch.set_num_threads(2)
    windows = quadruped_windows(n_windows=args.windows)
    data = SYSTEMS["quadruped"].data(500_000, args.workers)  # the models' training data
    predictors = {"hold the last COM height": HoldLast(0, "com_height")}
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
    table = horizon_table(predictors, windows, EPS)
    elapsed = time.perf_counter() - start
    print(f"# quadruped COM-height valid horizon (eps in meters), {len(windows)} held-out "
          f"windows of {windows.head.shape[1]} steps (seed 1)\n")
    print(format_table(table))
    print("\n" + markdown_table(["fitted predictor", "fit time (s)"],
                                 [[name, f"{s:.1f}"] for name, s in fit_times.items()]))
    if kinds:
        print("\n" + training_table("quadruped"))
    print(f"\nprediction of all rows: {elapsed:.0f} s; {platform.processor() or platform.machine()}"
          f", torch {torch.__version__}, {torch.get_num_threads()} threads")


if __name__ == "__main__":
    main()
