import numpy as np
import pytest
import torch

from ekm_lite._threads import torch_threads
from ekm_lite.systems import DoubleWell
from ekm_lite.train import TrainConfig, build_from_checkpoint, train


@pytest.fixture(scope="module")
def data():
    return DoubleWell().dataset(n_steps=8_000, n_chains=4, seed=11, progress=False, cache=False)


def quick(**kw):
    return TrainConfig(**{"steps": 30, "batch": 16, "rollout_start": 3, "rollout_end": 6,
                          "log_every": 10, "checkpoint_every": 10, **kw})


def test_curriculum_and_schedule():
    cfg = TrainConfig(steps=100, rollout_start=10, rollout_end=25, curriculum_frac=0.5)
    assert [cfg.rollout_length(s) for s in (0, 25, 50, 99)] == [10, 18, 25, 25]
    assert cfg.learning_rate(0) == pytest.approx(cfg.lr)
    assert cfg.learning_rate(100) == pytest.approx(cfg.lr * cfg.lr_final)


def test_warmup_rises_linearly_then_decays_from_the_peak():
    cfg = TrainConfig(steps=100, lr=1e-3, warmup_steps=10)
    rates = [cfg.learning_rate(s) for s in range(100)]
    assert rates[:10] == pytest.approx([1e-4 * (k + 1) for k in range(10)])
    assert rates[10] == pytest.approx(cfg.lr)  # the cosine starts where the warm-up ends
    assert all(np.diff(rates[10:]) <= 0)
    assert cfg.learning_rate(100) == pytest.approx(cfg.lr * cfg.lr_final)
    assert TrainConfig(steps=100).learning_rate(0) == pytest.approx(cfg.lr)  # default: none
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="warmup_steps must be in"):
            TrainConfig(steps=100, warmup_steps=bad)


@pytest.mark.parametrize("kind", ["koopman", "extended"])
def test_training_lowers_the_loss_and_is_repeatable(data, kind, tiny_model):
    runs = [train(tiny_model(kind), data,
                  quick(steps=60, lr=3e-3), progress=False) for _ in range(2)]
    first, last = runs[0].log[0]["head"], runs[0].log[-1]["head"]
    assert last < first
    assert [e["head"] for e in runs[0].log] == [e["head"] for e in runs[1].log]
    if kind == "extended":
        assert {"cycle_u", "cycle_v", "bounds"} <= set(runs[0].log[-1])


def test_checkpoint_resume_gives_the_same_model(data, tmp_path, tiny_model):
    whole = train(tiny_model("convex"), data, quick(),
                  progress=False).model
    ckpt = tmp_path / "run.ckpt"
    train(tiny_model("convex"), data, quick(), checkpoint=ckpt, progress=False,
          stop_at=20)  # interrupted after 20 of 30 steps
    state = torch.load(ckpt, weights_only=False)
    assert state["step"] == 20 and not list(tmp_path.glob("*.tmp"))
    resumed = train(tiny_model("convex"), data, quick(),
                    checkpoint=ckpt, progress=False).model
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    rebuilt = build_from_checkpoint(torch.load(ckpt, weights_only=False))
    torch.testing.assert_close(rebuilt.state_dict(), resumed.state_dict())


def test_resume_refuses_another_model(data, tmp_path, tiny_model):
    ckpt = tmp_path / "run.ckpt"
    train(tiny_model("koopman"), data, quick(steps=10), checkpoint=ckpt,
          progress=False)
    with pytest.raises(ValueError, match="holds another model"):
        train(tiny_model("convex"), data, quick(),
              checkpoint=ckpt, progress=False)


