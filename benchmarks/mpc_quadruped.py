"""MPC of the quadruped's COM height in closed loop on PyBullet: the table of issue 34, item 4.

Every task x controller runs from the state after the seeded burn-in and prints its row as it
goes (a markdown table): RMS COM error (cm), share of steps within 2 cm, median and worst solve
time (ms), tip-overs. Controllers: "extended", "convex", "koopman" (the learned models),
"shooting" (512 random sequences through the extended model), "zero" and "simulator" (CEM on
the true simulator, the reference). With every task, controller and the full 120 steps
measured, ``--store`` writes ``book/data/mpc_quadruped.json``. ``--cem SAMPLES HORIZON
ITERATIONS`` sizes the simulator's search (the stored table's: 16 6 2), to see how far a larger
search moves the reference:

    .venv/bin/python benchmarks/mpc_quadruped.py --controllers simulator --seeds 1 2 \\
        --cem 64 10 3

    .venv/bin/python benchmarks/mpc_quadruped.py --tasks sinusoid --controllers extended zero \\
        --steps 20
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ekm_lite.mpc._quadruped_tasks import make_env
from ekm_lite.mpc.quadruped import TASKS, make_controller, run_quadruped_loop

CONTROLLERS = ("extended", "convex", "koopman", "shooting", "zero", "simulator")
CEM = (16, 6, 2)  # the simulator's samples, horizon and iterations in the stored table
STORE = Path(__file__).resolve().parents[1] / "book" / "data" / "mpc_quadruped.json"
HEADER = ("| task | controller | seed | steps | RMS (cm) | within 2 cm | median (ms) | "
          "worst (ms) | tipped |\n|---|---|---|---|---|---|---|---|---|")


def build(name: str, reference: np.ndarray, horizon: int, cem: tuple[int, int, int]):
    """The controller called ``name`` for one reference (``cem``: the simulator's samples,
    horizon and iterations)."""
    if name == "simulator":
        samples, cem_horizon, iterations = cem
        return make_controller(name, reference, horizon=cem_horizon, samples=samples,
                               elites=max(samples // 4, 1), iterations=iterations)
    return make_controller(name, reference, horizon=horizon)


def row(task: str, name: str, seed: int, m: dict) -> str:
    """One markdown row of the metrics ``m``."""
    return (f"| {task} | {name} | {seed} | {m['steps']} | {m['rms_cm']:.2f} | "
            f"{100 * m['within_2cm']:.0f}% | {m['median_ms']:.1f} | {m['worst_ms']:.1f} | "
            f"{'yes' if m['tipped'] else 'no'} |")


def main(argv: list[str] | None = None) -> int:
    """Run the table; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLERS),
                        choices=CONTROLLERS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[2])
    parser.add_argument("--steps", type=int, default=None, help="override the tasks' 120")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--cem", nargs=3, type=int, default=list(CEM),
                        metavar=("SAMPLES", "HORIZON", "ITERATIONS"),
                        help="the simulator CEM's search (elites: a quarter of the samples)")
    parser.add_argument("--store", action="store_true",
                        help=f"write {STORE.name} (only for a complete table)")
    args = parser.parse_args(argv)
    rows, start = [], time.perf_counter()
    print(HEADER, flush=True)
    env = make_env()
    try:
        for seed in args.seeds:
            _, info = env.reset(seed=seed)
            com0 = info["com"]
            for task_name in args.tasks:
                task = TASKS[task_name]
                reference = task.reference(com0, max(args.horizon, args.cem[1]), args.steps)
                for name in args.controllers:
                    run = run_quadruped_loop(build(name, reference, args.horizon, args.cem),
                                             task, seed, args.steps, env)
                    m = {"task": task_name, "controller": name, "seed": seed, "start_com": com0,
                         **run.metrics(), "com": run.com.tolist()}
                    rows.append(m)
                    print(row(task_name, name, seed, m), flush=True)
    finally:
        env.close()
    wall = time.perf_counter() - start
    print(f"\nwall time {wall:.0f} s", flush=True)
    complete = (set(args.tasks) == set(TASKS) and set(args.controllers) == set(CONTROLLERS)
                and args.steps in (None, 120) and tuple(args.cem) == CEM)
    if args.store:
        if not complete:
            print("not stored: only a full table (every task and controller, 120 steps, the "
                  "default --cem) is stored", file=sys.stderr)
            return 1
        payload = {"command": " ".join(sys.argv), "wall_s": wall, "horizon": args.horizon,
                   "hardware": f"{platform.machine()}, {os.cpu_count()} cores", "rows": rows}
        fd, tmp = tempfile.mkstemp(dir=STORE.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f, indent=1)
        os.replace(tmp, STORE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
