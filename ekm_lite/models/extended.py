"""The Extended Koopman model: convex lifted dynamics of a state-dependent control transform."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.models.convex import ConvexConfig, _ConvexDynamics
from ekm_lite.nets.control_map import ControlMap
from ekm_lite.nets.cubic_map import CubicBoundedMap

_CONTROL_MAPS = ("autoencoder", "bounded_cubic")


@dataclass
class ExtendedConfig(ConvexConfig):
    """Sizes of :class:`~ekm_lite.models.extended.ExtendedKoopmanModel`.

    Attributes:
        map_width, map_depth: encoder and decoder of the control map (the paper: 512, 2).
        bound_decoder: also keep h_z^{-1} of the v-box inside the control box (h_z a bijection
            of the box onto itself); False lets the image of the controls shift with z (see
            ``ekm_lite.nets.control_map``). Used by the "autoencoder" map only.
        control_map: "autoencoder" (the paper's: encoder and decoder trained to be inverse
            and in range) or "bounded_cubic" (:class:`~ekm_lite.nets.CubicBoundedMap`: exactly
            invertible and inside the box by construction, cubic in each control and read off
            an encoder network, so a trained autoencoder model keeps its encoder:
            ``ekm_lite.models.bounding``).
    """

    map_width: int = 512
    map_depth: int = 2
    bound_decoder: bool = True
    control_map: str = "autoencoder"

    def __post_init__(self):
        super().__post_init__()
        if self.control_map not in _CONTROL_MAPS:
            raise ValueError(f"unknown control_map {self.control_map!r}; choose from "
                             f"{sorted(_CONTROL_MAPS)}")

    @classmethod
    def paper(cls, **kw):
        """The paper's sizes: lifting 10 x 512, lifted 256, ICNN 2 x 256, control map 2 x 512."""
        return super().paper(**{"map_width": 512, "map_depth": 2, **kw})

    @classmethod
    def small(cls, **kw):
        """Trains in minutes on a laptop CPU (control map 2 x 64)."""
        return super().small(**{"map_width": 64, "map_depth": 2, **kw})


class ExtendedKoopmanModel(LiftedModel):
    """z' = g(z, h_z(u)): the paper's "Extended Koopman model".

    Spanbauer & Hunter (2020), "Extended Koopman Models": g is input convex and h_z is a
    bounded, approximately invertible transformation of the control parameterized by the lifted
    state. An optimizer works on v = h_z(u) and applies u = h_z^{-1}(v): ``control_map.encode``
    is h_z (every step of the model goes through it) and ``control_map.decode`` is h_z^{-1}
    (the model's own steps never call it; an optimizer maps its plan back with it). The box v
    lies in is the model's :attr:`v_bounds` ([-1, 1] in every coordinate), not an attribute of
    the control map; a map may reach only part of it for a given z (with
    ``bound_decoder=False``, or the maps bounded by construction, whose ``image(z)`` gives
    that part). ``dynamics(z, v)`` is convex in (z, v).
    """

    kind = "extended"

    def __init__(self, config: ExtendedConfig):
        super().__init__(config)
        self.dynamics = _ConvexDynamics(config.n_z, config.n_u, config.icnn_width,
                                       config.icnn_depth, config.activation)
        if config.control_map == "bounded_cubic":
            self.control_map = CubicBoundedMap(config.n_z, config.n_u, config.map_width,
                                               config.map_depth)
        else:
            self.control_map = ControlMap(config.n_z, config.n_u, config.map_width,
                                          config.map_depth, config.bound_decoder)

    @property
    def v_bounds(self) -> tuple[float, float]:
        """The box of transformed controls v = h_z(u), (low, high) for every coordinate
        (normalized units): the range the control map is trained or built to stay in."""
        return (-1.0, 1.0)

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.dynamics(z, self.control_map.encode(z, u))

    @torch.no_grad()
    def map_errors(self, data, n: int = 4096, seed: int = 0, per_state: int = 21
                   ) -> dict[str, float]:
        """Round-trip and bound errors of the control map, in % of the bound.

        Evaluated on the lifted states of ``n`` random observed histories of ``data``,
        ``per_state`` controls each: for one control, a grid over [-1, 1]; for several,
        uniform random points of the whole box [-1, 1]^n_u (not its diagonal). Returns the
        worst-case and RMS round-trip errors ``|h^-1(h(u)) - u|`` and ``|h(h^-1(v)) - v|``
        and the largest excursion of h(u) (and, for a bounded decoder, of h^-1(v)) outside
        [-1, 1]. The v side samples the whole v-box, or, for a map with a state-dependent
        image (``image(z)``), that image.
        """
        rng = np.random.default_rng(seed)
        n_u = self.config.n_u
        z = self.lift_histories(data, n, rng).to(self.y_mean.device)  # (n, n_z)
        if n_u == 1:
            unit = np.tile(np.linspace(-1, 1, per_state), n)[:, None]  # (n * per_state, 1)
        else:
            unit = rng.uniform(-1, 1, (n * per_state, n_u))
        unit = torch.as_tensor(unit, dtype=torch.float32, device=z.device)
        h = self.control_map
        zz = z.repeat_interleave(per_state, 0)  # (n * per_state, n_z)
        v = unit
        if hasattr(h, "image"):
            low, high = h.image(zz)
            v = low + (unit + 1) / 2 * (high - low)
        hu, hv = h.encode(zz, unit), h.decode(zz, v)
        err_u, err_v = (h.decode(zz, hu) - unit).abs(), (h.encode(zz, hv) - v).abs()
        out_u = torch.relu(hu.abs() - 1).max()
        # an unbounded decoder may leave the control box by design: only h(u) is checked then
        out_v = torch.relu(hv.abs() - 1).max() if h.bound_decoder else torch.zeros(())
        # normalized units: the bound is 1, so an error of 0.02 is 2% of the control bound
        return {"roundtrip_u_max_pct": 100 * float(err_u.max()),
                "roundtrip_u_rms_pct": 100 * float(err_u.pow(2).mean().sqrt()),
                "roundtrip_v_max_pct": 100 * float(err_v.max()),
                "roundtrip_v_rms_pct": 100 * float(err_v.pow(2).mean().sqrt()),
                "out_of_bounds_max_pct": 100 * float(torch.maximum(out_u, out_v))}
