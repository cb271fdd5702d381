"""ekm_lite: a small PyTorch library that rebuilds *Extended Koopman Models* (Spanbauer & Hunter).

Public surface:
    systems:   simulators (``systems.DoubleWell``).
    baselines: Carleman linearization, EDMD / EDMDc and their dictionaries, the oracle ceiling.
    data:      trajectory sets, (history, future) windows, the on-disk cache.
    metrics:   the valid prediction horizon and its statistics.
    evaluate:  held-out windows and horizon tables for any predictor.
"""

from ekm_lite import baselines, data, evaluate, metrics, systems
from ekm_lite.systems import DoubleWell

__version__ = "0.1.0"

__all__ = ["DoubleWell", "baselines", "data", "evaluate", "metrics", "systems", "__version__"]
