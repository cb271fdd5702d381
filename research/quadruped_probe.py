"""How much of the next COM height do the observations and controls hold? Three direct fits.

    python benchmarks/quadruped_probe.py                   # one step ahead, about 6 minutes
    python benchmarks/quadruped_probe.py --ahead 1 10 --json book/data/quadruped_probe.json
    python benchmarks/quadruped_probe.py --structures mlp --toe-heights both   # with / without

Before blaming a lifted model for its horizon, ask what any predictor of the same inputs can
do. Each probe maps the last two observations (normalized) and the next ``k`` controls to the
COM height ``k`` steps later, trained by Adam on the 500,000-step training data (its change
from the last height is the target) and scored on the 400 held-out windows (median and 90th
percentile of the absolute error) beside holding the last height. The probes differ in how
the controls may enter:

- ``mlp``: any function of (y, u) (an MLP, 3 x 512, SiLU by default);
- ``bilinear``: a(y) + b(y) . u, the effect of the controls depending on the state (an MLP
  gives a and b);
- ``linear in u``: a(y) + B u with a constant B, as in a Koopman model's one step
  (z' = A z + B u, with the lift's features of y in z).

Each row also gives the error on 20,000 training transitions: a probe whose training error
is as large as its held-out error is underfitting (short of capacity or of steps), not short
of data. ``--chains`` trains on part of the data, to see how the error falls with more of it,
and ``--data-steps`` on more (``ekm-lite data quadruped --data-steps 2000000`` first: 50
chains of 40,000 steps, each starting as the 10,000 of the default data do).
``--joint-speed 4 2.5 --chains 10`` asks whether slower joints make the fit easier: new data
(100,000 steps) and held-out windows at each speed, the same way for each. ``--mirror yes``
adds each chain's left-right mirror image (the robot is symmetric about its sagittal plane),
twice the data at no simulation cost. ``--toe-heights`` adds to every observation the heights
of the four toes above the plane (forward kinematics of the base height, up axis and joint
angles, by PyBullet): the contacts hinge on them, and a network must otherwise learn them
from the joint angles.

Time: each probe is 4,000 steps of 1,024 windows on one thread, about 2 minutes (the toe
heights of the 500,000 training states: about 40 s more).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from _record import store
from torch import nn

from ekm_lite.evaluate import heldout_windows, quadruped_windows
from ekm_lite.systems import Quadruped
from ekm_lite.systems.quadruped import ACTUATED, OBSERVATIONS, mirror
from ekm_lite.tables import markdown_table

SCALE = 0.05  # m: the target (COM change) is fitted in these units
STRUCTURES = ("mlp", "bilinear", "linear in u")
TOES = (3, 7, 11, 15)  # the toe links of the four legs


def toe_heights(y: np.ndarray) -> np.ndarray:
    """(..., 35) observations -> (..., 4) heights of the toe links' frames above the plane.

    A toe's height is the base height plus the up axis (body coordinates) dotted with the toe's
    position in the body frame, which the joint angles alone fix.
    """
    client, robot, _ = Quadruped().connect()
    client.resetBasePositionAndOrientation(robot, [0, 0, 0], [0, 0, 0, 1])
    flat = y.reshape(-1, y.shape[-1]).astype(np.float64)
    angles = flat[:, [OBSERVATIONS.index(f"q{j}") for j in ACTUATED]]
    in_body = np.empty((len(flat), len(TOES), 3))
    for n, q in enumerate(angles):
        for j, angle in zip(ACTUATED, q, strict=True):
            client.resetJointState(robot, j, float(angle))
        links = client.getLinkStates(robot, list(TOES), computeForwardKinematics=1)
        in_body[n] = [link[4] for link in links]  # world frame = body frame here
    client.disconnect()
    up = flat[:, [OBSERVATIONS.index(f"up_{a}") for a in "xyz"]]
    height = flat[:, [OBSERVATIONS.index("base_height")]] + np.einsum("nk,nik->ni", up, in_body)
    return height.reshape(*y.shape[:-1], len(TOES)).astype(np.float32)


class Probe(nn.Module):
    """COM change after ``ahead`` steps from the last two observations and the controls."""

    def __init__(self, structure: str, n_y: int, n_u: int, width: int = 512,
                 activation: type[nn.Module] = nn.SiLU):
        super().__init__()
        self.structure, n_in, n_c = structure, 2 * n_y, n_u

        def mlp(n_from: int, n_to: int) -> nn.Sequential:
            return nn.Sequential(nn.Linear(n_from, width), activation(),
                                 nn.Linear(width, width), activation(),
                                 nn.Linear(width, width), activation(), nn.Linear(width, n_to))

        if structure == "mlp":
            self.net = mlp(n_in + n_c, 1)
        elif structure == "bilinear":
            self.net = mlp(n_in, 1 + n_c)  # a(y) and b(y)
        else:
            self.net, self.B = mlp(n_in, 1), nn.Linear(n_c, 1, bias=False)

    def forward(self, y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(B, 2 n_y) normalized observations, (B, k n_u) controls -> (B,) COM change / SCALE."""
        if self.structure == "mlp":
            return self.net(torch.cat([y, u], -1))[:, 0]
        out = self.net(y)  # (B, 1 + k n_u) or (B, 1)
        if self.structure == "bilinear":
            return out[:, 0] + (out[:, 1:] * u).sum(-1)
        return out[:, 0] + self.B(u)[:, 0]


