"""The quadruped's compute curve: median horizon against training compute, Extended model and
an unconstrained reference network, with a fitted trend and the paper's compute as an estimate.

    python benchmarks/quadruped_compute.py --flops          # FLOPs per step (~2 min), no training
    python benchmarks/quadruped_compute.py --run extended 1500   # one budget (resumable)
    python benchmarks/quadruped_compute.py --ladder         # every missing budget, cheapest first
    python benchmarks/quadruped_compute.py --ladder --data-steps 500000 --max-steps 4000
    python benchmarks/quadruped_compute.py --table          # the stored rows and the fit

Compute is counted, not timed: torch's ``FlopCounterMode`` counts the matrix products of one
Adam step (forward and backward) at each rollout length of the curriculum, on a synthetic batch
of the training shapes, and a run's ``train_flops`` is the sum over its steps of the count at
that step's rollout. ``core_hours`` is the run's training wall time on one thread of this
machine (the trainer's own clock, summed over resumes; data generation not included).
Horizons are medians over the first 300 held-out windows (those of the learning curves) within
1, 2 and 5 cm of the COM height.

The Extended runs are the shipped card's command with another ``--steps``; the reference is
``y' = y + f(y, u)`` on the 35 observations, f a residual MLP (3 x 256), trained by the same
:func:`ekm_lite.train` and recipe (no lift, no convexity, no control map: nothing an MPC
could use, and nothing that limits what it can fit). Rows from the research record
(``research/data/quadruped_ab.json``) of the same recipes are included with their data size,
so a reader can tell them from the new runs. Every row records its training data size
(``--data-steps``: the shipped 2,000,000 steps by default; the ladder of the book's curve runs on
500,000, the size of the research record's runs, which costs a quarter of the simulation).
Each run checkpoints under ``~/.cache/ekm_lite/checkpoints/q_compute_*`` and resumes.
Rows go to ``book/data/quadruped_compute.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ekm_lite import (
    TrainConfig,
    TrajectorySet,
    WindowSampler,
    heldout_windows,
    horizons,
    load_checkpoint,
    load_pretrained,
    multistep_loss,
    train,
)
from ekm_lite.data import _cache_dir
from ekm_lite.models.base import LiftedModel, ModelConfig
from ekm_lite.nets import ResidualMLP

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "book" / "data" / "quadruped_compute.json"
RECORD = ROOT / "research" / "data" / "quadruped_ab.json"
DATA_STEPS = 2_000_000  # the shipped Extended model's data
N_WINDOWS = 300
EPS = {"1cm": 0.01, "2cm": 0.02, "5cm": 0.05}
BUDGETS = {"extended": [375, 750, 1500, 3000, 6000, 12000, 48000],
           "reference": [125, 250, 500, 1000, 2000, 4000, 6000]}
#: Research-record rows of the same recipes (name -> model).
RECORDED = {"learning rate 5e-3": "extended", "learning rate 5e-3, 8,000 steps": "extended",
            "1M training steps, learning rate 5e-3": "extended",
            "2M training steps, 12,000 steps, learning rate 5e-3": "extended",
            "observation MLP (no lift)": "reference"}
#: The paper trained its quadruped model for 24 h on one RTX 2080 Ti.
PAPER = {"gpu": "RTX 2080 Ti", "peak_flops": 13.45e12, "hours": 24.0, "utilization": 0.3}


@dataclass
class ReferenceConfig(ModelConfig):
    """Sizes of :class:`ReferenceModel`: f of y' = y + f(y, u)."""

    step_width: int = 256
    step_depth: int = 3


class ReferenceModel(LiftedModel):
    """y' = y + f(y, u), f a residual MLP, on the normalized observations (no lift)."""

    kind = "reference"

    def __init__(self, config: ReferenceConfig):
        super().__init__(config)
        self.step_net = ResidualMLP(config.n_z + config.n_u, config.n_z, config.step_width,
                                    config.step_depth, zero_last=True)

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return z + self.step_net(torch.cat([z, u], -1))  # (B, n_z)


def _extended_command(steps: int, data_steps: int = DATA_STEPS) -> list[str]:
    """The shipped Extended card's command, with ``steps`` Adam steps on ``data_steps`` of
    training data and its own directory."""
    words = shlex.split(load_pretrained("quadruped", "extended").card["command"])[1:]
    words = [w for w in words if w != "--export"]
    words[words.index("--steps") + 1] = str(steps)
    words[words.index("--data-steps") + 1] = str(data_steps)
    words[words.index("--checkpoint-dir") + 1] = str(_directory("extended", steps, data_steps))
    words[words.index("--eval-every") + 1] = "0"
    return words


def _directory(model: str, steps: int, data_steps: int = DATA_STEPS) -> Path:
    suffix = "" if data_steps == DATA_STEPS else f"_{data_steps // 1000}k"
    return _cache_dir() / "checkpoints" / f"q_compute_{model}_{steps}{suffix}"