def test_polish_steps_follow_the_schedule(data, tiny_model, monkeypatch):
    cfg = quick(steps=4, polish_steps=3, polish_weight=50.0, cycle_weight=2.0, bounds_weight=3.0,
                consistency_weight=0.5, consistency_steps=2, log_every=1)
    assert cfg.total_steps == 7
    model = tiny_model("extended")
    with torch.no_grad():  # off the identity, so the control map's terms are not all zero
        for p in model.control_map.parameters():
            p.add_(0.1 * torch.randn_like(p))
    optimized = []  # what train() backpropagates, step by step
    backward = torch.Tensor.backward

    def spy(self, *args, **kwargs):
        optimized.append(self.item())
        return backward(self, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "backward", spy)
    result = train(model, data, cfg, progress=False)
    monkeypatch.undo()
    assert [e["step"] for e in result.log] == list(range(1, 8)) and len(optimized) == 7
    for entry, total in zip(result.log, optimized, strict=True):
        polishing = entry["step"] > cfg.steps
        w_map, w_bounds = (50.0, 50.0) if polishing else (2.0, 3.0)
        # each term large enough that a wrong weight shows (rel 1e-5 of a total near 1)
        assert min(entry[k] for k in ("cycle_u", "cycle_v", "bounds", "consistency")) > 1e-5
        expected = (entry["head"] + w_map * (entry["cycle_u"] + entry["cycle_v"])
                    + w_bounds * entry["bounds"] + 0.5 * entry["consistency"])
        assert total == pytest.approx(expected, rel=1e-5), entry
        if polishing:  # the final learning rate and the longest rollout
            assert entry["rollout"] == cfg.rollout_end
            assert entry["lr"] == pytest.approx(cfg.lr * cfg.lr_final)
        else:
            assert entry["lr"] > cfg.lr * cfg.lr_final


def test_latent_consistency_compares_each_rollout_step_with_the_lift_of_its_window(
        data, tiny_model):
    from ekm_lite.train import WindowSampler, latent_consistency

    model = tiny_model("convex", history=3)
    sampler = WindowSampler(data, 3, 6, "cpu", torch.Generator().manual_seed(0))
    y_hist, u_hist, u_future, _, y_future = sampler.sample(4, 5)
    z0 = model.lift(y_hist, u_hist)
    z = torch.cat([z0[:, None], model.rollout_lifted(z0, u_future)], 1)  # (4, 6, n_z)
    y_all, u_all = torch.cat([y_hist, y_future], 1), torch.cat([u_hist, u_future], 1)
    by_hand = torch.stack([(z[:, k] - model.lift(y_all[:, k:k + 4], u_all[:, k:k + 3]))
                           .pow(2).mean() for k in range(1, 6)]).mean()
    torch.testing.assert_close(latent_consistency(model, z, y_hist, u_hist, u_future,
                                                  y_future), by_hand)
    # a window's own lift is consistent with itself: z_k replaced by the lift gives zero
    exact = torch.cat([z0[:, None]] + [model.lift(y_all[:, k:k + 4], u_all[:, k:k + 3])[:, None]
                                       for k in range(1, 6)], 1)
    zero = latent_consistency(model, exact, y_hist, u_hist, u_future, y_future, n_steps=2,
                              generator=torch.Generator().manual_seed(1))
    assert zero.item() < 1e-12


def test_consistency_weight_reaches_the_objective_and_the_curve_is_recorded(
        data, tmp_path, tiny_model):
    from ekm_lite.train import weighted_total

    cfg = quick(consistency_weight=2.0, consistency_steps=2, eval_every=10)
    calls = []

    def evaluate(model):
        calls.append(model.training)
        return {"score": 1.0}

    result = train(tiny_model("koopman"), data, cfg, progress=False, evaluate=evaluate,
                   checkpoint=tmp_path / "c.ckpt")
    assert "consistency" in result.log[-1] and result.log[-1]["consistency"] > 0
    assert [p["step"] for p in result.curve] == [10, 20, 30] and calls == [False] * 3
    assert torch.load(tmp_path / "c.ckpt", weights_only=False)["extra"]["curve"] == result.curve
    terms = {"head": torch.tensor(1.0), "consistency": torch.tensor(3.0)}
    assert float(weighted_total(terms, cfg.weights(0))) == pytest.approx(7.0)
    polish = quick(steps=20, polish_steps=10, polish_weight=50.0)
    assert polish.weights(25)["cycle_u"] == 50.0 and polish.weights(5)["cycle_u"] == 1.0


