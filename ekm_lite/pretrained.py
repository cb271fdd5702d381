"""Shipped weights: name -> model, each with a JSON card that says how it was made.

A checkpoint ``<system>_<kind>.pt`` holds the weights (float16 on disk, float32 when loaded);
``<system>_<kind>.json`` beside it is the card: the model and training configs, seeds, the data
parameters, the exact command that trained it, wall time and hardware, and the horizons it
reached on held-out windows (per window, so a test can recompute a subset exactly).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import torch

from ekm_lite.data import atomic_write
from ekm_lite.models import LiftedModel, model_from_state
from ekm_lite.tables import markdown_table

PRETRAINED_DIR = Path(__file__).parent / "pretrained"
#: A label for each shipped kind, the order the tables list them in. A kind is a model class
#: ("koopman", "convex", "extended") or a variant of one: "extended_autoencoder" is the double
#: well's Extended model with the paper's autoencoder map, the model "extended" was made from
#: by swapping its map for one bounded by construction (chapter 4).
LABELS = {"koopman": "traditional Koopman (deep lifting, linear dynamics)",
          "convex": "Convex Koopman (ICNN dynamics)",
          "extended": "Extended Koopman (ICNN + control map)",
          "extended_autoencoder": "Extended Koopman, the paper's autoencoder map"}


def _split(stem: str) -> tuple[str, str]:
    """'<system>_<kind>' -> (system, kind), the longest kind of :data:`LABELS` that ends it."""
    for kind in sorted(LABELS, key=len, reverse=True):
        if stem.endswith("_" + kind):
            return stem[: -len(kind) - 1], kind
    return tuple(stem.rsplit("_", 1))


def available() -> list[tuple[str, str]]:
    """The (system, kind) pairs that ship with the package."""
    return sorted(_split(p.stem) for p in PRETRAINED_DIR.glob("*.json"))


def card(system: str, kind: str) -> dict:
    """The JSON card of a shipped model."""
    path = PRETRAINED_DIR / f"{system}_{kind}.json"
    if not path.exists():
        names = ", ".join(f"{s}/{k}" for s, k in available()) or "none"
        raise ValueError(f"no pretrained model {system!r}/{kind!r}; available: {names}")
    return json.loads(path.read_text())


def shipped(system: str) -> list[str]:
    """The kinds shipped for ``system``, in the order of :data:`LABELS`."""
    kinds = {k for s, k in available() if s == system}
    return [kind for kind in LABELS if kind in kinds]


def adam_steps(info: dict) -> int:
    """All Adam steps behind a card's model: its last run's and those of the runs it started
    from (``earlier_stages``, written when a run is started with ``--init``)."""
    return info["train_config"]["steps"] + sum(s["step"] for s in info.get("earlier_stages", []))


def training_table(system: str) -> str:
    """A markdown table of how each shipped model of ``system`` was trained (from its card).

    A model trained in stages (``--init``) shows the Adam steps and the wall time of all its
    stages, and the rollout curriculum of the last one.
    """
    rows = []
    for kind in shipped(system):
        info = card(system, kind)
        t = info["train_config"]
        stages = 1 + len(info.get("earlier_stages", []))
        # a card whose earlier stages lack a clock has no total: say the time is the last stage's
        minutes = (f"{info['wall_time_total_s'] / 60:.0f} min" if "wall_time_total_s" in info
                   else f"{info['wall_time_s'] / 60:.0f} min"
                   + (" (last stage)" if stages > 1 else ""))
        rows.append([LABELS[kind], f"{info['data']['n_steps']:,}",
                     f"{adam_steps(info):,}" + (f" in {stages} stages" if stages > 1 else ""),
                     f"{t['rollout_start']} -> {t['rollout_end']}", minutes, info["hardware"]])
    return markdown_table(["shipped model", "training data (steps)", "Adam steps",
                           "rollout curriculum", "training wall time", "hardware"], rows)


def load_pretrained(system: str, kind: str) -> LiftedModel:
    """A shipped model, ready to use (eval mode, CPU, float32).

    Args:
        system: "double_well", "double_well_control" (the control models of chapter 7) or
            "quadruped" (chapter 6); :func:`available` lists what ships.
        kind: "koopman", "convex" or "extended", or a variant (:data:`LABELS`).

    Raises:
        ValueError: no such model (the message lists what exists).

    Example:
        >>> model = load_pretrained("double_well", "extended")  # doctest: +SKIP
        >>> model.predict(y_hist, u_hist, u_future)             # doctest: +SKIP
    """
    info = card(system, kind)
    return load_file(PRETRAINED_DIR / f"{system}_{kind}.pt", info)


def load_file(path: Path, info: dict) -> LiftedModel:
    """Build the card's model and load weights from ``path`` (eval mode, CPU, float32)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    return model_from_state(info["kind"], info["model_config"], state).eval()


