"""Quadruped data: simulation speed, and how often random controls tip the robot over.

    python benchmarks/quadruped_data.py                   # speed + tip-over table (long)
    python benchmarks/quadruped_data.py --steps 20000     # a quicker tip-over table
    python benchmarks/quadruped_data.py --skip-tipping --speed-steps 20000   # speed only
    python benchmarks/quadruped_data.py --skip-tipping --profile 4000         # + where it goes
    python benchmarks/quadruped_data.py --steps 20000 --shipped-steps 100000 \
        --json book/data/quadruped_tipping.json

Prints markdown tables: steps per second of ``Quadruped.dataset`` with 1 and 2 worker
processes; with ``--profile N``, where one process spends its time over N steps (cProfile:
the physics substeps and motor commands, the observation calls, the rest); and, for the stock
body and widened ones, the number of flips (upright -> upside
down) under uniformly random controls, the share of states upside down, and the COM band.
With ``--json`` the tip-over table is also stored (atomically) for the book to show.
"""

from __future__ import annotations

import argparse
import cProfile
import itertools
import multiprocessing
import os
import pstats
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from _record import store

from ekm_lite.systems import Quadruped

BODIES = {
    "stock (collision box 0.05 x 0.25 x 0.19)": None,
    "widened sideways (0.88 x 1.5 x 0.19)": (0.88, 1.5, 0.19),
    "1.5 x 1.5 x 0.19": (1.5, 1.5, 0.19),
    "2 x 2 x 0.19 (shipped)": (2.0, 2.0, 0.19),
}


def tip_run(body, substeps: int, speed: float, n_steps: int,
            seed: int) -> tuple[int, int, np.ndarray]:
    sim = Quadruped(body_size=body, substeps=substeps, joint_speed=speed)
    traj = sim.random_trajectory(n_steps, seed=seed)
    flips = int(np.sum(~traj.tipped[:-1] & traj.tipped[1:]))
    return flips, int(traj.tipped.sum()), traj.com


def profile(n_steps: int) -> str:
    """Where one process spends the time of an ``n_steps`` random trajectory (a table)."""
    sim = Quadruped()
    sim.random_trajectory(5, seed=0)  # the URDF written, pybullet imported
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.runcall(sim.random_trajectory, n_steps, seed=1)
    total = time.perf_counter() - start
    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (calls, _, tottime, cumtime, _)
    cumulative = {name: row[3] for (_, _, name), row in stats.items()}
    parts = {"physics (_step: motor targets, substeps)": cumulative["_step"],
             "observation (_observe)": cumulative["_observe"]}
    parts["the rest (connect, burn-in bookkeeping, arrays)"] = total - sum(parts.values())
    lines = [f"| where one process spends {n_steps:,} steps ({n_steps / total:.0f} steps / s, "
             "with the profiler on) | seconds | share |", "|---|---|---|"]
    lines += [f"| {name} | {seconds:.2f} | {100 * seconds / total:.0f}% |"
              for name, seconds in parts.items()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="steps per body")
    parser.add_argument("--speed-steps", type=int, default=4_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--substeps", type=int, nargs="+", default=[18])
    parser.add_argument("--joint-speeds", type=float, nargs="+", default=[Quadruped.joint_speed],
                        help="hip and knee speeds at |u| = 1 for the tip-over runs (rad/s)")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--skip-tipping", action="store_true")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also profile one process over N steps")
    parser.add_argument("--json", type=Path,
                        help="also store the tables here (tip-overs, speed, profile)")
    parser.add_argument("--shipped-steps", type=int,
                        help="steps for the shipped body (default: --steps)")
    parser.add_argument("--bodies", nargs="+", metavar="AxBxC",
                        help="body boxes to test instead of the default ones ('stock' for none)")
    args = parser.parse_args()

    rate = ["| workers | steps | seconds | steps / s |", "|---|---|---|---|"]
    for workers in [] if args.skip_speed else sorted({1, args.workers}):
        cache = os.environ.get("EKM_LITE_CACHE")
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["EKM_LITE_CACHE"] = tmp  # a cold cache: every chain is simulated
            start = time.perf_counter()
            Quadruped().dataset(n_steps=args.speed_steps, n_chains=2 * args.workers,
                                workers=workers, cache=False, progress=False)
            seconds = time.perf_counter() - start
        if cache is None:
            del os.environ["EKM_LITE_CACHE"]
        else:
            os.environ["EKM_LITE_CACHE"] = cache
        rate.append(f"| {workers} | {args.speed_steps:,} | {seconds:.1f} | "
                     f"{args.speed_steps / seconds:.0f} |")
    if len(rate) > 2:
        print("\n".join(rate))

    where = profile(args.profile) if args.profile else ""
    if where:
        print("\n" + where)
    bodies = BODIES if not args.bodies else {
        b: None if b == "stock" else tuple(float(x) for x in b.split("x")) for b in args.bodies}
    if args.skip_tipping:
        return
    shipped = Quadruped().body_size
    chunks = 10  # independent random runs per body, spread over the workers
    context = multiprocessing.get_context("spawn")
    lines = ["| body | joint speed (rad/s) | substeps | steps | flips | upside down | "
             "COM 5-95% (m) | COM max (m) |", "|---|---|---|---|---|---|---|---|"]
    print("\n" + "\n".join(lines))
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        for name, body in bodies.items():
            steps = args.shipped_steps if body == shipped and args.shipped_steps else args.steps
            for substeps, speed in itertools.product(args.substeps, args.joint_speeds):
                jobs = [pool.submit(tip_run, body, substeps, speed, steps // chunks, 1000 + k)
                        for k in range(chunks)]
                results = [j.result() for j in jobs]
                flips = sum(r[0] for r in results)
                down = sum(r[1] for r in results) / sum(len(r[2]) for r in results)
                com = np.concatenate([r[2] for r in results])
                lo, hi = np.percentile(com, [5, 95])
                lines.append(f"| {name} | {speed:g} | {substeps} | {steps:,} | {flips} | "
                             f"{100 * down:.1f}% | {lo:.2f}-{hi:.2f} | {com.max():.2f} |")
                print(lines[-1], flush=True)
    if args.json:
        store(args.json, {"table": "\n".join(lines), "joint_speeds": args.joint_speeds,
                          "speed": "\n".join(rate) if len(rate) > 2 else "",
                          "profile": where}, workers=args.workers)


if __name__ == "__main__":
    main()
