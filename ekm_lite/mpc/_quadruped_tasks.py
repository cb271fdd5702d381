"""The quadruped's COM tasks, the closed loop on PyBullet and the controllers without a model.

Internal to :mod:`ekm_lite.mpc.quadruped`, which re-exports the public names. A loop starts
from the state after the simulator's seeded random burn-in (``QuadrupedEnv.reset(seed=...)``)
and runs 120 steps of 0.075 s; its metrics are the RMS COM error against the task's reference,
the share of steps within 2 cm of it, the solve times and whether the robot tipped over.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ekm_lite._checks import check_bounds

_DT, _N_U = 0.075, 12


@dataclass(frozen=True)
class QuadrupedTask:
    """One COM-height task: a reference of heights in m, one per step.

    Attributes:
        name: a short label.
        kind: "steps" (hold the start height for ``hold`` steps, then ``high`` to step
            ``switch``, then ``low``) or "sinusoid" (``mean + amplitude sin(2 pi k dt / period)``).
        steps: closed-loop steps.

    Example:
        >>> ref = TASKS["steps"].reference(start=0.2, horizon=10)
        >>> ref.shape, float(ref[0]), float(ref[10]), float(ref[65])
        ((131,), 0.2, 0.18, 0.14)
    """

    name: str
    kind: str
    steps: int = 120
    hold: int = 10
    high: float = 0.18
    switch: int = 65
    low: float = 0.14
    mean: float = 0.17
    amplitude: float = 0.02
    period: float = 3.0

    def reference(self, start: float, horizon: int = 10, steps: int | None = None
                  ) -> np.ndarray:
        """(steps + horizon + 1,) heights for steps 0..steps + horizon; ``start`` is the COM
        height after the burn-in (step 0)."""
        k = np.arange((self.steps if steps is None else steps) + horizon + 1)  # (L,)
        if self.kind == "steps":
            return np.where(k < self.hold, float(start), np.where(k < self.switch, self.high,
                                                                  self.low))
        if self.kind == "sinusoid":
            return self.mean + self.amplitude * np.sin(2 * np.pi * k * _DT / self.period)
        raise ValueError(f"unknown task kind {self.kind!r}")


#: The COM tasks by name: a hold-and-steps profile and a 3 s sinusoid around 0.17 m.
TASKS = {
    "steps": QuadrupedTask("steps: hold, 0.18 m from step 10, 0.14 m from step 65", "steps"),
    "sinusoid": QuadrupedTask("sinusoid: 0.17 m + 2 cm sin(2 pi t / 3 s)", "sinusoid"),
}


@dataclass
class QuadrupedLoop:
    """What one closed loop did.

    Attributes:
        com: (n + 1,) COM heights in m from the start (n = steps run, fewer if it tipped).
        reference: (n + 1,) the task's heights at the same steps.
        controls: (n, 12) applied controls.
        solve_times: (n,) seconds per control.
        tipped: whether the robot tipped over (the loop stops there).
    """

    task: QuadrupedTask
    seed: int
    com: np.ndarray
    reference: np.ndarray
    controls: np.ndarray
    solve_times: np.ndarray
    tipped: bool

    @property
    def errors(self) -> np.ndarray:
        """(n,) COM minus reference at steps 1..n, in m."""
        return self.com[1:] - self.reference[1:]

    @property
    def rms_cm(self) -> float:
        """RMS COM error over steps 1..n, in cm."""
        return float(100 * np.sqrt(np.mean(self.errors ** 2)))

    @property
    def within_2cm(self) -> float:
        """Share of steps 1..n within 2 cm of the reference."""
        return float(np.mean(np.abs(self.errors) <= 0.02))

    def metrics(self) -> dict:
        """The table's row: RMS (cm), share within 2 cm, median / worst solve (ms), tipped."""
        return {"rms_cm": self.rms_cm, "within_2cm": self.within_2cm,
                "median_ms": float(1e3 * np.median(self.solve_times)),
                "worst_ms": float(1e3 * np.max(self.solve_times)), "tipped": self.tipped,
                "steps": int(self.controls.shape[0])}


def make_env(**fields):
    """The loop's environment: ``QuadrupedEnv`` with ``deterministic_pairs`` (so that
    :class:`SimulatorMPC` restores states exactly), never truncated."""
    from ekm_lite.envs import QuadrupedEnv

    return QuadrupedEnv(max_steps=None, deterministic_pairs=True, **fields)


