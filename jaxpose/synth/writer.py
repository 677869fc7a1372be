"""``jaxpose synth``: write a complete synthetic session with ground truth.

The layout is the data-set layout every command reads (session.toml, calibration/<cam>/NNNN.png,
videos/<cam>/NNNNNN.png, init.toml, truth/). The session is built in a scratch folder beside
``out`` and moved into place at the end, so an interrupted run leaves nothing partial.

``truth/joints.npz`` holds ``joints`` (frames, 8, 5, 3) and ``reference`` (frames, 2, 3) as
documented, plus ``contacts`` (frames, 8) stance flags, ``phase`` (frames, 8) stride phase,
``body_position`` / ``body_rotation`` (body→world), ``pedipalps`` (frames, 2, 4, 3),
``hidden`` (frames, 8) legs left out of every view, and per view (cameras first):
``joints_2d`` (cams, frames, 8, 5, 2) true projections, ``visible`` (cams, frames, 8, 5) from the
renderer's depth buffer (in the image, not occluded, leg not hidden, frame not blacked out),
``reference_2d`` / ``reference_visible``, ``silhouette_area`` (cams, frames) px.

``truth/boards.npz``: board→world ``rotation`` (instants, 3, 3) and ``translation``,
``corners_local`` (54, 3) and ``corners_world`` (instants, 54, 3) in board order (row-major,
x fastest), ``corners_2d`` (cams, instants, 54, 2) true projections, ``corners_in_view``
(cams, instants, 54), ``facing_cosine`` (cams, instants): cosine between the board normal
and the direction to the camera (negative: seen from the back; the default glass board shows
its pattern, mirrored, from both sides).

``truth/synth.toml``: the resolved generator config, seed and frame count; it also marks the
folder as a synthetic session, the only kind of non-empty folder this function overwrites.

init.toml is frame 0 "clicked by hand": the true projections plus ``noise.click_px`` noise in
the views where the depth buffer shows the joint; a joint that fewer than two views show is
clicked in the two views that show it best (as a person would guess an occluded joint).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import shutil
import tempfile
import warnings
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from jaxpose.config import to_dict
from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import save_npz, write_text
from jaxpose.io.init_file import InitClicks, write_init
from jaxpose.io.rigfile import write_rig
from jaxpose.io.session import parse_session
from jaxpose.synth import jobs
from jaxpose.synth.animal import hidden_legs, simulate_walk
from jaxpose.synth.boards import board_corners_local, corner_views, plan_board_poses
from jaxpose.synth.config import LEGS, SynthConfig, camera_names, load_config
from jaxpose.synth.rays import cameras_from_arrays
from jaxpose.synth.render_animal import leg_radii
from jaxpose.synth.rig import make_rig, rig_arrays

MARKER = "truth/synth.toml"
CHUNK = 25


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise JaxposeError("exists and is not a folder.", file=out, fix="Choose another OUT.")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).is_file():
        raise JaxposeError(
            "is not empty and is not a synthetic session; refusing to overwrite it.",
            file=out,
            fix="Choose a new or empty folder.",
        )
    parent = out.parent if out.parent != Path("") else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JaxposeError(f"cannot create the parent folder ({e}).", file=parent) from e
    if not os.access(parent, os.W_OK):
        raise JaxposeError("is not writable.", file=parent, fix="Choose a writable location.")


def session_dict(cfg: SynthConfig) -> dict[str, Any]:
    """The session.toml of a synthetic session."""
    cams = camera_names(cfg)
    return {
        "recording": {
            "fps": float(cfg.gait.fps),
            "cameras": list(cams),
            "root_cameras": list(cams[: cfg.rig.floor_cameras]),
        },
        "board": {
            "kind": "chessboard",
            "inner_corners": list(cfg.board.inner_corners),
            "square_mm": float(cfg.board.square_mm),
        },
        "animal": {"legs": list(LEGS), "joints_per_leg": 5, "reference_points": 2},
        "silhouette": {"method": "chroma"},
    }


def _run_jobs(scene: jobs.Scene, cfg: SynthConfig, n_frames: int) -> list[dict]:
    n_cams = len(scene.cameras)
    ss = cfg.render.supersample
    ray_tasks = [(c, s) for c in range(n_cams) for s in sorted({ss, 1})]
    video_tasks = [
        (c, list(range(a, min(a + CHUNK, n_frames))))
        for c in range(n_cams)
        for a in range(0, n_frames, CHUNK)
    ]
    n_inst = len(scene.board_rotation)
    board_tasks = [
        (c, list(range(a, min(a + 2 * CHUNK, n_inst))))
        for c in range(n_cams)
        for a in range(0, n_inst, 2 * CHUNK)
    ]
    if cfg.render.workers > 1:
        # spawned workers: they never touch JAX, and a fork of a process running JAX's threads
        # is unsafe. A caller's script without a __main__ guard cannot spawn: render here then.
        ctx = multiprocessing.get_context("spawn")
        try:
            with cf.ProcessPoolExecutor(
                cfg.render.workers,
                mp_context=ctx,
                initializer=jobs.init_worker,
                initargs=(scene,),
            ) as pool:
                list(pool.map(jobs.ray_job, *zip(*ray_tasks, strict=True)))
                video = [pool.submit(jobs.video_job, *t) for t in video_tasks]
                boards = [pool.submit(jobs.board_job, *t) for t in board_tasks]
                results = [f.result() for f in video]
                for f in boards:
                    f.result()
            return results
        except (BrokenProcessPool, RuntimeError) as e:
            warnings.warn(
                f"parallel rendering failed ({e}); rendering in this process instead. "
                "A script that calls write_synthetic_session needs an "
                "`if __name__ == '__main__':` guard for the worker processes.",
                RuntimeWarning,
                stacklevel=3,
            )
    jobs.init_worker(scene)  # rays are computed on first use, in memory
    results = [jobs.video_job(*t) for t in video_tasks]
    for t in board_tasks:
        jobs.board_job(*t)
    return results


def _gather(results: list[dict], n_cams: int, n_frames: int) -> dict[str, np.ndarray]:
    per_cam: dict[int, list[dict]] = {}
    chunks_per_cam = len(results) // n_cams
    for i, r in enumerate(results):
        per_cam.setdefault(i // chunks_per_cam, []).append(r)
    out: dict[str, np.ndarray] = {}
    for key in ("joints_2d", "visible", "reference_2d", "reference_visible", "area"):
        out[key] = np.stack([np.concatenate([r[key] for r in per_cam[c]]) for c in range(n_cams)])
    return out


def _init_clicks(
    vis: dict[str, np.ndarray], cfg: SynthConfig, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Frame 0 clicked by hand: true projections + click noise where visible.

    A joint that fewer than two views show (occluded nearly everywhere) is clicked where a
    person would guess it: in the views where it projects inside the image and is hidden least.
    With ``noise.hidden_click_px`` > 0 every hidden joint is also guessed, with that noise, in
    each view where it projects inside the image.
    """
    rng = np.random.default_rng([seed, 505])
    j2 = vis["joints_2d"][:, 0].copy()  # (cams, 8, 5, 2)
    jv = vis["visible"][:, 0].copy()
    r2 = vis["reference_2d"][:, 0].copy()
    rv = vis["reference_visible"][:, 0].copy()
    n_cams = j2.shape[0]
    sizes = np.array([cfg.rig.image_size] * n_cams)
    inside = np.all((j2 >= 0) & (j2 <= sizes[:, None, None] - 1), axis=-1)
    for leg in range(j2.shape[1]):
        for j in range(j2.shape[2]):
            if jv[:, leg, j].sum() < 2:
                order = np.argsort(-(inside[:, leg, j].astype(int) * 2 + jv[:, leg, j]))
                jv[order[:2], leg, j] = True
    for r in range(r2.shape[1]):
        if rv[:, r].sum() < 2:
            rv[: cfg.rig.floor_cameras, r] = True
    noise = np.where(jv, cfg.noise.click_px, 0.0)[..., None]
    guess = cfg.noise.hidden_click_px
    if guess > 0:
        # a careful annotator also places the hidden joints in the views where they project
        # inside the image (as `jaxpose check` asks of joints clicked in narrow views only)
        noise = np.where((inside & ~jv)[..., None], guess, noise)
        jv = jv | inside
    j2 = j2 + rng.normal(0.0, 1.0, j2.shape) * noise
    r2 = r2 + rng.normal(0.0, cfg.noise.click_px, r2.shape)
    j2[~jv] = np.nan
    r2[~rv] = np.nan
    return j2, r2


