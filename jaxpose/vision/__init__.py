"""The image front end: frames, silhouettes, DCE-pruned skeletons, distance maps, tips, roots.

``FrontEnd(session, rig, config, init_clicks).process(i, images)`` gives a frame's
``FrameObservations``; ``FrameReader(session)`` streams the synchronized images.
"""

from jaxpose.vision.config import (
    FrontendConfig,
    SilhouetteConfig,
    frontend_config,
    silhouette_config,
)
from jaxpose.vision.distance_maps import distance_maps
from jaxpose.vision.frames import FrameReader, frame_counts
from jaxpose.vision.frontend import FrontEnd
from jaxpose.vision.observations import FrameObservations

__all__ = [
    "FrameObservations",
    "FrameReader",
    "FrontEnd",
    "FrontendConfig",
    "SilhouetteConfig",
    "distance_maps",
    "frame_counts",
    "frontend_config",
    "silhouette_config",
]
