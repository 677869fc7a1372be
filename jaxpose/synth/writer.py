"""``jaxpose synth``: write a complete synthetic session with ground truth.

The layout is the data-set layout every command reads (session.toml, calibration/<cam>/NNNN.png,
videos/<cam>/NNNNNN.png, init.toml, keypoints/<cam>.csv, truth/); the config's ``[output]``
table says which of them are written. The session is built in a scratch folder beside ``out``
and moved into place at the end, so an interrupted run leaves nothing partial.

``scale`` (config, ``--scale``) shrinks the whole scene about the world origin: animal, walk,
camera centres and board, intrinsics kept. Projections are unchanged by such a similarity, so
everything is rendered at scale 1 and only what is written in mm is scaled (calibration.toml,
the truth's 3D arrays, the board's ``square_mm``): the same images, 1 / scale times more px per
mm (a fly-sized rig at 0.05).

``truth/joints.npz`` holds ``joints`` (frames, 8, 5, 3) and ``reference`` (frames, n_ref, 3) as
documented, plus ``contacts`` (frames, 8) stance flags, ``phase`` (frames, 8) stride phase,
``body_position`` / ``body_rotation`` (body→world), ``pedipalps`` (frames, 2, 4, 3),
``hidden`` (frames, 8) legs left out of every view, and per view (cameras first):
``joints_2d`` (cams, frames, 8, 5, 2) true projections, ``in_image`` (cams, frames, 8, 5),
``reference_2d`` / ``reference_in_image``; with videos also ``visible`` (cams, frames, 8, 5)
from the renderer's depth buffer (in the image, not occluded, leg not hidden, frame not
blacked out), ``reference_visible``, ``silhouette_area`` (cams, frames) px.

``truth/boards.npz`` (with board images): board→world ``rotation`` (instants, 3, 3) and
``translation``, ``corners_local`` (54, 3) and ``corners_world`` (instants, 54, 3) in board
order (row-major, x fastest), ``corners_2d`` (cams, instants, 54, 2) true projections,
``corners_in_view`` (cams, instants, 54), ``facing_cosine`` (cams, instants): cosine between
the board normal and the direction to the camera (negative: seen from the back; the default
glass board shows its pattern, mirrored, from both sides). Without board images the true rig
is written as ``calibration.toml``.

``keypoints/<cam>.csv`` (``output.keypoints``): DeepLabCut CSVs of the true projections with a
network's errors (``[keypoints]``; :mod:`jaxpose.synth.keypoints`), body parts ``<leg>_j<k>``
named in session.toml ``[keypoints]``, and the body's reference marks as body points
``body_<k>`` (``[keypoints] body``); ``truth/keypoints.npz`` holds what each detection is
(``kind``: good, missing, outlier, outside the image; ``swapped`` legs; ``body_points``,
``body_likelihood``, ``body_kind`` (cams, frames, n_ref) for the marks).

``truth/synth.toml``: the resolved generator config, seed, frame count, scale, and ``files``,
every file the session wrote. It marks the folder as a synthetic session, the only kind of
non-empty folder this function writes into, and only with ``force``: then the listed files
are replaced and every other file (runs/, a calibration.toml of `jaxpose calibrate`, ...)
stays.

init.toml is frame 0 "clicked by hand": the true projections plus ``noise.click_px`` noise in
the views where the depth buffer shows the joint; a joint that fewer than two views show is
clicked in the two views that show it best (as a person would guess an occluded joint), and
with ``noise.hidden_click_px`` > 0 every hidden joint is also guessed, with that noise, in each
view where it falls inside the image. Without videos only frame 0's depth buffer is rendered.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import shutil
import tempfile
import warnings
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import tomli_w

from jaxpose.config import read_toml
from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import save_npz, write_text
from jaxpose.io.init_file import InitClicks, write_init
from jaxpose.io.rigfile import write_rig
from jaxpose.io.session import parse_session
from jaxpose.synth import jobs, rodent_session
from jaxpose.synth.animal import hidden_legs, simulate_walk
from jaxpose.synth.boards import (
    BoardPoses,
    board_corners_local,
    corner_views,
    plan_board_poses,
)
from jaxpose.synth.config import LEGS, SynthConfig, camera_names, load_config
from jaxpose.synth.keypoints import (
    body_part_names,
    network_body_detections,
    network_detections,
    part_names,
    write_keypoint_files,
)
from jaxpose.synth.marker import MARKER, write_marker
from jaxpose.synth.rays import cameras_from_arrays
from jaxpose.synth.render_animal import leg_radii
from jaxpose.synth.rig import make_rig, rig_arrays, scale_rig

CHUNK = 25


def _check_out(out: Path, force: bool) -> set[str] | None:
    """May ``out`` be written? Returns the files a synthetic session there wrote (to replace),
    or None for a new or empty folder."""
    if out.exists() and not out.is_dir():
        raise JaxposeError("exists and is not a folder.", file=out, fix="Choose another OUT.")
    written = None
    if out.is_dir() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise JaxposeError(
                "is not empty and is not a synthetic session; refusing to overwrite it.",
                file=out,
                fix="Choose a new or empty folder.",
            )
        if not force:
            raise JaxposeError(
                "already holds a synthetic session; refusing to overwrite it.",
                file=out,
                fix="Pass --force (force=True) to replace the files synth wrote there (what "
                "other commands wrote, such as runs/ or calibration.toml, stays), or choose a "
                "new folder.",
            )
        written = _written_files(out)
    parent = out.parent if out.parent != Path("") else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JaxposeError(f"cannot create the parent folder ({e}).", file=parent) from e
    if not os.access(parent, os.W_OK):
        raise JaxposeError("is not writable.", file=parent, fix="Choose a writable location.")
    return written


def _safe_relative(name: str) -> bool:
    p = PurePosixPath(name)
    return bool(name) and not p.is_absolute() and ".." not in p.parts and "\\" not in name


def _written_files(out: Path) -> set[str]:
    """The files (relative, posix) the synthetic session in ``out`` lists as its own."""
    marker = out / MARKER
    files = read_toml(marker).get("files")
    if files is None:
        return _legacy_files(out)
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise JaxposeError(
            "must be a list of the paths synth wrote.",
            file=marker,
            key="files",
            fix="Restore the file, or delete the session folder by hand.",
        )
    return {f for f in files if _safe_relative(f)}


def _legacy_files(out: Path) -> set[str]:
    """What a writer that kept no list wrote: its fixed layout."""
    names = {
        "session.toml",
        "init.toml",
        MARKER,
        "truth/joints.npz",
        "truth/boards.npz",
        "truth/calibration.toml",
    }
    for folder, digits in (("videos", 6), ("calibration", 4)):
        for p in out.glob(f"{folder}/*/{'[0-9]' * digits}.png"):
            names.add(p.relative_to(out).as_posix())
    return names


def _planned_texts(cfg: SynthConfig) -> list[str]:
    """The files besides images this config writes (to refuse a clash before rendering)."""
    if cfg.animal.kind == "rodent":
        return rodent_session.planned_files(cfg)
    names = ["session.toml", "truth/joints.npz", "truth/calibration.toml"]
    if cfg.output.init:
        names.append("init.toml")
    if cfg.output.boards:
        names.append("truth/boards.npz")
    else:
        names.append("calibration.toml")
    if cfg.output.keypoints:
        names += ["truth/keypoints.npz"] + [f"keypoints/{c}.csv" for c in camera_names(cfg)]
    return names


def _refuse_clashes(out: Path, names: list[str], written: set[str]) -> None:
    clash = [n for n in names if n not in written and (out / n).exists()]
    if clash:
        raise JaxposeError(
            f"holds {', '.join(clash[:5])}{' ...' if len(clash) > 5 else ''}, which synth did "
            "not write and would overwrite; nothing was changed.",
            file=out,
            fix="Move those files away, or write the session to a new folder.",
        )


def _move_into_place(tmp: Path, out: Path, written: set[str] | None) -> None:
    """Move the new session from ``tmp`` into ``out``: a new folder in one rename; over an
    old synthetic session, delete the files it wrote and move the new ones in, file by file
    (the marker last), leaving every other file where it is."""
    if out.is_dir() and not any(out.iterdir()):
        out.rmdir()
    if not out.exists():
        os.replace(tmp, out)
        return
    new = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
    _refuse_clashes(out, new, written or set())
    folders: set[Path] = set()
    for name in sorted(written or ()):
        if name == MARKER:
            continue
        path = out / name
        if path.is_file() or path.is_symlink():
            path.unlink()
            folders.update(p for p in path.parents if out in p.parents)
    for name in new:
        if name != MARKER:
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / name, out / name)
    os.replace(tmp / MARKER, out / MARKER)
    # folders the old files left empty (deepest first); a folder holding anything stays
    for folder in sorted(folders, key=lambda p: len(p.parts), reverse=True):
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def session_dict(cfg: SynthConfig) -> dict[str, Any]:
    """The session.toml of a synthetic session."""
    cams = camera_names(cfg)
    data: dict[str, Any] = {
        "recording": {
            "fps": float(cfg.gait.fps),
            "cameras": list(cams),
            "root_cameras": list(cams[: cfg.rig.floor_cameras]),
        },
        "board": {
            "kind": "chessboard",
            "inner_corners": list(cfg.board.inner_corners),
            "square_mm": float(cfg.board.square_mm * cfg.scale),
        },
        "animal": {
            "legs": list(LEGS),
            "joints_per_leg": 5,
            # the marks the image front end tracks; without images they are body points only
            "reference_points": len(cfg.animal.reference_mm)
            * (cfg.output.videos or cfg.output.init),
        },
        "silhouette": {"method": "chroma"},
    }
    if cfg.output.keypoints:
        # a network's unsure answers (likelihood < 0.5) count as missing
        data["keypoints"] = {**part_names(LEGS, 5), "min_likelihood": 0.5}
        if cfg.animal.reference_mm:  # the body's marks, as a network detects them
            data["keypoints"]["body"] = body_part_names(len(cfg.animal.reference_mm))
    return data


def _run_jobs(scene: jobs.Scene, cfg: SynthConfig, n_frames: int) -> list[dict]:
    n_cams = len(scene.cameras)
    ss = cfg.render.supersample
    video_tasks = [
        (c, list(range(a, min(a + CHUNK, n_frames))))
        for c in range(n_cams)
        for a in range(0, n_frames, CHUNK)
        if cfg.output.videos
    ]
    n_inst = len(scene.board_rotation)
    board_tasks = [
        (c, list(range(a, min(a + 2 * CHUNK, n_inst))))
        for c in range(n_cams)
        for a in range(0, n_inst, 2 * CHUNK)
    ]
    scales = ({ss} if video_tasks else set()) | ({1} if board_tasks else set())
    ray_tasks = [(c, s) for c in range(n_cams) for s in sorted(scales)]
    if not ray_tasks:
        return []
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
    import cv2

    threads = cv2.getNumThreads()  # the worker setup makes OpenCV single-threaded
    try:
        jobs.init_worker(scene)  # rays are computed on first use, in memory
        results = [jobs.video_job(*t) for t in video_tasks]
        for t in board_tasks:
            jobs.board_job(*t)
    finally:
        jobs.release_worker()
        cv2.setNumThreads(threads)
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
    *,
    force: bool = False,
) -> Path:
    """Write a synthetic session with ground truth into ``out``; returns the folder.

    What is written besides ``truth/`` is the config's ``[output]`` table (videos, board
    images or the true rig as calibration.toml, init.toml, keypoints/), its size ``scale``.

    Args:
        out: a new or empty folder, or (with ``force``) a previous synthetic session.
        frames: number of video frames (>= 1).
        seed: random seed of the rig, the walk, the boards and the noise.
        config: generator config (TOML file, dict or SynthConfig); defaults to the packaged
            ``default.toml``.
        overrides: nested dict merged over the config, e.g. ``{"noise": {"hairs": 300}}``,
            ``{"scale": 0.05, "output": {"videos": False, "keypoints": True}}``.
        force: replace a previous synthetic session in ``out``: only the files it lists as
            its own (``truth/synth.toml``) are deleted, any other file stays; a file of
            another origin at a path this session writes is refused.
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
    cfg = load_config(config, overrides)
    written = _check_out(out, force)
    if written is not None:
        _refuse_clashes(out, _planned_texts(cfg), written)
    parent = out.resolve().parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=parent))
    scratch = Path(tempfile.mkdtemp(prefix="jaxpose-synth-"))
    try:
        if cfg.animal.kind == "rodent":  # a keypoint session: nothing is rendered
            rodent_session.write_rodent_files(tmp, cfg, frames, seed)
        else:
            scene, rig, motion, boards = _build(cfg, seed, frames, tmp, scratch)
            results = _run_jobs(scene, cfg, frames)
            vis = None
            if cfg.output.videos:
                vis = _gather(results, len(scene.cameras), frames)
            elif cfg.output.init:
                vis = _first_frame_visibility(scene)
            _write_texts(tmp, cfg, rig, motion, boards, scene, vis, frames, seed)
        _move_into_place(tmp, out, written)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def _first_frame_visibility(scene: jobs.Scene) -> dict[str, np.ndarray]:
    """Frame 0's depth-buffer visibility in every view (for the clicks), without images."""
    import cv2

    threads = cv2.getNumThreads()
    try:
        jobs.init_worker(scene)
        infos = [jobs.frame_visibility(c, 0) for c in range(len(scene.cameras))]
    finally:
        jobs.release_worker()
        cv2.setNumThreads(threads)
    return {k: np.stack([i[k] for i in infos])[:, None] for k in infos[0]}


