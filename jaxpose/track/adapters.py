"""The tracking loop's seams to the other subsystems, in one place.

Model (jaxpose.fit.model), frame reader (jaxpose.vision.frames), front end
(jaxpose.vision.frontend), fitter (jaxpose.fit.pipeline). Each function here is the one call
the loop makes into that subsystem; what comes back is normalized to plain numpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxpose.errors import JaxposeError


def load_model(session, rig, keypoints=None, fit_config=None):
    """The animal model, the clicks it came from, and the detections' triangulation.

    With init.toml: measured on its clicks (``clicks.frame`` = its frame), no triangulation.
    Without, in a session of keypoints and no videos: measured on the detections of every frame
    (:func:`jaxpose.fit.model.model_from_keypoints`); clicks None, triangulated joints
    ``(frames, legs, J, 3)``. Neither: init.toml's missing-file error.
    """
    from jaxpose.fit.model import load_model as _load_model
    from jaxpose.fit.model import model_from_keypoints
    from jaxpose.io.init_file import read_init

    if session.init_toml.is_file() or keypoints is None or has_videos(session):
        # the image front end starts from the clicks (its reference marks)
        model = _load_model(session, rig)  # a missing init.toml is its JaxposeError
        return model, read_init(session.init_toml, session), None
    model, joints = model_from_keypoints(
        keypoints.points,
        keypoints.confidence,
        rig,
        tuple(session.animal.legs),
        threshold_px=_threshold_px(fit_config),
        file=session.root / "keypoints",
    )
    return model, None, joints


def _threshold_px(fit_config) -> float:
    """``[fit] keypoint_threshold_px`` (its default without a fit config)."""
    from jaxpose.fit.config import FitConfig

    return (fit_config or FitConfig()).keypoint_threshold_px


def first_pose(model, triangulated, frame: int) -> np.ndarray:
    """Where the fits start: the rest pose (the clicked frame's), or, from the detections,
    each leg's triangulation at ``frame`` or the nearest frame where it is consistent (a
    wrong start is not undone: the robust keypoint loss takes the right detections, far
    off, for outliers)."""
    from jaxpose.fit.model import consistent_legs, nearest_consistent

    rest = np.asarray(model.rest_joints, float)
    if triangulated is None:
        return rest
    good = consistent_legs(triangulated, model.lengths)
    return nearest_consistent(np.asarray(triangulated, float), good, frame, rest)


def has_videos(session) -> bool:
    """Whether the session has a videos/ folder (the image front end runs on it)."""
    return (session.root / "videos").is_dir()


class Frames:
    """The session's synchronized frames: ``n_frames``, ``read(t)`` -> (images, problems)."""

    def __init__(self, session):
        from jaxpose.vision.frames import FrameReader

        self._reader = FrameReader(session)
        self.n_frames = len(self._reader)

    def read(self, t: int) -> tuple[list, list[str]]:
        images = self._reader[t]
        return images, list(self._reader.problems.pop(t, []))

    def close(self) -> None:
        self._reader.close()


def open_frames(session) -> Frames:
    return Frames(session)


def make_frontend(session, rig, clicks, config, frames: Frames, saved=None):
    """The image front end, started from the init clicks, or from a finished chunk.

    ``saved``: ``(state, first_frame, last_frame, chunk_file)`` of the last finished chunk,
    ``state`` the arrays :func:`frontend_state` gave: the front end goes on after
    ``last_frame`` without reading a frame before it. A chunk saved without a state (an older
    run) is replayed from ``first_frame`` instead (the front end does not depend on the fits,
    so the replay is exact).
    """
    from jaxpose.vision.frontend import FrontEnd
    from jaxpose.vision.frontend_state import FrontEndState

    state, first_frame, last_frame, chunk_file = saved or ({}, 0, -1, None)
    if state:
        try:
            restored = FrontEndState.from_arrays(state)
        except KeyError as e:
            raise JaxposeError(
                f"the front-end state saved with the last finished chunk lacks {e}.",
                file=chunk_file,
                fix="Start the run afresh (--force).",
            ) from None
        if restored.last_frame != last_frame:
            raise JaxposeError(
                f"the front-end state saved with a chunk ending at frame {last_frame} is of "
                f"frame {restored.last_frame}.",
                file=chunk_file,
                fix="Start the run afresh (--force).",
            )
        return FrontEnd.from_state(restored, session, rig, config, init_clicks=clicks)
    frontend = FrontEnd(session, rig, config, init_clicks=clicks)
    if frontend.sil_config.method == "background":
        frontend.fit_backgrounds(frames._reader)
    for t in range(first_frame, last_frame + 1):
        frontend.process(t, frames.read(t)[0])
    return frontend


