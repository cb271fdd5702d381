"""ekm_lite: a small PyTorch library that rebuilds *Extended Koopman Models* (Spanbauer & Hunter).

Public surface::

    systems:    simulators (systems.DoubleWell).
    baselines:  Carleman linearization, EDMD / EDMDc and their dictionaries, the oracle ceiling.
    nets:       ResidualMLP, ICNN, ControlMap.
    models:     KoopmanModel, ConvexKoopmanModel, ExtendedKoopmanModel (make_model).
    train:      multi-step training with the curriculum, checkpoints and resume.
    load_pretrained: the shipped models, each with a JSON card.
    data, metrics, evaluate: windows and cache, the valid horizon, held-out evaluation.
"""

from ekm_lite import baselines, data, evaluate, metrics, models, nets, systems, train
from ekm_lite.models import make_model
from ekm_lite.pretrained import load_pretrained
from ekm_lite.systems import DoubleWell

#: The version of the package.
__version__ = "0.1.0"

__all__ = ["DoubleWell", "baselines", "data", "evaluate", "load_pretrained", "make_model",
           "metrics", "models", "nets", "systems", "train", "__version__"]
