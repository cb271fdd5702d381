"""Do the 35 observations hold the quadruped's state? The simulator rebuilt from one of them.

    python benchmarks/quadruped_markov.py                  # 100 windows, 10 steps, ~25 s
    python benchmarks/quadruped_markov.py --windows 400 \
        --json book/data/quadruped_markov.json             # ~90 s

A model that sees only the observations can predict no better than the observations allow.
Held-out windows of seed 1 carry the simulator's saved state (``Quadruped.ceiling_windows``);
from each, three runs of the window's own controls are compared with the run itself:

- ``restored``: the saved ``.bullet`` state restored (bit for bit the run, the check);
- ``rebuilt from the observation``: a fresh simulator placed as the last observation says
  (``Quadruped.simulate_from_observation``: x = y = 0, yaw 0, no contact cache);
- ``joints off by 1e-4 rad``: the perturbation oracle's smallest delta, for scale;

beside the shipped Extended model (``load_pretrained("quadruped", "extended")``) and holding
the last COM height. Prints the median / 90th percentile / max of the COM
height error (cm) after 1, 2, 5 and 10 steps. If the rebuilt run stays far closer than any
model's one-step error, the observations are (nearly) a state and the model's error is a
fitting problem, not missing information.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _record import store

from ekm_lite.evaluate import predict_windows
from ekm_lite.pretrained import load_pretrained
from ekm_lite.systems import Quadruped
from ekm_lite.tables import markdown_table

STEPS = (1, 2, 5, 10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=100)
    parser.add_argument("--json", type=Path, help="also store the rows and the command here")
    args = parser.parse_args()
    start = time.perf_counter()
    sim = Quadruped(deterministic_pairs=True)
    horizon = max(STEPS)
    windows = sim.ceiling_windows(n_windows=args.windows, horizon=horizon, max_history=1)
    truth = windows.head[:, :, 0]  # (B, horizon) COM heights after each step
    runs = {"restored": [], "rebuilt from the observation": [], "joints off by 1e-4 rad": []}
    rng = np.random.default_rng(0)
    for i, state in enumerate(windows.states):
        u = windows.u_future[i]
        runs["restored"].append(sim.simulate_from(state, u).com[1:])
        runs["rebuilt from the observation"].append(
            sim.simulate_from_observation(windows.y_hist[i, -1], u).com[1:])
        offsets = 1e-4 * rng.choice([-1.0, 1.0], sim.n_u)
        runs["joints off by 1e-4 rad"].append(sim.simulate_from(state, u, offsets).com[1:])
    model = load_pretrained("quadruped", "extended")
    runs["the shipped Extended model"] = list(predict_windows(model, windows)[:, :, 0])
    runs["hold the last height"] = [np.full(horizon, windows.y_hist[i, -1, 0])
                                    for i in range(len(windows))]
    rows = []
    for name, coms in runs.items():
        error = 100 * np.abs(np.array(coms) - truth)  # (B, horizon) cm
        rows.append({"run": name, **{f"step{k}": [float(np.median(error[:, k - 1])),
                                                  float(np.percentile(error[:, k - 1], 90)),
                                                  float(error[:, k - 1].max())] for k in STEPS}})
    body = [[r["run"]] + [" / ".join(f"{v:.3f}" for v in r[f"step{k}"]) for k in STEPS]
            for r in rows]
    text = markdown_table(["run"] + [f"step {k}: median / p90 / max (cm)" for k in STEPS], body)
    seconds = time.perf_counter() - start
    print(f"# the COM height from the rebuilt simulator, {len(windows)} held-out windows "
          f"({seconds:.0f} s)\n\n{text}")
    if args.json:
        store(args.json, {"rows": rows, "table": text, "n_windows": len(windows),
                          "seconds": round(seconds, 1)})


if __name__ == "__main__":
    main()
