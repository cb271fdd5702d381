"""Command line: ``ekm-lite train double-well --model extended --config small``.

    ekm-lite train double-well --model koopman --config small --steps 10000 --export
    ekm-lite evaluate double-well --model extended
    ekm-lite data quadruped --workers 2
    ekm-lite train quadruped --model extended --steps 6000 --export

``train`` writes resumable checkpoints to ``<cache>/checkpoints/`` (``~/.cache/ekm_lite`` or
``$EKM_LITE_CACHE``; interrupt it and run the same command again to continue); with
``--export`` it stores float16 weights and a JSON card in ``ekm_lite/pretrained/`` after
measuring the horizons on the held-out windows.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ekm_lite.data import TrajectorySet, Windows, cache_dir
from ekm_lite.evaluate import heldout_windows, horizons, quadruped_windows
from ekm_lite.metrics import horizon_stats
from ekm_lite.models import make_model
from ekm_lite.pretrained import (
    LABELS,
    PRETRAINED_DIR,
    as_stored,
    export,
    load_pretrained,
    write_checkpoint,
)
from ekm_lite.systems import DoubleWell, Quadruped
from ekm_lite.systems.double_well import control_dataset
from ekm_lite.systems.quadruped import OBSERVATIONS, mirrored_chains, upright_chains
from ekm_lite.train import TrainConfig, control_map_errors, train


@dataclass(frozen=True)
class System:
    """What the command line needs to know about a system."""

    name: str  # file prefix of its pretrained models
    data: Callable[[int, int, int], TrajectorySet]  # (n_steps, workers, n_chains) -> data
    windows: Callable[[], Windows]  # the held-out windows of its cards
    eps: tuple[float, ...]  # horizon tolerances, in the units of the outputs
    head: tuple[str, ...]  # default supervised head
    mirror: Callable[[TrajectorySet], TrajectorySet] | None = None  # data + their mirror images


DATA_CHAINS = 50  # independent simulated runs the training data are cut into (--data-chains)


def _control_data(n_steps: int, n_chains: int) -> TrajectorySet:
    if n_chains != DATA_CHAINS:  # control_dataset lays out its chains by its own recipe
        raise SystemExit("--data-chains: the double-well-control data fix their own chains")
    return control_dataset(n_steps=n_steps, seed=0)


SYSTEMS = {
    "double-well": System("double_well",
                          lambda n, w, c: DoubleWell().dataset(n_steps=n, n_chains=c, seed=0),
                          heldout_windows, (0.1, 0.2), ("x", "v")),
    "double-well-control": System("double_well_control",
                                  lambda n, w, c: _control_data(n, c),
                                  heldout_windows, (0.1, 0.2), ("x", "v")),
    "quadruped": System("quadruped",
                        lambda n, w, c: upright_chains(
                            Quadruped().dataset(n_steps=n, n_chains=c, seed=0, workers=w)),
                        quadruped_windows, (0.01, 0.02), OBSERVATIONS, mirrored_chains),
}


def _data_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the training data, shared by ``train`` and ``data``."""
    parser.add_argument("--data-steps", type=int, default=500_000)
    parser.add_argument("--data-chains", type=int, default=DATA_CHAINS,
                        help="independent simulated runs the data are cut into (more: shorter "
                             "runs, more of the states near each run's start)")
    parser.add_argument("--workers", type=int, default=2,
                        help="processes that simulate the data")


def _value(text: str):
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def measure(model, system: System, data=None) -> dict:
    """Horizons on the held-out windows (per window and statistics), map errors."""
    windows = system.windows()
    out = {"windows": {"n_windows": len(windows), "horizon": windows.head.shape[1],
                       "max_history": windows.u_hist.shape[1], "data_seed": 1},
           "eps": list(system.eps)}
    for eps in system.eps:
        h = horizons(model, windows, eps)
        out[f"horizons_eps{eps:g}"] = h.tolist()
        out[f"stats_eps{eps:g}"] = horizon_stats(h)
    if hasattr(model, "control_map") and data is not None:
        out["control_map"] = control_map_errors(model, data)
    return out


CURVE_WINDOWS = 300  # learning curves: the first 300 held-out windows


def learning_curve_probe(system: System) -> Callable:
    """The learning-curve evaluation: median horizons on the first 300 held-out windows."""
    windows = None

    def probe(model) -> dict[str, float]:
        nonlocal windows
        if windows is None:  # built on first use: the quadruped's windows take minutes
            windows = system.windows().subset(np.arange(CURVE_WINDOWS))
        return {f"median_eps{eps:g}": float(np.median(horizons(model, windows, eps)))
                for eps in system.eps}

    return probe


