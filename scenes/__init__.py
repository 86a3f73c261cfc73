"""proprioscope scenes: MuJoCo humanoids, pushes, impactors, ground truth and scenario runs.

Owns MuJoCo. Maps simulator data into the estimator's ``Measurement`` and scores the estimator
against the true contacts.
"""

from .bridge import ChannelNoise, NoiseConfig
from .controller import MotionConfig
from .impacts import Impact
from .pushes import Push
from .simulation import SimConfig, Simulation, Table
from .truth import GroundTruth, TrueContact

__all__ = [
    "ChannelNoise",
    "GroundTruth",
    "Impact",
    "MotionConfig",
    "NoiseConfig",
    "Push",
    "SimConfig",
    "Simulation",
    "Table",
    "TrueContact",
]
