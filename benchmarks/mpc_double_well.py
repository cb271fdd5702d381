"""Closed-loop MPC on the true double well: every controller on every task, one table.

    python benchmarks/mpc_double_well.py                       # all kinds, all five tasks
    python benchmarks/mpc_double_well.py --kinds nmpc koopman --tasks A B
    python benchmarks/mpc_double_well.py --json build/mpc.json  # also store rows + trajectories
    python benchmarks/mpc_double_well.py --velocity head difference  # both velocity choices

For each controller and task: success (at rest at the target on the last 10 steps), the
closed-loop cost and its ratio to the NMPC reference, the arrival step, and the solve time per
step (median, 95th percentile, max) against the 100 ms period. Every controller limits itself
to one BLAS / torch thread while it solves.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np

from ekm_lite.mpc import TASKS, make_controller, run_closed_loop
from ekm_lite.tables import _cell

#: The controllers of the table, each with its default solver and shipped model.
KINDS = ("nmpc", "koopman", "convex", "extended")


def store(path: Path, record: dict) -> None:
    """Write ``record`` as JSON with the running command and the hardware added, atomically
    (a temporary file beside ``path``, then renamed over it)."""
    full = {**record, "command": "python " + " ".join(map(shlex.quote, sys.argv)),
            "hardware": f"{platform.machine()}, {os.cpu_count()} cores"}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as f:
        json.dump(full, f, indent=1)
    os.replace(f.name, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=None, help="shorter closed loops")
    parser.add_argument("--horizon", type=int, nargs="*", default=[],
                        metavar="KIND=N", help="horizon per kind, e.g. extended=40")
    parser.add_argument("--velocity", nargs="+", default=["head"], choices=["head", "difference"],
                        help="how the learned controllers get the velocity the cost charges")
    parser.add_argument("--json", type=Path, help="also store the rows here")
    args = parser.parse_args()
    horizons = {kv.split("=")[0]: int(kv.split("=")[1]) for kv in args.horizon}

    header = ("| controller | task | success | cost | / NMPC | arrival | solve ms median / p95 /"
              " max | clipped | fallbacks | unconverged |")
    print(header + "\n|---|---|---|---|---|---|---|---|---|---|", flush=True)
    rows, reference = [], {}
    for name in args.tasks:
        task = TASKS[name]
        for kind, velocity in [(k, v) for k in args.kinds
                               for v in (args.velocity if k != "nmpc" else [None])]:
            options = {"horizon": horizons[kind]} if kind in horizons else {}
            if velocity is not None:
                options["velocity"] = velocity
            ctrl = make_controller(kind, task.target, task.c_max, **options)
            result = run_closed_loop(ctrl, task, steps=args.steps)
            if kind == "nmpc":
                reference[name] = result.cost
            ms = 1e3 * result.solve_times
            ratio = result.cost / reference[name] if name in reference else float("nan")
            row = {"kind": kind, "velocity": velocity, "task": name, "success": result.success,
                   "cost": result.cost, "ratio": ratio, "arrival": result.arrival,
                   "ms_median": float(np.median(ms)), "ms_p95": float(np.percentile(ms, 95)),
                   "ms_max": float(ms.max()), "clipped": result.clipped,
                   "fallbacks": ctrl.fallbacks,
                   "unconverged": getattr(ctrl, "unconverged", 0),
                   "horizon": getattr(ctrl, "horizon", None),
                   "positions": result.states[:, 0].round(6).tolist(),
                   "velocities": result.states[:, 1].round(6).tolist(),
                   "forces": result.forces.round(6).tolist()}
            rows.append(row)
            label = f"{kind} (N {row['horizon']}{', v diff' if velocity == 'difference' else ''})"
            print(f"| {_cell(label)} | {_cell(task.name)} | "
                  f"{'yes' if result.success else 'no'} | {result.cost:.2f} | {ratio:.3f} | "
                  f"{result.arrival if result.arrival is not None else '-'} | "
                  f"{row['ms_median']:.1f} / {row['ms_p95']:.1f} / {row['ms_max']:.0f} | "
                  f"{result.clipped} | {ctrl.fallbacks} | {row['unconverged']} |", flush=True)
    if args.json:
        store(args.json, {"rows": rows})


if __name__ == "__main__":
    main()
