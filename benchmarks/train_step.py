"""Time per training step of the double well's Extended model, with and without consistency.

    python benchmarks/train_step.py                  # about 2 minutes on one core

The latent consistency term lifts the true history once more for every rollout step it
covers; ``--consistency-steps K`` covers K of them, drawn at random each step. This table
times one Adam step (the loss of :func:`ekm_lite.train.objective`, its backward pass and the
update) at the shipped model's sizes and batch, on one thread, for the rollout lengths of its
training chain, so that a card's wall time can be read against the cost of each term.
"""

from __future__ import annotations

import argparse
import time

import torch

from ekm_lite.models import make_model
from ekm_lite.systems.double_well import DoubleWell
from ekm_lite.tables import markdown_table
from ekm_lite.train import TrainConfig, WindowSampler, objective

SIZES = dict(n_z=64, lift_width=256, icnn_width=128, map_width=128, bound_decoder=False)
VARIANTS = {"no consistency term": (0.0, 0),
            "consistency on every step": (1.0, 0),
            "consistency on 5 random steps": (1.0, 5)}


def seconds_per_step(sampler: WindowSampler, rollout: int, weight: float, steps_covered: int,
                     batch: int, repeats: int) -> float:
    """Median wall time of one Adam step over ``repeats`` steps, after two warm-up steps."""
    torch.manual_seed(0)
    model = make_model("extended", "small", **SIZES)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    config = TrainConfig(consistency_weight=weight, consistency_steps=steps_covered)
    generator = torch.Generator().manual_seed(0)
    times = []
    for i in range(repeats + 2):
        batch_ = sampler.sample(batch, rollout)
        start = time.perf_counter()
        total, _ = objective(model, batch_, config, step=0, generator=generator)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        if i >= 2:
            times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, nargs="+", default=[10, 30, 60])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = DoubleWell().dataset(progress=False)
    sampler = WindowSampler(data, history=2, max_rollout=max(args.rollouts), device="cpu",
                            generator=torch.Generator().manual_seed(0))
    rows = []
    for name, (weight, steps_covered) in VARIANTS.items():
        cells = [seconds_per_step(sampler, n, weight, steps_covered, args.batch, args.repeats)
                 for n in args.rollouts]
        rows.append([name, *(f"{1000 * s:.0f}" for s in cells)])
    print(f"# one Adam step of the double-well Extended model (batch {args.batch}, one thread), "
          "median ms")
    print(markdown_table(["loss", *(f"rollout {n}" for n in args.rollouts)], rows))


if __name__ == "__main__":
    main()