def make_fitter(model, rig, config):
    from jaxpose.fit.pipeline import FrameFitter

    return FrameFitter(model, rig, config)


def frame_data(obs, prev_joints, keypoints=None, prev_cov=None):
    """The fit's FrameData of one frame's observations, starting from ``prev_joints`` (with
    its covariance ``prev_cov`` ``(legs, J, 3, 3)``, or None).

    ``keypoints``: this frame's 2D detections ``(points (cams, legs, J, 2), conf (cams, legs,
    J))`` or None.
    """
    import jax

    from jaxpose.fit.data import from_observations

    if keypoints is None:
        data = from_observations(obs, prev_joints, prev_cov=prev_cov)
    else:
        data = from_observations(obs, prev_joints, keypoints[0], keypoints[1], prev_cov=prev_cov)
    # finish the copies now, so the fits' timings hold only the fits
    return jax.block_until_ready(data)


def load_keypoints(session, n_frames: int | None, rig=None):
    """The session's DeepLabCut/SLEAP detections (``keypoints/``), checked against the
    recording's frame count and the rig's image sizes, or None."""
    from jaxpose.io.keypoints import read_keypoints

    sizes = None if rig is None else tuple(tuple(int(v) for v in s) for s in rig.sizes)
    return read_keypoints(session, n_frames, sizes)


class BodySetup:
    """What the run needs for its body points: their triangulations, the model's rest roots
    and mean link length, the rig and the detections (for the reprojection errors)."""

    def __init__(self, observations, model, rig, keypoints):
        self.observations = observations
        self.rest_roots = np.asarray(model.rest_joints, float)[:, 0]
        self.link = float(np.mean(np.asarray(model.lengths, float)))
        self.rig = rig
        self.keypoints = keypoints


def load_body(session, rig, keypoints, model, fit_config=None) -> BodySetup | None:
    """The body points of ``[keypoints] body`` triangulated in every frame, or None when
    none are declared (or there are no keypoint files)."""
    from jaxpose.fit.body import triangulate_body

    if keypoints is None or not keypoints.body_names:
        return None
    obs = triangulate_body(
        keypoints.body_points,
        keypoints.body_confidence,
        rig,
        keypoints.body_names,
        threshold_px=_threshold_px(fit_config),
        file=session.root / "keypoints",
    )
    return BodySetup(obs, model, rig, keypoints)


def body_outputs(body: BodySetup, joints) -> tuple[np.ndarray, tuple[str, ...], dict[str, Any]]:
    """The body points of a finished run, carried by the fitted roots of ``joints``
    ``(frames, legs, J, 3)``: their places ``(frames, B, 3)``, their names, and report.json's
    ``body_points`` entry (each point's rest place, frames with a body pose, how often its
    triangulation was used, the median distance from it to the carried place (mm: how rigid
    the part is), and the median reprojection error (px) of the carried points against their
    detections (the median: a network's confident outliers, tens of px off, would dominate an
    RMS))."""
    from jaxpose.fit.body import carry_body_points, rest_body_points

    obs, roots = body.observations, np.asarray(joints, float)[:, :, 0]
    rest = rest_body_points(obs, body.rest_roots, roots)
    points, used = carry_body_points(obs, rest, body.rest_roots, roots, body.link)
    posed = np.all(np.isfinite(points), axis=-1)
    kp = body.keypoints
    dist = detection_distances(body.rig, points, kp.body_points, kp.body_confidence)
    gap = np.linalg.norm(points - obs.points, axis=-1)
    report: dict[str, Any] = {}
    for b, name in enumerate(obs.names):
        n_seen = int(np.isfinite(dist[:, :, b]).sum())
        report[name] = {
            "rest_mm": rest[b],
            "frames_posed": int(posed[:, b].sum()),
            "frames_used": int(used[:, b].sum()),
            "median_gap_mm": float(np.nanmedian(gap[:, b])) if used[:, b].any() else None,
            "reprojection_median_px": float(np.nanmedian(dist[:, :, b])) if n_seen else None,
        }
    return points, tuple(str(n) for n in obs.names), report


