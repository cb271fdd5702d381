import numpy as np
import pytest
import torch
from problems import tiny_model

from ekm_lite.baselines import OracleDoubleWell
from ekm_lite.diagnose import _lifted_head, diagnose
from ekm_lite.evaluate import heldout_windows
from ekm_lite.systems import DoubleWell


@pytest.fixture(scope="module")
def windows():
    return heldout_windows(n_windows=40, horizon=60)


class _Known:
    """A predictor whose errors are set by hand: window b's prediction is off by
    ``offset[b] * (k + 1)`` at step k, and the state it reads off the history is the true one
    plus ``state_error[b]`` (x, v)."""

    history, outputs, state_names = 1, ("x",), ("x", "v")

    def __init__(self, windows, offset, state_error):
        steps = np.arange(1, windows.head.shape[1] + 1)
        self.prediction = windows.head[..., :1] + offset[:, None, None] * steps[None, :, None]
        self.read = DoubleWell().recover_state(windows.y_hist, windows.u_hist) + state_error

    def predict(self, y_hist, u_hist, u_future):
        return self.prediction

    def state(self, y_hist, u_hist):
        return self.read


def test_the_exact_oracle_has_no_lift_error_and_its_simulator_is_itself(windows):
    d = diagnose(OracleDoubleWell(0.0), windows, eps=(0.1,))
    assert d.lift_error["x"]["median"] == 0 and d.lift_error["v"]["p90"] < 1e-9
    assert d.horizon[0.1]["median"] == 60 and d.error_q75.max() < 1e-9


def test_a_velocity_error_shows_in_the_lift_and_the_simulator_run_matches_the_oracle(windows):
    d = diagnose(OracleDoubleWell(0.05), windows, eps=(0.1, 0.2))
    assert d.lift_error["v"]["median"] == pytest.approx(0.05)
    assert d.lift_error["x"]["p90"] < 1e-9
    # the oracle's prediction *is* the true simulator from its lifted state
    assert d.simulator_horizon == d.horizon
    assert d.error_median[-1] > d.error_median[0]  # the velocity error grows


def test_error_quartiles_and_horizons_are_those_of_the_known_errors(windows):
    """Window b is off by s (b + 1) (k + 1) at step k (the windows in a shuffled order), so the
    quartiles over the 40 windows at step k are s (k + 1) times those of 1..40: 10.75, 20.5,
    30.25; its horizon at eps is floor(eps / (s (b + 1))), at most 60 (s irrational: no error
    sits on eps)."""
    s = 1e-3 * np.sqrt(2)
    order = np.random.default_rng(0).permutation(40)
    offset = s * (order + 1.0)
    d = diagnose(_Known(windows, offset, np.zeros((40, 2))), windows, eps=(0.1, 0.2))
    steps = np.arange(1, 61)
    for got, rank in ((d.error_q25, 10.75), (d.error_median, 20.5), (d.error_q75, 30.25)):
        np.testing.assert_allclose(got, s * rank * steps, rtol=1e-9, atol=1e-12)
    for eps in (0.1, 0.2):
        h = np.minimum(60, np.floor(eps / offset))
        assert d.horizon[eps] == pytest.approx({"median": np.median(h), "mean": h.mean(),
                                                "q25": np.percentile(h, 25),
                                                "q75": np.percentile(h, 75), "n": 40})
        # the state is read exactly: the true simulator from it never leaves the truth
        assert d.simulator_horizon[eps] == {"median": 60.0, "mean": 60.0, "q25": 60.0,
                                            "q75": 60.0, "n": 40}
    assert d.lift_error == {"x": {"median": 0.0, "p90": 0.0}, "v": {"median": 0.0, "p90": 0.0}}


def test_the_lift_error_is_that_of_the_known_read_out(windows):
    """The read-out is off by (s (b + 1), -2 s (b + 1)): median and 90th percentile of |error|
    over 1..40 are 20.5 and 36.1 times s (and twice that for v)."""
    s = 1e-3
    error = s * (np.random.default_rng(1).permutation(40) + 1.0)
    d = diagnose(_Known(windows, np.zeros(40), np.stack([error, -2 * error], -1)), windows,
                 eps=(0.1,))
    assert d.lift_error["x"] == pytest.approx({"median": 20.5 * s, "p90": 36.1 * s})
    assert d.lift_error["v"] == pytest.approx({"median": 41.0 * s, "p90": 72.2 * s})
    assert d.horizon[0.1]["median"] == 60 and d.error_q75.max() < 1e-12  # exact predictions
    assert d.simulator_horizon[0.1]["median"] < 60  # a wrong start leaves the truth
    row = d.row(eps=0.1, steps=(10,))
    assert row == {"lift x median": pytest.approx(20.5 * s), "lift x p90": pytest.approx(36.1 * s),
                   "lift v median": pytest.approx(41.0 * s), "lift v p90": pytest.approx(72.2 * s),
                   "horizon": 60.0, "simulator from lift": d.simulator_horizon[0.1]["median"],
                   "error at 10": pytest.approx(0.0, abs=1e-12)}


def test_a_lifted_model_is_read_through_its_head(windows):
    model = tiny_model("convex", u_box=5.0)  # the double well's control box
    names, head = _lifted_head(model, windows.y_hist, windows.u_hist)
    T = model.history
    with torch.no_grad():
        z = model.lift(torch.as_tensor(windows.y_hist[:, -T - 1:], dtype=torch.float32),
                       torch.as_tensor(windows.u_hist[:, -T:], dtype=torch.float32))
    assert names == ("x", "v")
    np.testing.assert_allclose(head, model.head(z).numpy(), rtol=1e-6)
    d = diagnose(model, windows, eps=(0.1,))
    truth = OracleDoubleWell(0.0).state(windows.y_hist, windows.u_hist)
    assert d.lift_error["x"]["median"] == pytest.approx(np.median(np.abs(head[:, 0] - truth[:, 0])))
    row = d.row(eps=0.1, steps=(10,))
    assert row["horizon"] == d.horizon[0.1]["median"]
    assert row["simulator from lift"] == d.simulator_horizon[0.1]["median"]
