"""The artificial-emotion slot: plug-in models that turn learning transitions into the agent's emotion.

Shipped models register themselves on import: `rolls` (Rolls' reinforcer theory) and `tdrl` (TD error
and value). See docs/emotion.md.
"""

from rig.emotion.feedback import NEUTRAL, Feedback, feedback
from rig.emotion.model import Emotion, EmotionModel, IntensityModel
from rig.emotion.registry import ENTRY_POINT_GROUP, create_model, known_models, model_parameters, register, unregister
from rig.emotion.rolls import RollsModel
from rig.emotion.tdrl import TDRLModel
from rig.emotion.transition import Transition

__all__ = [
    "ENTRY_POINT_GROUP",
    "NEUTRAL",
    "Emotion",
    "EmotionModel",
    "Feedback",
    "IntensityModel",
    "RollsModel",
    "TDRLModel",
    "Transition",
    "create_model",
    "feedback",
    "known_models",
    "model_parameters",
    "register",
    "unregister",
]
