"""proprioscope estimator: collision detection, isolation and identification for humanoids.

A pure library on numpy + pinocchio (trimesh only reads meshes).
"""

from .errors import EstimatorError
from .geometry import CollisionModel, ConvexPiece
from .model import LAYOUTS, ROBOTS, FTSensor, FTSensorSpec, RobotModel, load_robot

__all__ = [
    "LAYOUTS",
    "ROBOTS",
    "CollisionModel",
    "ConvexPiece",
    "EstimatorError",
    "FTSensor",
    "FTSensorSpec",
    "RobotModel",
    "load_robot",
]