def _config(model: str, steps: int) -> TrainConfig:
    if model == "extended":
        from ekm_lite.cli import _parser, _train_config
        return _train_config(_parser().parse_args(_extended_command(steps)))
    return TrainConfig(steps=steps, batch=1024, lr=2e-3, rollout_start=1, rollout_end=25,
                       output_weight=100.0, threads=1, grad_clip=1.0, eval_every=0)


def _build(model: str) -> LiftedModel:
    from ekm_lite.systems import Quadruped

    names = tuple(Quadruped.observation_names)
    torch.manual_seed(0)
    if model == "reference":
        return ReferenceModel(ReferenceConfig(n_y=35, n_u=12, head=names, n_out=1, history=1,
                                              n_z=35, observed_head=35))
    from ekm_lite import make_model
    from ekm_lite.models import ExtendedConfig

    return make_model("extended", ExtendedConfig(**load_pretrained("quadruped", "extended")
                                                 .card["model_config"]))


def flops_per_rollout(model: str) -> dict[int, float]:
    """FLOPs of one Adam step at each rollout length 1..25 (batch and terms of the recipe)."""
    net, config = _build(model), _config(model, 1000)
    rng = np.random.default_rng(0)
    y = rng.normal(size=(2, 200, 35)).astype(np.float32)
    u = rng.uniform(-1, 1, (2, 199, 12)).astype(np.float32)
    data = TrajectorySet(y, u, y, tuple(net.config.head), {})
    net.set_normalization(y, -np.ones(12), np.ones(12), y)
    sampler = WindowSampler(data, net.history, config.rollout_end)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
    consistency = config.consistency_steps if config.consistency_weight > 0 else None
    out = {}
    for n in range(config.rollout_start, config.rollout_end + 1):
        counter = FlopCounterMode(display=False)
        with counter:
            terms = multistep_loss(net, sampler.sample(config.batch, n), None, consistency,
                                   config.output_weight)
            loss = sum(config.weight(name) * value for name, value in terms.items())
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        out[n] = float(counter.get_total_flops())
    return out


def train_flops(per_rollout: dict[int, float], config: TrainConfig) -> float:
    """The FLOPs of a whole run: each step counted at its curriculum rollout length."""
    return sum(per_rollout[config.rollout_length(k)] for k in range(config.steps))


def _measure(net) -> dict[str, float]:
    windows = heldout_windows("quadruped").subset(np.arange(N_WINDOWS))
    return {k: float(np.median(horizons(net, windows, eps))) for k, eps in EPS.items()}


