"""Swapping a trained Extended model's control map for one bounded by construction."""

import pytest
import torch

from ekm_lite.models.bounding import bound_control_map


@pytest.fixture
def offset_model(tiny_model):
    """A tiny Extended model whose encoder is h_z(u) = u + 0.8: its image leaves the box."""
    model = tiny_model("extended")
    with torch.no_grad():
        model.control_map.encoder.out.bias.fill_(0.8)
    return model


def test_rescaled_dynamics_give_the_old_steps_exactly(offset_model):
    before = {k: v.clone() for k, v in offset_model.state_dict().items()}
    new, record = bound_control_map(offset_model, torch.randn(256, 8), steps=0)
    torch.testing.assert_close(offset_model.state_dict(), before)  # the caller's model is kept
    z, v = torch.randn(64, 8), torch.rand(64, 1) * 4 - 2
    torch.testing.assert_close(new.dynamics(z, v / record["scale"]), offset_model.dynamics(z, v))
    assert record["scale"] == pytest.approx(1.1 * 1.8, rel=1e-5)  # margin x max |u + 0.8|


def test_the_new_map_is_bounded_and_invertible_and_fits_the_old_one(offset_model):
    new, record = bound_control_map(offset_model, torch.randn(2048, 8), steps=1500, batch=256)
    assert new.config.control_map == "bounded"
    far = torch.randn(512, 8) * 10  # states the fit never saw: the bounds hold there too
    u = torch.rand(512, 1) * 2 - 1
    v = new.control_map.encode(far, u)
    assert v.abs().max() <= 1
    torch.testing.assert_close(new.control_map.decode(far, v), u, atol=1e-4, rtol=0)
    # on the fitted states, a step of the new model is a step of the old one
    z = torch.randn(256, 8)
    step_error = (new.step_normalized(z, u[:256]) - offset_model.step_normalized(z, u[:256]))
    assert record["fit_max"] < 0.05 and record["fit_rms"] < record["fit_max"]
    assert step_error.abs().max() < 0.05


def test_the_cubic_map_carries_the_old_encoder_over_without_a_fit(offset_model):
    new, record = bound_control_map(offset_model, torch.randn(256, 8), kind="bounded_cubic")
    assert new.config.control_map == "bounded_cubic" and record["fit_steps"] == 0
    # u + 0.8 is affine in u: the cubic through its four knots is the old map itself
    assert record["fit_max"] < 1e-5
    z, u = torch.randn(256, 8), torch.rand(256, 1) * 2 - 1
    torch.testing.assert_close(new.step_normalized(z, u), offset_model.step_normalized(z, u))
    far = torch.randn(512, 8) * 10
    v = new.control_map.encode(far, torch.rand(512, 1) * 2 - 1)
    assert v.abs().max() <= 1


def test_bounding_refuses_what_it_cannot_convert(tiny_model):
    with pytest.raises(ValueError, match="unknown kind 'spline'"):
        bound_control_map(tiny_model("extended"), torch.randn(4, 8), kind="spline")
    with pytest.raises(ValueError, match="autoencoder"):
        bound_control_map(tiny_model("convex"), torch.randn(4, 8))
    with pytest.raises(ValueError, match="autoencoder"):
        bound_control_map(tiny_model("extended", control_map="bounded"), torch.randn(4, 8))
    with pytest.raises(ValueError, match="n_z=8"):
        bound_control_map(tiny_model("extended"), torch.randn(4, 5))
