"""Camera model, rotations and triangulation: the pure geometric core."""

from jaxpose.geometry.camera import (
    Camera,
    camera_center,
    depth,
    distort,
    intrinsic_matrix,
    make_camera,
    project,
    project_rig,
    projection_matrix,
    rotation_matrix,
    stack_cameras,
    undistort_normalized,
    undistort_points,
    world_to_camera,
)
from jaxpose.geometry.rotation import compose, invert, rodrigues, rotation_to_rvec
from jaxpose.geometry.triangulate import (
    reprojection_errors,
    triangulate,
    triangulate_dlt,
    triangulation_spread,
)

__all__ = [
    "Camera",
    "camera_center",
    "compose",
    "depth",
    "distort",
    "intrinsic_matrix",
    "invert",
    "make_camera",
    "project",
    "project_rig",
    "projection_matrix",
    "reprojection_errors",
    "rodrigues",
    "rotation_matrix",
    "rotation_to_rvec",
    "stack_cameras",
    "triangulate",
    "triangulate_dlt",
    "triangulation_spread",
    "undistort_normalized",
    "undistort_points",
    "world_to_camera",
]
