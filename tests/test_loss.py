"""The training windows and the loss terms (ekm_lite.loss), value by value."""

import numpy as np
import pytest
import torch
from problems import randomize, tiny_double_well, tiny_model

from ekm_lite.data import TrajectorySet
from ekm_lite.loss import Batch, WindowSampler, _latent_consistency, multistep_loss


@pytest.fixture(scope="module")
def data():
    return tiny_double_well(n_steps=4_000, n_chains=4, seed=11)


def _labelled(n_chains: int = 3, n_steps: int = 40) -> TrajectorySet:
    """y[c, k] = 1000 c + k and u[c, k] = y[c, k] + 0.5, head (y, -y): every number says
    where in the data it was cut from."""
    y = 1000.0 * np.arange(n_chains)[:, None, None] + np.arange(n_steps + 1)[None, :, None]
    u = y[:, :-1] + 0.5
    return TrajectorySet(y, u, np.concatenate([y, -y], -1), ("x", "v"))


def test_the_sampler_cuts_windows_from_one_chain_at_every_valid_start():
    T, n_max, L = 3, 6, 40
    sampler = WindowSampler(_labelled(3, L), history=T, max_rollout=n_max)
    starts = set()
    for _ in range(40):
        b = sampler.sample(batch=32, n=4)
        assert isinstance(b, Batch)
        assert [tuple(t.shape) for t in b] == [(32, T + 1, 1), (32, T, 1), (32, 4, 1),
                                               (32, 5, 2), (32, 4, 1)]
        y = torch.cat([b.y_hist, b.y_future], 1)[..., 0]  # (32, T+5): consecutive steps
        u = torch.cat([b.u_hist, b.u_future], 1)[..., 0]  # (32, T+4)
        first = y[:, :1]
        assert torch.equal(y - first, torch.arange(T + 5.0).expand(32, -1))  # one chain, in order
        assert torch.equal(u, y[:, :-1] + 0.5)  # u_k acts between y_k and y_{k+1}
        assert torch.equal(b.head[..., 0], y[:, T:]) and torch.equal(b.head[..., 1], -y[:, T:])
        chain, start = first[:, 0] // 1000, first[:, 0] % 1000
        assert set(chain.tolist()) <= {0, 1, 2}
        starts |= set(start.int().tolist())
    # the last start leaves room for the longest rollout: y_s..y_{s+T+n_max} within the chain
    assert starts == set(range(L - T - n_max + 1))


def test_the_sampler_is_seeded_and_refuses_what_does_not_fit():
    data = _labelled()
    draws = [WindowSampler(data, 2, 5, generator=torch.Generator().manual_seed(3)).sample(8, 5)
             for _ in range(2)]
    assert all(torch.equal(a, b) for a, b in zip(*draws, strict=True))
    with pytest.raises(ValueError, match="too short"):
        WindowSampler(data, history=20, max_rollout=21)  # 41 > 40 steps
    sampler = WindowSampler(data, 2, 5)
    for n in (0, 6):
        with pytest.raises(ValueError, match=r"rollout length must be in 1\.\.5"):
            sampler.sample(4, n)


def test_the_head_term_is_the_normalized_rollout_error_and_output_weight_shifts_it(data):
    model = tiny_model("koopman")
    model.set_normalization(data.y, -5.0, 5.0, data.head)
    assert model.config.n_out == 1 < len(model.config.head)  # x predicted, v only supervised
    batch = WindowSampler(data, model.history, 6).sample(16, 6)
    with torch.no_grad():
        z0 = model.lift(batch.y_hist, batch.u_hist)
        z, states = z0, [z0]
        for k in range(6):  # the rollout, one physical control at a time
            z = model.step(z, batch.u_future[:, k])
            states.append(z)
        z = torch.stack(states, 1)  # (16, 7, n_z): z_0..z_6
        target = (batch.head - model.head_mean) / model.head_scale
        by_quantity = (z[..., :2] - target).pow(2).mean((0, 1))  # (2,): x, v
        assert set(multistep_loss(model, batch)) == {"head"}
        torch.testing.assert_close(multistep_loss(model, batch)["head"], by_quantity.mean())
        # weights (w, 1) scaled to average 1: (2w / (w + 1), 2 / (w + 1))
        expected = (6 * by_quantity[0] + 2 * by_quantity[1]) / 4 / 2
        torch.testing.assert_close(multistep_loss(model, batch, output_weight=3.0)["head"],
                                   expected)


def test_an_extended_model_adds_its_map_terms_and_consistency_when_asked(data):
    model = tiny_model("extended")
    randomize(model.control_map, scale=0.3)  # off the identity: the map's terms are not zero
    model.set_normalization(data.y, -5.0, 5.0, data.head)
    batch = WindowSampler(data, model.history, 5).sample(8, 5)
    terms = multistep_loss(model, batch, torch.Generator().manual_seed(0), consistency_steps=2)
    assert set(terms) == {"head", "consistency", "cycle_u", "cycle_v", "bounds"}
    assert all(value.ndim == 0 and value.item() > 0 for value in terms.values())


def test_latent_consistency_compares_each_rollout_step_with_the_lift_of_its_window(data):
    model = tiny_model("convex", history=3)
    batch = WindowSampler(data, 3, 6, "cpu", torch.Generator().manual_seed(0)).sample(4, 5)
    y_hist, u_hist, u_future, _, y_future = batch
    z0 = model.lift(y_hist, u_hist)
    z = torch.cat([z0[:, None], model.rollout_lifted(z0, u_future)], 1)  # (4, 6, n_z)
    y_all, u_all = torch.cat([y_hist, y_future], 1), torch.cat([u_hist, u_future], 1)
    by_hand = torch.stack([(z[:, k] - model.lift(y_all[:, k:k + 4], u_all[:, k:k + 3]))
                           .pow(2).mean() for k in range(1, 6)]).mean()
    torch.testing.assert_close(_latent_consistency(model, z, batch), by_hand)
    # a window's own lift is consistent with itself: z_k replaced by the lift gives zero
    exact = torch.cat([z0[:, None]] + [model.lift(y_all[:, k:k + 4], u_all[:, k:k + 3])[:, None]
                                       for k in range(1, 6)], 1)
    zero = _latent_consistency(model, exact, batch, n_steps=2,
                               generator=torch.Generator().manual_seed(1))
    assert zero.item() < 1e-12
