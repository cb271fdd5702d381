"""Training checkpoints: write one atomically, load one, resume from one, fine-tune from one.

A checkpoint is one ``torch.save``'d dict: the model's kind and config, its weights, the
optimizer and sampler state, the step, the training config, the log, JSON-able ``extra``
(the command, the learning curve, the stage a fine-tune started from) and the wall time.
Every read goes through one reader, which also accepts checkpoints of earlier versions whose
retired training options are at their defaults (:data:`_RETIRED`).

Example:
    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> from ekm_lite import DoubleWell, TrainConfig, train
    >>> data = DoubleWell().dataset(n_steps=2_000, n_chains=2, cache=False, progress=False)
    >>> path = Path(tempfile.mkdtemp()) / "run.ckpt"
    >>> _ = train("koopman", data, TrainConfig(steps=2, batch=4, rollout_start=2,
    ...           rollout_end=2), checkpoint=path, progress=False)
    >>> model, state = load_checkpoint(path)
    >>> model.kind, state["step"]
    ('koopman', 2)
"""

from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np
import torch

from ekm_lite.data import _atomic_write, _cache_dir
from ekm_lite.models import LiftedModel, _model_from_state

#: Retired training options and their defaults: a checkpoint that stored them at these values
#: loads (the weights averaged by such a run are the ones delivered).
_RETIRED = {"warmup_steps": 0, "polish_steps": 0, "polish_weight": 100.0, "head_discount": 1.0,
            "average_decay": 0.0}
_KEYS = ("kind", "model_config", "train_config", "model", "step", "extra")


