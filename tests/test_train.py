"""The training loop (ekm_lite.train): its config, its schedule, what it optimizes, and how it
survives a non-finite step."""

import math
from dataclasses import asdict, fields

import pytest
import torch
from problems import quick_config, randomize, tiny_double_well, tiny_model

from ekm_lite._threads import torch_threads
from ekm_lite.checkpoint import load_checkpoint
from ekm_lite.loss import Batch, WindowSampler
from ekm_lite.train import _MAX_NONFINITE_IN_A_ROW, TrainConfig, train


@pytest.fixture(scope="module")
def data():
    return tiny_double_well(n_steps=8_000, n_chains=4, seed=11)


def test_curriculum_and_schedule():
    cfg = TrainConfig(steps=100, rollout_start=10, rollout_end=25, curriculum_frac=0.5)
    assert [cfg.rollout_length(s) for s in (0, 25, 50, 99)] == [10, 18, 25, 25]
    assert cfg.learning_rate(0) == pytest.approx(cfg.lr)
    assert cfg.learning_rate(50) == pytest.approx(cfg.lr * (1 + cfg.lr_final) / 2)
    assert cfg.learning_rate(100) == pytest.approx(cfg.lr * cfg.lr_final)


@pytest.mark.parametrize("values, message", [
    ({"steps": -5}, "steps: must be >= 0, got -5"),
    ({"batch": 0}, "batch: must be positive, got 0"),
    ({"batch": True}, "batch: must be a finite number, got True"),
    ({"batch": "8"}, "batch: must be a finite number, got '8'"),
    ({"lr": -1.0}, "lr: must be positive, got -1.0"),
    ({"lr": math.nan}, "lr: must be a finite number, got nan"),
    ({"lr_final": 1.5}, "lr_final: must be in (0, 1], got 1.5"),
    ({"rollout_start": 0}, "rollout_start: must be positive, got 0"),
    ({"rollout_start": 30, "rollout_end": 10}, "rollout_end: the rollout must not shrink "
                                               "(30 -> 10)"),
    ({"curriculum_frac": 1.5}, "curriculum_frac: must be in [0, 1], got 1.5"),
    ({"grad_clip": 0.0}, "grad_clip: must be positive, got 0.0"),
    ({"output_weight": 0.0}, "output_weight: must be positive, got 0.0"),
    ({"cycle_weight": -1.0}, "cycle_weight: must be >= 0, got -1.0"),
    ({"threads": -1}, "threads: must be >= 0, got -1"),
    ({"log_every": 0}, "log_every: must be positive, got 0"),
    ({"device": "gpu"}, "device: must be cpu, cuda, cuda:N or auto, got 'gpu'"),
])
def test_every_field_is_checked_when_the_config_is_made(values, message):
    with pytest.raises(ValueError) as error:
        TrainConfig(**values)
    assert str(error.value) == message  # "<field>: <what is allowed>": the CLI names the flag


def test_a_stored_config_round_trips_and_unknown_or_retired_fields_are_refused():
    config = quick_config(consistency_weight=0.5, device="auto")
    assert TrainConfig.from_dict(asdict(config)) == config
    retired = {"warmup_steps", "polish_steps", "polish_weight", "head_discount",
               "average_decay"}
    assert not retired & {f.name for f in fields(TrainConfig)}
    with pytest.raises(ValueError, match=r"unknown TrainConfig fields \['warmup_steps'\]"):
        TrainConfig.from_dict({"steps": 1, "warmup_steps": 0})


@pytest.mark.parametrize("kind", ["koopman", "extended"])
def test_training_lowers_the_loss_and_is_repeatable(data, kind):
    runs = [train(tiny_model(kind), data, quick_config(steps=30, lr=3e-3), progress=False)
            for _ in range(2)]
    first, last = runs[0].log[0]["head"], runs[0].log[-1]["head"]
    assert last < first
    assert [e["head"] for e in runs[0].log] == [e["head"] for e in runs[1].log]
    assert runs[0].nonfinite_steps == 0 and runs[0].device == "cpu"
    assert runs[0].config == quick_config(steps=30, lr=3e-3)  # the result says how it was made
    if kind == "extended":
        assert {"cycle_u", "cycle_v", "bounds"} <= set(runs[0].log[-1])


def test_the_objective_is_the_weighted_sum_of_the_terms_on_the_schedule(data, monkeypatch):
    cfg = quick_config(steps=4, cycle_weight=2.0, bounds_weight=3.0, consistency_weight=0.5,
                consistency_steps=2, log_every=1, rollout_start=2, rollout_end=5,
                curriculum_frac=1.0)
    model = tiny_model("extended")
    randomize(model.control_map, scale=0.3)  # off the identity: the map's terms are not zero
    optimized = []  # what train() backpropagates, step by step
    backward = torch.Tensor.backward

    def spy(self, *args, **kwargs):
        optimized.append(self.item())
        return backward(self, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "backward", spy)
    result = train(model, data, cfg, progress=False)
    monkeypatch.undo()
    assert [e["step"] for e in result.log] == [1, 2, 3, 4] and len(optimized) == 4
    for step, (entry, total) in enumerate(zip(result.log, optimized, strict=True)):
        # each term large enough that a wrong weight shows (rel 1e-5 of a total near 1)
        assert min(entry[k] for k in ("cycle_u", "cycle_v", "bounds", "consistency")) > 1e-5
        expected = (entry["head"] + 2.0 * (entry["cycle_u"] + entry["cycle_v"])
                    + 3.0 * entry["bounds"] + 0.5 * entry["consistency"])
        assert total == pytest.approx(expected, rel=1e-5), entry
        assert entry["lr"] == pytest.approx(cfg.learning_rate(step))
        assert entry["rollout"] == [2, 3, 4, 4][step] == cfg.rollout_length(step)