def _projections(scene: jobs.Scene) -> dict[str, np.ndarray]:
    """True projections of every joint and mark, and whether they fall inside the image."""
    joints, reference = scene.joints, scene.reference
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("j2", "jin", "r2", "rin")}
    for cam in scene.cameras:
        w, h = cam.size
        for pts, px_key, in_key in ((joints, "j2", "jin"), (reference, "r2", "rin")):
            flat = pts.reshape(-1, 3)
            p, inside = np.zeros((0, 2)), np.zeros(0, bool)
            if len(flat):  # a session may have no reference marks
                p = cam.project(flat)
                inside = np.all((p >= 0) & (p <= np.array([w - 1, h - 1])), axis=-1)
                inside &= cam.depth(flat) > 0
            out[px_key].append(p.reshape(pts.shape[:-1] + (2,)))
            out[in_key].append(inside.reshape(pts.shape[:-1]))
    return {k: np.stack(v) for k, v in out.items()}


def _build(cfg: SynthConfig, seed: int, frames: int, out: Path, scratch: Path):
    rig = make_rig(cfg, seed)
    cameras = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    motion = simulate_walk(frames, seed, cfg)
    if cfg.output.boards:
        boards = plan_board_poses(cfg, cameras, seed)
    else:
        n = len(board_corners_local(cfg))
        boards = BoardPoses(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, n, 3)))
    for cam in camera_names(cfg) if cfg.output.videos else ():
        (out / "videos" / cam).mkdir(parents=True, exist_ok=True)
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