def track_keypoints(
    fitter, prev_joints, keypoints, a: int, b: int, size: int | None = None
) -> dict[str, np.ndarray]:
    """Fit frames ``a..b`` from the detections alone, in one compiled loop started from
    ``prev_joints``; returns ``joints`` ``(n, legs, J, 3)``, ``status``, ``steps``, ``cost``.

    ``size``: the loop's length (>= b - a; the frames past ``b`` are blank and dropped), so
    that every chunk of a run, the last one too, reuses one compiled loop.
    """
    import jax
    import jax.numpy as jnp

    from jaxpose.fit.data import make_frame_data

    n = b - a
    size = n if size is None else max(size, n)
    n_cams = keypoints.points.shape[1]
    prev = np.asarray(prev_joints, float)
    one = make_frame_data(prev, skeleton_dt=np.zeros((n_cams, 2, 2), np.float32))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (size, *x.shape)), one)
    points = np.full((size, *keypoints.points.shape[1:]), np.nan)
    conf = np.zeros((size, *keypoints.confidence.shape[1:]))
    points[:n], conf[:n] = keypoints.points[a:b], keypoints.confidence[a:b]
    res = fitter.track(_with_keypoints(batch, points, conf), follow_roots=True)
    return {
        "joints": np.asarray(res.joints, float)[:n],
        "status": np.asarray(res.status, np.int64)[:n],
        "steps": np.asarray(res.steps, np.int64)[:n],
        "cost": np.asarray(res.cost, float)[:n],
        "joints_cov": np.asarray(res.joints_cov, float)[:n],
    }


def _with_keypoints(batch, points, confidence):
    import equinox as eqx
    import jax.numpy as jnp

    return eqx.tree_at(
        lambda d: (d.keypoints_2d, d.keypoint_conf),
        batch,
        (jnp.asarray(points, float), jnp.asarray(confidence, float)),
    )


def detection_distances(rig, points, detections, confidence) -> np.ndarray:
    """Pixel distance of every detection used (confidence > 0) from the projection of its
    point: ``points`` ``(frames, *p, 3)`` (NaN = none), ``detections`` ``(frames, cams, *p,
    2)``, ``confidence`` ``(frames, cams, *p)``; ``(frames, cams, *p)``, NaN where either is
    missing."""
    import jax
    import jax.numpy as jnp

    from jaxpose.geometry.camera import project_rig

    pts = np.asarray(points, float)
    finite = np.all(np.isfinite(pts), axis=-1)
    uv = np.asarray(jax.jit(project_rig)(rig, jnp.asarray(np.where(finite[..., None], pts, 0))))
    uv = np.moveaxis(uv, 0, 1)  # frames, cams, *p, 2
    seen = (confidence > 0) & finite[:, None]
    dist = np.linalg.norm(uv - np.nan_to_num(detections), axis=-1)
    return np.where(seen, dist, np.nan)


def keypoint_residuals(rig, joints, keypoints, a: int, b: int):
    """Per frame and camera: the sum of squared reprojection errors (px²) of the fitted
    joints against the detections used, and their number."""
    dist = detection_distances(rig, joints, keypoints.points[a:b], keypoints.confidence[a:b])
    seen = np.isfinite(dist)
    sq = np.sum(np.where(seen, dist, 0.0) ** 2, axis=(2, 3))
    return sq, np.sum(seen, axis=(2, 3)).astype(np.int64)


