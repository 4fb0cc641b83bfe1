"""Neural modules: the ConvLSTM video predictor g_θ, the encoders q_ψ and E_φ, the context sources,
the TensorDict parts and the world model that composes them.

The planners live in :mod:`evf_rl.modules.planners` (imported on their own).
"""

from __future__ import annotations

from evf_rl.modules.context import ContextSource, ExperienceContext, OracleContext, properties_in_image_frame
from evf_rl.modules.convlstm import ConvLSTMCell
from evf_rl.modules.encoders import ExperienceEncoder, FrameEncoder
from evf_rl.modules.factory import make_world_model, two_stage_world_model, world_model_defaults
from evf_rl.modules.parts import ContextualPredictor, GeneratorStep, Posterior, Prior
from evf_rl.modules.sampling import explores
from evf_rl.modules.tracking import TrackingExperienceEncoder, object_track_features
from evf_rl.modules.video_predictor import VideoPredictor, scheduled_sampling_probability
from evf_rl.modules.world_model import EVFWorldModel

__all__ = [
    "ConvLSTMCell",
    "VideoPredictor",
    "scheduled_sampling_probability",
    "FrameEncoder",
    "ExperienceEncoder",
    "TrackingExperienceEncoder",
    "object_track_features",
    "ContextSource",
    "ExperienceContext",
    "OracleContext",
    "properties_in_image_frame",
    "Posterior",
    "Prior",
    "GeneratorStep",
    "ContextualPredictor",
    "EVFWorldModel",
    "explores",
    "make_world_model",
    "two_stage_world_model",
    "world_model_defaults",
]
