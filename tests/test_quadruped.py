"""The PyBullet quadruped: the URDF edit, determinism, the control modes, the data chunks."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from ekm_lite.systems import Quadruped  # noqa: E402
from ekm_lite.systems.quadruped import (  # noqa: E402
    ABDUCTION_JOINTS,
    ACTUATED,
    OBSERVATIONS,
    _pybullet,
    edit_urdf,
)


def stock_urdf() -> str:
    _, pybullet_data, _ = _pybullet()
    return (Path(pybullet_data.getDataPath()) / "quadruped" / "vision60.urdf").read_text()


def test_urdf_edit_widens_the_box_and_keeps_mass_with_box_inertia():
    text = edit_urdf(stock_urdf(), (1.5, 1.5, 0.19))
    assert text.count('<box size="1.5 1.5 0.19"/>') == 2  # visual and collision
    assert '<mass value="12"/>' in text
    i_xx = 12 / 12 * (1.5**2 + 0.19**2)
    i_zz = 12 / 12 * (1.5**2 + 1.5**2)
    assert f'ixx="{i_xx:.6g}"' in text and f'izz="{i_zz:.6g}"' in text


def test_urdf_edit_fails_loudly_on_an_unexpected_file():
    with pytest.raises(RuntimeError, match="expected"):
        edit_urdf(stock_urdf().replace("0.05 0.25 0.19", "0.1 0.25 0.19"), (1.5, 1.5, 0.19))


def test_loaded_body_has_the_files_inertia():
    sim = Quadruped()
    client, robot, masses = sim.connect()
    try:
        mass, _, inertia = client.getDynamicsInfo(robot, -1)[:3]
    finally:
        client.disconnect()
    assert mass == pytest.approx(12.0)
    a, b, c = sim.body_size
    assert inertia == pytest.approx((12 / 12 * (b**2 + c**2), 12 / 12 * (a**2 + c**2),
                                     12 / 12 * (a**2 + b**2)), rel=1e-5)
    assert masses.sum() == pytest.approx(12 + 4 * (2.75 + 0.625 + 0.2 + 0.15))


def test_trajectory_shapes_and_types():
    traj = Quadruped().random_trajectory(20, seed=3)
    assert traj.y.shape == (21, len(OBSERVATIONS)) and traj.y.dtype == np.float32
    assert traj.u.shape == (20, 12) and np.abs(traj.u).max() <= 1
    assert traj.com.shape == (21,) and traj.tipped.shape == (21,)
    assert not traj.tipped.any()
    assert np.allclose(traj.y[:, 0], traj.com, atol=1e-6)  # first observation: the COM height
    assert 0.05 < traj.com.min() and traj.com.max() < 1.0


def test_deterministic_by_seed_and_simulate_replays_random_trajectory():
    sim = Quadruped()
    a = sim.random_trajectory(15, seed=7)
    b = sim.random_trajectory(15, seed=7)
    c = sim.random_trajectory(15, seed=8)
    assert np.array_equal(a.y, b.y) and np.array_equal(a.u, b.u)
    assert not np.allclose(a.y, c.y)
    replay = sim.simulate(a.u, seed=7)  # same burn-in, same controls: the same run
    assert np.array_equal(replay.y, a.y)


def test_abduction_joints_follow_position_targets_within_their_limits():
    sim = Quadruped()
    u = np.zeros((30, 12))
    u[:, [ACTUATED.index(j) for j in ABDUCTION_JOINTS]] = 1.0  # hold +0.43 rad
    traj = sim.simulate(u, seed=0)
    q = traj.y[-1, 11:23]
    abd = [ACTUATED.index(j) for j in ABDUCTION_JOINTS]
    assert np.allclose(q[abd], 0.43, atol=0.02)


def test_hip_and_knee_joints_follow_velocity_targets():
    sim = Quadruped()
    u = np.zeros((4, 12))
    u[:, ACTUATED.index(1)] = 1.0  # hip of leg 0 at full speed (a slower one may stall
    traj = sim.simulate(u, seed=0, burn_in=0)  # under the body's weight)
    dq = traj.y[1:, 23 + ACTUATED.index(1)]
    assert np.allclose(dq, sim.joint_speed, rtol=0.1)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((5, 11)), "shape"),
    (np.full((5, 12), 1.5), r"lie in \[-1, 1\]"),
    (np.full((5, 12), np.nan), "NaN"),
])
def test_simulate_rejects_bad_controls(bad, match):
    with pytest.raises(ValueError, match=match):
        Quadruped().simulate(bad)


def test_import_does_not_import_pybullet():
    code = "import sys, ekm_lite, ekm_lite.systems; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_dataset_chunks_resume_to_the_same_data(tmp_path, monkeypatch):
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path))
    sim = Quadruped(burn_in=2)
    first = sim.dataset(n_steps=20, n_chains=2, workers=1, progress=False)
    assert first.y.shape == (2, 11, len(OBSERVATIONS)) and first.head_names == OBSERVATIONS
    assert np.array_equal(first.head, first.y)  # the head is every observation, COM first
    assert first.params["u_max"] == 1.0  # the control box a model is trained for
    assert first.y.dtype == np.float32 and first.u.dtype == np.float32
    chunks = sorted(tmp_path.glob("quadruped-chunks-*/chain-*.npz"))
    assert len(chunks) == 2
    for path in tmp_path.glob("quadruped-*.npz"):  # the assembled file
        path.unlink()
    chunks[1].unlink()  # as if interrupted before the second chain was written
    again = sim.dataset(n_steps=20, n_chains=2, workers=1, progress=False)
    assert np.array_equal(first.y, again.y) and np.array_equal(first.u, again.u)
    alone = sim.dataset_chain(1, n_steps=20, n_chains=2)
    assert np.array_equal(alone.y, first.y[1])
    assert np.array_equal(alone.com.astype(np.float32), first.head[1, :, 0])
    # the dataset's seeds are not the public API's seeds
    public = sim.random_trajectory(10, seed=0)
    assert not np.allclose(public.u, first.u[0])


def test_upright_chains_drops_whole_runs_that_tipped():
    from ekm_lite.data import TrajectorySet
    from ekm_lite.systems.quadruped import upright_chains

    y = np.zeros((3, 5, len(OBSERVATIONS)), dtype=np.float32)
    y[..., OBSERVATIONS.index("up_z")] = 1.0
    y[1, 3, OBSERVATIONS.index("up_z")] = -0.5  # chain 1 tips over once
    data = TrajectorySet(y, np.zeros((3, 4, 12), np.float32), y[..., :1], ("com_height",))
    kept = upright_chains(data)
    assert kept.y.shape[0] == 2 and kept.params["dropped_chains"] == [1]


def test_oracle_at_delta_zero_is_the_straight_run_bit_for_bit():
    from ekm_lite.baselines import OracleQuadruped
    from ekm_lite.evaluate import WINDOWS_PER_CHAIN, predict_windows

    sim = Quadruped(deterministic_pairs=True)
    T, n = 2, 12
    windows = sim.ceiling_windows(n_windows=3, horizon=n, max_history=T)
    span = T + n + 1
    straight = sim.dataset_chain(0, n_steps=WINDOWS_PER_CHAIN * span, n_chains=1, seed=1)
    starts = np.arange(3) * span + T + 1  # the first predicted step of each window
    truth = straight.com[starts[:, None] + np.arange(n)]  # (3, n) float64, no state saved
    assert np.array_equal(windows.y_hist, straight.y[(starts - T - 1)[:, None] + np.arange(T + 1)])
    exact = predict_windows(OracleQuadruped(windows, delta=0.0), windows)
    assert exact.shape == (3, n, 1) and np.array_equal(exact[..., 0], truth)
    off = predict_windows(OracleQuadruped(windows, delta=1e-2), windows)
    assert not np.array_equal(off, exact) and np.abs(off - exact).max() < 0.2
    again = predict_windows(OracleQuadruped(windows, delta=1e-2), windows.subset([2, 0]))
    assert np.array_equal(again, off[[2, 0]])  # a window's offsets do not depend on the batch


def test_every_step_oracle_knocks_the_joints_before_each_step():
    from ekm_lite.baselines import OracleQuadruped
    from ekm_lite.evaluate import predict_windows

    sim = Quadruped(deterministic_pairs=True)
    windows = sim.ceiling_windows(n_windows=2, horizon=6, max_history=1)
    state, u = windows.states[0], windows.u_future[0]  # (6, 12)
    run = sim.simulate_from(state, u)
    once = np.zeros((6, 12))
    once[0] = 1e-2
    assert np.array_equal(sim.simulate_from(state, u, once).y,
                          sim.simulate_from(state, u, once[0]).y)
    late = np.zeros((6, 12))
    late[3] = 1e-2  # after observation 3, before step 3: observations 0-3 are the run's
    knocked = sim.simulate_from(state, u, late)
    assert np.array_equal(knocked.y[:4], run.y[:4])
    assert not np.array_equal(knocked.y[4], run.y[4])
    exact = predict_windows(OracleQuadruped(windows, 0.0, every_step=True), windows)
    assert np.array_equal(exact, predict_windows(OracleQuadruped(windows, 0.0), windows))
    oracle = OracleQuadruped(windows, 1e-2, every_step=True)
    rows = oracle.offsets(0, 6)
    assert rows.shape == (6, 12) and np.array_equal(np.abs(rows), np.full((6, 12), 1e-2))
    start_only = OracleQuadruped(windows, 1e-2)
    assert np.array_equal(rows[0], start_only.offsets(0))  # the first row is the start's
    every, first = predict_windows(oracle, windows), predict_windows(start_only, windows)
    assert np.array_equal(every[:, 0], first[:, 0]) and not np.array_equal(every, first)
    with pytest.raises(ValueError, match="one row per control"):
        sim.simulate_from(state, u, np.zeros((5, 12)))


def test_oracle_and_ceiling_windows_reject_bad_input():
    from ekm_lite.baselines import OracleQuadruped
    from ekm_lite.data import Windows

    with pytest.raises(ValueError, match="deterministic_pairs"):
        Quadruped().ceiling_windows(n_windows=1, horizon=2)
    with pytest.raises(ValueError, match="seed 0"):
        Quadruped(deterministic_pairs=True).ceiling_windows(n_windows=1, horizon=2, seed=0)
    windows = Quadruped(deterministic_pairs=True).ceiling_windows(1, horizon=2, max_history=1)
    with pytest.raises(ValueError, match="delta"):
        OracleQuadruped(windows, delta=-1e-3)
    plain = Windows(windows.y_hist, windows.u_hist, windows.u_future, windows.head)
    with pytest.raises(TypeError, match="saved simulator states"):
        OracleQuadruped(plain)
    stranger = windows.y_hist[:, -1:].copy()
    stranger[..., 0] += 0.01
    with pytest.raises(ValueError, match="matches no saved state"):
        OracleQuadruped(windows).predict(stranger, windows.u_hist[:, :0], windows.u_future)
    with pytest.raises(ValueError, match="restore"):
        windows.system.simulate_from(b"not a bullet file", np.zeros((2, 12)))


def test_from_params_rebuilds_the_simulator_of_a_card():
    sim = Quadruped(joint_speed=2.5, burn_in=3)
    card_data = json.loads(json.dumps({**sim.params(), "n_steps": 10, "dropped_chains": []}))
    assert Quadruped.from_params(card_data) == sim  # body_size comes back as a tuple
    with pytest.raises(ValueError, match="not the parameters of a quadruped"):
        Quadruped.from_params({"system": "double_well"})


def test_simulator_rebuilt_from_an_observation_starts_at_that_observation():
    sim = Quadruped()
    run = sim.random_trajectory(12, seed=4)
    observation = run.y[10]  # a moving, tilted state
    assert np.abs(observation[5:11]).max() > 0.05 and observation[4] < 0.9999
    again = sim.simulate_from_observation(observation, run.u[10:])
    assert again.y.shape == (3, 35) and again.com.shape == (3,)
    # the base height, up axis, body-frame velocities and joints as given
    np.testing.assert_allclose(again.y[0, 1:], observation[1:], atol=1e-5)
    # the COM height: the run's came from link states one physics substep (1/240 s) old,
    # the rebuilt one's from the placed links; the body moves about 1 m/s here
    assert abs(again.y[0, 0] - observation[0]) < 5e-3


def test_simulate_from_observation_rejects_bad_input():
    sim = Quadruped()
    y = sim.random_trajectory(1, seed=0).y[0]
    with pytest.raises(ValueError, match="observation"):
        sim.simulate_from_observation(y[:34], np.zeros((2, 12)))
    tilted = y.copy()
    tilted[2:5] = [0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="unit length"):
        sim.simulate_from_observation(tilted, np.zeros((2, 12)))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        sim.simulate_from_observation(y, np.full((2, 12), 1.5))


def test_the_mirror_image_of_a_step_is_the_step_of_the_mirror_image():
    from ekm_lite.systems.quadruped import mirror

    sim = Quadruped()
    run = sim.random_trajectory(40, seed=0)
    for s in (0, 12, 24, 36):
        u = run.u[s : s + 1]  # (1, 12)
        step = sim.simulate_from_observation(run.y[s], u).y  # (2, 35)
        of_mirror = sim.simulate_from_observation(*mirror(run.y[s], u)).y
        mirrored, _ = mirror(step, u)
        # a state that is not its own mirror image: the legs' angles differ side to side
        assert np.abs(of_mirror[0, 11:23] - step[0, 11:23]).max() > 0.1
        # the COM height agrees to a tenth of a millimetre (the 2 cm band: 200 times that),
        # the joint angles to a milliradian
        assert abs(mirrored[1, 0] - of_mirror[1, 0]) < 1e-4
        np.testing.assert_allclose(mirrored[1, 11:23], of_mirror[1, 11:23], atol=1e-3)


def test_mirror_is_an_involution_that_swaps_the_sides():
    from ekm_lite.systems.quadruped import mirror

    rng = np.random.default_rng(0)
    y = rng.normal(size=(4, 3, 35)).astype(np.float32)
    u = rng.uniform(-1, 1, (4, 2, 12)).astype(np.float32)
    y_m, u_m = mirror(y, u)
    assert y_m.dtype == np.float32 and u_m.shape == u.shape
    back_y, back_u = mirror(y_m, u_m)
    assert np.array_equal(back_y, y) and np.array_equal(back_u, u)
    q = OBSERVATIONS.index
    assert np.array_equal(y_m[..., q("com_height")], y[..., q("com_height")])
    assert np.array_equal(y_m[..., q("up_y")], -y[..., q("up_y")])
    assert np.array_equal(y_m[..., q("omega_y")], y[..., q("omega_y")])  # pitch rate kept
    # front left (joints 0, 1, 2) <-> front right (8, 9, 10): abduction flips, hip keeps
    assert np.array_equal(y_m[..., q("q8")], -y[..., q("q0")])
    assert np.array_equal(y_m[..., q("dq9")], y[..., q("dq1")])
    assert np.array_equal(u_m[..., ACTUATED.index(0)], -u[..., ACTUATED.index(8)])
    with pytest.raises(ValueError, match="last dimension 12"):
        mirror(y, u[..., :11])


def test_mirrored_chains_doubles_the_data_and_mirrors_the_head_by_name():
    from ekm_lite.data import TrajectorySet
    from ekm_lite.systems.quadruped import mirror, mirrored_chains

    rng = np.random.default_rng(1)
    y = rng.normal(size=(3, 5, 35)).astype(np.float32)
    u = rng.uniform(-1, 1, (3, 4, 12)).astype(np.float32)
    names = ("com_height", "q8", "q0", "up_y")  # any order, each with its mirror image
    head = y[..., [OBSERVATIONS.index(n) for n in names]]
    data = mirrored_chains(TrajectorySet(y, u, head, names, {"system": "quadruped"}))
    assert data.y.shape == (6, 5, 35) and data.params["mirrored"] is True
    y_m, u_m = mirror(y, u)
    assert np.array_equal(data.y[3:], y_m) and np.array_equal(data.u[3:], u_m)
    assert np.array_equal(data.head[3:], y_m[..., [OBSERVATIONS.index(n) for n in names]])
    with pytest.raises(ValueError, match=r"mirror images \['q8'\]"):
        mirrored_chains(TrajectorySet(y, u, head[..., 2:3], ("q0",)))
    with pytest.raises(ValueError, match="not observations"):
        mirrored_chains(TrajectorySet(y, u, head[..., :1], ("x",)))
