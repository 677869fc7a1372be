"""The renderer's numpy cameras honour a fisheye lens and a skew as the camera core does."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxpose.geometry import make_camera, project_rig
from jaxpose.synth.rays import cameras_from_arrays, pixel_rays
from jaxpose.synth.rig import rig_arrays


def _rig():
    """A fisheye camera with skew and a pinhole one on a small 96x72 image (f 60 and 90 px)."""
    return make_camera(
        [[0.1, -0.2, 0.05], [-0.1, 0.3, 0.0]],
        [[5.0, -3.0, 400.0], [-8.0, 2.0, 420.0]],
        [[60.0, 60.5], [90.0, 89.0]],
        [[47.2, 35.8], [48.0, 36.1]],
        [[0.04, -0.02, 0.008, -0.003, 0.0], [-0.2, 0.05, 1e-3, -1e-3, 0.0]],
        names=("fish", "pin"),
        sizes=((96, 72), (96, 72)),
        skew=[0.8, 0.0],
        fisheye=[True, False],
    )


def test_renderer_cameras_project_and_cast_rays_through_the_lens():
    rig = _rig()
    cams = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    assert [c.fisheye for c in cams] == [True, False] and cams[0].skew == 0.8
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 80
    core = np.asarray(project_rig(rig, jnp.asarray(pts)))
    for c, cam in enumerate(cams):
        np.testing.assert_allclose(cam.project(pts), core[c], atol=1e-8)
        # normalized coordinates of the projections are the points' own x/z, y/z
        cam_pts = pts @ cam.rotation.T + cam.tvec
        xy = cam_pts[:, :2] / cam_pts[:, 2:]
        # (the pinhole one keeps OpenCV's default 5 fixed-point steps: 1e-6)
        np.testing.assert_allclose(cam.normalized(core[c]), xy, atol=1e-9 if cam.fisheye else 1e-6)
    # every pixel's ray, followed 300 mm out, projects back onto that pixel's centre
    for c, cam in enumerate(cams):
        rays = pixel_rays(cam, 1).reshape(-1, 3).astype(float)
        world = cam.position + 300.0 * rays
        w, h = cam.size
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 2)
        back = np.asarray(project_rig(rig, jnp.asarray(world)))[c]
        # the map is exact at its spline nodes (6 px apart) and splined between them: on this
        # tiny wide lens (f 60 px) the spline is off by ~5e-3 px, a real camera's far less
        assert np.max(np.abs(back - grid)) < 0.01
