"""The ``sequence`` method of a run: the anatomy from frames spread over the whole run, then
the run tracked again with it.

One frame cannot place a hidden root (its height and the coxa's length trade off); a sequence
can (:mod:`jaxpose.fit.sequence`). After the per-frame tracking has finished:

1. **Anatomy.** The front end is replayed (it does not depend on the fits, so the replay is
   exact) and the observations of ``[fit] sequence_frames`` frames spread evenly over the
   tracked range are kept; the sequence solve estimates every leg's link lengths and its
   root's offset in the body frame from them jointly with their poses, started from the
   per-frame fit's. Saved as ``chunks/sequence/anatomy.npz``.
2. **Tracking again.** The run is tracked once more, chunk by chunk, with the estimated
   anatomy: each frame's roots moved by the offsets (turned with the body), the fit's links
   the estimated ones. These chunks are saved under ``chunks/sequence/`` like the first
   pass's (with the front end's state), so a killed run resumes after the last one; their
   poses are the ``sequence`` method's.

Memory: the anatomy frames' images (two distance maps a camera, float32: about 16 MB a frame
for 6 cameras of 659x494 px); the second pass holds one frame at a time.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.geometry.align import umeyama
from jaxpose.io.atomic import save_npz
from jaxpose.record.chunks import stage_dir
from jaxpose.track import adapters

STAGE = "sequence"
TRACKING_METHODS = ("fabrik", "joint")
"""What the second pass runs per frame: FABRIK's start, then the joint solve."""


def anatomy_path(run_dir: Path) -> Path:
    return stage_dir(run_dir, STAGE) / "anatomy.npz"


def anatomy_frames(start: int, end: int, count: int) -> np.ndarray:
    """``count`` frames spread evenly over ``start..end-1`` (fewer when the run is shorter)."""
    return np.unique(np.round(np.linspace(start, end - 1, min(count, end - start))).astype(int))


def shift_roots(rest_roots: np.ndarray, roots: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """This frame's roots moved by the anatomy's offsets (body frame: turned as the roots
    turned since the rest pose; with fewer than three known roots, not turned)."""
    roots = np.asarray(roots, float)
    ok = np.all(np.isfinite(roots), axis=-1)
    rot = np.eye(3)
    if ok.sum() >= 3:
        rot = umeyama(rest_roots[ok], roots[ok], with_scale=False).rotation
    return roots + np.asarray(offsets, float) @ rot.T


def model_with_anatomy(model, lengths, offsets, cov=None):
    """The model with the estimated link lengths, its rest roots moved by the offsets, and
    (``cov``: the solve's ``anatomy_cov``) the anatomy's covariance, which the fit's joint
    covariances then inherit instead of the clicks'."""
    import equinox as eqx
    import jax.numpy as jnp

    rest = jnp.asarray(model.rest_joints).at[:, 0].add(jnp.asarray(offsets, float))
    cov = None if cov is None else jnp.asarray(cov, float)
    return eqx.tree_at(
        lambda m: (m.lengths, m.rest_joints, m.anchor_cov),
        model,
        (jnp.asarray(lengths, float), rest, cov),
        is_leaf=lambda x: x is None,
    )


class ShiftedRoots:
    """A front end whose observations carry the anatomy's roots (everything else as is)."""

    def __init__(self, frontend, rest_roots: np.ndarray, offsets: np.ndarray):
        self.frontend = frontend
        self.rest_roots = np.asarray(rest_roots, float)
        self.offsets = np.asarray(offsets, float)

    def process(self, t: int, images):
        obs = self.frontend.process(t, images)
        roots = shift_roots(self.rest_roots, obs.roots, self.offsets)
        return dataclasses.replace(obs, roots=roots)

    def state(self):
        return self.frontend.state()

    def close(self) -> None:
        adapters.close_frontend(self.frontend)


def _usable(joints: np.ndarray, model, roots: np.ndarray) -> np.ndarray:
    """The per-frame fit's pose, a lost leg replaced by the rest pose on this frame's roots."""
    from jaxpose.fit.model import rest_pose_at

    ok = np.all(np.isfinite(joints), axis=(-1, -2))
    if ok.all():
        return joints
    return np.where(ok[:, None, None], joints, rest_pose_at(model, roots))


def collect_frames(frontend, reader, frames: np.ndarray, start: int, joints, keypoints, model):
    """Replay the front end from ``start`` and keep the FrameData of ``frames`` (a leading
    frame axis), each started from the per-frame fit's pose ``joints[t]`` (which is also the
    sequence solve's start, returned second)."""
    import jax
    import jax.numpy as jnp

    wanted = set(int(t) for t in frames)
    datas, starts = [], []
    for t in range(start, int(frames.max()) + 1):
        obs = frontend.process(t, reader.read(t)[0])
        if t not in wanted:
            continue
        pose = _usable(np.asarray(joints[t], float), model, obs.roots)
        kp = None if keypoints is None else (keypoints.points[t], keypoints.confidence[t])
        datas.append(adapters.frame_data(obs, pose, kp))
        starts.append(pose)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *datas)
    return batch, np.stack(starts)


