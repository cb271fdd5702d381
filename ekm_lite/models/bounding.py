"""Give a trained Extended Koopman model a control map that is bounded by construction.

The paper's control map (an encoder and a decoder trained to be inverse and in range) holds its
bounds only approximately, and a map bounded by construction trained from scratch reaches far
shorter horizons. A trained encoder is, for the double well, close to affine in u at every
state, v = a(z) + b(z) u, with offsets that leave the box. :func:`bound_control_map` keeps such
a model's lift and dynamics and swaps its map:

1. the scale S = ``margin`` x the largest ``|h_z(u)|`` over observed states and valid controls;
2. the dynamics read v / S instead of v: the columns of the ICNN's input weights that multiply
   v are multiplied by S, so g_new(z, v / S) = g_old(z, v) exactly, and convexity is kept (a
   linear change of variables);
3. the new map stands in for ``h_z(u) / S``:

   - ``kind="bounded_cubic"`` (:class:`~ekm_lite.nets.CubicBoundedMap`): the old encoder is
     copied into the new map's, with gain 1 / S, so the new map is the cubic in u through the
     old map's values at u = -1, 0, 1/2 and 1. Nothing is fitted; the map changes only by the
     old encoder's departure from a cubic (at most 1.6e-4 of the bound for the double-well
     model of the first training chain, whose median horizon at eps 0.1 went from 94 to 92.5
     on the first 300 held-out windows and from 98 to 98.5 on all 1,000, with no fine-tune;
     the shipped model is such a swap of a cheaper chain's model, 107 -> 106 on all 1,000);
   - ``kind="bounded"`` (:class:`~ekm_lite.nets.BoundedControlMap`): a new network is fitted
     to it (mean squared error at random valid controls). The fit misses by a few thousandths
     of the bound, RMS, and that costs most of the shipped model's horizon, so the swap is the
     start of a long fine-tune with the multi-step loss.

Bounds and invertibility then hold for every z. ``ekm-lite train ... --set
control_map=bounded_cubic --init CHECKPOINT`` (or ``bounded``), where the checkpoint holds the
autoencoder model, swaps the map and fine-tunes (chapter 4 and ``book/data/double_well_ab.json``
tell what each reached).
"""

from __future__ import annotations

import copy
import time

import torch

from ekm_lite.models import ExtendedConfig, ExtendedKoopmanModel
from ekm_lite.models.extended import CONTROL_MAPS

BOUNDED_KINDS = tuple(k for k in CONTROL_MAPS if k != "autoencoder")  # what it can put in


def _v_columns(model: ExtendedKoopmanModel) -> list[torch.nn.Linear]:
    """The ICNN's input layers: each one reads [z, v]."""
    icnn = model.dynamics.icnn
    return [*icnn.W, icnn.W_out]


def bound_control_map(model: ExtendedKoopmanModel, z: torch.Tensor, steps: int = 15_000,
                      batch: int = 4096, lr: float = 2e-3, margin: float = 1.1, seed: int = 0,
                      kind: str = "bounded") -> tuple[ExtendedKoopmanModel, dict[str, float]]:
    """A copy of an autoencoder-mapped Extended model with a map bounded by construction.

    Args:
        model: an :class:`~ekm_lite.models.ExtendedKoopmanModel` with the "autoencoder"
            control map.
        z: lifted states (N, n_z): the scale S is read on them and, for ``kind="bounded"``,
            the new map is fitted on them (observed states, from the model's own lift of
            training histories).
        steps, batch, lr: Adam steps, states per step and peak learning rate (cosine decay)
            of the fit (``kind="bounded"`` only).
        margin: S is ``margin`` times the largest ``|h_z(u)|`` seen (at least 1).
        seed: seeds the new map's initialization and the fit's draws.
        kind: "bounded_cubic" (the old encoder carried over, nothing fitted) or "bounded" (a
            new map fitted).

    Returns:
        ``(new_model, record)``: the new model, float32 in eval mode, and a record of
        ``kind``, ``scale`` (S), the new map's RMS and worst error against the old one at the
        first 20,000 states of ``z`` (held out of the fit when ``z`` holds more than 40,000)
        in units of the old v (``fit_rms``, ``fit_max``), its fit steps and its wall time
        (``wall_s``).

    Raises:
        ValueError: not an Extended model with the autoencoder map, an unknown kind, or z of
            the wrong shape.

    Example:
        >>> from ekm_lite.models import make_model
        >>> old = make_model("extended", n_z=4, lift_width=8, lift_depth=1, icnn_width=8,
        ...                  map_width=8)
        >>> new, record = bound_control_map(old, torch.randn(64, 4), kind="bounded_cubic")
        >>> new.config.control_map, record["scale"] >= 1, record["fit_steps"]
        ('bounded_cubic', True, 0)
    """
    if not isinstance(model, ExtendedKoopmanModel) or model.config.control_map != "autoencoder":
        raise ValueError("bound_control_map needs an Extended model with the 'autoencoder' "
                         f"control map, got {type(model).__name__}")
    if kind not in BOUNDED_KINDS:
        raise ValueError(f"unknown kind {kind!r}; choose from {sorted(BOUNDED_KINDS)}")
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
                                                     "control_map": kind}))
    kept = {k: v for k, v in old.state_dict().items() if not k.startswith("control_map.")}
    new.load_state_dict(kept, strict=False)  # the new map keeps its fresh initialization
    with torch.no_grad():
        for layer in _v_columns(new):
            layer.weight[:, n_z:] *= scale  # g_new(z, v / S) = g_old(z, v)

    held = z[:20_000]  # the new map is judged on these; held out when there are enough states
    h = new.control_map
    if kind == "bounded_cubic":
        h.encoder.load_state_dict(old.control_map.encoder.state_dict())
        h.gain.fill_(1.0 / scale)
        steps = 0
    else:
        _fit(h, old.control_map, z[20_000:] if len(z) > 40_000 else z, scale, steps, batch, lr,
             draw, generator)
    with torch.no_grad():
        ub = draw(len(held))
        error = (h.encode(held, ub) * scale - old.control_map.encode(held, ub)).abs()
    record = {"kind": kind, "scale": scale, "fit_rms": float(error.pow(2).mean().sqrt()),
              "fit_max": float(error.max()), "fit_steps": steps,
              "wall_s": round(time.perf_counter() - began, 1)}
    return new.eval(), record


def _fit(h, target_map, z: torch.Tensor, scale: float, steps: int, batch: int, lr: float,
         draw, generator: torch.Generator) -> None:
    """Fit the map ``h`` to ``target_map.encode / scale`` on the states ``z`` (Adam, cosine)."""
    optimizer = torch.optim.Adam(h.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(steps, 1), lr * 1e-3)
    for _ in range(steps):
        zb = z[torch.randint(len(z), (batch,), generator=generator)]  # (batch, n_z)
        ub = draw(batch)  # (batch, n_u)
        with torch.no_grad():
            target = target_map.encode(zb, ub) / scale  # (batch, n_u)
        loss = (h.encode(zb, ub) - target).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