def fit(structure: str, ahead: int, steps: int, seed: int = 0, toes: bool = False,
        width: int = 512, activation: str = "silu", lr: float = 1e-3, chains: int = 50,
        joint_speed: float | None = None, data_steps: int = 500_000,
        mirrored: bool = False) -> dict:
    """Train one probe and score it on the held-out windows (and on training transitions).

    Adam at ``lr``, dropped to ``lr / 5`` for the last quarter of the steps, on the first
    ``chains`` of the 50 training chains of ``data_steps`` in all (as ``ekm-lite data quadruped
    --data-steps`` makes and caches them; 10,000 steps each by default). With ``joint_speed``,
    on new data of that simulator instead: ``chains`` chains of 10,000 steps (seed 0) and 400
    held-out windows (seed 1), made as :func:`~ekm_lite.evaluate.quadruped_windows` makes them.
    With ``mirrored``, the chains are followed by their left-right mirror images
    (:func:`~ekm_lite.systems.quadruped.mirror`): twice the data at no simulation cost.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    if joint_speed is None:
        data = Quadruped().dataset(n_steps=data_steps, progress=False)
        y, u = data.y[:chains], data.u[:chains]  # (C, L+1, n_y), (C, L, n_u)
        windows = quadruped_windows()
    else:
        sim = Quadruped(joint_speed=joint_speed)
        data = sim.dataset(n_steps=10_000 * chains, n_chains=chains, progress=False)
        y, u = data.y, data.u
        windows = heldout_windows(400, 120, 8, system=sim)  # at 4 rad/s: quadruped_windows()
    start = time.perf_counter()
    if mirrored:
        y_m, u_m = mirror(y, u)
        y, u = np.concatenate([y, y_m]), np.concatenate([u, u_m])  # (2C, L+1, n_y), (2C, L, n_u)
    if toes:
        y = np.concatenate([y, toe_heights(y)], -1)  # (C, L+1, n_y + 4)
    flat = y.reshape(-1, y.shape[-1])
    mean, std = flat.mean(0), flat.std(0) + 1e-8
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731

    def inputs(last_two: np.ndarray, controls: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return (t(((last_two - mean) / std).reshape(len(last_two), -1)),
                t(controls.reshape(len(controls), -1)))

    probe = Probe(structure, y.shape[-1], u.shape[-1] * ahead, width,
                  {"silu": nn.SiLU, "relu": nn.ReLU}[activation])
    optimizer = torch.optim.Adam(probe.parameters(), lr)
    chains, length = u.shape[:2]
    for step in range(steps):
        if step == int(0.75 * steps):
            optimizer.param_groups[0]["lr"] = lr / 5
        c = rng.integers(chains, size=1024)
        s = rng.integers(1, length - ahead + 1, size=1024)  # y_{s-1}, y_s, u_s..u_{s+k-1}
        last_two = y[c[:, None], s[:, None] + np.array([-1, 0])]  # (B, 2, n_y)
        controls = u[c[:, None], s[:, None] + np.arange(ahead)]  # (B, k, n_u)
        target = t((y[c, s + ahead, 0] - y[c, s, 0]) / SCALE)
        loss = (probe(*inputs(last_two, controls)) - target).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    c = rng.integers(chains, size=20_000)  # training transitions, for the training error
    s = rng.integers(1, length - ahead + 1, size=20_000)
    with torch.no_grad():
        change = probe(*inputs(y[c[:, None], s[:, None] + np.array([-1, 0])],
                               u[c[:, None], s[:, None] + np.arange(ahead)])).numpy()
    train_error = np.abs(y[c, s, 0] + SCALE * change - y[c, s + ahead, 0])
    last_two = windows.y_hist[:, -2:]  # (B, 2, n_y)
    if toes:
        last_two = np.concatenate([last_two, toe_heights(last_two)], -1)
    with torch.no_grad():
        change = probe(*inputs(last_two, windows.u_future[:, :ahead])).numpy()
    last = windows.y_hist[:, -1, 0]
    truth = windows.head[:, ahead - 1, 0]
    error, hold = np.abs(last + SCALE * change - truth), np.abs(last - truth)
    changed = [f"width {width}"] * (width != 512) + [activation] * (activation != "silu") + [
        f"lr {lr:g}"] * (lr != 1e-3) + ["toe heights"] * toes + [
        f"{u.shape[0] * u.shape[1] // (1 + mirrored) // 1000:,}k training steps"] * (
        u.shape[0] * u.shape[1] // (1 + mirrored) != 500_000) + ["mirrored"] * mirrored + (
        [] if joint_speed is None else [f"{joint_speed:g} rad/s"])
    return {"structure": ", ".join([structure, *changed]), "ahead": ahead,
            "steps": steps, "seconds": round(time.perf_counter() - start, 1),
            "train_median_cm": 100 * float(np.median(train_error)),
            "train_p90_cm": 100 * float(np.percentile(train_error, 90)),
            "median_cm": 100 * float(np.median(error)),
            "p90_cm": 100 * float(np.percentile(error, 90)),
            "hold_median_cm": 100 * float(np.median(hold)),
            "hold_p90_cm": 100 * float(np.percentile(hold, 90))}


def table(rows: list[dict]) -> str:
    """The rows as markdown; the training error is a column where every row has it."""
    train = all("train_p90_cm" in r for r in rows)
    body = [[r["structure"], r["ahead"], f"{r['median_cm']:.2f} / {r['p90_cm']:.2f}",
             *([f"{r['train_median_cm']:.2f} / {r['train_p90_cm']:.2f}"] if train else []),
             f"{r['hold_median_cm']:.2f} / {r['hold_p90_cm']:.2f}", f"{r['seconds']:.0f}"]
            for r in rows]
    return markdown_table(["probe", "steps ahead", "|error| median / p90 (cm)",
                           *(["on training data (cm)"] if train else []),
                           "hold-last median / p90 (cm)", "fit (s)"], body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ahead", type=int, nargs="+", default=[1])
    parser.add_argument("--structures", nargs="+", default=list(STRUCTURES), choices=STRUCTURES)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--width", type=int, default=512, help="hidden width (3 layers)")
    parser.add_argument("--activation", choices=("silu", "relu"), default="silu")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate")
    parser.add_argument("--chains", type=int, nargs="+", default=[50],
                        help="train on the first N of the 50 training chains (a row each)")
    parser.add_argument("--data-steps", type=int, default=500_000,
                        help="training steps in all, in 50 chains (ekm-lite data quadruped "
                             "--data-steps N makes them)")
    parser.add_argument("--joint-speed", type=float, nargs="+",
                        help="new data at these hip and knee speeds (rad/s), a row each")
    parser.add_argument("--toe-heights", choices=("no", "yes", "both"), default="no",
                        help="add the four toe heights to the observations (both: a row each)")
    parser.add_argument("--mirror", choices=("no", "yes", "both"), default="no",
                        help="add the chains' left-right mirror images (both: a row each)")
    parser.add_argument("--json", type=Path, help="also store the rows and the command here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    toes = {"no": [False], "yes": [True], "both": [False, True]}[args.toe_heights]
    if not all(1 <= c <= 50 for c in args.chains):
        parser.error(f"--chains must be between 1 and 50, got {args.chains}")
    if args.joint_speed and args.data_steps != 500_000:
        parser.error("--data-steps is for the training data; --joint-speed makes its own")
    net = {"width": args.width, "activation": args.activation, "lr": args.lr,
           "data_steps": args.data_steps}
    speeds = args.joint_speed or [None]
    mirrors = {"no": [False], "yes": [True], "both": [False, True]}[args.mirror]
    rows = [fit(s, k, args.steps, toes=t, chains=c, joint_speed=v, mirrored=m, **net)
            for k in args.ahead for s in args.structures for t in toes for c in args.chains
            for v in speeds for m in mirrors]
    text = table(rows)
    print(f"# what the observations hold: the COM height k steps ahead, {len(rows)} probes on "
          f"the 400 held-out windows\n\n{text}")
    if args.json:
        store(args.json, {"rows": rows, "table": text})


if __name__ == "__main__":
    main()
