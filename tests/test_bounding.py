"""Swapping a trained Extended model's control map for the cubic one, bounded by construction."""

import pytest
import torch
from problems import tiny_model

from ekm_lite.models.bounding import _bound_control_map


@pytest.fixture
def offset_model():
    """A tiny Extended model whose encoder is h_z(u) = u + 0.8: its image leaves the box."""
    model = tiny_model("extended")
    with torch.no_grad():
        model.control_map.encoder.out.bias.fill_(0.8)
    return model


def test_rescaled_dynamics_give_the_old_steps_exactly(offset_model):
    before = {k: v.clone() for k, v in offset_model.state_dict().items()}
    new, record = _bound_control_map(offset_model, torch.randn(256, 8))
    torch.testing.assert_close(offset_model.state_dict(), before)  # the caller's model is kept
    z, v = torch.randn(64, 8), torch.rand(64, 1) * 4 - 2
    with torch.no_grad():
        torch.testing.assert_close(new.dynamics(z, v / record["scale"]),
                                   offset_model.dynamics(z, v))
    assert record["scale"] == pytest.approx(1.1 * 1.8, rel=1e-5)  # margin x max |u + 0.8|
    assert _bound_control_map(offset_model, torch.randn(256, 8), margin=2.0)[1]["scale"] == \
        pytest.approx(2.0 * 1.8, rel=1e-5)


def test_the_cubic_map_carries_the_old_encoder_over_without_a_fit(offset_model):
    new, record = _bound_control_map(offset_model, torch.randn(256, 8))
    assert new.config.control_map == "bounded_cubic" and record["fit_steps"] == 0
    assert record["kind"] == "bounded_cubic" and not new.training
    # u + 0.8 is affine in u: the cubic through its four knots is the old map itself
    assert record["fit_max"] < 1e-5 and record["fit_rms"] <= record["fit_max"]
    z, u = torch.randn(256, 8), torch.rand(256, 1) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(new.step_normalized(z, u), offset_model.step_normalized(z, u))
        far = torch.randn(512, 8) * 10  # states the scale was never read on: bounded there too
        v = new.control_map.encode(far, torch.rand(512, 1) * 2 - 1)
    assert v.abs().max() <= 1


def test_bounding_refuses_what_it_cannot_convert():
    with pytest.raises(ValueError, match="autoencoder"):
        _bound_control_map(tiny_model("convex"), torch.randn(4, 8))
    with pytest.raises(ValueError, match="autoencoder"):
        _bound_control_map(tiny_model("extended", control_map="bounded_cubic"), torch.randn(4, 8))
    with pytest.raises(ValueError, match="n_z=8"):
        _bound_control_map(tiny_model("extended"), torch.randn(4, 5))
