"""ekm_lite.envs: both systems as Gymnasium environments, stepped as their simulators step."""

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ekm_lite.envs import DoubleWellEnv, QuadrupedEnv
from ekm_lite.systems import DoubleWell, Quadruped

DOUBLE_WELL_ID, QUADRUPED_ID = "ekm_lite/DoubleWell-v0", "ekm_lite/Quadruped-v0"  # documented ids

# what check_env says about every unbounded observation box, and about a force box wider than
# [-1, 1]: recommendations, documented in the environments
EXPECTED_WARNINGS = ("infinity", "symmetric and normalized")


def _check(env) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    other = [str(w.message) for w in caught
             if not any(text in str(w.message) for text in EXPECTED_WARNINGS)]
    assert not other, other


# ---------------------------------------------------------------------------- registration
def test_ids_registered_on_import_of_envs_only():
    assert {DOUBLE_WELL_ID, QUADRUPED_ID} <= set(gymnasium.registry)
    code = ("import sys, ekm_lite; print('gymnasium' in sys.modules, "
            "'ekm_lite.envs' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False"]  # no global side effects at package import


# ---------------------------------------------------------------------------- double well
@pytest.mark.parametrize("kwargs", [{}, {"c_max": 1.0, "observe_velocity": True},
                                    {"normalize_action": True, "state0": None}])
def test_double_well_passes_the_checker(kwargs):
    _check(gymnasium.make(DOUBLE_WELL_ID, **kwargs).unwrapped)


@pytest.mark.parametrize("normalize", [False, True])
def test_double_well_rollout_is_the_simulation(normalize):
    well, c_max = DoubleWell(), 2.0
    forces = np.random.default_rng(0).uniform(-c_max, c_max, 60)
    env = DoubleWellEnv(c_max=c_max, normalize_action=normalize, observe_velocity=True,
                        max_steps=None)
    obs, info = env.reset(options={"state": (0.3, -0.2)})
    states = [obs]
    for f in forces:
        obs, *_ = env.step(np.array([f / c_max if normalize else f]))
        states.append(obs)
    expected = well.simulate(np.array([[0.3, -0.2]]), forces[None, :, None])[0]
    np.testing.assert_allclose(np.array(states), expected, rtol=0, atol=1e-12)


def test_double_well_observation_reward_and_truncation():
    env = DoubleWellEnv(c_max=1.0, target=0.5, max_steps=5)
    obs, info = env.reset(seed=1)
    assert obs.shape == (1,) and obs.dtype == np.float64 and obs[0] == -1.0
    states, forces, rewards, flags = [info["state"]], [0.3, -1.0, 1.0, 0.2, 1.0 + 1e-10], [], []
    for f in forces:
        obs, reward, terminated, truncated, info = env.step(f)  # a float is one force too
        assert obs[0] == info["state"][0] and not terminated
        states.append(info["state"])
        rewards.append(reward)
        flags.append(truncated)
    assert flags == [False] * 4 + [True] and info["force"] == 1.0  # clipped onto the box
    x, v = np.array(states)[1:].T  # the tasks' stage cost, the state cost after the step
    cost = (x - 0.5) ** 2 + 0.1 * v**2 + 0.01 * np.clip(forces, -1, 1) ** 2
    np.testing.assert_allclose(-np.array(rewards), cost, rtol=1e-12)


def test_double_well_starts():
    env = DoubleWellEnv(state0=None)
    a, b = env.reset(seed=7)[1]["state"], env.reset(seed=7)[1]["state"]
    assert a[1] == 0.0 and -1.5 <= a[0] <= 1.5 and np.array_equal(a, b)
    assert env.reset()[1]["state"][0] != a[0]  # the stream goes on without a seed
    assert np.array_equal(env.reset(options={"state": [0.1, 0.2]})[1]["state"], [0.1, 0.2])
    assert np.array_equal(DoubleWellEnv().reset()[1]["state"], [-1.0, 0.0])


def test_double_well_rejects_bad_input():
    env = DoubleWellEnv(c_max=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0.0)
    env.reset()
    with pytest.raises(ValueError, match=r"action must lie in \[-1, 1\]"):
        env.step(np.array([1.5]))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="last dimension 1"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match=r'options\["state"\]'):
        env.reset(options={"state": (1.0,)})
    with pytest.raises(ValueError, match="c_max"):
        DoubleWellEnv(c_max=6.0)
    with pytest.raises(ValueError, match="render"):
        DoubleWellEnv(render_mode="human")


class _PD:
    """A small controller of the closed-loop convention: history 2, a clipped PD law."""

    history = 2

    def __init__(self, target: float, c_max: float):
        self.target, self.c_max = target, c_max

    def reset(self):
        pass

    def __call__(self, y_hist, u_hist):
        x, x_prev = y_hist[-1, 0], y_hist[-2, 0]
        u = -3.0 * (x - self.target) - 20.0 * (x - x_prev) - 0.1 * u_hist[-1, 0]
        return float(np.clip(u, -self.c_max, self.c_max))


