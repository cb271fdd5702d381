"""Do the quadruped models underfit or overfit? One step ahead on seen, mirrored and unseen data.

    python benchmarks/quadruped_fit.py --data-steps 1000000 --json book/data/quadruped_fit.json
    python benchmarks/quadruped_fit.py --checkpoint "a run=path/to/quadruped_extended.ckpt"

A model whose error on its own training transitions is far below its error on held-out ones
has learned what it saw and needs more data (or a prior that generalizes); one that misses
both alike is short of fitting (capacity, steps), and more data of the same kind will not
sharpen it. For each shipped quadruped model (and each ``--checkpoint NAME=PATH``, a row named
NAME), the COM error one step ahead (median and 90th percentile, cm) on three sets:

- **training transitions**: windows from the first 10,000 steps of each of the 50 training
  chains. Every shipped model trained on them: each dataset's chains (``--data-steps``, any
  size that is cached) start with the 10,000 steps of the default 500,000-step data;
- **their mirror images** (:func:`~ekm_lite.systems.quadruped.mirror`): the same
  transitions seen from the other side, which no shipped model trained on, yet physically
  as valid (the robot is left-right symmetric);
- **the 400 held-out windows** (data seed 1), the first predicted step.

Holding the last height is the floor on each set. Takes a few seconds per model on one core
once the data and the held-out windows are cached.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from _record import store

from ekm_lite.data import TrajectorySet, Windows, make_windows
from ekm_lite.evaluate import predict_windows, quadruped_windows
from ekm_lite.pretrained import LABELS, available, load_pretrained
from ekm_lite.systems import Quadruped
from ekm_lite.systems.quadruped import OBSERVATIONS, mirror
from ekm_lite.tables import markdown_table
from ekm_lite.train import build_from_checkpoint

SEEN = 10_000  # steps of each chain that every shipped model trained on
STRIDE = 25  # one window every 25 steps: 400 a chain, 20,000 in all


def one_step_errors(model, windows: Windows) -> np.ndarray:
    """|COM error| one step ahead, in cm, on each window: (B,)."""
    first = Windows(windows.y_hist, windows.u_hist, windows.u_future[:, :1], windows.head[:, :1])
    return 100 * np.abs(predict_windows(model, first)[:, 0, 0] - first.head[:, 0, 0])


def seen_windows(data: TrajectorySet, history: int, mirrored: bool) -> Windows:
    """One-step windows from the first ``SEEN`` steps of every chain (or their mirror images)."""
    y, u = data.y[:, : SEEN + 1], data.u[:, :SEEN]  # (C, SEEN+1, 35), (C, SEEN, 12)
    if mirrored:
        y, u = mirror(y, u)
    return make_windows(TrajectorySet(y, u, y, OBSERVATIONS), history, 1, stride=STRIDE)


def stats(errors: np.ndarray) -> dict:
    return {"median": float(np.median(errors)), "p90": float(np.percentile(errors, 90))}


def measure(name: str, model, data: TrajectorySet, heldout: Windows) -> dict:
    row = {"model": name}
    sets = {"training": seen_windows(data, model.history, False),
            "mirrored": seen_windows(data, model.history, True), "held-out": heldout}
    for key, windows in sets.items():
        row[key] = stats(one_step_errors(model, windows))
        row[f"{key} (hold)"] = stats(100 * np.abs(windows.y_hist[:, -1, 0]
                                                  - windows.head[:, 0, 0]))
    return row


def table(rows: list[dict]) -> str:
    cell = lambda s: f"{s['median']:.2f} / {s['p90']:.2f}"  # noqa: E731
    return markdown_table(
        ["model", "training transitions", "their mirror images", "held-out windows",
         "holding (training / held-out)"],
        [[r["model"], cell(r["training"]), cell(r["mirrored"]), cell(r["held-out"]),
          f"{cell(r['training (hold)'])}; {cell(r['held-out (hold)'])}"] for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-steps", type=int, default=500_000,
                        help="which cached training data to read the seen steps from")
    parser.add_argument("--checkpoint", nargs="+", default=[], metavar="NAME=PATH",
                        help="also measure these checkpoints, in rows named NAME")
    parser.add_argument("--json", type=Path, help="also store the rows and the command here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.data_steps % 50 or args.data_steps < 50 * SEEN:
        parser.error(f"--data-steps must be a multiple of 50 and at least {50 * SEEN:,}")
    data = Quadruped().dataset(n_steps=args.data_steps, progress=False)
    heldout = quadruped_windows()
    kinds = [kind for kind in LABELS if ("quadruped", kind) in available()]
    models = {LABELS[kind]: load_pretrained("quadruped", kind) for kind in kinds}
    for pair in args.checkpoint:
        name, sep, path = pair.partition("=")
        if not sep or not name or not path:
            parser.error(f"--checkpoint takes NAME=PATH, got {pair!r}")
        state = torch.load(Path(path).expanduser(), map_location="cpu", weights_only=False)
        models[name] = build_from_checkpoint(state).eval()
    rows = [measure(name, model, data, heldout) for name, model in models.items()]
    text = table(rows)
    print("# one-step COM error (cm, median / p90): seen, mirrored and unseen transitions\n")
    print(text)
    if args.json:
        store(args.json, {"rows": rows, "table": text, "seen_steps_per_chain": SEEN,
                          "stride": STRIDE, "data_steps": args.data_steps})


if __name__ == "__main__":
    main()