def write_synthetic_session(
    out: str | Path,
    frames: int = 100,
    seed: int = 0,
    config: str | Path | dict | SynthConfig | None = None,
    overrides: dict[str, Any] | None = None,
) -> Path:
    """Write a synthetic session with ground truth into ``out``; returns the folder.

    Args:
        out: a new or empty folder, or a previous synthetic session (replaced).
        frames: number of video frames (>= 1).
        seed: random seed of the rig, the walk, the boards and the noise.
        config: generator config (TOML file, dict or SynthConfig); defaults to the packaged
            ``default.toml``.
        overrides: nested dict merged over the config, e.g. ``{"noise": {"hairs": 300}}``.
    """
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise JaxposeError(
            f"frames must be an integer >= 1, got {frames!r}.",
            key="frames",
            fix="Pass --frames N with N >= 1.",
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise JaxposeError(f"seed must be an integer >= 0, got {seed!r}.", key="seed")
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        # a rendering worker is importing the caller's script, which calls us at top level:
        # stop here (the caller then renders in its own process and warns)
        raise RuntimeError(
            "write_synthetic_session was called while a worker process imported the main "
            "script; put the call under `if __name__ == '__main__':`."
        )
    frames, seed = int(frames), int(seed)
    out = Path(out)
    _check_out(out)
    cfg = load_config(config, overrides)
    parent = out.resolve().parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=parent))
    scratch = Path(tempfile.mkdtemp(prefix="jaxpose-synth-"))
    try:
        for cam in camera_names(cfg):
            (tmp / "videos" / cam).mkdir(parents=True)
            (tmp / "calibration" / cam).mkdir(parents=True)
        scene, rig, motion, boards = _build(cfg, seed, frames, tmp, scratch)
        cameras, hidden = list(scene.cameras), scene.hidden
        vis = _gather(_run_jobs(scene, cfg, frames), len(cameras), frames)
        _write_texts(tmp, cfg, rig, motion, boards, cameras, vis, hidden, frames, seed)
        _swap_into_place(tmp, out)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def _build(cfg: SynthConfig, seed: int, frames: int, out: Path, scratch: Path):
    rig = make_rig(cfg, seed)
    cameras = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    motion = simulate_walk(frames, seed, cfg)
    boards = plan_board_poses(cfg, cameras, seed)
    scene = jobs.Scene(
        cfg,
        tuple(cameras),
        camera_names(cfg),
        seed,
        motion.joints,
        leg_radii(cfg, motion.joints),
        hidden_legs(cfg, frames),
        motion.pedipalps,
        motion.body_position,
        motion.body_rotation,
        motion.reference,
        boards.rotation,
        boards.translation,
        out,
        scratch,
    )
    return scene, rig, motion, boards


