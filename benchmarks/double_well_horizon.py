"""Valid prediction horizons of every double-well predictor on held-out windows.

    python benchmarks/double_well_horizon.py            # the full table (about 2 minutes)
    python benchmarks/double_well_horizon.py --windows 200 --orders 1 3

Prints a markdown table (median / mean / quartiles at eps 0.1 and 0.2, over non-overlapping
held-out windows of 200 steps from data seed 1; training data is seed 0) and the fit time of
each fitted predictor.
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

import ekm_lite as ek
from ekm_lite.baselines import (
    RBF,
    CarlemanDoubleWell,
    EDMDc,
    Identity,
    OracleDoubleWell,
    Polynomial,
    TimeDelay,
)
from ekm_lite.evaluate import heldout_windows, horizon_table
from ekm_lite.pretrained import _LABELS, _shipped, _training_table, load_pretrained
from ekm_lite.tables import markdown_table


def edmd_variants() -> dict[str, EDMDc]:
    return {
        "EDMDc, DMDc on 2 delays + past controls": EDMDc(Identity(), TimeDelay(2)),
        "EDMDc, cubic polynomials of 2 delays": EDMDc(
            Identity() + Polynomial(3, bias=True), TimeDelay(2)),
        "EDMDc, quintic polynomials of 1 delay": EDMDc(
            Identity() + Polynomial(5, bias=True), TimeDelay(1)),
        "EDMDc, 100 Gaussian RBFs + cubic, 2 delays": EDMDc(
            Identity() + Polynomial(3, bias=True) + RBF(100), TimeDelay(2)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=1000)
    parser.add_argument("--orders", type=int, nargs="*", default=[1, 3, 5, 7])
    args = parser.parse_args()

    torch.set_num_threads(2)
    windows = heldout_windows(n_windows=args.windows)
    data = ek.DoubleWell().dataset()
    predictors, fit_times = {}, {}
    for dv in (1e-1, 1e-2, 1e-3):
        predictors[f"oracle: true simulator, velocity off by {dv:g}"] = OracleDoubleWell(dv)
    predictors["oracle: true simulator, finite-difference velocity"] = OracleDoubleWell(
        finite_difference=True)
    for order in args.orders:
        predictors[f"Carleman, order {order}"] = CarlemanDoubleWell(order)
    for name, model in edmd_variants().items():
        start = time.perf_counter()
        model.fit(data)
        fit_times[name] = time.perf_counter() - start
        predictors[name] = model
    for name in fit_times:  # relifted: the same fit as a nonlinear predictor, not Koopman
        predictors[name + ", relifted (NARX, not Koopman)"] = predictors[name].with_relift()
    kinds = _shipped("double_well")
    for kind in kinds:
        predictors[_LABELS[kind]] = load_pretrained("double_well", kind)

    start = time.perf_counter()
    table = horizon_table(predictors, windows)
    elapsed = time.perf_counter() - start
    print(f"# double-well valid prediction horizon, {len(windows)} held-out windows of "
          f"{windows.head.shape[1]} steps (seed 1)\n")
    print(table)
    print("\n" + markdown_table(["fitted predictor", "fit time (s)"],
                                 [[name, f"{s:.1f}"] for name, s in fit_times.items()]))
    if kinds:
        print("\n" + _training_table("double_well"))
        print("| the paper's Extended Koopman model | to convergence | 10 -> 25 | 2 h | "
              "one RTX 2080 Ti GPU |")
    print(f"\nprediction of all rows: {elapsed:.0f} s; {platform.processor() or platform.machine()}"
          f", torch {torch.__version__}, {torch.get_num_threads()} threads")


if __name__ == "__main__":
    main()