def test_closed_loop_through_the_env_is_run_closed_loop():
    """The rewrite of ``mpc.tasks.run_closed_loop`` through the env gives identical results."""
    from ekm_lite.mpc import TASKS, run_closed_loop

    task, steps = TASKS["A"], 40
    controller = _PD(task.target, task.c_max)
    expected = run_closed_loop(controller, task, steps=steps)

    env = DoubleWellEnv(c_max=task.c_max, target=task.target, max_steps=steps)
    T = controller.history
    controller.reset()
    obs, info = env.reset(options={"state": (task.x0, 0.0)})
    x_hist, u_hist, states, forces, rewards = [obs[0]] * (T + 1), [0.0] * T, [info["state"]], [], []
    for _ in range(steps):
        u = controller(np.array(x_hist[-(T + 1):])[:, None], np.array(u_hist[-T:]).reshape(T, 1))
        obs, reward, _, truncated, info = env.step(u)
        x_hist.append(obs[0])
        u_hist.append(info["force"])
        states.append(info["state"])
        forces.append(info["force"])
        rewards.append(reward)
    assert truncated
    assert np.array_equal(np.array(states), expected.states)
    assert np.array_equal(np.array(forces), expected.forces)
    assert -sum(rewards) == pytest.approx(expected.cost, rel=1e-12)


# ---------------------------------------------------------------------------- quadruped
def test_quadruped_passes_the_checker():
    env = gymnasium.make(QUADRUPED_ID, burn_in=2, render_mode="rgb_array",
                         frame_size=(32, 24))
    _check(env.unwrapped)  # renders too: the spec makes an env of each render mode
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (24, 32, 3) and frame.dtype == np.uint8
    env.close()


def test_quadruped_rollout_is_the_simulation():
    """The key property: stepping the env is ``Quadruped.simulate``, bit for bit, episode
    after episode in the env's one client."""
    sim, rng = Quadruped(), np.random.default_rng(5)
    env = QuadrupedEnv(max_steps=None)
    for seed, burn_in, n in ((3, None, 20), (4, 6, 15), (3, 0, 3)):
        controls = rng.uniform(-1, 1, (n, 12))
        options = None if burn_in is None else {"burn_in": burn_in}
        obs, info = env.reset(seed=seed, options=options)
        client = env.client
        ys, coms, tips = [obs], [info["com"]], [info["tipped"]]
        for u in controls:
            obs, reward, terminated, truncated, info = env.step(u)
            ys.append(obs)
            coms.append(info["com"])
            tips.append(info["tipped"])
            assert reward == -((info["com"] - env.target_height) ** 2)
            assert terminated == info["tipped"] and not truncated
        assert env.client is client  # one client: rebuilt in place, not reconnected
        run = sim.simulate(controls, seed=seed, burn_in=burn_in)
        assert obs.dtype == np.float32 and obs.shape == (35,)
        assert np.array_equal(np.array(ys), run.y)
        assert np.array_equal(np.array(coms), run.com)
        assert np.array_equal(np.array(tips), run.tipped)
    obs, info = env.reset(seed=4, options={"burn_in": 6, "history": 3})  # a first call's history
    burn = np.random.default_rng(4).uniform(-1, 1, (6, 12))
    assert info["y_hist"].shape == (4, 35) and np.array_equal(info["y_hist"][-1], obs)
    assert np.array_equal(info["y_hist"][0], sim.simulate(np.zeros((0, 12)), 4, burn_in=3).y[0])
    assert np.array_equal(info["u_hist"], burn[3:].astype(np.float32))
    with pytest.raises(ValueError, match="history"):
        env.reset(options={"burn_in": 2, "history": 3})
    env.close()
    env.close()
    assert env.client is None


def test_quadruped_tipping_terminates_and_bad_actions_raise():
    env = QuadrupedEnv(burn_in=0, max_steps=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(12))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must lie in \[-1, 1\].*scaled"):
        env.step(np.full(12, 1.5))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(12, np.nan))
    with pytest.raises(ValueError, match="last dimension 12"):
        env.step(np.zeros(11))
    with pytest.raises(ValueError, match="burn_in"):
        env.reset(options={"burn_in": -1})
    upside_down = env.client.getQuaternionFromEuler([np.pi, 0.0, 0.0])
    env.client.resetBasePositionAndOrientation(env.robot, [0.0, 0.0, 0.4], upside_down)
    _, _, terminated, truncated, info = env.step(np.zeros(12))
    assert info["tipped"] and terminated and not truncated
    assert env.step(np.zeros(12))[3]  # truncated after max_steps
    env.close()
    with pytest.raises(TypeError):
        QuadrupedEnv(not_a_field=1)
