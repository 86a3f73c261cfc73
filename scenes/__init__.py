"""proprioscope scenes: MuJoCo humanoids, pushes, impactors, ground truth and scenario runs.

Owns MuJoCo. Maps simulator data into the estimator's ``Measurement`` and scores the estimator
against the true contacts.
"""

from .bridge import ChannelNoise, NoiseConfig
from .controller import MotionConfig
from .impacts import Impact
from .pushes import Push
from .runner import format_report, run_scenario
from .scenario import Scenario, ScenarioError, load_scenario, shipped_scenarios
from .simulation import SimConfig, Simulation, Table
from .truth import GroundTruth, TrueContact

__all__ = [
    "ChannelNoise",
    "GroundTruth",
    "Impact",
    "MotionConfig",
    "NoiseConfig",
    "Push",
    "Scenario",
    "ScenarioError",
    "SimConfig",
    "Simulation",
    "Table",
    "TrueContact",
    "format_report",
    "load_scenario",
    "run_scenario",
    "shipped_scenarios",
]
