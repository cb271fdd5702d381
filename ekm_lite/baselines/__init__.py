"""Baselines the paper compares against: Carleman linearization and EDMD / EDMDc, plus the
physical ceilings (the true simulator from an imperfect state: the double well's velocity, the
quadruped's joint angles) and the hold-last floor.

EDMD's dictionaries compose with ``+`` (``Identity() + Polynomial(3)``); a dictionary of your
own subclasses :class:`~ekm_lite.baselines.dictionaries.Dictionary`.
"""

from ekm_lite.baselines.carleman import CarlemanDoubleWell
from ekm_lite.baselines.dictionaries import RBF, Identity, Polynomial, TimeDelay
from ekm_lite.baselines.edmd import EDMDc
from ekm_lite.baselines.hold import HoldLast
from ekm_lite.baselines.oracle import OracleDoubleWell
from ekm_lite.baselines.quadruped_oracle import OracleQuadruped

__all__ = ["RBF", "CarlemanDoubleWell", "EDMDc", "HoldLast", "Identity", "OracleDoubleWell",
           "OracleQuadruped", "Polynomial", "TimeDelay"]