def test_init_starts_from_a_checkpoint_and_records_it(data, tmp_path, tiny_model):
    first = tmp_path / "first.ckpt"
    trained = train(tiny_model("koopman"), data, quick(steps=20), checkpoint=first,
                    extra={"command": "stage one"}, progress=False).model
    second = tmp_path / "second.ckpt"
    tuned = train(tiny_model("koopman"), data, quick(steps=1, lr=0.0), checkpoint=second,
                  init=first, progress=False).model  # lr 0: the weights stay the init's
    torch.testing.assert_close(tuned.state_dict(), trained.state_dict())
    recorded = torch.load(second, weights_only=False)["extra"]["init"]
    assert recorded["command"] == "stage one" and recorded["step"] == 20
    with pytest.raises(ValueError, match="holds another model"):
        train(tiny_model("convex"), data, quick(), init=first, progress=False)


class _StubMap(torch.nn.Module):
    """A control map given by two functions; it records every control it encodes."""

    def __init__(self, encode, decode, bound_decoder=True, image=None):
        super().__init__()
        self._encode, self._decode, self.bound_decoder = encode, decode, bound_decoder
        if image is not None:
            self.image = image
        self.seen_u, self.seen_z = [], []

    def encode(self, z, u):
        self.seen_u.append(u.clone())
        self.seen_z.append(z.clone())
        return self._encode(u)

    def decode(self, z, v):
        return self._decode(v)


def _two_control_data(chains=3, steps=40, seed=0):
    from ekm_lite.data import TrajectorySet

    rng = np.random.default_rng(seed)
    y = rng.normal(size=(chains, steps + 1, 1))
    return TrajectorySet(y, rng.uniform(-1, 1, (chains, steps, 2)), y.copy(), ("x",))


def test_control_map_errors_sample_the_whole_box_of_two_controls(tiny_model):
    from ekm_lite.train import control_map_errors

    data = _two_control_data()
    model = tiny_model("extended", n_u=2, head=("x",))
    swap = lambda u: u.flip(-1)  # noqa: E731  exactly invertible, and the identity on u1 = u2
    model.control_map = _StubMap(swap, swap)
    errors = control_map_errors(model, data, n=50, per_state=21)
    assert errors == {"roundtrip_u_max_pct": 0.0, "roundtrip_u_rms_pct": 0.0,
                      "roundtrip_v_max_pct": 0.0, "roundtrip_v_rms_pct": 0.0,
                      "out_of_bounds_max_pct": 0.0}
    u = model.control_map.seen_u[0]  # the controls it sampled (h(u) comes first)
    assert u.shape == (50 * 21, 2) and float(u.abs().max()) <= 1
    assert float((u[:, 0] - u[:, 1]).abs().median()) > 0.3  # not the diagonal
    for signs in ([1, 1], [1, -1], [-1, 1], [-1, -1]):  # every corner of the box
        assert bool(((u * torch.tensor(signs)) > 0.8).all(-1).any()), signs
    # the lifted states are those of the data's histories: y_s..y_{s+T}, u_s..u_{s+T-1}
    T = model.history
    with torch.no_grad():
        every = torch.cat([
            model.lift(torch.as_tensor(data.y[c, s:s + T + 1][None], dtype=torch.float32),
                       torch.as_tensor(data.u[c, s:s + T][None], dtype=torch.float32))
            for c in range(3) for s in range(40 - T)])
        distance = (model.control_map.seen_z[0][:, None] - every[None]).abs().amax(-1)
    assert float(distance.min(1).values.max()) < 1e-6

    # a decoder that is not the encoder's inverse reads as one, off the diagonal only
    model.control_map = _StubMap(swap, lambda v: v)
    broken = control_map_errors(model, data, n=50, per_state=21)
    assert broken["roundtrip_u_max_pct"] > 150 and broken["roundtrip_u_rms_pct"] > 50
    assert broken["roundtrip_v_max_pct"] > 150


def test_control_map_errors_read_bounds_and_a_state_dependent_image(tiny_model):
    from ekm_lite.train import control_map_errors

    data = _two_control_data()
    model = tiny_model("extended", n_u=2, head=("x",))
    model.control_map = _StubMap(lambda u: 1.5 * u, lambda v: v / 1.5)  # leaves the v-box
    errors = control_map_errors(model, data, n=50)
    assert errors["roundtrip_u_max_pct"] < 1e-4 and 40 < errors["out_of_bounds_max_pct"] <= 50
    # inverse on its image [-0.5, 0.5]: the v side samples the image, not the whole v-box
    half = lambda z: (torch.full((len(z), 2), -0.5), torch.full((len(z), 2), 0.5))  # noqa: E731
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v, image=half)
    errors = control_map_errors(model, data, n=50)
    assert max(errors.values()) < 1e-4  # h^-1 of the whole v-box would leave the box by 100%
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v)
    assert control_map_errors(model, data, n=50)["out_of_bounds_max_pct"] > 90
    # an unbounded decoder may leave the control box: only h(u) counts then
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v, bound_decoder=False)
    assert control_map_errors(model, data, n=50)["out_of_bounds_max_pct"] == 0


