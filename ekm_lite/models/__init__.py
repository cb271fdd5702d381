"""The three model classes behind one interface: lift, step, rollout, predict."""

from dataclasses import fields

from ekm_lite.models.base import LiftedModel, ModelConfig
from ekm_lite.models.convex import ConvexConfig, ConvexKoopmanModel
from ekm_lite.models.extended import ExtendedConfig, ExtendedKoopmanModel
from ekm_lite.models.koopman import KoopmanConfig, KoopmanModel

#: The kinds :func:`make_model` builds, each with its model class and its config class.
_MODELS = {"koopman": (KoopmanModel, KoopmanConfig), "convex": (ConvexKoopmanModel, ConvexConfig),
          "extended": (ExtendedKoopmanModel, ExtendedConfig)}


def make_model(kind: str, config: str | ModelConfig = "small", **overrides) -> LiftedModel:
    """Build a model by name: ``make_model("extended", "paper", n_y=40, n_u=12)``.

    Args:
        kind: "koopman", "convex" or "extended".
        config: "small", "paper" or a config object of the right class.
        overrides: config fields to change (with a named config).
    """
    if kind not in _MODELS:
        raise ValueError(f"unknown model {kind!r}; choose from {sorted(_MODELS)}")
    model_cls, config_cls = _MODELS[kind]
    if isinstance(config, str):
        if config not in ("small", "paper"):
            raise ValueError(f"unknown config {config!r}; choose 'small' or 'paper'")
        known = {f.name for f in fields(config_cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown {config_cls.__name__} fields {unknown}; known: "
                             f"{sorted(known)}")
        config = getattr(config_cls, config)(**overrides)
    elif not isinstance(config, config_cls):
        raise ValueError(f"a {kind} model needs a {config_cls.__name__}, got "
                         f"{type(config).__name__}")
    return model_cls(config)


def _model_from_state(kind: str, model_config: dict, state: dict | None = None) -> LiftedModel:
    """The model a checkpoint or a card describes, with its weights (the one step from stored
    numbers to a model, for training checkpoints and shipped weights alike).

    Args:
        kind: "koopman", "convex" or "extended".
        model_config: the config as ``config.to_dict()`` stored it; fields added to the config
            class since then take their defaults.
        state: a state dict (floating tensors of any precision are loaded as float32); None
            leaves the fresh initialization.
    """
    if kind not in _MODELS:
        raise ValueError(f"unknown model {kind!r}; choose from {sorted(_MODELS)}")
    _, config_cls = _MODELS[kind]
    model = make_model(kind, config_cls(**model_config))
    if state is not None:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v
                               for k, v in state.items()})
    return model


# The model classes (KoopmanModel, ConvexKoopmanModel, ExtendedKoopmanModel, on LiftedModel) are
# what make_model returns; they stay importable from here, but the surface is the configs.
__all__ = ["ConvexConfig", "ExtendedConfig", "KoopmanConfig", "make_model"]
