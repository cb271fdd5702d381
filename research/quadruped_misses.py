"""Which steps does the quadruped's Extended model miss? Its first predicted step, by motion.

    python benchmarks/quadruped_misses.py --json book/data/quadruped_misses.json   # ~1 minute

On the 400 held-out windows (``quadruped_windows()``), the shipped Extended model's error in the
COM height one step ahead, grouped by how far the COM truly moves in that step (the bins are
the quartiles of that move, the top quarter split at its 90th percentile), and the state at the
last observation of the windows it misses by more than 2 cm against all windows: the base's
height, its vertical speed, how upright it is, and which way the COM moves.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _record import store

from ekm_lite.evaluate import predict_windows, quadruped_windows
from ekm_lite.pretrained import load_pretrained
from ekm_lite.systems.quadruped import OBSERVATIONS
from ekm_lite.tables import markdown_table

TOLERANCE_CM = 2.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="extended", help="the shipped quadruped model")
    parser.add_argument("--json", type=Path, help="also store the tables and the command here")
    args = parser.parse_args()
    windows = quadruped_windows()
    model = load_pretrained("quadruped", args.kind)
    last = windows.y_hist[:, -1]  # (B, 35) the last observation
    truth = windows.head[:, 0, 0]  # (B,) COM height after one step
    error = 100 * np.abs(predict_windows(model, windows)[:, 0, 0] - truth)  # cm
    move = 100 * (truth - last[:, 0])  # cm, signed
    missed = error > TOLERANCE_CM
    edges = [0.0, *np.quantile(np.abs(move), [0.5, 0.75, 0.9]), np.inf]
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (np.abs(move) >= lo) & (np.abs(move) < hi)
        bins.append([f"{lo:.2f} to {hi:.2f}" if np.isfinite(hi) else f"over {lo:.2f}",
                     int(inside.sum()), f"{np.median(error[inside]):.2f}",
                     f"{missed[inside].mean():.1%}"])
    by_move = markdown_table(["COM move in the step (cm)", "windows", "median error (cm)",
                              f"missed by > {TOLERANCE_CM:g} cm"], bins)

    def column(name: str) -> np.ndarray:
        return last[:, OBSERVATIONS.index(name)]

    quantities = {"COM move in the step, abs (cm)": np.abs(move),
                  "base height at the last observation (m)": column("base_height"),
                  "vertical speed of the base there, abs (m/s)": np.abs(column("vel_z")),
                  "up axis z there (1: level)": column("up_z")}
    rows = [[name, f"{np.median(q[missed]):.3g}", f"{np.median(q):.3g}"]
            for name, q in quantities.items()]
    rows.append(["COM moving down in the step (share, not a median)",
                 f"{np.mean(move[missed] < 0):.0%}", f"{np.mean(move < 0):.0%}"])
    state = markdown_table(["median",
                            f"the {int(missed.sum())} missed windows",
                            f"all {len(missed)} windows"], rows)
    print(f"# {args.kind}: the first predicted step on {len(missed)} held-out windows\n\n"
          f"{by_move}\n\n{state}")
    if args.json:
        store(args.json, {"kind": args.kind, "by_move": by_move, "state": state,
                          "missed": int(missed.sum()), "n_windows": len(missed)})


if __name__ == "__main__":
    main()
