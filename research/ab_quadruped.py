"""Record an A/B training run of a quadruped model: horizons and error by step, held out.

Each run is a checkpoint written by ``ekm-lite train quadruped ...``; this script measures it
on the first 300 held-out quadruped windows (those of the learning curves), adds the lever it
tests and its baseline, and stores the row in ``book/data/quadruped_ab.json`` (chapter 6 shows
the table). Rows are replaced by name, so rerunning a measurement is harmless. Each row also
gives the one-step COM error on all 400 held-out windows (median and 90th percentile), the
number ``benchmarks/quadruped_probe.py`` reports for a direct fit, so a model can be set
beside the probes; rows recorded before this column show n/a.

    python benchmarks/ab_quadruped.py --name "T = 1" --lever "history 1" --baseline "T = 4" \\
        --checkpoint ~/.cache/ekm_lite/checkpoints/q4_ext_T1/quadruped_extended.ckpt
    python benchmarks/ab_quadruped.py --show
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from _record import ab_arguments, record_row
from quadruped_fit import one_step_errors, stats

from ekm_lite.diagnose import diagnose
from ekm_lite.evaluate import quadruped_windows
from ekm_lite.systems.quadruped import OBSERVATIONS
from ekm_lite.tables import markdown_table
from ekm_lite.train import build_from_checkpoint

STORE = Path(__file__).resolve().parents[1] / "book" / "data" / "quadruped_ab.json"
N_WINDOWS = 300
EPS = (0.01, 0.02, 0.05)  # meters
STEPS = (1, 10, 30, 60, 120)  # where the median COM error is reported


def measure(checkpoint: Path, build: Callable[[dict], torch.nn.Module] = build_from_checkpoint
            ) -> dict:
    """A checkpoint's model on the first 300 held-out windows; ``build`` makes the model from
    the checkpoint's state (a kind outside the library brings its own)."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    model = build(state).eval()
    every = quadruped_windows()  # the 400 held-out windows
    windows = every.subset(np.arange(N_WINDOWS))
    one_step = one_step_errors(model, every)  # (400,) |COM error| one step ahead, cm
    d = diagnose(model, windows, windows.y_hist[:, -1], OBSERVATIONS, eps=EPS)
    lift = {name: d.lift_error[name]["median"] for name in ("com_height", "base_height", "up_z")
            if name in d.lift_error}
    return {
        "command": state["extra"].get("command"), "kind": state["kind"],
        "history": model.history, "steps": state["step"],
        "wall_s": round(state["wall_time"] or float("nan"), 1),
        **{f"median_{100 * e:g}cm": d.horizon[e]["median"] for e in EPS},
        "lift_error_median": lift,
        # a diverged model's error is stored as None (JSON null), not NaN
        "error_median_at": {str(k): float(d.error_median[k - 1])
                            if np.isfinite(d.error_median[k - 1]) else None for k in STEPS},
        "one_step_cm": stats(one_step),
        "curve": state["extra"].get("curve", []),
    }


def _cm(error: float | None) -> str:
    """An error in meters as centimetres; None (a diverged model) as 'inf'."""
    return "inf" if error is None else f"{100 * error:.1f}"


def _one_step(error: dict | None) -> str:
    """The one-step error's median / p90 in cm; n/a for a row recorded without it."""
    return "n/a" if error is None else f"{error['median']:.2f} / {error['p90']:.2f}"


def table(rows: list[dict]) -> str:
    return markdown_table(
        ["run", "lever (against its baseline)", "baseline", "T", "steps", "1 cm", "2 cm", "5 cm",
         "median COM error (cm) at " + " / ".join(map(str, STEPS)),
         "one-step error median / p90 (cm, 400 windows)", "wall (min)"],
        [[r["name"], r["lever"], r["baseline"], r["history"], f"{r['steps']:,}",
          *(f"{r[f'median_{100 * e:g}cm']:g}" for e in EPS),
          " / ".join(_cm(r["error_median_at"][str(k)]) for k in STEPS),
          _one_step(r.get("one_step_cm")),
          f"{r['wall_s'] / 60:.0f}"] for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ab_arguments(parser)
    args = parser.parse_args()
    measured = None
    if not args.show:
        if not (args.name and args.checkpoint):
            parser.error("--name and --checkpoint are needed to record a run")
        torch.set_num_threads(1)
        measured = measure(args.checkpoint.expanduser())
    rows = record_row(STORE, args, measured)
    print(f"# quadruped A/B runs, median horizon on the first {N_WINDOWS} held-out windows\n")
    print(table(rows))


if __name__ == "__main__":
    main()