def test_control_map_errors_grid_one_control(tiny_model):
    from ekm_lite.systems import DoubleWell
    from ekm_lite.train import control_map_errors

    data = DoubleWell().dataset(n_steps=2_000, n_chains=2, seed=3, progress=False, cache=False)
    model = tiny_model("extended")
    model.control_map = _StubMap(lambda u: u, lambda v: v)
    assert max(control_map_errors(model, data, n=8, per_state=5).values()) == 0
    u = model.control_map.seen_u[0]
    torch.testing.assert_close(u[:, 0], torch.linspace(-1, 1, 5).repeat(8))


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_weight_average_is_what_a_run_delivers_and_resumes(data, tmp_path, tiny_model, kind):
    def run(decay, name, stop_at=None):
        return train(tiny_model(kind), data, quick(steps=6, average_decay=decay,
                                                   checkpoint_every=2),
                     checkpoint=tmp_path / name, progress=False, stop_at=stop_at)

    def weights(model):
        return torch.cat([p.detach().flatten() for p in model.parameters()])

    averaged = run(0.5, "a.ckpt")
    state = torch.load(tmp_path / "a.ckpt", weights_only=False)
    last = build_from_checkpoint({**state, "averaged": state["model"]})
    assert torch.equal(weights(build_from_checkpoint(state)), weights(averaged.model))
    assert not torch.allclose(weights(averaged.model), weights(last))  # an average, not the last
    run(0.5, "b.ckpt", stop_at=3)  # interrupted off a checkpoint boundary, then resumed
    assert torch.equal(weights(run(0.5, "b.ckpt").model), weights(averaged.model))
    nearly_last = run(1e-9, "c.ckpt")  # decay -> 0: the average is the last weights
    torch.testing.assert_close(weights(nearly_last.model), weights(last), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="average_decay must be in"):
        run(1.5, "d.ckpt")


def test_a_head_can_pick_any_data_columns_by_name(data, tiny_model):
    # the head (v, x) reverses the data's (x, v): the model's first head quantity is v
    model = train(tiny_model("koopman", head=("v", "x")), data, quick(steps=2),
                  progress=False).model
    v = data.head[..., 1].ravel()
    assert model.head_mean[0].item() == pytest.approx(v.mean(), rel=1e-5)
    with pytest.raises(ValueError, match=r"\['theta'\] not in the data's head"):
        train(tiny_model("koopman", head=("x", "theta")), data, quick(steps=2), progress=False)
    with pytest.raises(ValueError, match="observed_head=1"):
        train(tiny_model("koopman", head=("v", "x"), observed_head=1), data, quick(steps=2),
              progress=False)


def test_head_discount_weights_early_rollout_steps(data, tiny_model):
    from ekm_lite.train import WindowSampler, losses

    model = train(tiny_model("koopman"), data, quick(steps=2), progress=False).model
    sampler = WindowSampler(data, model.history, 6, "cpu", torch.Generator().manual_seed(0))
    batch = sampler.sample(16, 6)
    with torch.no_grad():
        plain = losses(model, batch)["head"]
        assert losses(model, batch, head_discount=1.0)["head"] == plain
        # a vanishing discount keeps step 0 alone, whose error the step-0 lift alone decides
        z0 = model.lift(batch[0], batch[1])
        target = (batch[3][:, 0] - model.head_mean) / model.head_scale
        step0 = (z0[:, : target.shape[-1]] - target).pow(2).mean()
        torch.testing.assert_close(losses(model, batch, head_discount=1e-12)["head"], step0)


