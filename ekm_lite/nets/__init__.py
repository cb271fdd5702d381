"""Torch building blocks; they know nothing about systems."""

from ekm_lite.nets.control_map import ControlMap
from ekm_lite.nets.cubic_map import CubicBoundedMap
from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP

__all__ = ["ICNN", "ControlMap", "CubicBoundedMap", "ResidualMLP"]
