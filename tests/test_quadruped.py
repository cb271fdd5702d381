"""The PyBullet quadruped: the URDF edit, determinism, the control modes, the data chunks, and
the ceiling's restarts from saved states."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from ekm_lite.baselines import OracleQuadruped  # noqa: E402
from ekm_lite.baselines.quadruped_oracle import _restart  # noqa: E402
from ekm_lite.data import _WINDOWS_PER_CHAIN  # noqa: E402
from ekm_lite.evaluate import heldout_windows  # noqa: E402
from ekm_lite.systems import Quadruped  # noqa: E402
from ekm_lite.systems.quadruped import _edit_urdf, _pybullet  # noqa: E402

OBSERVATIONS = Quadruped.observation_names
ACTUATED = Quadruped.actuated_joints
ABDUCTION_JOINTS = Quadruped.abduction_joints
ceiling_windows = OracleQuadruped.ceiling_windows


def stock_urdf() -> str:
    _, pybullet_data, _ = _pybullet()
    return (Path(pybullet_data.getDataPath()) / "quadruped" / "vision60.urdf").read_text()


def test_urdf_edit_widens_the_box_and_keeps_mass_with_box_inertia():
    text = _edit_urdf(stock_urdf(), (1.5, 1.5, 0.19))
    assert text.count('<box size="1.5 1.5 0.19"/>') == 2  # visual and collision
    assert '<mass value="12"/>' in text
    i_xx = 12 / 12 * (1.5**2 + 0.19**2)
    i_zz = 12 / 12 * (1.5**2 + 1.5**2)
    assert f'ixx="{i_xx:.6g}"' in text and f'izz="{i_zz:.6g}"' in text


def test_urdf_edit_fails_loudly_on_an_unexpected_file():
    with pytest.raises(RuntimeError, match="expected"):
        _edit_urdf(stock_urdf().replace("0.05 0.25 0.19", "0.1 0.25 0.19"), (1.5, 1.5, 0.19))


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


def test_a_trajectory_holds_physical_values():
    sim = Quadruped()
    traj = sim.random_trajectory(20, seed=3)
    assert traj.y.shape == (21, len(OBSERVATIONS)) and traj.y.dtype == np.float32
    assert np.isfinite(traj.y).all() and np.isfinite(traj.com).all()
    assert traj.u.shape == (20, 12) and np.abs(traj.u).max() <= 1
    assert traj.com.shape == (21,) and traj.tipped.shape == (21,)
    assert not traj.tipped.any()
    assert np.allclose(traj.y[:, 0], traj.com, atol=1e-6)  # first observation: the COM height
    # the 0.19 m thick body lies no lower than about its half-thickness, and at 4 rad/s random
    # controls do not throw the robot up
    assert 0.05 < traj.com.min() and traj.com.max() < 0.6
    # the up axis (in body coordinates) is a unit vector, pointing up while the body is upright
    np.testing.assert_allclose(np.linalg.norm(traj.y[:, 2:5], axis=1), 1.0, atol=1e-5)
    assert (traj.y[:, OBSERVATIONS.index("up_z")] > 0).all()
    # position-controlled abduction joints stay within the URDF's limits (+-0.43 rad)
    abduction = [OBSERVATIONS.index(f"q{j}") for j in ABDUCTION_JOINTS]
    assert np.abs(traj.y[:, abduction]).max() < 0.43 + 0.02
    # the COM height is the mass-weighted mean of the 17 links' centers of mass: by hand, as
    # dropped (the standing start, its base at 0.45 m, no step), the legs hanging below the base
    client, robot, masses = sim.connect()
    try:
        heights = [client.getBasePositionAndOrientation(robot)[0][2]] + [
            client.getLinkState(robot, k)[0][2] for k in range(client.getNumJoints(robot))]
    finally:
        client.disconnect()
    dropped = sim.simulate(np.zeros((0, 12)), burn_in=0)
    assert dropped.com[0] == pytest.approx(masses @ heights / masses.sum(), abs=1e-9)
    assert dropped.y[0, OBSERVATIONS.index("base_height")] == pytest.approx(0.45)
    assert 0.3 < dropped.com[0] < 0.45
    # zero controls from the same seed: the same run, bit for bit
    a, b = (sim.simulate(np.zeros((10, 12)), seed=5) for _ in range(2))
    assert np.array_equal(a.y, b.y) and np.array_equal(a.com, b.com)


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
    from ekm_lite.systems.quadruped_data import _upright_chains

    y = np.zeros((3, 5, len(OBSERVATIONS)), dtype=np.float32)
    y[..., OBSERVATIONS.index("up_z")] = 1.0
    y[1, 3, OBSERVATIONS.index("up_z")] = -0.5  # chain 1 tips over once
    data = TrajectorySet(y, np.zeros((3, 4, 12), np.float32), y[..., :1], ("com_height",))
    kept = _upright_chains(data)
    assert kept.y.shape[0] == 2 and kept.params["dropped_chains"] == [1]


def test_oracle_at_delta_zero_is_the_straight_run_bit_for_bit():
    sim = Quadruped(deterministic_pairs=True)
    T, n = 2, 12
    windows = ceiling_windows(sim, n_windows=3, horizon=n, max_history=T)
    span = T + n + 1
    straight = sim.dataset_chain(0, n_steps=_WINDOWS_PER_CHAIN * span, n_chains=1, seed=1)
    starts = np.arange(3) * span + T + 1  # the first predicted step of each window
    truth = straight.com[starts[:, None] + np.arange(n)]  # (3, n) float64, no state saved
    assert np.array_equal(windows.y_hist, straight.y[(starts - T - 1)[:, None] + np.arange(T + 1)])
    exact = windows.predict(OracleQuadruped(windows, delta=0.0))
    assert exact.shape == (3, n, 1) and np.array_equal(exact[..., 0], truth)
    off = windows.predict(OracleQuadruped(windows, delta=1e-2))
    assert not np.array_equal(off, exact) and np.abs(off - exact).max() < 0.2
    again = windows.subset([2, 0]).predict(OracleQuadruped(windows, delta=1e-2))
    assert np.array_equal(again, off[[2, 0]])  # a window's offsets do not depend on the batch


def test_ceiling_windows_are_laid_out_as_the_heldout_windows(tmp_path, monkeypatch):
    # one layout for both: the same simulator gives the same windows through the dataset's
    # worker process and through the ceiling's own saving run (21 windows: a second chain)
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path))
    sim = Quadruped(deterministic_pairs=True, burn_in=3)
    saved = ceiling_windows(sim, n_windows=21, horizon=3, max_history=1)
    plain = heldout_windows(sim, n_windows=40, horizon=3, max_history=1)
    assert len(saved) == 21 and saved.head.shape == (21, 3, 1) and len(saved.states) == 21
    for field in ("y_hist", "u_hist", "u_future"):
        assert np.array_equal(getattr(saved, field), getattr(plain, field)[:21]), field
    assert np.array_equal(saved.head[..., 0], plain.head[:21, :, 0])  # the COM height
    assert saved.tipped.shape == (21, 5) and not saved.tipped.any()


def test_every_step_oracle_knocks_the_joints_before_each_step():
    sim = Quadruped(deterministic_pairs=True)
    windows = ceiling_windows(sim, n_windows=2, horizon=6, max_history=1)
    state, u = windows.states[0], windows.u_future[0]  # (6, 12)
    run = _restart(sim, state, u)
    once = np.zeros((6, 12))
    once[0] = 1e-2
    assert np.array_equal(_restart(sim, state, u, once).y, _restart(sim, state, u, once[0]).y)
    late = np.zeros((6, 12))
    late[3] = 1e-2  # after observation 3, before step 3: observations 0-3 are the run's
    knocked = _restart(sim, state, u, late)
    assert np.array_equal(knocked.y[:4], run.y[:4])
    assert not np.array_equal(knocked.y[4], run.y[4])
    exact = windows.predict(OracleQuadruped(windows, 0.0, every_step=True))
    assert np.array_equal(exact, windows.predict(OracleQuadruped(windows, 0.0)))
    oracle = OracleQuadruped(windows, 1e-2, every_step=True)
    rows = oracle.offsets(0, 6)
    assert rows.shape == (6, 12) and np.array_equal(np.abs(rows), np.full((6, 12), 1e-2))
    start_only = OracleQuadruped(windows, 1e-2)
    assert np.array_equal(rows[0], start_only.offsets(0))  # the first row is the start's
    every, first = windows.predict(oracle), windows.predict(start_only)
    assert np.array_equal(every[:, 0], first[:, 0]) and not np.array_equal(every, first)
    with pytest.raises(ValueError, match="one row per control"):
        _restart(sim, state, u, np.zeros((5, 12)))


def test_oracle_and_ceiling_windows_reject_bad_input():
    from ekm_lite.data import Windows

    with pytest.raises(ValueError, match="deterministic_pairs"):
        ceiling_windows(Quadruped(), n_windows=1, horizon=2)
    with pytest.raises(ValueError, match="seed 0"):
        ceiling_windows(n_windows=1, horizon=2, seed=0)
    with pytest.raises(ValueError, match="horizon >= 1"):
        ceiling_windows(n_windows=1, horizon=0)
    windows = ceiling_windows(n_windows=1, horizon=2, max_history=1)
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
        _restart(windows.system, b"not a bullet file", np.zeros((2, 12)))


def test_from_params_rebuilds_the_simulator_of_a_card():
    sim = Quadruped(joint_speed=2.5, burn_in=3)
    card_data = json.loads(json.dumps({**sim.params(), "n_steps": 10, "dropped_chains": []}))
    assert Quadruped.from_params(card_data) == sim  # body_size comes back as a tuple
    with pytest.raises(ValueError, match="not the parameters of a quadruped"):
        Quadruped.from_params({"system": "double_well"})


def test_loading_pybullet_prints_nothing():
    """PyBullet's C banner ("pybullet build time: ...") goes to stderr on import; a chapter's
    stderr fails the book build (-W), so the library's import silences it."""
    code = ("from ekm_lite.systems.quadruped import _pybullet\n"
            "_pybullet()\n"
            "from ekm_lite.envs import QuadrupedEnv\n"
            "QuadrupedEnv().reset(seed=1)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""


def test_silencing_needs_no_posix_libc(monkeypatch, capfd):
    """On Windows ``ctypes.CDLL(None)`` raises: the silencer must not reach for it there."""
    from ekm_lite.systems import quadruped

    def no_libc(*args):
        raise TypeError("no process libc here")

    monkeypatch.setattr(quadruped, "_POSIX", False)  # as on Windows
    monkeypatch.setattr(quadruped.ctypes, "CDLL", no_libc)
    with quadruped._silent_output(1):
        print("hidden")
    print("shown")
    assert capfd.readouterr().out == "shown\n"