def start_pose(fitter, prev_joints, obs) -> np.ndarray:
    """The pose a fit starts this frame from: its last one, except for the legs whose tip was
    found again after an occlusion (``obs.tip_reacquired``): their last pose may be far off,
    so they restart from the model's rest pose carried onto this frame's roots."""
    again = getattr(obs, "tip_reacquired", None)
    prev = np.asarray(prev_joints, float)
    if again is None or not np.any(again):
        return prev
    from jaxpose.fit.model import rest_pose_at

    rest = rest_pose_at(fitter.model, obs.roots)
    return np.where(np.asarray(again, bool)[:, None, None], rest, prev)


def start_cov(prev_cov, obs) -> np.ndarray:
    """The covariance of :func:`start_pose`'s pose: the last one's, except for the legs that
    restart from the rest pose (their previous pose no longer enters the fit: zeros)."""
    again = getattr(obs, "tip_reacquired", None)
    cov = np.asarray(prev_cov, float)
    if again is None or not np.any(again):
        return cov
    return np.where(np.asarray(again, bool)[:, None, None, None], 0.0, cov)


def with_prev(data, prev_joints, prev_cov=None):
    """The same FrameData with another start pose (and its covariance, where the data has
    one) (the big image arrays are shared)."""
    import equinox as eqx
    import jax.numpy as jnp

    data = eqx.tree_at(lambda d: d.prev_joints, data, jnp.asarray(prev_joints, float))
    if prev_cov is not None and data.prev_cov is not None:
        data = eqx.tree_at(lambda d: d.prev_cov, data, jnp.asarray(prev_cov, float))
    return data


def fit_data(fitter, data) -> dict[str, np.ndarray]:
    """Fit one frame. Returns numpy arrays (so the call has finished when it returns):
    ``joints`` (the final pose), ``joints_<method>`` for each method the fitter computed,
    ``status`` (legs,) int (0 = solved), ``steps`` (legs,) int, ``cost`` (legs,) float."""
    return normalize_result(fitter.fit(data))


def fit_frame(fitter, obs, prev_joints) -> dict[str, np.ndarray]:
    """:func:`frame_data` then :func:`fit_data`."""
    return fit_data(fitter, frame_data(obs, prev_joints))


def timing_fitters(model, rig, config) -> dict[str, Any]:
    """Fitters that stop after FABRIK and after the paper's correction, to time each method."""
    import dataclasses

    methods = config.per_frame_methods
    out = {}
    for i, m in enumerate(methods[:-1]):
        out[m] = make_fitter(model, rig, dataclasses.replace(config, methods=methods[: i + 1]))
    return out


def normalize_result(res: Any) -> dict[str, np.ndarray]:
    """A jaxpose.fit.pipeline.FitResult as numpy arrays."""
    out = {f"joints_{m}": np.asarray(v, float) for m, v in res.by_method.items()}
    out["joints"] = np.asarray(res.joints, float)
    legs = out["joints"].shape[0]
    out["status"] = np.asarray(getattr(res, "status", np.zeros(legs)), np.int64).reshape(legs)
    out["steps"] = np.asarray(getattr(res, "steps", np.zeros(legs)), np.int64).reshape(legs)
    out["cost"] = np.asarray(getattr(res, "cost", np.full(legs, np.nan)), float).reshape(legs)
    cov = getattr(res, "joints_cov", None)
    shape = (*out["joints"].shape, 3)
    out["joints_cov"] = np.full(shape, np.nan) if cov is None else np.asarray(cov, float)
    return out


def frontend_state(frontend) -> dict[str, np.ndarray]:
    """What the front end carries from frame to frame (flat arrays), saved with each chunk."""
    return frontend.state().to_arrays()


def close_frontend(frontend) -> None:
    close = getattr(frontend, "close", None)
    if close is not None:
        close()
