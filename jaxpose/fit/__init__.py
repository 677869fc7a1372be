"""Fitting: the animal model, FABRIK, the paper's correction, loss terms and the LM solve.

Entry point for the tracking loop: :class:`jaxpose.fit.pipeline.FrameFitter` with a
:class:`jaxpose.fit.data.FrameData` per frame.
"""

from jaxpose.fit.config import FitConfig, parse_fit_config
from jaxpose.fit.data import FrameData, from_observations, make_frame_data
from jaxpose.fit.model import AnimalModel, load_model, model_from_clicks, model_from_joints
from jaxpose.fit.pipeline import FitResult, FrameFitter
from jaxpose.fit.solve import STATUS_NAMES

__all__ = [
    "STATUS_NAMES",
    "AnimalModel",
    "FitConfig",
    "FitResult",
    "FrameData",
    "FrameFitter",
    "from_observations",
    "load_model",
    "make_frame_data",
    "model_from_clicks",
    "model_from_joints",
    "parse_fit_config",
]
