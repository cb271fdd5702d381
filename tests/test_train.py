import pytest
import torch

from ekm_lite.models import make_model
from ekm_lite.systems import DoubleWell
from ekm_lite.train import TrainConfig, build_from_checkpoint, train

SIZES = dict(n_z=8, lift_width=16, lift_depth=2)


@pytest.fixture(scope="module")
def data():
    return DoubleWell().dataset(n_steps=8_000, n_chains=4, seed=11, progress=False, cache=False)


def fresh(kind, **kw):
    torch.manual_seed(0)
    return make_model(kind, "small", **SIZES, **kw)


def quick(**kw):
    return TrainConfig(**{"steps": 30, "batch": 16, "rollout_start": 3, "rollout_end": 6,
                          "log_every": 10, "checkpoint_every": 10, **kw})


def test_curriculum_and_schedule():
    cfg = TrainConfig(steps=100, rollout_start=10, rollout_end=25, curriculum_frac=0.5)
    assert [cfg.rollout_length(s) for s in (0, 25, 50, 99)] == [10, 18, 25, 25]
    assert cfg.learning_rate(0) == pytest.approx(cfg.lr)
    assert cfg.learning_rate(100) == pytest.approx(cfg.lr * cfg.lr_final)


@pytest.mark.parametrize("kind", ["koopman", "extended"])
def test_training_lowers_the_loss_and_is_repeatable(data, kind):
    extra = {"icnn_width": 8, "map_width": 8} if kind == "extended" else {}
    runs = [train(fresh(kind, **extra), data,
                  quick(steps=60, lr=3e-3), progress=False) for _ in range(2)]
    first, last = runs[0].log[0]["head"], runs[0].log[-1]["head"]
    assert last < first
    assert [e["head"] for e in runs[0].log] == [e["head"] for e in runs[1].log]
    if kind == "extended":
        assert {"cycle_u", "cycle_v", "bounds"} <= set(runs[0].log[-1])


def test_checkpoint_resume_gives_the_same_model(data, tmp_path):
    whole = train(fresh("convex", icnn_width=8), data, quick(),
                  progress=False).model
    ckpt = tmp_path / "run.ckpt"
    train(fresh("convex", icnn_width=8), data, quick(), checkpoint=ckpt, progress=False,
          stop_at=20)  # interrupted after 20 of 30 steps
    state = torch.load(ckpt, weights_only=False)
    assert state["step"] == 20 and not list(tmp_path.glob("*.tmp"))
    resumed = train(fresh("convex", icnn_width=8), data, quick(),
                    checkpoint=ckpt, progress=False).model
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    rebuilt = build_from_checkpoint(torch.load(ckpt, weights_only=False))
    torch.testing.assert_close(rebuilt.state_dict(), resumed.state_dict())


def test_resume_refuses_another_model(data, tmp_path):
    ckpt = tmp_path / "run.ckpt"
    train(fresh("koopman"), data, quick(steps=10), checkpoint=ckpt,
          progress=False)
    with pytest.raises(ValueError, match="holds another model"):
        train(fresh("convex", icnn_width=8), data, quick(),
              checkpoint=ckpt, progress=False)


def test_polish_steps_follow_the_schedule(data):
    cfg = quick(steps=20, polish_steps=10, polish_weight=50.0)
    assert cfg.total_steps == 30
    assert cfg.learning_rate(25) == pytest.approx(cfg.lr * cfg.lr_final)
    result = train(fresh("extended", icnn_width=8, map_width=8), data, cfg, progress=False)
    assert result.log[-1]["step"] == 30 and result.log[-1]["rollout"] == cfg.rollout_end


def test_latent_consistency_compares_each_rollout_step_with_the_lift_of_its_window(data):
    from ekm_lite.train import WindowSampler, latent_consistency

    model = fresh("convex", icnn_width=8, history=3)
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


def test_consistency_weight_reaches_the_objective_and_the_curve_is_recorded(data, tmp_path):
    from ekm_lite.train import weighted_total

    cfg = quick(consistency_weight=2.0, consistency_steps=2, eval_every=10)
    calls = []

    def evaluate(model):
        calls.append(model.training)
        return {"score": 1.0}

    result = train(fresh("koopman"), data, cfg, progress=False, evaluate=evaluate,
                   checkpoint=tmp_path / "c.ckpt")
    assert "consistency" in result.log[-1] and result.log[-1]["consistency"] > 0
    assert [p["step"] for p in result.curve] == [10, 20, 30] and calls == [False] * 3
    assert torch.load(tmp_path / "c.ckpt", weights_only=False)["extra"]["curve"] == result.curve
    terms = {"head": torch.tensor(1.0), "consistency": torch.tensor(3.0)}
    assert float(weighted_total(terms, cfg.weights(0))) == pytest.approx(7.0)
    polish = quick(steps=20, polish_steps=10, polish_weight=50.0)
    assert polish.weights(25)["cycle_u"] == 50.0 and polish.weights(5)["cycle_u"] == 1.0


def test_init_starts_from_a_checkpoint_and_records_it(data, tmp_path):
    first = tmp_path / "first.ckpt"
    trained = train(fresh("koopman"), data, quick(steps=20), checkpoint=first,
                    extra={"command": "stage one"}, progress=False).model
    second = tmp_path / "second.ckpt"
    tuned = train(fresh("koopman"), data, quick(steps=1, lr=0.0), checkpoint=second,
                  init=first, progress=False).model  # lr 0: the weights stay the init's
    torch.testing.assert_close(tuned.state_dict(), trained.state_dict())
    recorded = torch.load(second, weights_only=False)["extra"]["init"]
    assert recorded["command"] == "stage one" and recorded["step"] == 20
    with pytest.raises(ValueError, match="holds another model"):
        train(fresh("convex", icnn_width=8), data, quick(), init=first, progress=False)
