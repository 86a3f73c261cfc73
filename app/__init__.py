"""proprioscope browser app: click a live MuJoCo humanoid, watch the estimator find the contact.

Composes `scenes` (simulation) and `estimator` (detection, isolation, identification); holds no
physics or estimation math of its own.
"""

from app.backend import BackendConfig
from app.interaction import PushCommand, PushSettings, click_push, drag_force
from app.simloop import Frame, SimLoop

__all__ = [
    "BackendConfig",
    "Frame",
    "PushCommand",
    "PushSettings",
    "SimLoop",
    "click_push",
    "drag_force",
]
