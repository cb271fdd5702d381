"""The Extended Koopman model: convex lifted dynamics of a state-dependent control transform."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ekm_lite.models.base import LiftedModel
from ekm_lite.models.convex import ConvexConfig, ConvexDynamics
from ekm_lite.nets.bounded_map import BoundedControlMap
from ekm_lite.nets.control_map import ControlMap
from ekm_lite.nets.cubic_map import CubicBoundedMap

CONTROL_MAPS = ("autoencoder", "bounded", "bounded_cubic")


@dataclass
class ExtendedConfig(ConvexConfig):
    """Sizes of :class:`ExtendedKoopmanModel`.

    Attributes:
        map_width, map_depth: encoder and decoder of the control map (the paper: 512, 2).
        bound_decoder: also keep h_z^{-1} of the v-box inside the control box (h_z a bijection
            of the box onto itself); False lets the image of the controls shift with z (see
            :mod:`ekm_lite.nets.control_map`). Used by the "autoencoder" map only.
        control_map: "autoencoder" (the paper's: encoder and decoder trained to be inverse
            and in range), "bounded" (:mod:`ekm_lite.nets.bounded_map`: exactly invertible
            and inside the box by construction) or "bounded_cubic"
            (:mod:`ekm_lite.nets.cubic_map`: the same guarantees, cubic in each control and
            read off an encoder network, so a trained autoencoder model keeps its encoder).
    """

    map_width: int = 512
    map_depth: int = 2
    bound_decoder: bool = True
    control_map: str = "autoencoder"

    def __post_init__(self):
        super().__post_init__()
        if self.control_map not in CONTROL_MAPS:
            raise ValueError(f"unknown control_map {self.control_map!r}; choose from "
                             f"{sorted(CONTROL_MAPS)}")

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
        self.dynamics = ConvexDynamics(config.n_z, config.n_u, config.icnn_width,
                                       config.icnn_depth, config.activation)
        if config.control_map == "bounded":
            self.control_map = BoundedControlMap(config.n_z, config.n_u, config.map_width,
                                                 config.map_depth)
        elif config.control_map == "bounded_cubic":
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
