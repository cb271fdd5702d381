"""Simulators. They know nothing about learning.

``Quadruped`` needs pybullet, which is imported only when a quadruped is simulated.
"""

from ekm_lite.systems.double_well import DoubleWell
from ekm_lite.systems.quadruped import Quadruped

__all__ = ["DoubleWell", "Quadruped"]
