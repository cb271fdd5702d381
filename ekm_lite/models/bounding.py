"""Give a trained Extended Koopman model a control map that is bounded by construction.

The paper's control map (an encoder and a decoder trained to be inverse and in range) holds its
bounds only approximately. A trained encoder is, for the double well, close to affine in u at
every state, v = a(z) + b(z) u, with offsets that leave the box. :func:`_bound_control_map`
keeps such a model's lift and dynamics and swaps its map for a
:class:`~ekm_lite.nets.CubicBoundedMap`:

1. the scale S = ``margin`` x the largest ``|h_z(u)|`` over observed states and valid controls;
2. the dynamics read v / S instead of v: the columns of the ICNN's input weights that multiply
   v are multiplied by S, so g_new(z, v / S) = g_old(z, v) exactly, and convexity is kept (a
   linear change of variables);
3. the old encoder is copied into the new map's, with gain 1 / S, so the new map is the cubic
   in u through the old map's values at u = -1, 0, 1/2 and 1. Nothing is fitted; the map
   changes only by the old encoder's departure from a cubic.

Bounds and invertibility then hold for every z. ``ekm-lite train ... --set
control_map=bounded_cubic --init CHECKPOINT``, where the checkpoint holds the autoencoder
model, swaps the map (and fine-tunes, with ``--steps`` > 0).
"""
from __future__ import annotations

import copy
import time

import torch

from ekm_lite.models import ExtendedConfig, ExtendedKoopmanModel


def _v_columns(model: ExtendedKoopmanModel) -> list[torch.nn.Linear]:
    """The ICNN's input layers: each one reads [z, v]."""
    icnn = model.dynamics.icnn
    return [*icnn.W, icnn.W_out]


def _bound_control_map(model: ExtendedKoopmanModel, z: torch.Tensor, margin: float = 1.1,
                      seed: int = 0) -> tuple[ExtendedKoopmanModel, dict[str, float]]:
    """A copy of an autoencoder-mapped Extended model with a map bounded by construction.

    Args:
        model: an :class:`~ekm_lite.models.extended.ExtendedKoopmanModel` with the "autoencoder"
            control map.
        z: lifted states (N, n_z): the scale S is read on them (observed states, from the
            model's own lift of training histories).
        margin: S is ``margin`` times the largest ``|h_z(u)|`` seen (at least 1).
        seed: seeds the random controls S is read at, and the new map's initialization.

    Returns:
        ``(new_model, record)``: the new model, float32 in eval mode, and a record of
        ``kind``, ``scale`` (S), the new map's RMS and worst error against the old one at the
        first 20,000 states of ``z`` in units of the old v (``fit_rms``, ``fit_max``),
        ``fit_steps`` (0: nothing is fitted) and its wall time (``wall_s``).

    Raises:
        ValueError: not an Extended model with the autoencoder map, or z of the wrong shape.

    Example:
        >>> from ekm_lite.models import make_model
        >>> old = make_model("extended", n_z=4, lift_width=8, lift_depth=1, icnn_width=8,
        ...                  map_width=8)
        >>> new, record = _bound_control_map(old, torch.randn(64, 4))
        >>> new.config.control_map, record["scale"] >= 1, record["fit_steps"]
        ('bounded_cubic', True, 0)
    """
    if not isinstance(model, ExtendedKoopmanModel) or model.config.control_map != "autoencoder":
        raise ValueError("bound_control_map needs an Extended model with the 'autoencoder' "
                         f"control map, got {type(model).__name__}")
    n_z, n_u = model.config.n_z, model.config.n_u
    if z.ndim != 2 or z.shape[1] != n_z:
        raise ValueError(f"z must be (N, n_z={n_z}), got {tuple(z.shape)}")
    began = time.perf_counter()
    old = copy.deepcopy(model).float().eval()  # the caller's model is left as it was
    generator = torch.Generator().manual_seed(seed)
    draw = lambda n: torch.rand(n, n_u, generator=generator) * 2 - 1  # noqa: E731
    with torch.no_grad():
        corners = torch.tensor([-1.0, 1.0]).expand(n_u, 2).T  # (2, n_u): the box's diagonal
        reach = max(old.control_map.encode(z, corners[i].expand(len(z), n_u)).abs().max()
                    for i in range(2))
        reach = max(float(reach), float(old.control_map.encode(z, draw(len(z))).abs().max()))
    scale = margin * max(1.0, reach)

    with torch.random.fork_rng():  # seeds the new map without touching the global generator
        torch.manual_seed(seed)
        new = ExtendedKoopmanModel(ExtendedConfig(**{**old.config.to_dict(),
                                                     "control_map": "bounded_cubic"}))
    kept = {k: v for k, v in old.state_dict().items() if not k.startswith("control_map.")}
    new.load_state_dict(kept, strict=False)  # the new map keeps its fresh initialization
    with torch.no_grad():
        for layer in _v_columns(new):
            layer.weight[:, n_z:] *= scale  # g_new(z, v / S) = g_old(z, v)

    held = z[:20_000]  # the new map is judged on these
    h = new.control_map
    h.encoder.load_state_dict(old.control_map.encoder.state_dict())
    h.gain.fill_(1.0 / scale)
    with torch.no_grad():
        ub = draw(len(held))
        error = (h.encode(held, ub) * scale - old.control_map.encode(held, ub)).abs()
    record = {"kind": "bounded_cubic", "scale": scale,
              "fit_rms": float(error.pow(2).mean().sqrt()),
              "fit_max": float(error.max()), "fit_steps": 0,
              "wall_s": round(time.perf_counter() - began, 1)}
    return new.eval(), record

