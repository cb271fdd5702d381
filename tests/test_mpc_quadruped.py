"""The quadruped's COM controllers (ekm_lite.mpc.quadruped): a 10-step smoke loop each."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("osqp")

from ekm_lite.mpc._quadruped_tasks import make_env  # noqa: E402
from ekm_lite.mpc.quadruped import TASKS, make_controller, run_quadruped_loop  # noqa: E402

STEPS, HORIZON, SEED = 10, 2, 2  # a short horizon keeps each loop to a few seconds


@pytest.fixture(scope="module")
def env():
    env = make_env()
    yield env
    env.close()


@pytest.fixture(scope="module")
def reference(env):
    _, info = env.reset(seed=SEED)
    return TASKS["steps"].reference(info["com"], HORIZON, STEPS)  # (STEPS + HORIZON + 1,)


def spy(controller) -> list:
    """Record the window the plan is optimized for at every solve."""
    seen, original = [], controller.optimize

    def optimize(z0):
        seen.append(controller.window.copy())
        return original(z0)

    controller.optimize = optimize
    return seen


@pytest.mark.parametrize("kind", ["koopman", "convex", "extended", "shooting"])
def test_smoke_loop(kind, env, reference):
    ctrl = make_controller(kind, reference, horizon=HORIZON)
    seen = spy(ctrl)
    plans = []
    run = None

    class Recorder:  # keeps the plan of every call
        history = ctrl.history

        def reset(self):
            ctrl.reset()

        def __call__(self, y_hist, u_hist):
            u = ctrl(y_hist, u_hist)
            plans.append(ctrl.plan)
            return u

    run = run_quadruped_loop(Recorder(), TASKS["steps"], SEED, STEPS, env)
    assert run.controls.shape == (STEPS, 12) and run.com.shape == (STEPS + 1,)
    assert not run.tipped and np.isfinite(run.rms_cm)
    assert ctrl.fallbacks == 0 and ctrl.clipped == 0
    for k, plan in enumerate(plans):
        forces = plan["forces"]  # (N, 12), as planned: no clip after the solve
        assert forces.shape == (HORIZON, 12)
        assert np.all(np.abs(forces) <= 1 + 1e-6), f"call {k}: {np.abs(forces).max()}"
        np.testing.assert_array_equal(plan["reference"], reference[k + 1:k + 1 + HORIZON])
    assert len(seen) == STEPS
    for k, window in enumerate(seen):
        np.testing.assert_array_equal(window, reference[k + 1:k + 1 + HORIZON])


def test_reset_rewinds(env, reference):
    ctrl = make_controller("koopman", reference, horizon=HORIZON)
    _, info = env.reset(seed=SEED, options={"history": 1})
    first = ctrl(info["y_hist"], info["u_hist"])
    ctrl(info["y_hist"], info["u_hist"])
    assert ctrl.calls == 2
    np.testing.assert_array_equal(ctrl.window, reference[2:2 + HORIZON])
    ctrl.reset()
    assert ctrl.calls == 0 and ctrl.plan is None
    np.testing.assert_allclose(ctrl(info["y_hist"], info["u_hist"]), first, atol=1e-6)
    np.testing.assert_array_equal(ctrl.plan["reference"], reference[1:1 + HORIZON])


def test_reference_runs_out(env):
    ctrl = make_controller("koopman", np.full(HORIZON + 2, 0.17), horizon=HORIZON)
    _, info = env.reset(seed=SEED, options={"history": 1})
    ctrl(info["y_hist"], info["u_hist"])
    ctrl(info["y_hist"], info["u_hist"])
    with pytest.raises(ValueError, match="reference too short"):
        ctrl(info["y_hist"], info["u_hist"])


@pytest.mark.parametrize("bad, match", [(np.full(5, 0.17), "too short"),
                                        (np.r_[np.full(20, 0.17), np.nan], "NaN"),
                                        (np.full((20, 2), 0.17), "dimensions")])
def test_bad_reference(bad, match):
    with pytest.raises(ValueError, match=match):
        make_controller("koopman", bad, horizon=10)


def test_unknown_kind_and_a_model_for_a_baseline():
    with pytest.raises(ValueError, match="unknown controller kind 'nmpc'"):
        make_controller("nmpc", np.full(20, 0.17))
    with pytest.raises(ValueError, match="'zero' baseline uses no model"):
        make_controller("zero", np.full(20, 0.17), model=object())
    with pytest.raises(ValueError, match="reference too short"):
        make_controller("zero", np.full(5, 0.17))


def test_wrong_history_shape(reference):
    ctrl = make_controller("koopman", reference, horizon=HORIZON)
    with pytest.raises(ValueError, match="y_hist"):
        ctrl(np.zeros((2, 34)), np.zeros((1, 12)))


def test_tasks_and_baselines(env):
    ref = TASKS["steps"].reference(0.2, 10)
    assert ref.shape == (131,) and ref[9] == 0.2 and ref[10] == 0.18 and ref[65] == 0.14
    sine = TASKS["sinusoid"].reference(0.2, 10)
    np.testing.assert_allclose(sine[20], 0.17 + 0.02 * np.sin(2 * np.pi * 20 * 0.075 / 3))
    run = run_quadruped_loop(make_controller("zero", sine), TASKS["sinusoid"], SEED, 3, env)
    assert np.all(run.controls == 0) and run.metrics()["steps"] == 3
    sim = make_controller("simulator", TASKS["sinusoid"].reference(run.com[0], 2, 3),
                          horizon=2, samples=3, iterations=1)
    planned = run_quadruped_loop(sim, TASKS["sinusoid"], SEED, 3, env)
    assert planned.com[0] == run.com[0]  # the same start
    assert np.all(np.abs(planned.controls) <= 1)
    np.testing.assert_array_equal(sim.plan["reference"], sim.reference[3:5])


@pytest.mark.parametrize("kind", ["extended", "koopman"])
def test_the_stored_table_is_reproduced(kind, env):
    """The first 10 steps of chapter 8's stored loops (book/data/mpc_quadruped.json, N = 10)
    come back from the shipped models: a change to a model, a solver, the task or the env moves
    the COM by centimetres; 1 mm leaves room for float rounding on another CPU."""
    stored = json.loads((Path(__file__).parents[1] / "book" / "data" /
                         "mpc_quadruped.json").read_text())
    row = next(r for r in stored["rows"]
               if (r["task"], r["controller"], r["seed"]) == ("steps", kind, SEED))
    _, info = env.reset(seed=SEED)
    assert info["com"] == pytest.approx(row["start_com"], abs=1e-9)
    reference = TASKS["steps"].reference(info["com"], stored["horizon"])
    ctrl = make_controller(kind, reference, horizon=stored["horizon"])
    run = run_quadruped_loop(ctrl, TASKS["steps"], SEED, STEPS, env)
    np.testing.assert_allclose(run.com, row["com"][:STEPS + 1], atol=1e-3)
