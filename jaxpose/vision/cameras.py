"""The front end's numpy view of a rig: the geometry core's NumPy twin, under its old name.

Everything lives in :mod:`jaxpose.geometry.numpy_twin` (one home for the geometry); this
module only keeps the front end's imports short.
"""

from jaxpose.geometry.numpy_twin import RigArrays, epipolar_distances, triangulate_views

__all__ = ["RigArrays", "epipolar_distances", "triangulate_views"]
