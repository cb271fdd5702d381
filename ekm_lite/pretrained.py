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

from ekm_lite.data import _atomic_write
from ekm_lite.models import LiftedModel, _model_from_state
from ekm_lite.tables import markdown_table

_PRETRAINED_DIR = Path(__file__).parent / "pretrained"
#: A label for each shipped kind, the order the tables list them in. A kind is a model class
#: ("koopman", "convex", "extended") or a variant of one: "extended_autoencoder" is the double
#: well's Extended model with the paper's autoencoder map, the model "extended" was made from
#: by swapping its map for one bounded by construction (chapter 4).
_LABELS = {"koopman": "traditional Koopman (deep lifting, linear dynamics)",
          "convex": "Convex Koopman (ICNN dynamics)",
          "extended": "Extended Koopman (ICNN + control map)",
          "extended_autoencoder": "Extended Koopman, the paper's autoencoder map"}


def _split(stem: str) -> tuple[str, str]:
    """'<system>_<kind>' -> (system, kind), the longest kind of :data:`_LABELS` that ends it."""
    for kind in sorted(_LABELS, key=len, reverse=True):
        if stem.endswith("_" + kind):
            return stem[: -len(kind) - 1], kind
    return tuple(stem.rsplit("_", 1))


def _available() -> list[tuple[str, str]]:
    """The (system, kind) pairs that ship with the package."""
    return sorted(_split(p.stem) for p in _PRETRAINED_DIR.glob("*.json"))


def _card(system: str, kind: str) -> dict:
    """The JSON card of a shipped model."""
    path = _PRETRAINED_DIR / f"{system}_{kind}.json"
    if not path.exists():
        names = ", ".join(f"{s}/{k}" for s, k in _available()) or "none"
        raise ValueError(f"no pretrained model {system!r}/{kind!r}; available: {names}")
    return json.loads(path.read_text())


def _shipped(system: str) -> list[str]:
    """The kinds shipped for ``system``, in the order of :data:`_LABELS`."""
    kinds = {k for s, k in _available() if s == system}
    return [kind for kind in _LABELS if kind in kinds]


def _adam_steps(info: dict) -> int:
    """All Adam steps behind a card's model: its last run's and those of the runs it started
    from (``earlier_stages``, written when a run is started with ``--init``)."""
    return info["train_config"]["steps"] + sum(s["step"] for s in info.get("earlier_stages", []))


def _training_table(system: str) -> str:
    """A markdown table of how each shipped model of ``system`` was trained (from its card).

    A model trained in stages (``--init``) shows the Adam steps and the wall time of all its
    stages, and the rollout curriculum of the last one.
    """
    rows = []
    for kind in _shipped(system):
        info = _card(system, kind)
        t = info["train_config"]
        stages = 1 + len(info.get("earlier_stages", []))
        # a card whose earlier stages lack a clock has no total: say the time is the last stage's
        minutes = (f"{info['wall_time_total_s'] / 60:.0f} min" if "wall_time_total_s" in info
                   else f"{info['wall_time_s'] / 60:.0f} min"
                   + (" (last stage)" if stages > 1 else ""))
        rows.append([_LABELS[kind], f"{info['data']['n_steps']:,}",
                     f"{_adam_steps(info):,}" + (f" in {stages} stages" if stages > 1 else ""),
                     f"{t['rollout_start']} -> {t['rollout_end']}", minutes, info["hardware"]])
    return markdown_table(["shipped model", "training data (steps)", "Adam steps",
                           "rollout curriculum", "training wall time", "hardware"], rows)


def load_pretrained(system: str, kind: str) -> LiftedModel:
    """A shipped model, ready to use (eval mode, CPU, float32).

    Args:
        system: "double_well", "double_well_control" (the control models of chapter 7) or
            "quadruped" (chapter 6); a wrong name lists what ships.
        kind: "koopman", "convex" or "extended", or a variant ("extended_autoencoder").

    Returns:
        The model; ``model.card`` is its JSON card (the command that trained it, its configs
        and seeds, the data, wall time and the horizons it reached on held-out windows).

    Raises:
        ValueError: no such model (the message lists what exists).

    Example:
        >>> model = load_pretrained("double_well", "extended")  # doctest: +SKIP
        >>> model.predict(y_hist, u_hist, u_future)             # doctest: +SKIP
    """
    info = _card(system, kind)
    model = _load_file(_PRETRAINED_DIR / f"{system}_{kind}.pt", info)
    model.card = info  # how it was made: the command, configs, seeds, data, horizons
    return model


def _load_file(path: Path, info: dict) -> LiftedModel:
    """Build the card's model and load weights from ``path`` (eval mode, CPU, float32)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    return _model_from_state(info["kind"], info["model_config"], state).eval()


def _as_stored(model: LiftedModel) -> LiftedModel:
    """A copy of ``model`` with its weights rounded to float16, as :func:`load_pretrained` gives
    them back (measure this one, so the card describes the shipped weights)."""
    stored = copy.deepcopy(model).eval()
    with torch.no_grad():
        for tensor in stored.state_dict().values():
            if tensor.is_floating_point():
                tensor.copy_(tensor.half().float())
    return stored


def _export(model: LiftedModel, path: Path, info: dict, half: bool = True) -> None:
    """Write weights (float16 if ``half``) and the card beside them, each atomically."""
    path = Path(path)
    state = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu()
             for k, v in model.state_dict().items()}
    _atomic_write(path, lambda tmp: torch.save(state, tmp))
    info = {**info, "kind": model.kind, "model_config": model.config.to_dict(),
            "storage": "float16" if half else "float32"}
    _atomic_write(path.with_suffix(".json"),
                 lambda tmp: tmp.write_text(json.dumps(info, indent=1) + "\n"))

