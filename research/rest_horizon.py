"""Prediction from rest: every shipped double-well model on low-amplitude held-out windows.

    python benchmarks/rest_horizon.py            # 400 windows of 100 steps (under a minute)

The MPC tasks start at rest and hold still with small forces, states the paper's random
forcing (|u| <= 5) almost never visits. These windows come from ``RestStarts`` (start at rest at
a random position in [-1.5, 1.5], forces uniform in [-1, 1], data seed 1): the table shows what
each model gives up or gains there, at tolerances 0.05 (the task's success box) and 0.1.
"""

from __future__ import annotations

import argparse

import torch

from ekm_lite.evaluate import heldout_windows, horizon_table
from ekm_lite.metrics import format_table
from ekm_lite.pretrained import LABELS, load_pretrained, shipped
from ekm_lite.systems.double_well import RestStarts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=400)
    parser.add_argument("--horizon", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    windows = heldout_windows(n_windows=args.windows, horizon=args.horizon, system=RestStarts())
    predictors = {}
    for system, note in (("double_well", "paper's data"),
                         ("double_well_control", "paper's data + rest starts")):
        for kind in shipped(system):
            predictors[f"{LABELS[kind]}, {note}"] = load_pretrained(system, kind)
    print(format_table(horizon_table(predictors, windows, eps=(0.05, 0.1))))


if __name__ == "__main__":
    main()
