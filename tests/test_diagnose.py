import numpy as np
import pytest
import torch

from ekm_lite.baselines import OracleDoubleWell
from ekm_lite.diagnose import diagnose_double_well, diagnosis_rows, lifted_head
from ekm_lite.evaluate import heldout_windows


@pytest.fixture(scope="module")
def windows():
    return heldout_windows(40, horizon=60)


def test_the_exact_oracle_has_no_lift_error_and_its_simulator_is_itself(windows):
    d = diagnose_double_well(OracleDoubleWell(0.0), windows, eps=(0.1,))
    assert d.lift_error["x"]["median"] == 0 and d.lift_error["v"]["p90"] < 1e-9
    assert d.horizon[0.1]["median"] == 60 and d.error_q75.max() < 1e-9


def test_a_velocity_error_shows_in_the_lift_and_the_simulator_run_matches_the_oracle(windows):
    d = diagnose_double_well(OracleDoubleWell(0.05), windows, eps=(0.1, 0.2))
    assert d.lift_error["v"]["median"] == pytest.approx(0.05)
    # the oracle's prediction *is* the true simulator from its lifted state
    assert d.simulator_horizon == d.horizon
    assert d.error_q25.shape == (60,)
    assert np.all(d.error_q25 <= d.error_median) and np.all(d.error_median <= d.error_q75)
    assert d.error_median[-1] > d.error_median[0]  # the velocity error grows


def test_a_lifted_model_is_read_through_its_head(windows, tiny_model):
    model = tiny_model("convex", u_box=5.0)  # the double well's control box
    names, head = lifted_head(model, windows.y_hist, windows.u_hist)
    T = model.history
    with torch.no_grad():
        z = model.lift(torch.as_tensor(windows.y_hist[:, -T - 1:], dtype=torch.float32),
                       torch.as_tensor(windows.u_hist[:, -T:], dtype=torch.float32))
    assert names == ("x", "v")
    np.testing.assert_allclose(head, model.head(z).numpy(), rtol=1e-6)
    d = diagnose_double_well(model, windows, eps=(0.1,))
    truth = OracleDoubleWell(0.0).state(windows.y_hist, windows.u_hist)
    assert d.lift_error["x"]["median"] == pytest.approx(np.median(np.abs(head[:, 0] - truth[:, 0])))
    row = diagnosis_rows({"untrained": d}, eps=0.1, steps=(10,))[0]
    assert row["horizon"] == d.horizon[0.1]["median"]
    assert row["simulator from lift"] == d.simulator_horizon[0.1]["median"]
