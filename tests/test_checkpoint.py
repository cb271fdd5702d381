"""Training checkpoints (ekm_lite.checkpoint): resume, load, fine-tune, and the files written
before the training options of the tuning record were retired."""

from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from problems import quick_config, tiny_double_well, tiny_model

from ekm_lite.checkpoint import _as_typed, load_checkpoint
from ekm_lite.train import TrainConfig, train


@pytest.fixture(scope="module")
def data():
    return tiny_double_well(n_steps=8_000, n_chains=4, seed=11)


def weights(model):
    return torch.cat([p.detach().flatten() for p in model.state_dict().values()])


#: The options the old TrainConfig had and this one has not, at the old defaults.
RETIRED_DEFAULTS = {"warmup_steps": 0, "polish_steps": 0, "polish_weight": 100.0,
                    "head_discount": 1.0, "average_decay": 0.0}


def _as_written_before_the_split(path: Path, **retired) -> None:
    """Rewrite a checkpoint with the key set the old trainer wrote: every old TrainConfig
    field (the retired ones at their defaults unless given), no backoff record in extra."""
    state = torch.load(path, weights_only=False)
    old_fields = ("steps", "batch", "lr", "lr_final", "warmup_steps", "rollout_start",
                  "rollout_end", "curriculum_frac", "cycle_weight", "bounds_weight",
                  "grad_clip", "seed", "device", "threads", "checkpoint_every", "log_every",
                  "polish_steps", "polish_weight", "consistency_weight", "consistency_steps",
                  "head_discount", "output_weight", "eval_every", "average_decay")
    values = {**state["train_config"], **RETIRED_DEFAULTS, **retired}
    state["train_config"] = {name: values[name] for name in old_fields}
    state["extra"] = {k: v for k, v in state["extra"].items()
                      if k not in ("lr_backoff", "nonfinite_steps")}
    torch.save(state, path)


def test_an_interrupted_run_resumes_to_the_same_model(data, tmp_path):
    config = quick_config(steps=20)
    whole = train(tiny_model("convex"), data, config, progress=False).model
    ckpt = tmp_path / "run.ckpt"
    train(tiny_model("convex"), data, config, checkpoint=ckpt, progress=False,
          stop_at=10)  # interrupted after 10 of 20 steps
    model, state = load_checkpoint(ckpt)
    assert state["step"] == 10 and not list(tmp_path.glob("*.tmp"))
    assert [e["step"] for e in state["log"]] == [10] and not model.training
    assert TrainConfig.from_dict(state["train_config"]) == config
    resumed = train(tiny_model("convex"), data, config, checkpoint=ckpt, progress=False).model
    assert torch.equal(weights(whole), weights(resumed))
    assert torch.equal(weights(load_checkpoint(ckpt)[0]), weights(resumed))


def test_resume_refuses_another_model(data, tmp_path):
    ckpt = tmp_path / "run.ckpt"
    train(tiny_model("koopman"), data, quick_config(steps=10), checkpoint=ckpt, progress=False)
    with pytest.raises(ValueError, match="holds another model"):
        train(tiny_model("convex"), data, quick_config(), checkpoint=ckpt, progress=False)


def test_load_checkpoint_says_what_a_file_is_not(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "none.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.ckpt")
    torch.save({"kind": "koopman", "model": {}}, tmp_path / "other.ckpt")
    with pytest.raises(ValueError, match=r"not an ekm_lite training checkpoint \(missing "
                                         r"\['model_config', 'train_config', 'step', 'extra'\]"):
        load_checkpoint(tmp_path / "other.ckpt")


def test_a_checkpoint_written_before_the_split_loads_and_resumes(data, tmp_path):
    whole = train(tiny_model("koopman"), data, quick_config(), progress=False).model
    ckpt = tmp_path / "old.ckpt"
    train(tiny_model("koopman"), data, quick_config(), checkpoint=ckpt, progress=False, stop_at=20)
    _as_written_before_the_split(ckpt)
    assert "warmup_steps" in torch.load(ckpt, weights_only=False)["train_config"]
    model, state = load_checkpoint(ckpt)
    assert not set(RETIRED_DEFAULTS) & set(state["train_config"])  # dropped on reading
    assert TrainConfig.from_dict(state["train_config"]) == quick_config()
    assert state["step"] == 20
    resumed = train(tiny_model("koopman"), data, quick_config(), checkpoint=ckpt, progress=False)
    assert torch.equal(weights(resumed.model), weights(whole))  # as if never interrupted
    assert resumed.nonfinite_steps == 0


@pytest.mark.parametrize("retired", [{"warmup_steps": 100}, {"polish_steps": 5},
                                     {"head_discount": 0.9}])