def estimate_anatomy(model, rig, fit_config, batch, joints0) -> dict[str, np.ndarray]:
    """The sequence solve on the collected frames (the run's loss as
    :func:`jaxpose.fit.sequence.sequence_loss` takes it); the anatomy and the solve's
    figures."""
    import equinox as eqx
    import jax.numpy as jnp

    from jaxpose.fit.sequence import fit_sequence, sequence_loss

    solve = eqx.filter_jit(fit_sequence)
    seq = solve(
        model,
        rig,
        sequence_loss(fit_config),
        batch,
        jnp.asarray(joints0, float),
        prior_weight=fit_config.sequence_prior,
        max_steps=fit_config.sequence_max_steps,
        lengths=fit_config.sequence_lengths,
        roots=fit_config.sequence_roots,
    )
    out = {
        "lengths": np.asarray(seq.anatomy.lengths, float),
        "root_offsets": np.asarray(seq.anatomy.root_offsets, float),
        "anatomy_cov": np.asarray(seq.anatomy_cov, float),
        "prior_cov": np.asarray(seq.prior_cov, float),
        "body_axes": np.asarray(seq.body_axes, float),
        "clicked_lengths": np.asarray(model.lengths, float),
        "status": np.asarray(seq.solve.status, np.int64),
        "steps": np.asarray(seq.solve.steps, np.int64),
        "cost": np.asarray(seq.solve.cost, float),
        "initial_cost": np.asarray(seq.solve.initial_cost, float),
    }
    if not all(np.all(np.isfinite(out[k])) for k in ("lengths", "root_offsets", "anatomy_cov")):
        raise JaxposeError(
            "the sequence solve gave a non-finite anatomy "
            f"(status {int(out['status'])}, {int(out['steps'])} steps).",
            fix="Look at the per-frame fit's report (its frames are the solve's start); "
            "[fit] sequence_prior higher keeps the anatomy nearer the clicks'.",
        )
    return out


def ensure_anatomy(run_dir, session, rig, clicks, cfg, model, bounds, joints, keypoints, show):
    """The run's anatomy: read from ``chunks/sequence/anatomy.npz``, or estimated (replaying
    the front end) and saved there."""
    path = anatomy_path(run_dir)
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    start, end = bounds[0][0], bounds[-1][1]
    frames = anatomy_frames(start, end, cfg.fit.sequence_frames)
    t0 = time.perf_counter()
    reader = adapters.open_frames(session)
    try:
        frontend = adapters.make_frontend(session, rig, clicks, cfg.frontend, reader, None)
        try:
            if show:
                print(f"sequence: replaying the front end for {len(frames)} anatomy frames")
            batch, joints0 = collect_frames(
                frontend, reader, frames, start, joints, keypoints, model
            )
        finally:
            adapters.close_frontend(frontend)
    finally:
        reader.close()
    t1 = time.perf_counter()
    out = estimate_anatomy(model, rig, cfg.fit, batch, joints0)
    out["frames"] = frames
    out["time_collect_s"] = np.asarray(t1 - t0)
    out["time_solve_s"] = np.asarray(time.perf_counter() - t1)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, **out)
    return out


