"""Where in its simulated run a quadruped state lies, and what that does to the horizons.

Every quadruped run starts from the same standing pose, and the first few hundred steps of
random controls move the body more than the later ones, once it has settled. The held-out
windows lie in the first 2,580 steps of their runs (20 windows of 129 steps each), while the
training data's 50 runs are 10,000 to 40,000 steps long, so most training states come from
later in a run than any held-out window. This script measures both:

- for training data (each ``--data`` entry, ``STEPS:CHAINS``): the share of its transitions in
  each span of steps since the burn-in, and how far the COM moves a step there (median, cm);
- for the 400 held-out windows, by the window's place in its run (0 to 19): the COM's move a
  step and the median 2 cm horizon of every predictor stored in
  ``book/data/quadruped_horizon.json`` (the table of chapter 6.8), plus any checkpoint given
  with ``--checkpoint NAME=PATH``.

    python benchmarks/quadruped_chain_position.py --data 1000000:50 1000000:400 \\
        --json book/data/quadruped_chain_position.json

The training data are read from the cache (simulated first if missing: about 31 minutes for
1,000,000 steps on two cores).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from _record import store

from ekm_lite.cli import SYSTEMS
from ekm_lite.evaluate import WINDOWS_PER_CHAIN, horizons, quadruped_windows
from ekm_lite.tables import markdown_table
from ekm_lite.train import build_from_checkpoint

HORIZONS = Path(__file__).resolve().parents[1] / "book" / "data" / "quadruped_horizon.json"
SPAN = 129  # steps a held-out window spans (8 of history, 120 predicted, 1 shared)
EDGES = (0, SPAN, 4 * SPAN, WINDOWS_PER_CHAIN * SPAN, 10_000)  # steps since the burn-in
EPS = 0.02  # meters
GROUPS = {"first (0)": [0], "1 to 3": [1, 2, 3], "4 to 19": list(range(4, 20))}  # places


def _spans(length: int) -> list[tuple[int, int]]:
    """The spans of steps since the burn-in, the last one open to the run's end."""
    edges = [e for e in EDGES if e < length] + [length]
    return list(zip(edges[:-1], edges[1:], strict=True))


def training_positions(n_steps: int, n_chains: int, workers: int) -> dict:
    """Share of transitions and median |COM move| a step, by span of steps since burn-in."""
    data = SYSTEMS["quadruped"].data(n_steps, workers, n_chains)  # as `ekm-lite train` sees it
    move = 100 * np.abs(np.diff(data.y[..., 0], axis=1))  # (C, L) cm, COM move per step
    spans = _spans(move.shape[1])
    return {"run_length": int(move.shape[1]), "spans": spans,
            "share": [float((hi - lo) / move.shape[1]) for lo, hi in spans],
            "median_move_cm": [float(np.median(move[:, lo:hi])) for lo, hi in spans]}


def heldout_positions(checkpoints: dict[str, Path]) -> dict:
    """Per window place in its run: median |COM move| a step and median 2 cm horizons."""
    windows = quadruped_windows()
    n_runs = len(windows) // WINDOWS_PER_CHAIN
    com = np.concatenate([windows.y_hist[:, -1:, 0], windows.head[..., 0]], axis=1)  # (B, 121)
    move = 100 * np.abs(np.diff(com, axis=1)).reshape(n_runs, WINDOWS_PER_CHAIN, -1)
    stored = json.loads(HORIZONS.read_text())["horizons"]
    per_window = {name: np.asarray(h[f"{EPS:g}"]) for name, h in stored.items()}
    for name, path in checkpoints.items():
        state = torch.load(path, map_location="cpu", weights_only=False)
        per_window[name] = horizons(build_from_checkpoint(state).eval(), windows, EPS)
    by_place = {name: h.reshape(n_runs, WINDOWS_PER_CHAIN) for name, h in per_window.items()}
    return {"median_move_cm": np.median(move, axis=(0, 2)).round(3).tolist(),
            "median_horizon_2cm": {name: np.median(h, axis=0).tolist()
                                   for name, h in by_place.items()},
            "groups": {group: {"median_move_cm": float(np.median(move[:, idx])),
                               "median_horizon_2cm": {name: float(np.median(h[:, idx]))
                                                      for name, h in by_place.items()}}
                       for group, idx in GROUPS.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", default=["1000000:50"], metavar="STEPS:CHAINS")
    parser.add_argument("--checkpoint", nargs="*", default=[], metavar="NAME=PATH",
                        help="also score these training checkpoints by window place")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    training = {}
    for entry in args.data:
        steps, chains = (int(part) for part in entry.split(":"))
        training[f"{steps:,} steps in {chains} runs"] = training_positions(
            steps, chains, args.workers)
    checkpoints = dict(entry.split("=", 1) for entry in args.checkpoint)
    heldout = heldout_positions({k: Path(v).expanduser() for k, v in checkpoints.items()})
    rows = []
    for name, t in training.items():
        for (lo, hi), share, move in zip(t["spans"], t["share"], t["median_move_cm"],
                                         strict=True):
            rows.append([name, f"{lo:,} to {hi:,}", f"{share:.1%}", f"{move:.2f}"])
    print(markdown_table(["training data", "steps since the burn-in", "share of transitions",
                          "median COM move a step (cm)"], rows))
    groups = heldout["groups"]
    print()
    print(markdown_table(
        ["held-out windows by their place in the run", *groups],
        [["median COM move a step (cm)", *(f"{g['median_move_cm']:.2f}" for g in groups.values())],
         *([f"{name}: median 2 cm horizon",
            *(f"{g['median_horizon_2cm'][name]:g}" for g in groups.values())]
           for name in heldout["median_horizon_2cm"])]))
    if args.json:
        store(args.json, {"training": training, "heldout": heldout,
                          "window_span": SPAN, "eps": EPS}, workers=args.workers)


if __name__ == "__main__":
    main()
