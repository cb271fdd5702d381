"""How far can a network with no structure follow the quadruped on this budget? For scale.

    python benchmarks/quadruped_reference.py --steps 6000 --name "observation MLP (no lift)"
    python benchmarks/quadruped_reference.py --lift 128 --lr 5e-3 --width 128 --depth 2 \
        --consistency-weight 1 --name "lifted MLP dynamics"
    python benchmarks/quadruped_reference.py --steps 20 --eval-every 0 --no-record  # smoke test

The 35 observations hold the quadruped's state (``benchmarks/quadruped_markov.py``), so the
plainest predictor is a network that steps the observations themselves:

    y' = y + f(y, u),    f a residual MLP, in the normalized units of the head,

with no lift, no convexity and no control map: nothing an MPC could use, but nothing that
limits what it can fit either. It is trained by the library's own :func:`ekm_lite.train.train`
(the same windows, multi-step loss, curriculum, clipping and learning-curve probe) on the same
data as the row "1M training steps, learning rate 5e-3" (1,000,000 steps in 50 runs), with
that row's recipe: rollouts 1 -> 25, batch 1,024, the COM weighted 100, 6,000 steps of a cosine
from the peak learning rate. Two things differ by default, because a model without a lift has
no use for them: no latent consistency term (z is the observation, so that term is the head
error again), and a peak learning rate of 2e-3 (a plain residual MLP rolled out 25 steps).

``--lift N_Z`` puts the Extended model's lift back (the 35 observations and a ResNet for the
other N_Z - 35 coordinates) and steps the lifted state with the same unconstrained
z' = z + f(z, u): with the baseline's sizes, learning rate and consistency term (second
example), it differs from the Extended model only in its dynamics, so the pair of rows tells
the cost of the lift apart from the cost of the convex dynamics and the control map.

Its horizon bounds what the Extended model can be asked for at this compute: were this
unconstrained simulator, trained as long, far short of 120 steps within 2 cm, a convex
model on one core for the same time would be too. Each run is recorded as a row of
``book/data/quadruped_ab.json`` (``benchmarks/ab_quadruped.py`` measures it, with this file's
builder), so it sits beside the Extended models in chapter 6's A/B table. The checkpoint
(``<cache>/checkpoints/q_reference[_liftN_Z]/``) resumes when the same command runs again.

Time: with the default width 256 and depth 3, one Adam step at rollout 25 and batch 1,024
costs about as much as the Extended model's on one thread.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
from _record import record_row
from ab_quadruped import STORE, measure

from ekm_lite.cli import DATA_CHAINS, SYSTEMS, learning_curve_probe
from ekm_lite.data import cache_dir
from ekm_lite.models.base import LiftedModel, ModelConfig
from ekm_lite.nets.mlp import ResidualMLP
from ekm_lite.systems.quadruped import OBSERVATIONS
from ekm_lite.train import TrainConfig, delivered_weights, train


@dataclass
class StepConfig(ModelConfig):
    """Sizes of :class:`MLPStepModel`.

    Attributes:
        step_width, step_depth: the residual MLP f of z' = z + f(z, u).
    """

    step_width: int = 256
    step_depth: int = 3


class MLPStepModel(LiftedModel):
    """z' = z + f(z, u), f a residual MLP: lifted dynamics with no structure at all.

    Not one of the paper's models: the reference an unconstrained network sets for them (see
    the module docstring). With ``n_z == observed_head == n_y`` there is no lift and z is the
    normalized observation. The last layer of f starts at zero, so rollouts start at z' = z.
    """

    kind = "mlp_step"

    def __init__(self, config: StepConfig):
        super().__init__(config)
        c = config
        self.step_net = ResidualMLP(c.n_z + c.n_u, c.n_z, c.step_width, c.step_depth,
                                    zero_last=True)

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return z + self.step_net(torch.cat([z, u], -1))  # (B, n_z)


def build(state: dict) -> MLPStepModel:
    """The model of a checkpoint this script wrote, with the weights its run delivers."""
    model = MLPStepModel(StepConfig(**state["model_config"]))
    model.load_state_dict(delivered_weights(state))
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--rollout", type=int, nargs=2, default=(1, 25))
    parser.add_argument("--output-weight", type=float, default=100.0)
    parser.add_argument("--width", type=int, default=256, help="of f")
    parser.add_argument("--depth", type=int, default=3, help="of f")
    parser.add_argument("--lift", type=int, default=0, metavar="N_Z",
                        help="0: no lift (z is the observation); else the lifted dimension, "
                             "the 35 observations first, the rest from a lifting ResNet")
    parser.add_argument("--lift-width", type=int, default=256)
    parser.add_argument("--lift-depth", type=int, default=4)
    parser.add_argument("--consistency-weight", type=float, default=0.0)
    parser.add_argument("--consistency-steps", type=int, default=5)
    parser.add_argument("--data-steps", type=int, default=1_000_000)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-dir", type=Path, default=None,
                        help="default: <cache>/checkpoints/q_reference (with --lift N_Z: "
                             "q_reference_liftN_Z)")
    parser.add_argument("--name", default="observation MLP (no lift)")
    parser.add_argument("--baseline", default="1M training steps, learning rate 5e-3")
    parser.add_argument("--no-record", action="store_true", help="train only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    system = SYSTEMS["quadruped"]
    data = system.data(args.data_steps, 2, DATA_CHAINS)  # the CLI's data (cached once made)
    n_y, n_u = data.y.shape[-1], data.u.shape[-1]
    torch.manual_seed(args.seed)
    model = MLPStepModel(StepConfig(
        n_y=n_y, n_u=n_u, head=OBSERVATIONS, n_out=1, history=1, n_z=args.lift or n_y,
        observed_head=n_y, lift_width=args.lift_width, lift_depth=args.lift_depth,
        step_width=args.width, step_depth=args.depth))
    config = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr,
                         rollout_start=args.rollout[0], rollout_end=args.rollout[1],
                         output_weight=args.output_weight, eval_every=args.eval_every,
                         consistency_weight=args.consistency_weight,
                         consistency_steps=args.consistency_steps,
                         seed=args.seed, threads=1, grad_clip=1.0)
    default = "q_reference" + (f"_lift{args.lift}" if args.lift else "")
    directory = (args.checkpoint_dir or cache_dir() / "checkpoints" / default).expanduser()
    checkpoint = directory / "quadruped_mlp_step.ckpt"
    command = "python " + " ".join(map(shlex.quote, sys.argv))
    result = train(model, data, config, checkpoint=checkpoint, extra={"command": command},
                   progress=False, evaluate=learning_curve_probe(system))
    print(f"trained in {result.wall_time:.0f} s; curve {result.curve}; last log {result.log[-1]}")
    if args.no_record:
        return
    lift = (f"a lift to {args.lift} (the 35 observations and a ResNet {args.lift_depth} x "
            f"{args.lift_width} for the rest)" if args.lift else
            "no lift (z: the 35 normalized observations)")
    consistency = (f"consistency weight {args.consistency_weight:g} on "
                   f"{args.consistency_steps} steps" if args.consistency_weight else
                   "no consistency term")
    args.lever = (f"unconstrained dynamics z' = z + f(z, u), f a residual MLP {args.depth} x "
                  f"{args.width}, instead of the ICNN and the control map; {lift}; the "
                  f"baseline's data and recipe (rollouts {args.rollout[0]} -> "
                  f"{args.rollout[1]}, batch {args.batch:,}, COM weight {args.output_weight:g},"
                  f" {args.steps:,} steps), {consistency}, peak learning rate {args.lr:g}")
    rows = record_row(STORE, args, measure(checkpoint, build))
    row = next(r for r in rows if r["name"] == args.name)
    print({k: row[k] for k in ("median_1cm", "median_2cm", "median_5cm", "one_step_cm")})


if __name__ == "__main__":
    main()
