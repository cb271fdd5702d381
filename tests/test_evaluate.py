import numpy as np
import pytest

from ekm_lite.baselines import OracleDoubleWell
from ekm_lite.data import _EVAL_SEED
from ekm_lite.evaluate import heldout_windows, horizon_table, horizons
from ekm_lite.systems import DoubleWell
from ekm_lite.systems.double_well import _control_dataset


@pytest.fixture(scope="module")
def windows():
    return heldout_windows(n_windows=40, horizon=50, max_history=4)


def test_heldout_windows_are_disjoint_from_training(windows):
    T, n = 4, 50
    assert windows.y_hist.shape == (40, T + 1, 1) and windows.head.shape == (40, n, 2)
    # every window is a piece of the held-out chains (seed _EVAL_SEED), found by its first
    # control (random floats: a value marks one sample), and no two share an observation
    held = DoubleWell().dataset(n_steps=2 * 20 * (T + n + 1), n_chains=2, seed=_EVAL_SEED,
                                progress=False)
    spans = {0: [], 1: []}
    for w in range(len(windows)):
        ((c, s),) = np.argwhere(held.u[..., 0] == windows.u_hist[w, 0, 0])
        np.testing.assert_array_equal(windows.y_hist[w], held.y[c, s:s + T + 1])
        np.testing.assert_array_equal(windows.u_hist[w], held.u[c, s:s + T])
        np.testing.assert_array_equal(windows.u_future[w], held.u[c, s + T:s + T + n])
        np.testing.assert_array_equal(windows.head[w], held.head[c, s + T + 1:s + T + n + 1])
        spans[int(c)].append(set(range(s, s + T + n + 1)))  # the observations y_s..y_{s+T+n}
    for chain in spans.values():
        assert len(chain) == 20
        assert all(not (a & b) for i, a in enumerate(chain) for b in chain[i + 1:])
    # and no sample of them is in the training data of the command line (`ekm-lite train
    # double-well`: seed 0) or of the control models (`double-well-control`)
    u_held = set(windows.u_hist.ravel()) | set(windows.u_future.ravel())
    y_held = set(windows.y_hist.ravel())
    for data in (DoubleWell().dataset(seed=0, progress=False), _control_dataset(seed=0)):
        shared_u, shared_y = u_held & set(data.u.ravel()), y_held & set(data.y.ravel())
        assert not shared_u and not shared_y, (
            f"{len(shared_u)} controls, {len(shared_y)} observations shared with {data.params}")
    with pytest.raises(ValueError, match="training data"):
        heldout_windows(n_windows=20, seed=0)
    with pytest.raises(ValueError, match="multiple of 20"):
        heldout_windows(n_windows=30)
    with pytest.raises(TypeError, match="keyword n_windows"):
        heldout_windows(40)  # the first argument is the system
    with pytest.raises(ValueError, match="unknown system"):
        heldout_windows("pendulum")


def test_each_system_defaults_to_the_layout_of_its_cards():
    from ekm_lite.data import _HELD_OUT, _heldout_layout

    assert _heldout_layout("double_well") == _HELD_OUT["double_well"]
    dw, quad = _HELD_OUT["double_well"], _HELD_OUT["quadruped"]
    assert (dw.n_windows, dw.horizon, dw.max_history, dw.seed) == (1000, 200, 8, 1)
    assert (quad.n_windows, quad.horizon, quad.max_history, quad.seed) == (400, 120, 8, 1)
    assert quad.span == 129 and quad.n_chains == 20 and quad.chain_length == 20 * 129
    assert _heldout_layout("quadruped", n_windows=21).n_chains == 2  # a partial last chain
    with pytest.raises(ValueError, match="no held-out layout"):
        _heldout_layout("pendulum")


def test_short_history_predictors_see_the_last_samples(windows):
    seen = {}

    class Spy:
        history = 1

        def predict(self, y_hist, u_hist, u_future):
            seen["y"], seen["u"] = y_hist, u_hist
            return np.zeros(u_future.shape[:2] + (1,))

    out = windows.predict(Spy())
    assert out.shape == (40, 50, 1)
    np.testing.assert_array_equal(seen["y"], windows.y_hist[:, -2:])
    np.testing.assert_array_equal(seen["u"], windows.u_hist[:, -1:])
    Spy.history = 5
    with pytest.raises(ValueError, match="needs history 5"):
        windows.predict(Spy())


def test_exact_oracle_reaches_the_full_horizon(windows):
    exact = OracleDoubleWell(0.0)
    assert (horizons(exact, windows, 0.1) == 50).all()
    table = horizon_table({"exact": exact, "off": OracleDoubleWell(0.1)}, windows, eps=(0.1,))
    assert table["exact"][0.1]["median"] == 50
    assert table["off"][0.1]["median"] < 50


def test_horizons_at_several_tolerances_are_those_at_each(windows):
    off = OracleDoubleWell(0.1)
    per_window = horizons(off, windows, [0.1, 0.2])  # one prediction, two tolerances
    assert per_window.shape == (2, 40)
    for row, eps in zip(per_window, (0.1, 0.2), strict=True):
        np.testing.assert_array_equal(row, horizons(off, windows, eps))
    assert (per_window[1] >= per_window[0]).all() and (per_window[1] > per_window[0]).any()
    table = horizon_table({"off": off}, windows, eps=iter([0.1, 0.2]))  # any iterable
    assert table["off"][0.2]["median"] == np.median(per_window[1])
