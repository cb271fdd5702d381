"""Give a trained Extended Koopman model a control map that is bounded by construction.

The paper's control map (an encoder and a decoder trained to be inverse and in range) holds its
bounds only approximately, and a map bounded by construction trained from scratch
(:class:`ekm_lite.nets.BoundedControlMap`) reaches far shorter horizons. A trained encoder is,
for the double well, close to affine in u at every state, v = a(z) + b(z) u, with offsets that
leave the box. :func:`bound_control_map` keeps such a model's lift and dynamics and swaps its map:

1. the scale S = ``margin`` x the largest ``|h_z(u)|`` over observed states and valid controls;
2. the dynamics read v / S instead of v: the columns of the ICNN's input weights that multiply
   v are multiplied by S, so g_new(z, v / S) = g_old(z, v) exactly, and convexity is kept (a
   linear change of variables);
3. a :class:`~ekm_lite.nets.BoundedControlMap` is fitted to ``h_z(u) / S`` on those states
   (mean squared error at random valid controls).

Bounds and invertibility then hold for every z; what changes is the fit error. Horizons are
sensitive to it (a few thousandths of the bound, RMS, cost the shipped double-well model most of
its horizon), so the swap is the start of a fine-tune with the multi-step loss, not a finished
model: ``ekm-lite train ... --set control_map=bounded --init CHECKPOINT``, where the checkpoint
holds the autoencoder model (chapter 4 and ``book/data/double_well_ab.json`` tell what it
reached).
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


def bound_control_map(model: ExtendedKoopmanModel, z: torch.Tensor, steps: int = 15_000,
                      batch: int = 4096, lr: float = 2e-3, margin: float = 1.1, seed: int = 0
                      ) -> tuple[ExtendedKoopmanModel, dict[str, float]]:
    """A copy of an autoencoder-mapped Extended model with a map bounded by construction.

    Args:
        model: an :class:`~ekm_lite.models.ExtendedKoopmanModel` with the "autoencoder"
            control map.
        z: lifted states (N, n_z) the new map is fitted on (observed states, from the model's
            own lift of training histories).
        steps, batch, lr: Adam steps, states per step and peak learning rate (cosine decay)
            of the fit.
        margin: S is ``margin`` times the largest ``|h_z(u)|`` seen (at least 1).
        seed: seeds the new map's initialization and the fit's draws.

    Returns:
        ``(new_model, record)``: the new model, float32 in eval mode, and a record of
        ``scale`` (S), the fit's RMS and worst error at the first 20,000 states of ``z`` (held
        out of the fit when ``z`` holds more than 40,000) in units of the old v (``fit_rms``,
        ``fit_max``), its steps and its wall time (``wall_s``).

    Raises:
        ValueError: not an Extended model with the autoencoder map, or z of the wrong shape.

    Example:
        >>> from ekm_lite.models import make_model
        >>> old = make_model("extended", n_z=4, lift_width=8, lift_depth=1, icnn_width=8,
        ...                  map_width=8)
        >>> new, record = bound_control_map(old, torch.randn(64, 4), steps=10, batch=16)
        >>> new.config.control_map, record["scale"] >= 1
        ('bounded', True)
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
                                                     "control_map": "bounded"}))
    kept = {k: v for k, v in old.state_dict().items() if not k.startswith("control_map.")}
    new.load_state_dict(kept, strict=False)  # the new map keeps its fresh initialization
    with torch.no_grad():
        for layer in _v_columns(new):
            layer.weight[:, n_z:] *= scale  # g_new(z, v / S) = g_old(z, v)

    held = z[:20_000]  # the fit is judged on these; held out when there are enough states
    fit = z[20_000:] if len(z) > 40_000 else z
    h = new.control_map
    optimizer = torch.optim.Adam(h.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(steps, 1), lr * 1e-3)
    for _ in range(steps):
        zb = fit[torch.randint(len(fit), (batch,), generator=generator)]  # (batch, n_z)
        ub = draw(batch)  # (batch, n_u)
        with torch.no_grad():
            target = old.control_map.encode(zb, ub) / scale  # (batch, n_u)
        loss = (h.encode(zb, ub) - target).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
    with torch.no_grad():
        ub = draw(len(held))
        error = (h.encode(held, ub) * scale - old.control_map.encode(held, ub)).abs()
    record = {"scale": scale, "fit_rms": float(error.pow(2).mean().sqrt()),
              "fit_max": float(error.max()), "fit_steps": steps,
              "wall_s": round(time.perf_counter() - began, 1)}
    return new.eval(), record