def test_an_old_checkpoint_that_used_a_retired_option_is_refused(data, tmp_path, retired):
    ckpt = tmp_path / "old.ckpt"
    train(tiny_model("koopman"), data, quick_config(steps=10), checkpoint=ckpt, progress=False)
    _as_written_before_the_split(ckpt, **retired)
    (name, value), = retired.items()
    message = f"trained with {name}={value}, an option this version no longer has"
    with pytest.raises(ValueError, match=message):
        load_checkpoint(ckpt)
    with pytest.raises(ValueError, match=message):
        train(tiny_model("koopman"), data, quick_config(steps=20), checkpoint=ckpt, progress=False)


def test_an_old_averaged_checkpoint_delivers_its_average_and_cannot_be_resumed(data, tmp_path):
    ckpt = tmp_path / "averaged.ckpt"
    train(tiny_model("koopman"), data, quick_config(steps=10), checkpoint=ckpt, progress=False)
    _as_written_before_the_split(ckpt, average_decay=0.5)
    state = torch.load(ckpt, weights_only=False)
    average = {k: v + 1.0 if v.is_floating_point() else v for k, v in state["model"].items()}
    torch.save({**state, "averaged": average, "averaged_state": {"n_averaged": 10}}, ckpt)
    model, loaded = load_checkpoint(ckpt)
    assert torch.equal(weights(model), torch.cat([v.flatten() for v in average.values()]))
    assert loaded["optimizer"] is None and "averaged_state" not in loaded
    with pytest.raises(ValueError, match="cannot be resumed"):
        train(tiny_model("koopman"), data, quick_config(steps=20), checkpoint=ckpt, progress=False)


def test_init_starts_from_a_checkpoint_and_records_it(data, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # the record names the init as typed: ~/...
    first = tmp_path / "first.ckpt"
    trained = train(tiny_model("koopman"), data, quick_config(steps=20), checkpoint=first,
                    extra={"command": "stage one"}, progress=False).model
    second = tmp_path / "second.ckpt"
    tuned = train(tiny_model("koopman"), data, quick_config(steps=1, lr=1e-12), checkpoint=second,
                  init=first, progress=False).model  # lr ~ 0: the weights stay the init's
    torch.testing.assert_close(weights(tuned), weights(trained))
    recorded = load_checkpoint(second)[1]["extra"]["init"]
    assert recorded["command"] == "stage one" and recorded["step"] == 20
    assert recorded["checkpoint"] == "~/first.ckpt"
    assert TrainConfig.from_dict(recorded["train_config"]) == quick_config(steps=20)
    with pytest.raises(ValueError, match="holds another model"):
        train(tiny_model("convex"), data, quick_config(), init=first, progress=False)


def test_init_from_the_autoencoder_model_swaps_in_the_cubic_map(data, tmp_path):
    first = tmp_path / "autoencoder.ckpt"
    train(tiny_model("extended"), data, quick_config(steps=10), checkpoint=first, progress=False)
    old = load_checkpoint(first)[0]
    cubic = train(tiny_model("extended", control_map="bounded_cubic"), data, quick_config(steps=0),
                  init=first, progress=False, checkpoint=tmp_path / "cubic.ckpt")  # the swap alone
    recorded = load_checkpoint(tmp_path / "cubic.ckpt")[1]["extra"]["init"]
    assert recorded["bounded_map"]["kind"] == "bounded_cubic"
    assert recorded["bounded_map"]["fit_steps"] == 0 and recorded["bounded_map"]["scale"] >= 1.1
    torch.testing.assert_close(cubic.model.lift_net.state_dict(), old.lift_net.state_dict())
    torch.testing.assert_close(cubic.model.control_map.encoder.state_dict(),
                               old.control_map.encoder.state_dict())  # carried over, no fit
    with pytest.raises(ValueError, match="holds another model"):  # other sizes: refused
        train(tiny_model("extended", control_map="bounded_cubic", n_z=6), data, quick_config(),
              init=first, progress=False)


def test_as_typed_writes_the_home_directory_as_a_tilde(tmp_path, monkeypatch):
    home = tmp_path / "me"
    monkeypatch.setenv("HOME", str(home))
    assert Path.home() == home
    assert _as_typed(home / ".cache" / "x") == "~/.cache/x"
    assert _as_typed(f"{home}/.cache/ekm_lite/checkpoints") == "~/.cache/ekm_lite/checkpoints"
    assert _as_typed(home) == "~"
    assert _as_typed("~/already") == "~/already"
    for other in (tmp_path / "elsewhere" / "x", Path(f"{home}2") / "x", Path("/opt/x")):
        assert _as_typed(other) == str(other)  # not under the home directory: left alone
    assert _as_typed("relative/x") == "relative/x"


def test_a_config_stored_in_a_checkpoint_is_the_run_config(data, tmp_path):
    config = quick_config(steps=5, consistency_weight=0.5, consistency_steps=2)
    train(tiny_model("koopman"), data, config, checkpoint=tmp_path / "c.ckpt", progress=False)
    stored = load_checkpoint(tmp_path / "c.ckpt")[1]["train_config"]
    assert stored == asdict(config) and TrainConfig.from_dict(stored) == config