def run(model: str, steps: int, data_steps: int = DATA_STEPS) -> dict:
    """Train (or resume) one budget on ``data_steps`` of data and measure it; one row."""
    directory = _directory(model, steps, data_steps)
    if model == "extended":
        command = ["ekm-lite", *_extended_command(steps, data_steps)]
        subprocess.run([sys.executable, "-m", "ekm_lite.cli", *command[1:]], check=True,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
        net = load_checkpoint(directory / "quadruped_extended.ckpt")[0]
    else:
        from ekm_lite._registry import DATA_CHAINS, SYSTEMS

        command = ["python", "benchmarks/quadruped_compute.py", "--run", model, str(steps),
                   "--data-steps", str(data_steps)]
        torch.set_num_threads(1)
        data = SYSTEMS["quadruped"].data(data_steps, 1, DATA_CHAINS)
        net = _build(model)
        net = train(net, data, _config(model, steps), checkpoint=directory / "reference.ckpt",
                    progress=False).model
    name = "quadruped_extended.ckpt" if model == "extended" else "reference.ckpt"
    wall = torch.load(directory / name, weights_only=False, map_location="cpu")["wall_time"]
    return {"model": model, "steps": steps, "data_steps": data_steps,
            "core_hours": wall / 3600, "horizon": _measure(net),
            "source": "benchmarks/quadruped_compute.py", "command": shlex.join(command)}


def recorded_rows() -> list[dict]:
    """The research record's runs of the same recipes."""
    rows = []
    for r in json.loads(RECORD.read_text()):
        if r["name"] in RECORDED:
            words = shlex.split(r["command"])
            data = int(words[words.index("--data-steps") + 1]) if "--data-steps" in words \
                else (1_000_000 if RECORDED[r["name"]] == "reference" else 500_000)
            rows.append({"model": RECORDED[r["name"]], "steps": r["steps"], "data_steps": data,
                         "core_hours": r["wall_s"] / 3600,
                         "horizon": {k: r[f"median_{k}"] for k in EPS},
                         "source": f"research/data/quadruped_ab.json: {r['name']}",
                         "command": r["command"]})
    return rows


def fit(rows: list[dict]) -> dict:
    """log2 h = a + b log2 FLOPs per model and tolerance (least squares), the slope's standard
    error, and the FLOPs at which the trend reaches 120 steps, with the range where its +-1
    standard error band does (the band of the fitted line, from the coefficients' covariance,
    as chapter 6's Figure 6.3 draws it; None: not reached below 1e21 FLOP)."""
    out = {}
    for model in sorted({r["model"] for r in rows}):
        mine = [r for r in rows if r["model"] == model]
        if len({r["train_flops"] for r in mine}) < 3:
            continue
        x = np.log2([r["train_flops"] for r in mine])
        X = np.stack([np.ones_like(x), x], axis=1)
        grid = np.linspace(x.min(), math.log2(1e21), 4000)
        G = np.stack([np.ones_like(grid), grid], axis=1)
        for key in EPS:
            y = np.log2([max(r["horizon"][key], 0.5) for r in mine])  # 0 steps: half a step
            coef = np.linalg.lstsq(X, y, rcond=None)[0]
            residual = y - X @ coef
            cov = residual @ residual / (len(x) - 2) * np.linalg.inv(X.T @ X)
            mean, se = G @ coef, np.sqrt(np.einsum("ij,jk,ik->i", G, cov, G))
            need = [float(2 ** grid[np.argmax(v >= math.log2(120))])
                    if (v >= math.log2(120)).any() else None for v in (mean + se, mean, mean - se)]
            out.setdefault(model, {})[key] = {
                "per_doubling": float(2 ** coef[1]), "per_doubling_se": float(np.sqrt(cov[1, 1])),
                "points": len(mine), "flops_for_120": need[1],
                "flops_for_120_range": [need[0], need[2]]}
    return out


def store(rows: list[dict], flops: dict[str, dict[int, float]]) -> dict:
    for r in rows:
        r["train_flops"] = train_flops(flops[r["model"]], _config(r["model"], r["steps"]))
    rows.sort(key=lambda r: (r["model"], r["train_flops"]))
    paper = PAPER["peak_flops"] * PAPER["utilization"] * PAPER["hours"] * 3600
    shipped = next(r for r in rows if r["model"] == "extended" and r["steps"] == 12000)
    result = {"rows": rows, "fit": fit(rows),
              "flops_per_step": {m: {str(k): v for k, v in f.items()} for m, f in flops.items()},
              "paper_estimate": {
                  **PAPER, "train_flops": paper, "core_hours": None,
                  "times_shipped": paper / shipped["train_flops"],
                  "arithmetic": (f"{PAPER['peak_flops'] / 1e12:.2f} TFLOP/s fp32 peak of one "
                                 f"{PAPER['gpu']} x {PAPER['utilization']:.0%} assumed "
                                 f"utilization x {PAPER['hours']:g} h = {paper:.2e} FLOP")}}
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, OUT)
    return result


def table(result: dict) -> str:
    lines = ["| model | steps | data | train FLOPs | core-hours | 1 cm | 2 cm | 5 cm | source |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        h = r["horizon"]
        lines.append(f"| {r['model']} | {r['steps']:,} | {r['data_steps'] / 1e6:g}M | "
                     f"{r['train_flops']:.2e} | {r['core_hours']:.2f} | {h['1cm']:g} | "
                     f"{h['2cm']:g} | {h['5cm']:g} | {r['source'].split(':')[0]} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flops", action="store_true", help="count FLOPs per step only")
    parser.add_argument("--run", nargs=2, metavar=("MODEL", "STEPS"))
    parser.add_argument("--ladder", action="store_true", help="run every missing budget")
    parser.add_argument("--table", action="store_true", help="print the stored rows only")
    parser.add_argument("--data-steps", type=int, default=DATA_STEPS,
                        help="training data of the runs (default: the shipped 2,000,000)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="the ladder runs only budgets up to this many Adam steps")
    args = parser.parse_args()
    if args.table:
        print(table(json.loads(OUT.read_text())))
        return
    stored = json.loads(OUT.read_text()) if OUT.exists() else {"rows": []}
    flops = ({m: {int(k): v for k, v in f.items()} for m, f in stored["flops_per_step"].items()}
             if "flops_per_step" in stored and not args.flops else
             {m: flops_per_rollout(m) for m in BUDGETS})
    rows = [r for r in stored["rows"] if not r["source"].startswith("research/")]
    todo = []
    if args.run:
        todo = [(args.run[0], int(args.run[1]))]
    elif args.ladder:
        todo = sorted(((m, s) for m, budgets in BUDGETS.items() for s in budgets
                       if args.max_steps is None or s <= args.max_steps),
                      key=lambda job: job[1])
    for model, steps in todo:
        if any(r["model"] == model and r["steps"] == steps and r["data_steps"] == args.data_steps
               for r in [*rows, *recorded_rows()]):
            continue
        rows.append(run(model, steps, args.data_steps))
        store([*rows, *recorded_rows()], flops)
    print(table(store([*rows, *recorded_rows()], flops)))


if __name__ == "__main__":
    main()
