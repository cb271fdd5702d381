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