def _scene_for(cfg: SynthConfig, seed: int, frames: int, scratch: Path) -> jobs.Scene:
    """The render scene of a session, writing nowhere but ``scratch`` (for benchmarks)."""
    scratch.mkdir(parents=True, exist_ok=True)
    return _build(cfg, seed, frames, scratch, scratch)[0]


def _write_texts(tmp, cfg, rig, motion, boards, cameras, vis, hidden, frames, seed) -> None:
    session_data = session_dict(cfg)
    write_text(tmp / "session.toml", tomli_w.dumps(session_data))
    session = parse_session(session_data, tmp)
    meta = {
        "generator": "jaxpose.synth",
        "seed": seed,
        "frames": frames,
        "board_instants": int(len(boards.rotation)),
    }
    write_rig(tmp / "truth" / "calibration.toml", rig, meta)
    j2, r2 = _init_clicks(vis, cfg, seed)
    write_init(tmp / "init.toml", InitClicks(0, j2, r2), session)
    save_npz(
        tmp / "truth" / "joints.npz",
        joints=motion.joints,
        reference=motion.reference,
        contacts=motion.contacts,
        body_position=motion.body_position,
        body_rotation=motion.body_rotation,
        phase=motion.phase,
        pedipalps=motion.pedipalps,
        hidden=hidden,
        joints_2d=vis["joints_2d"],
        visible=vis["visible"],
        reference_2d=vis["reference_2d"],
        reference_visible=vis["reference_visible"],
        silhouette_area=vis["area"],
        legs=np.array(LEGS),
        cameras=np.array(camera_names(cfg)),
    )
    local = board_corners_local(cfg)
    px, inside, cos = [], [], []
    for k in range(len(boards.rotation)):
        p, i, c = corner_views(cameras, boards.rotation[k], boards.translation[k], local, 0.0)
        px.append(p)
        inside.append(i)
        cos.append(c)
    save_npz(
        tmp / "truth" / "boards.npz",
        rotation=boards.rotation,
        translation=boards.translation,
        corners_local=local,
        corners_world=boards.corners_world,
        corners_2d=np.transpose(np.array(px), (1, 0, 2, 3)),
        corners_in_view=np.transpose(np.array(inside), (1, 0, 2)),
        facing_cosine=np.array(cos).T,
    )
    synth = {"seed": seed, "frames": frames, "config": to_dict(cfg)}
    write_text(tmp / MARKER, tomli_w.dumps(synth))


def _swap_into_place(tmp: Path, out: Path) -> None:
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