def _read(path: str | Path, device: str = "cpu") -> dict:
    """The stored dict of a checkpoint, checked; retired options dropped (see module doc)."""
    path = Path(path).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:  # our own files: they hold numpy arrays and dicts beside the tensors
        state = torch.load(path, map_location=device, weights_only=False)
    except Exception as error:  # noqa: BLE001 - any unpickling failure is reported as such
        raise ValueError(f"{path} is not a readable checkpoint: {error}") from error
    missing = [k for k in _KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise ValueError(f"{path} is not an ekm_lite training checkpoint (missing {missing})")
    config = dict(state["train_config"])
    for name, default in _RETIRED.items():
        value = config.pop(name, default)
        if value != default and not (name == "average_decay" and "averaged" in state):
            raise ValueError(f"{path} was trained with {name}={value}, an option this version "
                             "no longer has; load it with the commit that wrote it")
    state["train_config"] = config
    if "averaged" in state:  # a weight average was what such a run delivered
        state["model"] = state.pop("averaged")
        state.pop("averaged_state", None)
        state["optimizer"] = None  # its moments belong to the raw weights: do not resume them
    return state


def load_checkpoint(path: str | Path) -> tuple[LiftedModel, dict]:
    """The model a training checkpoint holds (eval mode, CPU, float32) and the stored dict.

    Args:
        path: a checkpoint written by :func:`ekm_lite.train`.

    Returns:
        ``(model, state)``: ``state["step"]``, ``state["train_config"]``, ``state["log"]``
        and ``state["extra"]`` (the command, the learning curve) tell how it was made.

    Raises:
        FileNotFoundError: no file there.
        ValueError: the file is not a training checkpoint.
    """
    state = _read(path)
    return _model_from_state(state["kind"], state["model_config"], state["model"]).eval(), state


def _save_checkpoint(path: str | Path, model: LiftedModel, optimizer, step: int,
                    train_config: dict, generator: torch.Generator, log: list,
                    extra: dict | None = None, wall_time: float | None = None) -> None:
    """Everything needed to resume, written atomically (a temp file, then a rename)."""
    state = {
        "kind": model.kind, "model_config": model.config.to_dict(),
        "train_config": dict(train_config), "model": model.state_dict(),
        "optimizer": optimizer.state_dict(), "step": step, "generator": generator.get_state(),
        "log": log, "extra": extra or {}, "wall_time": wall_time,
    }
    _atomic_write(Path(path), lambda tmp: torch.save(state, tmp))


def _holds(state: dict, model: LiftedModel) -> bool:
    """Whether a checkpoint holds a model of this kind and config (fields added to the config
    after the checkpoint was written count with their defaults)."""
    if state["kind"] != model.kind:
        return False
    return type(model.config)(**state["model_config"]).to_dict() == model.config.to_dict()


def _resume(path: str | Path, model: LiftedModel, optimizer, generator: torch.Generator,
           device: str = "cpu") -> dict:
    """Load weights, optimizer and sampler state from ``path`` into the run; the stored dict.

    Raises:
        ValueError: the checkpoint holds another model.
    """
    state = _read(path, device)
    if state.get("optimizer") is None:
        raise ValueError(f"checkpoint {path} delivers averaged weights (a retired option): it "
                         "loads (load_checkpoint) but cannot be resumed")
    if not _holds(state, model):
        raise ValueError(f"checkpoint {path} holds another model ({state['kind']}, "
                         f"{state['model_config']}); delete it or use another checkpoint path")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"])
    return state


def _swaps_to_bounded(state: dict, model: LiftedModel) -> bool:
    """Whether ``state`` holds ``model`` but with the autoencoder map where it has the cubic."""
    if state["kind"] != "extended" or model.kind != "extended":
        return False
    wanted = model.config.to_dict()
    return (wanted["control_map"] == "bounded_cubic"
            and state["model_config"].get("control_map", "autoencoder") == "autoencoder"
            and {**wanted, "control_map": "autoencoder"}
            == type(model.config)(**state["model_config"]).to_dict())


def _load_init(model: LiftedModel, init: str | Path, data, seed: int) -> dict:
    """Start ``model`` from the weights of a converged run (fine-tuning); what to record of it.

    A checkpoint of the same Extended model with the paper's autoencoder map may start a model
    with the "bounded_cubic" map: the map is swapped first
    (``ekm_lite.models.bounding._bound_control_map``, its scale read on 200,000 lifted
    training histories), and the swap is recorded under "bounded_map".

    Raises:
        ValueError: the checkpoint holds another model.
    """
    first = _read(init)
    record = {}
    if _swaps_to_bounded(first, model):
        from ekm_lite.models.bounding import _bound_control_map

        old = _model_from_state(first["kind"], first["model_config"], first["model"])
        z = old.lift_histories(data, 200_000, np.random.default_rng(seed))  # (200000, n_z)
        bounded, record["bounded_map"] = _bound_control_map(old, z, seed=seed)
        model.load_state_dict(bounded.state_dict())
    elif _holds(first, model):
        model.load_state_dict(first["model"])
    else:
        raise ValueError(f"init checkpoint {init} holds another model ({first['kind']}, "
                         f"{first['model_config']})")
    return {"checkpoint": _as_typed(init), "step": first["step"],
            "wall_time": first.get("wall_time"), "command": first["extra"].get("command"),
            "train_config": first["train_config"], **record}


def _as_typed(path: str | Path) -> str:
    """A path as a user would type it: the home directory as ``~`` (cards stay portable)."""
    text, home = str(Path(path).expanduser()), str(Path.home())
    return "~" + text[len(home):] if text == home or text.startswith(home + "/") else text


def _earlier_stages(path: str | Path) -> list[dict]:
    """The runs a fine-tuned checkpoint started from, latest first (``extra["init"]``, then
    the init of that checkpoint, while its file is there): command, steps, wall time each."""
    stages, seen = [], set()
    init = _read(path)["extra"].get("init")
    while init and init["checkpoint"] not in seen:
        seen.add(init["checkpoint"])
        stages.append(init)
        previous = Path(init["checkpoint"]).expanduser()
        if not previous.exists():
            break
        extra = _read(previous)["extra"]
        if "earlier_stages" in extra:  # rebuilt from a card (_write_checkpoint)
            return stages + [s for s in extra["earlier_stages"] if s["checkpoint"] not in seen]
        init = extra.get("init")
    return stages


def _write_checkpoint(system: str, kind: str, path: str | Path | None = None) -> Path:
    """Write a shipped model as the training checkpoint its card's command wrote.

    Fine-tuning starts from a checkpoint (``ekm-lite train ... --init CHECKPOINT``); this one
    rebuilds it from the shipped weights where the original is gone (a new machine): the
    weights (float16 as shipped, loaded as float32), the configs, the command, steps and wall
    time, and the card's earlier stages. Its optimizer state is a fresh Adam's.

    Args:
        system, kind: the shipped model.
        path: where to write; default: where the card's command wrote it (its
            ``--checkpoint-dir``, else the cache's ``checkpoints`` folder).

    Returns:
        The path written (atomically).
    """
    from ekm_lite.pretrained import load_pretrained

    model = load_pretrained(system, kind)
    info = model.card
    if path is None:
        words = shlex.split(info["command"])
        folder = (Path(words[words.index("--checkpoint-dir") + 1]).expanduser()
                  if "--checkpoint-dir" in words else _cache_dir() / "checkpoints")
        path = folder / f"{system}_{info['kind']}.ckpt"  # a variant's file, as trained
    config = {k: v for k, v in info["train_config"].items() if k not in _RETIRED}
    extra = {"command": info["command"], "curve": info.get("learning_curve", []),
             "rebuilt_from_shipped": f"{system}_{kind}.pt ({info.get('storage', 'float16')})"}
    if info.get("init"):
        extra["init"] = info["init"]
        extra["earlier_stages"] = info.get("earlier_stages", [info["init"]])
    optimizer = torch.optim.Adam(model.parameters(), lr=config["lr"])
    _save_checkpoint(Path(path).expanduser(), model, optimizer, config["steps"], config,
                    torch.Generator().manual_seed(config["seed"]), [], extra,
                    info["wall_time_s"])
    return Path(path).expanduser()
