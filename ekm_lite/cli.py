"""Command line: ``ekm-lite train double-well --model extended --config small``.

    ekm-lite train double-well --model koopman --config small --steps 10000 --export
    ekm-lite evaluate double-well --model extended

``train`` writes resumable checkpoints to ``build/checkpoints/`` (interrupt it and run the same
command again to continue); with ``--export`` it stores float16 weights and a JSON card in
``ekm_lite/pretrained/`` after measuring the horizons on the held-out windows.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ekm_lite.evaluate import heldout_windows, horizons
from ekm_lite.metrics import horizon_stats
from ekm_lite.models import make_model
from ekm_lite.pretrained import PRETRAINED_DIR, as_stored, export, load_pretrained
from ekm_lite.systems import DoubleWell
from ekm_lite.train import TrainConfig, control_map_errors, train

SYSTEMS = ("double-well",)
EPS = (0.1, 0.2)


def _value(text: str):
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def measure(model, data=None) -> dict:
    """Horizons on the 1,000 held-out windows (per window and statistics), map errors."""
    windows = heldout_windows()
    out = {"windows": {"n_windows": len(windows), "horizon": windows.head.shape[1],
                       "max_history": windows.u_hist.shape[1], "data_seed": 1}}
    for eps in EPS:
        h = horizons(model, windows, eps)
        out[f"horizons_eps{eps:g}"] = h.tolist()
        out[f"stats_eps{eps:g}"] = horizon_stats(h)
    if hasattr(model, "control_map") and data is not None:
        out["control_map"] = control_map_errors(model, data)
    return out


def cmd_train(args) -> None:
    overrides = {kv.split("=", 1)[0]: _value(kv.split("=", 1)[1]) for kv in args.set}
    data = DoubleWell().dataset(n_steps=args.data_steps, seed=0)
    torch.manual_seed(args.seed)  # the initialization; train() seeds the sampling
    model = make_model(args.model, args.config, n_y=1, n_u=1, head=tuple(args.head),
                       **overrides)
    cfg = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr,
                      rollout_start=args.rollout[0], rollout_end=args.rollout[1],
                      seed=args.seed, device=args.device, threads=args.threads,
                      cycle_weight=args.cycle_weight, bounds_weight=args.cycle_weight,
                      polish_steps=args.polish_steps, polish_weight=args.polish_weight)
    ckpt = Path(args.checkpoint_dir) / f"double_well_{args.model}.ckpt"
    command = "ekm-lite " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    start = time.perf_counter()
    result = train(model, data, cfg, checkpoint=ckpt, extra={"command": command},
                   progress=not args.quiet)
    print(f"trained {args.model} in {time.perf_counter() - start:.0f} s; last log "
          f"{result.log[-1]}")
    if not args.export:
        return
    path = PRETRAINED_DIR / f"double_well_{args.model}.pt"
    info = {
        "system": "double_well", "command": command, "train_config": cfg.__dict__,
        "data": data.params, "seed": args.seed,
        "wall_time_s": round(result.wall_time, 1),
        "wall_time_complete": result.wall_time_complete,
        "hardware": f"{platform.machine()}, {os.cpu_count()} cores, "
                    f"{torch.get_num_threads()} torch threads, device {args.device}",
        "torch": torch.__version__, "final_losses": result.log[-1],
    }
    shipped = as_stored(result.model.cpu())
    info.update(measure(shipped, data))  # horizons of the stored (float16) weights
    export(shipped, path, info)
    s1, s2 = info["stats_eps0.1"], info["stats_eps0.2"]
    print(f"exported {path}: median horizon {s1['median']:.0f} (eps 0.1), "
          f"{s2['median']:.0f} (eps 0.2)")


def cmd_evaluate(args) -> None:
    model = load_pretrained("double_well", args.model)
    result = measure(model)
    for eps in EPS:
        s = result[f"stats_eps{eps:g}"]
        print(f"{args.model} eps {eps:g}: median {s['median']:.1f}, mean {s['mean']:.1f}, "
              f"quartiles {s['q25']:.0f}-{s['q75']:.0f} over {s['n']} windows")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="ekm-lite", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a model (resumable)")
    t.add_argument("system", choices=SYSTEMS)
    t.add_argument("--model", required=True, choices=("koopman", "convex", "extended"))
    t.add_argument("--config", default="small", choices=("small", "paper"))
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a model config field, e.g. --set n_z=64")
    t.add_argument("--head", nargs="+", default=["x", "v"])
    t.add_argument("--steps", type=int, default=10_000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--rollout", type=int, nargs=2, default=(10, 25), metavar=("START", "END"))
    t.add_argument("--cycle-weight", type=float, default=1.0,
                   help="weight of the control map's cyclic and bound terms (extended)")
    t.add_argument("--polish-steps", type=int, default=0,
                   help="extra steps with the control map's terms weighted --polish-weight")
    t.add_argument("--polish-weight", type=float, default=100.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="cpu")
    t.add_argument("--threads", type=int, default=0)
    t.add_argument("--data-steps", type=int, default=500_000)
    t.add_argument("--checkpoint-dir", default="build/checkpoints")
    t.add_argument("--export", action="store_true", help="store weights and card in the package")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)
    e = sub.add_parser("evaluate", help="horizons of a shipped model on held-out windows")
    e.add_argument("system", choices=SYSTEMS)
    e.add_argument("--model", required=True, choices=("koopman", "convex", "extended"))
    e.set_defaults(func=cmd_evaluate)
    args = parser.parse_args(argv)
    np.seterr(all="ignore")
    args.func(args)


if __name__ == "__main__":
    main()