def as_stored(model: LiftedModel) -> LiftedModel:
    """A copy of ``model`` with its weights rounded to float16, as :func:`load_pretrained` gives
    them back (measure this one, so the card describes the shipped weights)."""
    stored = copy.deepcopy(model).eval()
    with torch.no_grad():
        for tensor in stored.state_dict().values():
            if tensor.is_floating_point():
                tensor.copy_(tensor.half().float())
    return stored


def export(model: LiftedModel, path: Path, info: dict, half: bool = True) -> None:
    """Write weights (float16 if ``half``) and the card beside them, each atomically."""
    path = Path(path)
    state = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu()
             for k, v in model.state_dict().items()}
    atomic_write(path, lambda tmp: torch.save(state, tmp))
    info = {**info, "kind": model.kind, "model_config": model.config.to_dict(),
            "storage": "float16" if half else "float32"}
    atomic_write(path.with_suffix(".json"),
                 lambda tmp: tmp.write_text(json.dumps(info, indent=1) + "\n"))


def write_checkpoint(system: str, kind: str, path: Path | None = None) -> Path:
    """Write a shipped model as the training checkpoint its card's command wrote.

    Fine-tuning starts from a checkpoint (``ekm-lite train ... --init CHECKPOINT``); this one
    rebuilds it from the shipped weights where the original is gone (a new machine): the
    weights (float16, as shipped, loaded as float32), the model and training configs, the
    command, steps and wall time, and the card's earlier stages, so that a card of a fine-tune
    still lists every stage. Its optimizer state is a fresh Adam's.

    Args:
        system, kind: the shipped model (:func:`available`).
        path: where to write; default: where the card's command wrote it, the
            ``--checkpoint-dir`` of the command (the cache's ``checkpoints`` folder without
            one), ``<system>_<model class>.ckpt``.

    Returns:
        The path written (atomically).
    """
    import shlex

    from ekm_lite.data import cache_dir
    from ekm_lite.train import TrainConfig, save_checkpoint

    info = card(system, kind)
    if path is None:
        words = shlex.split(info["command"])
        folder = (Path(words[words.index("--checkpoint-dir") + 1]).expanduser()
                  if "--checkpoint-dir" in words else cache_dir() / "checkpoints")
        path = folder / f"{system}_{info['kind']}.ckpt"  # a variant's file, as trained
    model = load_pretrained(system, kind)
    train_config = TrainConfig(**info["train_config"])
    extra = {"command": info["command"], "curve": info.get("learning_curve", []),
             "rebuilt_from_shipped": f"{system}_{kind}.pt ({info.get('storage', 'float16')})"}
    if info.get("init"):
        extra["init"] = info["init"]
        extra["earlier_stages"] = info.get("earlier_stages", [info["init"]])
    optimizer = torch.optim.Adam(model.parameters(), lr=train_config.lr)
    save_checkpoint(Path(path), model, optimizer, train_config.total_steps, train_config,
                    torch.Generator().manual_seed(train_config.seed), [], extra,
                    info["wall_time_s"])
    return Path(path)
