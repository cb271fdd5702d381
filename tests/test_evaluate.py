import numpy as np
import pytest

from ekm_lite.baselines import OracleDoubleWell
from ekm_lite.evaluate import heldout_windows, horizon_table, horizons, predict_windows


@pytest.fixture(scope="module")
def windows():
    return heldout_windows(n_windows=40, horizon=50, max_history=4)


def test_heldout_windows_are_disjoint_from_training(windows):
    assert windows.y_hist.shape == (40, 5, 1) and windows.head.shape == (40, 50, 2)
    with pytest.raises(ValueError, match="training data"):
        heldout_windows(n_windows=20, seed=0)
    with pytest.raises(ValueError, match="multiple of 20"):
        heldout_windows(n_windows=30)


def test_short_history_predictors_see_the_last_samples(windows):
    seen = {}

    class Spy:
        history = 1

        def predict(self, y_hist, u_hist, u_future):
            seen["y"], seen["u"] = y_hist, u_hist
            return np.zeros(u_future.shape[:2] + (1,))

    out = predict_windows(Spy(), windows)
    assert out.shape == (40, 50, 1)
    np.testing.assert_array_equal(seen["y"], windows.y_hist[:, -2:])
    np.testing.assert_array_equal(seen["u"], windows.u_hist[:, -1:])
    Spy.history = 5
    with pytest.raises(ValueError, match="needs history 5"):
        predict_windows(Spy(), windows)


def test_exact_oracle_reaches_the_full_horizon(windows):
    exact = OracleDoubleWell(0.0)
    assert (horizons(exact, windows, 0.1) == 50).all()
    table = horizon_table({"exact": exact, "off": OracleDoubleWell(0.1)}, windows, eps=(0.1,))
    assert table["exact"][0.1]["median"] == 50
    assert table["off"][0.1]["median"] < 50
