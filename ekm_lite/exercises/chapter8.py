"""The checks of chapter 8's exercises (book/08_quadruped_control.ipynb).

Each check recomputes what it compares with from the library (the shipped models, the
controllers, PyBullet from the seeded burn-in); nothing is read from the notebook but the
answers.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from ekm_lite.exercises import _digest, _exercise

_SEED = 2  # the chapter's burn-in seed


def _replay(controls: np.ndarray, seed: int = _SEED) -> np.ndarray:
    """(n + 1,) COM heights of ``controls`` (n, 12) applied from the seeded start, in the
    loop's environment (sorted contact pairs, so a replay from the seed is exact)."""
    from ekm_lite.mpc._quadruped_tasks import make_env

    env = make_env()
    try:
        _, info = env.reset(seed=seed)
        com = [info["com"]]
        for u in controls:
            _, _, terminated, _, info = env.step(np.clip(u, -1.0, 1.0))
            com.append(info["com"])
            if terminated:
                break
    finally:
        env.close()
    return np.array(com)


# ------------------------------------------------------------------ 8.1 (conceptual)
_ANSWER_8_1 = "3e23e8160039594a"


@_exercise("8.1", "answer_8_1")
def _why_not_a_qp(answer_8_1) -> str:
    assert _digest(answer_8_1) == _ANSWER_8_1, (
        f"{answer_8_1!r} is not it. Hint: the box is the same for every controller, and the "
        "cost is a sum of squares of the predicted COM. For which model is the predicted COM "
        "an affine function of the controls? A square of an affine function is convex; a "
        "square of a convex, non-monotone one need not be.")
    return ("only a linear model makes the predicted COM affine in the controls; through the "
            "ICNN and the control map it is not, so the tracking cost is not convex in them and "
            "Gauss-Newton returns a local optimum, warm-started from the previous plan.")


# ------------------------------------------------------------------ 8.2 (compute)
@cache
def _koopman_gap_cm() -> float:
    """The largest |predicted - simulated| COM over the Koopman QP's first plan, in cm."""
    from ekm_lite.mpc._quadruped_tasks import make_env
    from ekm_lite.mpc.quadruped import TASKS, make_controller

    env = make_env()
    try:
        _, info = env.reset(seed=_SEED, options={"history": 1})
        ctrl = make_controller("koopman", TASKS["steps"].reference(info["com"], 10))
        ctrl(info["y_hist"], info["u_hist"])
    finally:
        env.close()
    plan = ctrl.plan
    simulated = _replay(np.asarray(plan["forces"]))[1:]
    return float(100 * np.max(np.abs(np.asarray(plan["positions"]) - simulated)))


@_exercise("8.2", "koopman_gap_cm")
def _koopman_plan_gap(koopman_gap_cm) -> str:
    want, mine = _koopman_gap_cm(), float(koopman_gap_cm)
    assert np.isfinite(mine) and mine >= 0, f"koopman_gap_cm = {mine!r}: a gap is >= 0"
    assert abs(mine - want) <= 0.01 + 1e-3 * want, (
        f"koopman_gap_cm = {mine:.3f} cm; the check finds {want:.3f} cm. Hint: plan once from "
        f"QuadrupedEnv(max_steps=None, deterministic_pairs=True).reset(seed={_SEED}, "
        "options={'history': 1}) with the steps task's reference, replay plan['forces'] from "
        "a fresh reset with the same seed, and compare plan['positions'] with the simulated "
        "COM of steps 1..10, in cm (not m).")
    return (f"the traditional model's plan misses its own COM by up to {want:.2f} cm within "
            "0.75 s: the QP is solved globally, for a model that does not hold the robot.")


# ------------------------------------------------------------------ 8.3 (experiment)
@_exercise("8.3", "short_ctrl", "short_run")
def _short_horizon(short_ctrl, short_run) -> str:
    from ekm_lite.mpc.quadruped import TASKS

    task = TASKS["steps"]
    assert getattr(short_ctrl, "kind", None) == "extended", (
        "short_ctrl is not an Extended controller. Hint: make_controller(\"extended\", "
        "reference, horizon=3).")
    N = int(short_ctrl.horizon)
    assert N < 10, f"short_ctrl plans {N} steps ahead; the exercise asks for fewer than 10"
    assert getattr(short_run, "task", None) is not None and short_run.task.name == task.name, (
        "short_run is not a closed loop of the steps task. Hint: store what "
        "run_quadruped_loop(short_ctrl, TASKS[\"steps\"], seed=2) returns.")
    assert short_run.seed == _SEED, f"short_run starts from seed {short_run.seed}, not {_SEED}"
    controls, com = np.asarray(short_run.controls), np.asarray(short_run.com)
    assert short_run.tipped or controls.shape == (task.steps, 12), (
        f"short_run holds {controls.shape[0]} steps, the task has {task.steps}: run it all")
    assert com.shape == (controls.shape[0] + 1,), "short_run.com must hold one height more"
    assert np.all(np.abs(controls) <= 1.0), "a stored control lies outside [-1, 1]"
    replay = _replay(controls)
    assert replay.shape == com.shape and np.allclose(replay, com, atol=1e-6), (
        "short_run's COM heights are not what its controls give on PyBullet from the seeded "
        "start. Hint: store the QuadrupedLoop that run_quadruped_loop returned, unchanged.")
    errors = com[1:] - task.reference(com[0], 0)[1:com.shape[0]]
    rms = float(100 * np.sqrt(np.mean(errors ** 2)))
    assert abs(rms - short_run.rms_cm) < 1e-9 * max(1.0, rms), (
        f"short_run.rms_cm is {short_run.rms_cm:.4f}, its COM gives {rms:.4f}")
    return (f"with N = {N} ({N * 0.075:.3f} s ahead) the RMS COM error is {rms:.2f} cm"
            f"{', and the robot tipped' if short_run.tipped else ''}. Compare it with the "
            "N = 10 row of section 8.4.")