HEIGHT_SHARE_NOTE = 0.1
"""Below this share of the roots' height information from the frames (on every leg), the
report says that the roots' heights are the clicks'."""


def _root_sd(anatomy: dict[str, np.ndarray], leg: int, shares: np.ndarray | None) -> dict:
    """The root's standard deviation per world axis (mm) after the solve, where saved; with
    the prior's saved too (anatomy.npz since the frames' share was written), its standard
    deviation along the body's axes before and after, and the frames' share of each entry's
    information (``shares``: :func:`jaxpose.fit.sequence.frames_share`'s, every leg's)."""
    cov = anatomy.get("anatomy_cov")
    if cov is None:
        return {}
    out = {"root_sd_mm": [float(x) for x in np.sqrt(np.diag(cov[leg, :3, :3]))]}
    if shares is not None:
        axes, prior = anatomy["body_axes"], anatomy["prior_cov"]

        def body_sd(c):
            return [float(x) for x in np.sqrt(np.diag(axes.T @ c[leg, :3, :3] @ axes))]

        share = shares[leg]
        out["root_sd_body_mm"] = body_sd(cov)
        out["root_sd_clicks_body_mm"] = body_sd(prior)
        out["frames_share"] = {
            "root_horizontal": [float(x) for x in share[:2]],
            "root_height": float(share[2]),
            "lengths": [float(x) for x in share[3:]],
        }
    return out


def _shares(anatomy: dict[str, np.ndarray]) -> np.ndarray:
    from jaxpose.fit.sequence import frames_share

    share = frames_share(anatomy["prior_cov"], anatomy["anatomy_cov"], anatomy["body_axes"])
    return np.asarray(share, float)


def height_note(anatomy: dict[str, np.ndarray]) -> str | None:
    """What a report says where the frames placed no root's height (every leg's share below
    :data:`HEIGHT_SHARE_NOTE`), else None."""
    if "prior_cov" not in anatomy:
        return None
    share = _shares(anatomy)[:, 2]
    if share.max() >= HEIGHT_SHARE_NOTE:
        return None
    up = anatomy["body_axes"][:, 2]
    sd = np.sqrt(np.einsum("i,lij,j->l", up, anatomy["anatomy_cov"][:, :3, :3], up))
    return (
        f"the frames gave {span(share, '.0%')} of what is known of the roots' heights, so "
        f"the heights are the clicks' (sd {span(sd, '.2f')} mm), as where each coxa swings "
        "about an axis near the body's up axis, which says nothing of where along it the root "
        "sits; only better clicks of the roots improve them."
    )


def span(values: np.ndarray, fmt: str) -> str:
    """``"lo-hi"`` of the values as ``fmt`` writes them (one value where they agree)."""
    lo, hi = format(values.min(), fmt), format(values.max(), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def anatomy_report(anatomy: dict[str, np.ndarray], legs) -> dict:
    """report.json's ``sequence`` entry: the solve, per leg the root offset, its standard
    deviations and the frames' share of its information (:func:`_root_sd`) and the length
    changes (mm), and ``note`` where the frames placed no root's height (:func:`height_note`)."""
    from jaxpose.track.summary import _status_name

    off = anatomy["root_offsets"]
    dl = anatomy["lengths"] - anatomy["clicked_lengths"]
    shares = _shares(anatomy) if "prior_cov" in anatomy else None
    out = {
        "frames": [int(t) for t in anatomy["frames"]],
        "status": _status_name(int(anatomy["status"])),
        "steps": int(anatomy["steps"]),
        "cost": float(anatomy["cost"]),
        "initial_cost": float(anatomy["initial_cost"]),
        "time_collect_s": float(anatomy["time_collect_s"]),
        "time_solve_s": float(anatomy["time_solve_s"]),
        "per_leg": {
            leg: {
                "root_offset_mm": [float(x) for x in off[i]],
                "root_offset_norm_mm": float(np.linalg.norm(off[i])),
                **_root_sd(anatomy, i, shares),
                "length_change_mm": [float(x) for x in dl[i]],
            }
            for i, leg in enumerate(legs)
        },
    }
    note = height_note(anatomy)
    if note:
        out["note"] = note
    return out