def _write_texts(tmp, cfg, rig, motion, boards, scene, vis, frames, seed) -> None:
    s = cfg.scale
    cams = camera_names(cfg)
    session_data = session_dict(cfg)
    write_text(tmp / "session.toml", tomli_w.dumps(session_data))
    session = parse_session(session_data, tmp)
    meta = {
        "generator": "jaxpose.synth",
        "seed": seed,
        "frames": frames,
        "scale": s,
        "board_instants": int(len(boards.rotation)),
    }
    true_rig = scale_rig(rig, s)
    write_rig(tmp / "truth" / "calibration.toml", true_rig, meta)
    if not cfg.output.boards:
        write_rig(tmp / "calibration.toml", true_rig, meta | {"source": "truth"})
    if cfg.output.init:
        j2, r2 = _init_clicks(vis, cfg, seed)
        write_init(tmp / "init.toml", InitClicks(0, j2, r2), session)
    proj = _projections(scene)
    seen = {}
    if cfg.output.videos:
        seen = {
            "visible": vis["visible"],
            "reference_visible": vis["reference_visible"],
            "silhouette_area": vis["area"],
        }
    save_npz(
        tmp / "truth" / "joints.npz",
        joints=motion.joints * s,
        reference=motion.reference * s,
        contacts=motion.contacts,
        body_position=motion.body_position * s,
        body_rotation=motion.body_rotation,
        phase=motion.phase,
        pedipalps=motion.pedipalps * s,
        hidden=scene.hidden,
        joints_2d=proj["j2"],
        in_image=proj["jin"],
        reference_2d=proj["r2"],
        reference_in_image=proj["rin"],
        legs=np.array(LEGS),
        cameras=np.array(cams),
        **seen,
    )
    if cfg.output.boards:
        _write_board_truth(tmp, cfg, scene, boards)
    if cfg.output.keypoints:
        sizes = np.array([c.size for c in scene.cameras])
        det = network_detections(cfg, proj["j2"], sizes, scene.hidden, seed)
        body = None
        extra = {}
        if cfg.animal.reference_mm:
            body = network_body_detections(cfg, proj["r2"], sizes, seed)
            extra = {
                "body_points": body.points[:, :, 0],
                "body_likelihood": body.likelihood[:, :, 0],
                "body_kind": body.kind[:, :, 0],
            }
        write_keypoint_files(tmp / "keypoints", cams, det, LEGS, body)
        save_npz(
            tmp / "truth" / "keypoints.npz",
            points=det.points,
            likelihood=det.likelihood,
            kind=det.kind,
            swapped=det.swapped,
            cameras=np.array(cams),
            legs=np.array(LEGS),
            **extra,
        )
    write_marker(tmp, cfg, seed, frames)


def _write_board_truth(tmp: Path, cfg: SynthConfig, scene: jobs.Scene, boards) -> None:
    s = cfg.scale
    local = board_corners_local(cfg)
    px, inside, cos = [], [], []
    for k in range(len(boards.rotation)):
        p, i, c = corner_views(
            list(scene.cameras), boards.rotation[k], boards.translation[k], local, 0.0
        )
        px.append(p)
        inside.append(i)
        cos.append(c)
    save_npz(
        tmp / "truth" / "boards.npz",
        rotation=boards.rotation,
        translation=boards.translation * s,
        corners_local=local * s,
        corners_world=boards.corners_world * s,
        corners_2d=np.transpose(np.array(px), (1, 0, 2, 3)),
        corners_in_view=np.transpose(np.array(inside), (1, 0, 2)),
        facing_cosine=np.array(cos).T,
    )