def cmd_train(args) -> None:
    overrides = {kv.split("=", 1)[0]: _value(kv.split("=", 1)[1]) for kv in args.set}
    system = SYSTEMS[args.system]
    if args.threads:  # the whole command (training, its learning curve, the export's card)
        torch.set_num_threads(args.threads)
    if args.mirror and system.mirror is None:
        raise SystemExit(f"--mirror: the {args.system} has no mirror symmetry in ekm_lite")
    data = system.data(args.data_steps, args.workers, args.data_chains)
    if args.mirror:
        data = system.mirror(data)
    torch.manual_seed(args.seed)  # the initialization; train() seeds the sampling
    model = make_model(args.model, args.config, n_y=data.y.shape[-1], n_u=data.u.shape[-1],
                       head=tuple(args.head or system.head), **overrides)
    cfg = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr, warmup_steps=args.warmup,
                      rollout_start=args.rollout[0], rollout_end=args.rollout[1],
                      seed=args.seed, device=args.device, threads=args.threads,
                      cycle_weight=args.cycle_weight, bounds_weight=args.cycle_weight,
                      polish_steps=args.polish_steps, polish_weight=args.polish_weight,
                      consistency_weight=args.consistency_weight,
                      consistency_steps=args.consistency_steps, eval_every=args.eval_every,
                      head_discount=args.head_discount, output_weight=args.output_weight,
                      average_decay=args.average_decay)
    checkpoint_dir = Path(args.checkpoint_dir or cache_dir() / "checkpoints")
    ckpt = checkpoint_dir / f"{system.name}_{args.model}.ckpt"
    command = "ekm-lite " + " ".join(shlex.quote(a) for a in args.argv)
    start = time.perf_counter()
    init = Path(args.init).expanduser() if args.init else None
    result = train(model, data, cfg, checkpoint=ckpt, extra={"command": command},
                   progress=not args.quiet, evaluate=learning_curve_probe(system), init=init)
    last = result.log[-1] if result.log else {}  # none for --steps 0 (a map swap alone)
    print(f"trained {args.model} in {time.perf_counter() - start:.0f} s; last log {last}")
    if not args.export:
        return
    path = PRETRAINED_DIR / f"{system.name}_{args.model}.pt"
    info = {
        "system": system.name, "command": command, "train_config": cfg.__dict__,
        "data": data.params, "seed": args.seed,
        "wall_time_s": round(result.wall_time, 1),
        "wall_time_complete": result.wall_time_complete,
        "hardware": f"{platform.machine()}, {os.cpu_count()} cores, "
                    f"{torch.get_num_threads()} torch threads, device {args.device}",
        "torch": torch.__version__, "final_losses": last,
        "learning_curve": result.curve,
    }
    stages = earlier_stages(ckpt)
    if stages:  # a fine-tuned model: the card tells every stage before this one
        info["init"] = stages[0]
        info["earlier_stages"] = stages
        if all(stage.get("wall_time") is not None for stage in stages):
            # the map swap of a bounded fine-tune (models.bounding) ran before its clock started
            swap = stages[0].get("bounded_map", {}).get("wall_s", 0.0)
            info["wall_time_total_s"] = round(
                result.wall_time + swap + sum(stage["wall_time"] for stage in stages), 1)
    shipped = as_stored(result.model.cpu())
    info.update(measure(shipped, system, data))  # horizons of the stored (float16) weights
    export(shipped, path, info)
    medians = ", ".join(f"{info[f'stats_eps{e:g}']['median']:.0f} (eps {e:g})"
                        for e in system.eps)
    print(f"exported {path}: median horizon {medians}")


def earlier_stages(checkpoint: Path) -> list[dict]:
    """The runs a fine-tuned checkpoint started from, latest first (``extra["init"]``, then
    the init of that checkpoint, while its file is there): command, steps, wall time each."""
    stages, seen = [], set()
    init = torch.load(checkpoint, map_location="cpu", weights_only=False)["extra"].get("init")
    while init and init["checkpoint"] not in seen:
        seen.add(init["checkpoint"])
        stages.append(init)
        path = Path(init["checkpoint"])
        if not path.exists():
            break
        extra = torch.load(path, map_location="cpu", weights_only=False)["extra"]
        if "earlier_stages" in extra:  # rebuilt from a card (pretrained.write_checkpoint)
            return stages + [s for s in extra["earlier_stages"] if s["checkpoint"] not in seen]
        init = extra.get("init")
    return stages