def test_output_weight_shifts_the_head_error_onto_the_predicted_outputs(data, tiny_model):
    from ekm_lite.train import WindowSampler, losses

    model = train(tiny_model("koopman"), data, quick(steps=2), progress=False).model
    assert model.config.n_out == 1 < len(model.config.head)  # x predicted, v only supervised
    sampler = WindowSampler(data, model.history, 6, "cpu", torch.Generator().manual_seed(0))
    batch = sampler.sample(16, 6)
    with torch.no_grad():
        z0 = model.lift(batch[0], batch[1])
        z = torch.cat([z0[:, None], model.rollout_lifted(z0, batch[2])], 1)
        target = (batch[3] - model.head_mean) / model.head_scale
        by_quantity = (z[..., : target.shape[-1]] - target).pow(2).mean((0, 1))  # (n_head,)
        torch.testing.assert_close(losses(model, batch)["head"], by_quantity.mean())
        torch.testing.assert_close(losses(model, batch, output_weight=1.0)["head"],
                                   losses(model, batch)["head"])
        # weights (w, 1) scaled to average 1: (2w / (w + 1), 2 / (w + 1))
        expected = (6 * by_quantity[0] + 2 * by_quantity[1]) / 4 / 2
        torch.testing.assert_close(losses(model, batch, output_weight=3.0)["head"], expected)
    with pytest.raises(ValueError, match="output_weight must be positive"):
        TrainConfig(output_weight=0.0)


def test_init_from_the_autoencoder_model_bounds_its_map(data, tmp_path, tiny_model, monkeypatch):
    import ekm_lite.models.bounding as bounding

    fit = bounding.bound_control_map
    monkeypatch.setattr(bounding, "bound_control_map",
                        lambda model, z, seed, kind: fit(model, z[:2048], steps=20, batch=64,
                                                         seed=seed, kind=kind))
    first = tmp_path / "autoencoder.ckpt"
    train(tiny_model("extended"), data, quick(steps=10), checkpoint=first, progress=False)
    bounded = tiny_model("extended", control_map="bounded")
    result = train(bounded, data, quick(steps=1, lr=0.0), init=first, progress=False,
                   checkpoint=tmp_path / "bounded.ckpt")
    recorded = torch.load(tmp_path / "bounded.ckpt", weights_only=False)["extra"]["init"]
    assert recorded["bounded_map"]["fit_steps"] == 20 and recorded["bounded_map"]["scale"] >= 1.1
    old = build_from_checkpoint(torch.load(first, weights_only=False))
    torch.testing.assert_close(result.model.lift_net.state_dict(), old.lift_net.state_dict())
    with pytest.raises(ValueError, match="holds another model"):  # other sizes: refused
        train(tiny_model("extended", control_map="bounded", n_z=6), data, quick(), init=first,
              progress=False)
    cubic = train(tiny_model("extended", control_map="bounded_cubic"), data, quick(steps=0),
                  init=first, progress=False, checkpoint=tmp_path / "cubic.ckpt")  # the swap alone
    recorded = torch.load(tmp_path / "cubic.ckpt", weights_only=False)["extra"]["init"]
    assert recorded["bounded_map"]["kind"] == "bounded_cubic"
    assert recorded["bounded_map"]["fit_steps"] == 0  # the old encoder is carried over
    torch.testing.assert_close(cubic.model.control_map.encoder.state_dict(),
                               old.control_map.encoder.state_dict())


def test_threads_apply_while_training_and_are_restored(data, tiny_model, monkeypatch):
    seen = []
    real = torch.nn.utils.clip_grad_norm_

    def spy(*args, **kwargs):  # called once per Adam step, inside the training loop
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy)
    before = torch.get_num_threads()
    want = 1 if before != 1 else 2
    train(tiny_model("koopman"), data, quick(steps=3, threads=want), progress=False)
    assert seen == [want] * 3
    assert torch.get_num_threads() == before


def test_torch_threads_restores_the_count_after_an_error():
    before = torch.get_num_threads()
    want = 1 if before != 1 else 2
    with pytest.raises(RuntimeError, match="inside"):
        with torch_threads(want):
            assert torch.get_num_threads() == want
            raise RuntimeError("inside")
    assert torch.get_num_threads() == before
    with torch_threads(0):  # 0 leaves the count alone
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="thread count"):
        with torch_threads(-1):
            pass
