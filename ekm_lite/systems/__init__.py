"""Simulators. They know nothing about learning."""

from ekm_lite.systems.double_well import DoubleWell

__all__ = ["DoubleWell"]
