"""Record an A/B training run of a double-well model: horizons and diagnosis on held-out windows.

Each run is a checkpoint written by ``ekm-lite train double-well ...``; this script measures it
on the first 300 held-out windows (the learning curves use the same ones), adds the lever it
tests and its baseline, and stores the row in ``book/data/double_well_ab.json`` (chapter 5
shows the table). Rows are replaced by name, so rerunning a measurement is harmless.

    python benchmarks/ab_double_well.py --name "consistency 1" --lever "consistency weight 1" \\
        --baseline "shipped v3" --checkpoint ~/.cache/ekm_lite/checkpoints/dw_ext_c1_r30/...
    python benchmarks/ab_double_well.py --show
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from _record import ab_arguments, record_row

from ekm_lite.diagnose import diagnose_double_well
from ekm_lite.evaluate import heldout_windows
from ekm_lite.pretrained import card, load_pretrained
from ekm_lite.tables import markdown_table
from ekm_lite.train import build_from_checkpoint

STORE = Path(__file__).resolve().parents[1] / "book" / "data" / "double_well_ab.json"
N_WINDOWS = 300


def measure(checkpoint: Path | None, pretrained: str | None = None) -> dict:
    """A checkpoint's model, or a shipped one ("double_well:extended"), on 300 windows."""
    if pretrained:
        system, kind = pretrained.split(":")
        info = card(system, kind)
        model = load_pretrained(system, kind)
        state = {"kind": kind, "step": info["train_config"]["steps"],
                 "wall_time": info["wall_time_s"],
                 "extra": {"command": info["command"], "curve": info.get("learning_curve", [])}}
    else:
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        model = build_from_checkpoint(state).eval()
    windows = heldout_windows().subset(np.arange(N_WINDOWS))
    d = diagnose_double_well(model, windows, eps=(0.1, 0.2))
    return {
        "command": state["extra"].get("command"), "kind": state["kind"],
        "steps": state["step"], "wall_s": round(state["wall_time"] or float("nan"), 1),
        "median_eps0.1": d.horizon[0.1]["median"], "median_eps0.2": d.horizon[0.2]["median"],
        "simulator_from_lift_eps0.1": (d.simulator_horizon or {}).get(0.1, {}).get("median"),
        "lift_x_median": d.lift_error["x"]["median"], "lift_v_median": d.lift_error["v"]["median"],
        "error_at_10_30_60": [float(d.error_median[k - 1]) for k in (10, 30, 60)],
        "curve": state["extra"].get("curve", []),
    }


def table(rows: list[dict]) -> str:
    return markdown_table(
        ["run", "lever (against its baseline)", "baseline", "eps 0.1", "eps 0.2",
         "truth from the lift", "median error at 10 / 30 / 60", "wall (min)"],
        [[r["name"], r["lever"], r["baseline"], f"{r['median_eps0.1']:g}",
          f"{r['median_eps0.2']:g}",
          "-" if r["simulator_from_lift_eps0.1"] is None
          else f"{r['simulator_from_lift_eps0.1']:g}",
          " / ".join(f"{e:.3f}" for e in r["error_at_10_30_60"]), f"{r['wall_s'] / 60:.0f}"]
         for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ab_arguments(parser)
    parser.add_argument("--pretrained", help="a shipped model instead, e.g. double_well:extended")
    args = parser.parse_args()
    measured = None
    if not args.show:
        if not (args.name and (args.checkpoint or args.pretrained)):
            parser.error("--name and --checkpoint (or --pretrained) are needed to record a run")
        source = args.checkpoint.expanduser() if args.checkpoint else None
        measured = measure(source, args.pretrained)
    rows = record_row(STORE, args, measured)
    print(f"# double-well A/B runs, median horizon on the first {N_WINDOWS} held-out windows\n")
    print(table(rows))


if __name__ == "__main__":
    main()