def test_consistency_weight_reaches_the_objective_and_the_curve_is_recorded(data, tmp_path):
    cfg = quick_config(consistency_weight=2.0, consistency_steps=2, eval_every=10)
    assert cfg.weight("consistency") == 2.0 and cfg.weight("head") == 1.0
    calls = []

    def evaluate(model):
        calls.append(model.training)
        return {"score": 1.0}

    result = train(tiny_model("koopman"), data, cfg, progress=False, evaluate=evaluate,
                   checkpoint=tmp_path / "c.ckpt")
    assert "consistency" in result.log[-1] and result.log[-1]["consistency"] > 0
    assert [p["step"] for p in result.curve] == [10, 20, 30] and calls == [False] * 3
    assert load_checkpoint(tmp_path / "c.ckpt")[1]["extra"]["curve"] == result.curve


def test_a_head_can_pick_any_data_columns_by_name(data):
    # the head (v, x) reverses the data's (x, v): the model's first head quantity is v
    model = train(tiny_model("koopman", head=("v", "x")), data, quick_config(steps=2),
                  progress=False).model
    v = data.head[..., 1].ravel()
    assert model.head_mean[0].item() == pytest.approx(v.mean(), rel=1e-5)
    with pytest.raises(ValueError, match=r"\['theta'\] not in the data's head"):
        train(tiny_model("koopman", head=("x", "theta")), data, quick_config(steps=2),
              progress=False)
    with pytest.raises(ValueError, match="observed_head=1"):
        train(tiny_model("koopman", head=("v", "x"), observed_head=1), data, quick_config(steps=2),
              progress=False)


def _nan_at(monkeypatch, steps: set[int]) -> None:
    """Make the sampler's draws at these steps (0-based calls) NaN batches."""
    sample, calls = WindowSampler.sample, []

    def poisoned(self, batch, n):
        drawn = sample(self, batch, n)
        calls.append(n)
        if len(calls) - 1 in steps:
            return Batch(torch.full_like(drawn.y_hist, math.nan), *drawn[1:])
        return drawn

    monkeypatch.setattr(WindowSampler, "sample", poisoned)


def test_a_nan_batch_is_skipped_and_the_learning_rate_halved_from_then_on(data, tmp_path,
                                                                          monkeypatch):
    _nan_at(monkeypatch, {5})
    cfg = quick_config(steps=12, log_every=1, checkpoint_every=0)
    result = train(tiny_model("koopman"), data, cfg, checkpoint=tmp_path / "n.ckpt",
                   progress=False)
    assert result.nonfinite_steps == 1
    assert [e["step"] for e in result.log] == [1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]
    for entry in result.log:  # the lr of step k (0-based) is entry["step"] - 1's
        step = entry["step"] - 1
        expected = cfg.learning_rate(step) * (0.5 if step > 5 else 1.0)
        assert entry["lr"] == pytest.approx(expected, rel=1e-12), entry
        assert math.isfinite(entry["head"])
    assert all(torch.isfinite(p).all() for p in result.model.parameters())
    extra = load_checkpoint(tmp_path / "n.ckpt")[1]["extra"]
    assert extra["nonfinite_steps"] == 1 and extra["lr_backoff"] == 0.5  # a resume keeps them


def test_nineteen_nan_steps_in_a_row_are_survived_and_twenty_stop_the_run(data, monkeypatch):
    run = range(3, 3 + _MAX_NONFINITE_IN_A_ROW - 1)  # steps 3..21: 19 in a row
    _nan_at(monkeypatch, set(run))
    result = train(tiny_model("koopman"), data, quick_config(steps=24, log_every=1), progress=False)
    assert _MAX_NONFINITE_IN_A_ROW == 20 and result.nonfinite_steps == 19
    last = result.log[-1]
    assert last["lr"] == pytest.approx(quick_config(steps=24).learning_rate(23) / 2 ** 19)
    monkeypatch.undo()
    _nan_at(monkeypatch, set(range(3, 100)))
    with pytest.raises(FloatingPointError, match="20 non-finite steps in a row up to step 22"):
        train(tiny_model("koopman"), data, quick_config(steps=40), progress=False)


def test_device_auto_is_the_cpu_without_a_gpu(data, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = quick_config(steps=3, device="auto")
    assert cfg.resolved_device() == "cpu"
    result = train(tiny_model("koopman"), data, cfg, progress=False)
    assert result.device == "cpu" and result.log[-1]["step"] == 3
    assert {p.device.type for p in result.model.parameters()} == {"cpu"}
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert cfg.resolved_device() == "cuda" and quick_config(device="cpu").resolved_device() == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_device_auto_trains_on_the_gpu_where_there_is_one(data):
    result = train(tiny_model("koopman"), data, quick_config(steps=3, device="auto"),
                   progress=False)
    assert result.device == "cuda" and result.nonfinite_steps == 0
    assert {p.device.type for p in result.model.parameters()} == {"cuda"}


def test_threads_apply_while_training_and_are_restored(data, monkeypatch):
    seen = []
    real = torch.nn.utils.clip_grad_norm_

    def spy(*args, **kwargs):  # called once per Adam step, inside the training loop
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy)
    before = torch.get_num_threads()
    want = 1 if before != 1 else 2
    train(tiny_model("koopman"), data, quick_config(steps=3, threads=want), progress=False)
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