def run_quadruped_loop(controller: Callable[[np.ndarray, np.ndarray], np.ndarray],
                       task: QuadrupedTask, seed: int = 2, steps: int | None = None,
                       env=None) -> QuadrupedLoop:
    """Run ``controller`` on PyBullet from the state after the seeded burn-in.

    The controller sees the last T + 1 observations and T controls (T = its ``history``);
    one with an ``attach(env)`` method (``make_controller("simulator", ...)``) is handed the
    environment.

    Args:
        controller: a callable ``(y_hist, u_hist) -> u (12,)`` with ``history``, ``reset()``.
        task: the task (its reference is rebuilt from the start height for the metrics).
        seed: the burn-in's seed.
        steps: override the task's steps (short runs).
        env: a ``make_env`` environment to reuse (closed by the caller).

    Raises:
        ValueError: a control that is not finite or outside [-1, 1].

    Example:
        >>> run = run_quadruped_loop(ZeroControl(), TASKS["sinusoid"], seed=2, steps=3)
        ... # doctest: +SKIP
        >>> run.com.shape, run.controls.shape, run.tipped  # doctest: +SKIP
        ((4,), (3, 12), False)
    """
    own = env is None
    env = make_env() if own else env
    steps = task.steps if steps is None else int(steps)
    T = max(int(controller.history), 1)
    try:
        y, info = env.reset(seed=seed, options={"history": T})
        ys, us = list(info["y_hist"]), list(info["u_hist"])
        com = [info["com"]]
        controller.reset()
        if hasattr(controller, "attach"):
            controller.attach(env)
        controls, times, tipped = [], [], False
        for k in range(steps):
            t_hist = controller.history
            start = time.perf_counter()
            u = np.asarray(controller(np.array(ys[-(t_hist + 1):]), np.array(
                us[-t_hist:] if t_hist else []).reshape(t_hist, _N_U)), dtype=float)  # (12,)
            times.append(time.perf_counter() - start)
            if u.shape != (_N_U,) or not np.all(np.isfinite(u)):
                raise ValueError(f"the controller returned {u!r} at step {k}: need 12 finite "
                                 "controls")
            check_bounds(f"the controls at step {k}", u, -1.0, 1.0, context=" ([-1, 1])")
            u = np.clip(u, -1.0, 1.0)
            y, _, terminated, _, info = env.step(u)
            ys.append(y)
            us.append(u.astype(np.float32))
            controls.append(u)
            com.append(info["com"])
            if terminated:
                tipped = True
                break
    finally:
        if own:
            env.close()
    n = len(controls)
    return QuadrupedLoop(task, seed, np.array(com), task.reference(com[0], 0, steps)[:n + 1],
                         np.array(controls).reshape(n, _N_U), np.array(times), tipped)


class ZeroControl:
    """The zero-control baseline: every control 0 (the body sags to a pose-dependent rest)."""

    history = 1
    kind = "zero"

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        return np.zeros(_N_U)


class SimulatorMPC:
    """The reference controller: the cross-entropy method on the TRUE simulator.

    Each call saves the PyBullet state, rolls ``samples`` control sequences of ``horizon``
    steps out from it (Gaussian around the previous plan shifted by one step, clipped to
    [-1, 1]; the mean itself is always one of them), refits the mean to the ``elites``
    cheapest for ``iterations`` rounds, restores the state and returns the best sequence's
    first control. The cost is the learned controllers' (``q`` per m^2, ``r_u`` per ``|u|^2``).
    Exact only on a ``make_env`` environment (``deterministic_pairs=True``).

    Example:
        >>> ctrl = SimulatorMPC(np.full(20, 0.17), samples=4, horizon=2, iterations=1)
        >>> run = run_quadruped_loop(ctrl, TASKS["sinusoid"], seed=2, steps=2)  # doctest: +SKIP
    """

    history = 1
    kind = "simulator"

    def __init__(self, reference, horizon: int = 6, samples: int = 16, elites: int = 4,
                 iterations: int = 2, sigma: float = 0.5, q: float = 1e4, r_u: float = 1e-2,
                 seed: int = 0):
        from ekm_lite.mpc.quadruped import _check_reference

        self.reference = _check_reference(reference, horizon)
        self.horizon, self.samples, self.elites = int(horizon), int(samples), int(elites)
        self.iterations, self.sigma, self.q, self.r_u, self.seed = (
            int(iterations), float(sigma), float(q), float(r_u), int(seed))
        self.env = None
        self.reset()

    def attach(self, env) -> None:
        """The environment whose client the plans are rolled out in."""
        self.env = env

    def reset(self) -> None:
        """Rewind to call 0 and forget the previous plan."""
        self.calls, self.plan = 0, None
        self._mean = np.zeros((self.horizon, _N_U))
        self._rng = np.random.default_rng(self.seed)

    def _rollout(self, U: np.ndarray, window: np.ndarray) -> float:
        env, sim = self.env, self.env.system
        com = np.zeros(len(U))
        for i, u in enumerate(U):
            sim._step(env.client, env.robot, u.astype(np.float32).astype(np.float64))
            com[i] = sim._observe(env.client, env.robot, env._masses)[1]
        return float(self.q * np.sum((com - window) ** 2) + self.r_u * np.sum(U ** 2))

    def __call__(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        if self.env is None:
            raise RuntimeError("SimulatorMPC plans on the loop's env: run it through "
                               "run_quadruped_loop (or call attach(env))")
        k, N = self.calls, self.horizon
        if k + 1 + N > self.reference.shape[0]:
            raise ValueError(f"reference too short: call {k} needs {k + 1 + N} heights")
        window = self.reference[k + 1:k + 1 + N]  # (N,)
        client = self.env.client
        saved = client.saveState()
        mean = np.concatenate([self._mean[1:], self._mean[-1:]])  # (N, 12)
        best, best_cost = mean, np.inf
        try:
            for _ in range(self.iterations):
                U = np.clip(mean + self.sigma * self._rng.standard_normal(
                    (self.samples, N, _N_U)), -1, 1)  # (S, N, 12)
                U[0] = mean
                costs = np.zeros(self.samples)
                for s in range(self.samples):
                    client.restoreState(saved)
                    costs[s] = self._rollout(U[s], window)
                order = np.argsort(costs)
                if costs[order[0]] < best_cost:
                    best, best_cost = U[order[0]], costs[order[0]]
                mean = U[order[: self.elites]].mean(0)
        finally:
            client.restoreState(saved)
            client.removeState(saved)
        self._mean = best
        self.plan = {"forces": best, "cost": best_cost, "reference": window}
        self.calls += 1
        return best[0].copy()