def cmd_data(args) -> None:
    data = SYSTEMS[args.system].data(args.data_steps, args.workers, args.data_chains)
    print(f"{args.system}: y {data.y.shape}, u {data.u.shape}, head {data.head_names}")


def cmd_evaluate(args) -> None:
    system = SYSTEMS[args.system]
    model = load_pretrained(system.name, args.model)
    result = measure(model, system)
    for eps in system.eps:
        s = result[f"stats_eps{eps:g}"]
        print(f"{args.model} eps {eps:g}: median {s['median']:.1f}, mean {s['mean']:.1f}, "
              f"quartiles {s['q25']:.0f}-{s['q75']:.0f} over {s['n']} windows")


def cmd_checkpoint(args) -> None:
    path = write_checkpoint(SYSTEMS[args.system].name, args.model,
                            Path(args.out).expanduser() if args.out else None)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="ekm-lite", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a model (resumable)")
    t.add_argument("system", choices=SYSTEMS)
    t.add_argument("--model", required=True, choices=("koopman", "convex", "extended"))
    t.add_argument("--config", default="small", choices=("small", "paper"))
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a model config field, e.g. --set n_z=64")
    t.add_argument("--head", nargs="+", default=None,
                   help="supervised head: names of the data's head columns (default: x v for "
                        "the double well, all 35 observations for the quadruped)")
    t.add_argument("--steps", type=int, default=10_000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--warmup", type=int, default=0, metavar="STEPS",
                   help="raise the learning rate linearly over this many first steps (0: none)")
    t.add_argument("--rollout", type=int, nargs=2, default=(10, 25), metavar=("START", "END"))
    t.add_argument("--cycle-weight", type=float, default=1.0,
                   help="weight of the control map's cyclic and bound terms (extended)")
    t.add_argument("--polish-steps", type=int, default=0,
                   help="extra steps with the control map's terms weighted --polish-weight")
    t.add_argument("--polish-weight", type=float, default=100.0)
    t.add_argument("--consistency-weight", type=float, default=0.0,
                   help="weight of the latent consistency term (0: the paper's loss)")
    t.add_argument("--consistency-steps", type=int, default=0,
                   help="rollout steps in that term, drawn at random each step (0: all)")
    t.add_argument("--head-discount", type=float, default=1.0,
                   help="weight the head error at rollout step k by this to the power k "
                        "(1: every step alike, the paper's loss)")
    t.add_argument("--output-weight", type=float, default=1.0,
                   help="weight of the predicted outputs in the head error against 1 for the "
                        "other supervised quantities (1: all alike)")
    t.add_argument("--average-decay", type=float, default=0.0,
                   help="deliver an exponential moving average of the weights with this decay "
                        "per step, e.g. 0.999 (0: the last weights)")
    t.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="start from the weights of this checkpoint (fine-tuning a converged run)")
    t.add_argument("--eval-every", type=int, default=0,
                   help="steps between learning-curve points (median horizons on the first "
                        f"{CURVE_WINDOWS} held-out windows)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="cpu")
    t.add_argument("--threads", type=int, default=0)
    _data_arguments(t)
    t.add_argument("--mirror", action="store_true",
                   help="train on the data and their left-right mirror images (quadruped)")
    t.add_argument("--checkpoint-dir", default=None,
                   help="where resumable checkpoints go (default: <cache>/checkpoints)")
    t.add_argument("--export", action="store_true", help="store weights and card in the package")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)
    d = sub.add_parser("data", help="generate (or load) a system's training data")
    d.add_argument("system", choices=SYSTEMS)
    _data_arguments(d)
    d.set_defaults(func=cmd_data)
    e = sub.add_parser("evaluate", help="horizons of a shipped model on held-out windows")
    e.add_argument("system", choices=SYSTEMS)
    e.add_argument("--model", required=True, choices=tuple(LABELS))
    e.set_defaults(func=cmd_evaluate)
    k = sub.add_parser("checkpoint", help="write a shipped model as the training checkpoint "
                                          "its card's command wrote (to fine-tune it, --init)")
    k.add_argument("system", choices=SYSTEMS)
    k.add_argument("--model", required=True, choices=tuple(LABELS))
    k.add_argument("--out", default=None, help="path (default: the one the card's command wrote)")
    k.set_defaults(func=cmd_checkpoint)
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command, for the card
    np.seterr(all="ignore")
    args.func(args)


if __name__ == "__main__":
    main()
