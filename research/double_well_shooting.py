"""Could the double well's ICNN controllers use the quadruped's single shooting instead of IPOPT?

Issue 32 asks for a smaller library; the double well's Convex and Extended controllers solve the
exact program with IPOPT over lifted states and forces (``ekm_lite.mpc._icnn_mpc`` and
``_nlp``, about 500 lines), while the quadruped's solve it by projected Gauss-Newton over the
controls alone (``ekm_lite.mpc._shooting``). This probe writes the shooting program for the
double well's tracking cost (position and velocity outputs, the position now for the difference
velocity) and runs it in closed loop on every task, with the IPOPT controllers' cold-start
candidates (rest, full pushes, one switch every 5 steps) and warm starts:

    python research/double_well_shooting.py --kinds extended convex --horizons 40 60

It prints one row per (kind, horizon, velocity, task): success, cost, cost / NMPC (from
``book/data/mpc_double_well.json``), Gauss-Newton iterations and the median solve time. Run on
the current library from the repository root; it changes nothing in it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ekm_lite import load_pretrained
from ekm_lite.mpc import TASKS, run_closed_loop
from ekm_lite.mpc._controller import LearnedController, SolveError, control_affine
from ekm_lite.mpc._derivatives import AffineNet

STORED = Path(__file__).resolve().parents[1] / "book" / "data" / "mpc_double_well.json"


class Program:
    """min |P vec(Y(U)) + offset|^2 + r_u |U|^2 over |u| <= c_max, Y_k = C z_k + d."""

    def __init__(self, model, N, C, d, cost, c_max):
        self.N, self.n_z, self.n_u = N, model.config.n_z, model.config.n_u
        self.g = AffineNet.from_icnn(model.dynamics.icnn)
        self.h = (AffineNet.from_residual_mlp(model.control_map.encoder)
                  if model.kind == "extended" else None)
        self.c_max = c_max
        self.a, self.c = control_affine(model, c_max)
        self.C, self.d = C, d
        self.P, self.base, self.D = cost.residual_map(N)
        self.r_u = cost.r_u

    def rollout(self, z0, U):
        z, Z, tape = z0[None], [], []
        for u in U:
            un = (self.a * u + self.c)[None]
            enc = None
            if self.h is not None:
                out, enc = self.h.forward(np.concatenate([z, un], -1))
                un = un + out
            z, slopes = self.g.forward(np.concatenate([z, un], -1))
            Z.append(z[0])
            tape.append((enc, slopes))
        return np.array(Z), tape

    def jacobian(self, tape):
        N, n_z, p = self.N, self.n_z, self.C.shape[0]
        adj, jac = np.zeros((N, p, n_z)), np.zeros((N, p, N, self.n_u))
        for j in range(N - 1, -1, -1):
            adj[j] += self.C
            enc, slopes = tape[j]
            x = self.g.vjp(slopes, adj[j:].reshape(-1, n_z))
            adj_z, adj_v = x[:, :n_z], x[:, n_z:]
            if enc is not None:
                e = self.h.vjp(enc, adj_v)
                adj_z, adj_v = adj_z + e[:, :n_z], adj_v + e[:, n_z:]
            jac[j:, :, j] = (adj_v * self.a).reshape(N - j, p, self.n_u)
            adj[j:] = adj_z.reshape(N - j, p, n_z)
        return jac.reshape(N * p, N * self.n_u)

    def residuals(self, z0, U, offset, jacobian=True):
        Z, tape = self.rollout(z0, U)
        r = np.r_[self.P @ (Z @ self.C.T + self.d).ravel() + offset, np.sqrt(self.r_u) * U.ravel()]
        if not jacobian:
            return r, None
        return r, np.vstack([self.P @ self.jacobian(tape), np.sqrt(self.r_u) * np.eye(U.size)])

    def solve(self, z0, offset, U0, iterations_max):
        b, shape = self.c_max, (self.N, self.n_u)
        x = np.clip(U0, -b, b).ravel()
        with np.errstate(over="raise", invalid="raise"):
            try:
                r, J = self.residuals(z0, x.reshape(shape), offset)
                cost, it = r @ r, 0
                while it < iterations_max:
                    it += 1
                    g, H = J.T @ r, J.T @ J
                    free = ~(((x <= -b) & (g > 0)) | ((x >= b) & (g < 0)))
                    step = np.zeros_like(x)
                    step[free] = -np.linalg.solve(H[np.ix_(free, free)], g[free])
                    for _ in range(10):
                        trial = np.clip(x + step, -b, b)
                        rt, _ = self.residuals(z0, trial.reshape(shape), offset, False)
                        if rt @ rt <= cost - 1e-4 * (g @ (x - trial)):
                            break
                        step = step / 2
                    else:
                        break
                    x, previous = trial, cost
                    r, J = self.residuals(z0, x.reshape(shape), offset)
                    cost = r @ r
                    if previous - cost <= 1e-3 * cost + 1e-4:
                        break
            except (FloatingPointError, np.linalg.LinAlgError) as err:
                raise SolveError(str(err)) from err
        return x.reshape(shape), it


class ShootingMPC(LearnedController):
    """The double well's ICNN controller on :class:`Program`."""

    def __init__(self, model, target, c_max, horizon, velocity, warm=20, cold=100):
        self.kind, self.model_kinds = model.kind, (model.kind,)
        self.warm, self.cold = warm, cold
        super().__init__(model, target, c_max, horizon, velocity)
        self.program = Program(model, self.horizon, self.C, self.d, self.cost, self.c_max)

    def reset(self):
        super().reset()
        self.iterations = []

    def optimize(self, z0):
        p, N = self.program, self.horizon
        offset = p.base + p.D @ (self.C @ z0 + self.d)[:1]
        warm = self.warm_start()
        if warm is not None:
            U0, budget = warm[0], self.warm
        else:  # the IPOPT controllers' candidates: rest, full pushes, one switch every 5 steps
            patterns = [np.zeros(N), np.full(N, self.c_max), np.full(N, -self.c_max)]
            for k in range(5, N, 5):
                for sign in (1.0, -1.0):
                    swing = np.full(N, sign * self.c_max)
                    swing[k:] = -sign * self.c_max
                    patterns.append(swing)
            costs = []
            for pattern in patterns:
                with np.errstate(over="ignore", invalid="ignore"):
                    r, _ = p.residuals(z0, pattern[:, None], offset, False)
                costs.append(r @ r if np.all(np.isfinite(r)) else np.inf)
            U0, budget = patterns[int(np.argmin(costs))][:, None], self.cold
        U, it = p.solve(z0, offset, U0, budget)
        self.iterations.append(it)
        self.keep(U)
        return {"forces": U[:, 0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kinds", nargs="+", default=["extended", "convex"])
    parser.add_argument("--horizons", nargs="+", type=int, default=[40, 60])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    args = parser.parse_args()
    nmpc = {r["task"]: r["cost"] for r in json.loads(STORED.read_text())["rows"]
            if r["kind"] == "nmpc"}
    print("| kind | N | velocity | task | success | cost | / NMPC | GN iterations median / max "
          "| median ms |\n|---|---|---|---|---|---|---|---|---|")
    for kind in args.kinds:
        model = load_pretrained("double_well_control", kind)
        for N in args.horizons:
            for velocity in ("head", "difference"):
                for name in args.tasks:
                    task = TASKS[name]
                    ctrl = ShootingMPC(model, task.target, task.c_max, N, velocity)
                    run = run_closed_loop(ctrl, task)
                    print(f"| {kind} | {N} | {velocity} | {name} | {run.success} | {run.cost:.2f} "
                          f"| {run.cost / nmpc[name]:.3f} | {np.median(ctrl.iterations):.0f} / "
                          f"{max(ctrl.iterations)} | {1e3 * np.median(run.solve_times):.0f} |",
                          flush=True)


if __name__ == "__main__":
    main()
