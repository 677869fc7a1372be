"""``jaxpose check``: validate a session folder against the data-set layout, listing every problem.

Checks run independently and collect what they find rather than stopping at the first: the
session.toml, board images per camera (same instants across cameras), the videos (present,
readable first and last frames, equal frame counts, one image size per camera), init.toml,
calibration.toml (cameras and sizes), truth/ and keypoints/. Nothing is written.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.images import image_header_size
from jaxpose.io.session import IMAGE_SUFFIXES, Session, load_session

Severity = Literal["error", "defect", "warning", "advice"]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a session folder.

    Attributes:
        file: the file or folder concerned.
        key: the key, camera, leg or joint concerned (or None).
        message: what is wrong and what is expected.
        fix: what to do about it (or None).
        severity: "error": the session cannot be used as it is; "defect": some frames are
            damaged (tracking runs, degraded, on the views that have them); "warning": a step
            still to do (no calibration.toml or init.toml yet); "advice": usable, but
            better input would give better results (it never stops a command).
        area: what it concerns: "session", "videos", "board", "rig", "init", "truth" or
            "keypoints" (commands heed only the areas they read).
    """

    file: Path
    key: str | None
    message: str
    fix: str | None = None
    severity: Severity = "error"
    area: str = "session"

    def __str__(self) -> str:
        where = f"{self.file}" + (f" [{self.key}]" if self.key else "")
        text = f"{where}: {self.message}"
        if self.fix:
            text += f" {self.fix}"
        prefix = {
            "error": "",
            "defect": "damaged frames: ",
            "warning": "warning: ",
            "advice": "advice: ",
        }[self.severity]
        return prefix + " ".join(text.split())

    @classmethod
    def from_error(cls, error: JaxposeError, file: Path, area: str = "session") -> Problem:
        path = error.file or file
        fix = error.fix or (
            f"Correct {'[' + error.key + ']' if error.key else 'it'} in {path.name} and run "
            "`jaxpose check` again."
        )
        return cls(path, error.key, error.problem, fix, "error", area)


@dataclass
class _Report:
    """What the checks found, plus facts later checks compare against."""

    problems: list[Problem] = field(default_factory=list)
    # camera -> (width, height) seen in its video frames / board images
    video_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    board_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    frame_counts: dict[str, int] = field(default_factory=dict)
    rig: Any = None  # calibration.toml's rig where it is usable with the session as it is
    clicks: Any = None  # init.toml's clicks, where readable
    keypoints: Any = None  # the keypoint files as `track` reads them, where readable
    area: str = "session"

    def add(
        self,
        file: Path,
        key: str | None,
        message: str,
        fix: str | None = None,
        severity: Severity = "error",
    ) -> None:
        self.problems.append(Problem(Path(file), key, message, fix, severity, self.area))

    def guard(self, file: Path, fn: Callable[[], object]) -> object | None:
        """Run ``fn``; a JaxposeError becomes a problem (and None is returned)."""
        try:
            return fn()
        except JaxposeError as e:
            self.problems.append(Problem.from_error(e, file, self.area))
            return None


def check_session(path: str | Path) -> list[Problem]:
    """Validate a session folder; returns every problem found (empty = usable).

    Problems of severity "warning" (no init.toml or calibration.toml yet) do not make the
    session unusable for the command that produces them; :func:`errors` filters the rest.
    """
    root = Path(path)
    report = _Report()
    try:
        session = load_session(root)
    except JaxposeError as e:
        return [Problem.from_error(e, root / "session.toml")]
    for area, check in CHECKS:
        report.area = area
        check(session, report)
    return report.problems


def errors(problems: list[Problem]) -> list[Problem]:
    """The problems that make ``jaxpose check`` fail: errors and damaged frames."""
    return [p for p in problems if p.severity in ("error", "defect")]


def blocking(problems: list[Problem], areas: tuple[str, ...] | None = None) -> list[Problem]:
    """The errors in ``areas`` (a command's inputs; None: all) that it cannot run with.

    The one verdict: ``jaxpose check`` fails on exactly these (all areas), ``track`` and the
    other commands on those of their areas; damaged frames ("defect") stop neither, the views
    that have them are left out of those frames.
    """
    return [p for p in problems if p.severity == "error" and (areas is None or p.area in areas)]


# -- images ---------------------------------------------------------------------------------


def _decode_size(path: Path) -> tuple[int, int] | None:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        return None
    return int(image.shape[1]), int(image.shape[0])


def _check_image_files(
    files: list[Path], report: _Report, camera: str, what: str
) -> tuple[int, int] | None:
    """Header-check every file, decode the first and last; returns the camera's image size."""
    sizes: dict[tuple[int, int], list[Path]] = {}
    bad: list[Path] = []
    for p in files:
        size = image_header_size(p) if p.suffix.lower() in (".png", ".jpg", ".jpeg") else (0, 0)
        if size is None or (size != (0, 0) and min(size) <= 0):
            bad.append(p)
        elif size != (0, 0):
            sizes.setdefault(size, []).append(p)
    for p in {files[0], files[-1]} - set(bad):
        decoded = _decode_size(p)
        if decoded is None:
            bad.append(p)
        else:
            sizes.setdefault(decoded, [])
            if p not in sizes[decoded]:
                sizes[decoded].append(p)
    for p in sorted(bad)[:5]:
        report.add(
            p,
            camera,
            f"this {what} image cannot be read (empty, truncated or no image).",
            "Replace or re-export it.",
            "defect",
        )
    if len(bad) > 5:
        report.add(
            files[0].parent,
            camera,
            f"{len(bad) - 5} more unreadable {what} images.",
            "Replace or re-export them.",
            "defect",
        )
    if len(sizes) > 1:
        ranked = sorted(sizes.items(), key=lambda kv: -len(kv[1]))
        main = ranked[0][0]
        for size, paths in ranked[1:]:
            report.add(
                paths[0] if paths else files[0].parent,
                camera,
                f"image is {size[0]}x{size[1]} px but the other {what} images of "
                f"this camera are {main[0]}x{main[1]} px.",
                "All images of one camera must have one size.",
                "defect",
            )
        return main
    return next(iter(sizes)) if sizes else None


# -- videos ---------------------------------------------------------------------------------


def _frame_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _check_frame_folder(folder: Path, camera: str, report: _Report) -> int | None:
    files = _frame_files(folder)
    if not files:
        report.add(
            folder,
            camera,
            "the frame folder holds no images (png or jpg).",
            "Put one image per frame here, named 000000.png, 000001.png, ...",
        )
        return None
    names = [p.stem for p in files]
    not_numbers = [p for p, n in zip(files, names, strict=True) if not n.isdigit()]
    if not_numbers:
        report.add(
            not_numbers[0],
            camera,
            f"frame images must be named by frame number (NNNNNN.png); "
            f"{len(not_numbers)} file(s) are not, e.g. '{not_numbers[0].name}'.",
            "Rename them.",
        )
    else:
        numbers = sorted(int(n) for n in names)
        expected = set(range(numbers[0], numbers[0] + len(numbers)))
        if set(numbers) != expected or len(set(numbers)) != len(numbers):
            missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
            report.add(
                folder,
                camera,
                f"frame numbers are not contiguous: missing {_few(missing)}.",
                "Every frame must have an image; re-export the frames.",
                "defect",
            )
    size = _check_image_files(files, report, camera, "frame")
    if size is not None:
        report.video_sizes[camera] = size
    return len(files)


def _check_video_file(
    path: Path, camera: str, report: _Report, sizes: dict[str, tuple[int, int]]
) -> int | None:
    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            report.add(
                path,
                camera,
                "the video cannot be opened (truncated or not a video).",
                "Re-export it (mp4, H.264 or mp4v), or give a folder of frame images.",
            )
            return None
        count = int(round(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
        ok, first = capture.read()
        if not ok or first is None:
            report.add(
                path, camera, "the video's first frame cannot be decoded.", "Re-export the video."
            )
            return None
        sizes[camera] = (int(first.shape[1]), int(first.shape[0]))
        if count <= 0:
            report.add(path, camera, "the video reports no frame count.", "Re-export the video.")
            return None
        if count > 1:
            capture.set(cv2.CAP_PROP_POS_FRAMES, count - 1)
            ok, last = capture.read()
            if not ok or last is None:
                report.add(
                    path,
                    camera,
                    f"the video claims {count} frames but its last frame cannot be decoded "
                    "(truncated?).",
                    "Re-export or re-copy the video.",
                    "defect",
                )
        return count
    finally:
        capture.release()


def _missing_videos(session: Session, report: _Report) -> None:
    """No videos/: a calibration-only session (board images, no recording yet) is usable for
    `jaxpose calibrate`, so that is a step still to do; without board images it is an error."""
    if "keypoints" in observation_sources(session):
        return  # a keypoints session: the fit observes the detections alone
    calibration_only = (session.root / "calibration").is_dir()
    report.add(
        session.root / "videos",
        None,
        "no videos/ yet (a calibration-only session)."
        if calibration_only
        else "the videos/ folder is missing.",
        "Put videos/<camera>.mp4 or videos/<camera>/NNNNNN.png there for every camera"
        + (" before annotate and track." if calibration_only else "."),
        "warning" if calibration_only else "error",
    )


def _check_board_spec(session: Session, report: _Report) -> None:
    """``[board]`` as calibrate will read it (dictionary, marker size, marker count)."""
    from jaxpose.calib.boards import validate_board

    report.guard(session.toml_path, lambda: validate_board(session.board, session.toml_path))


def _check_videos(session: Session, report: _Report) -> None:
    videos = session.root / "videos"
    if not videos.is_dir():
        _missing_videos(session, report)
        return
    for cam in session.cameras:
        source = session.video_source(cam)
        if source is None:
            others = sorted(p.name for p in videos.iterdir())
            report.add(
                videos,
                cam,
                f"no video for camera '{cam}': expected videos/{cam}.mp4 or videos/{cam}/ "
                f"(found: {_few(others) or 'nothing'}).",
                "Add it, or fix the camera name in session.toml [recording] cameras.",
            )
            continue
        count = (
            _check_frame_folder(source, cam, report)
            if source.is_dir()
            else _check_video_file(source, cam, report, report.video_sizes)
        )
        if count is not None:
            report.frame_counts[cam] = count
    counts = report.frame_counts
    if len(set(counts.values())) > 1:
        listing = ", ".join(f"{c}: {n}" for c, n in counts.items())
        longest = max(counts.values())
        short = [c for c, n in counts.items() if n < (1 - MAX_SHORT_FRACTION) * longest]
        report.add(
            videos,
            ", ".join(short) or None,
            f"cameras have different frame counts ({listing}); the videos must be "
            "frame-synchronized."
            + (
                f" {', '.join(short)} would be missing from more than "
                f"{MAX_SHORT_FRACTION:.0%} of the frames."
                if short
                else ""
            ),
            "Trim them to the same frames (or re-export the short ones whole).",
            "error" if short else "defect",
        )


# -- calibration images ---------------------------------------------------------------------


def _check_board_images(session: Session, report: _Report) -> None:
    folder = session.root / "calibration"
    has_rig = session.calibration_toml.is_file()
    if not folder.is_dir():
        if not has_rig:
            report.add(
                folder,
                None,
                "neither calibration/ (board images) nor calibration.toml is present.",
                "Add board images per camera (calibration/<camera>/NNNN.png) or a "
                "calibration.toml.",
            )
        return
    instants: dict[str, set[str]] = {}
    for cam in session.cameras:
        images = session.calibration_images(cam)
        video = session.calibration_video(cam)
        if images:
            instants[cam] = {p.stem for p in images}
            size = _check_image_files(images, report, cam, "board")
            if size is not None:
                report.board_sizes[cam] = size
        elif video is not None:
            _check_video_file(video, cam, report, report.board_sizes)
        else:
            present = sorted(p.name for p in folder.iterdir())
            report.add(
                folder,
                cam,
                f"no board images for camera '{cam}': expected calibration/{cam}/ with "
                f"images or calibration/{cam}.mp4 (found: {_few(present) or 'nothing'}).",
                "Add them, or fix the camera name in session.toml.",
                "error" if not has_rig else "warning",
            )
    if len(instants) > 1:
        union = set().union(*instants.values())
        for cam, names in instants.items():
            missing = sorted(union - names)
            if missing:
                report.add(
                    folder / cam,
                    cam,
                    f"board images of instants {_few(missing)} exist for other cameras but "
                    "not this one; a file name is one instant shared by all cameras.",
                    "Name the images of one instant the same in every camera folder.",
                )
    for cam, size in report.board_sizes.items():
        video = report.video_sizes.get(cam)
        if video is not None and video != size:
            report.add(
                folder / cam,
                cam,
                f"board images are {size[0]}x{size[1]} px but the videos are "
                f"{video[0]}x{video[1]} px.",
                "Calibrate with the camera at the recording's resolution.",
            )


# -- calibration.toml, init.toml, truth, keypoints ------------------------------------------


def _check_rig_file(path: Path, session: Session, report: _Report, strict: bool = False):
    """The rig of ``path`` when it is usable with the session as it is, else None.

    ``strict`` (the session's own calibration.toml): its cameras must be session.toml's, in
    its order, as every command that reads the rig requires.
    """
    from jaxpose.io.rigfile import read_rig

    before = len(report.problems)
    result = report.guard(path, lambda: read_rig(path))
    if result is None:
        return None
    rig, _ = result
    names = list(rig.names)
    missing = [c for c in session.cameras if c not in names]
    extra = [c for c in names if c not in session.cameras]
    if missing:
        report.add(
            path,
            None,
            f"has no camera named {missing} (it has {names}).",
            "Re-run `jaxpose calibrate`, or rename the cameras to match session.toml.",
        )
    if extra:
        report.add(
            path,
            None,
            f"has camera(s) {extra} that session.toml does not list.",
            "Remove them or add them to [recording] cameras.",
            "error" if strict else "warning",
        )
    elif strict and not missing and tuple(names) != tuple(session.cameras):
        report.add(
            path,
            None,
            f"lists its cameras in the order {names} but session.toml [recording] cameras "
            f"in the order {list(session.cameras)}; the rig is read in session.toml's order "
            "(two names swapped?).",
            "Re-run `jaxpose calibrate`, or order (or rename) the [cam_N] tables of "
            "calibration.toml to follow session.toml.",
        )
    for name, size in zip(names, rig.sizes, strict=False):
        seen = report.video_sizes.get(name)
        if seen is not None and tuple(size) != seen:
            report.add(
                path,
                f"{name}.size",
                f"says {size[0]}x{size[1]} px but the camera's images are {seen[0]}x{seen[1]} px.",
                "Re-calibrate at the recording's resolution.",
            )
    return rig if len(report.problems) == before and not missing else None


def _check_calibration(session: Session, report: _Report):
    path = session.calibration_toml
    if not path.is_file():
        report.add(
            path,
            None,
            "no calibration.toml yet.",
            "Run `jaxpose calibrate` (needed before annotate and track).",
            "warning",
        )
        return None
    return _check_rig_file(path, session, report, strict=True)


def _check_init(session: Session, report: _Report, rig) -> None:
    from jaxpose.io.init_file import read_init

    path = session.init_toml
    from jaxpose.io.node_keypoints import is_skeleton_session

    if not path.is_file() and is_skeleton_session(session):
        return  # a skeleton's nodes are fitted from the detections alone: nothing to click
    if not path.is_file() and observation_sources(session) == ["keypoints"]:
        report.add(
            path,
            None,
            "no init.toml: the animal (link lengths, rest pose) is measured on the keypoints "
            "of every frame.",
            "Nothing to do; click the first frame (`jaxpose annotate`) to give it by hand.",
            "advice",
        )
        return
    if not path.is_file():
        report.add(
            path,
            None,
            "no init.toml yet (the first frame's joints, clicked by hand).",
            "Run `jaxpose annotate` (needed before track).",
            "warning",
        )
        return
    clicks = report.guard(path, lambda: read_init(path, session))
    if clicks is None:
        return
    report.clicks = clicks
    counts = set(report.frame_counts.values())
    if counts and clicks.frame >= min(counts):
        report.add(
            path,
            "frame",
            f"frame {clicks.frame} is past the videos' {min(counts)} frames.",
            "Set frame to the annotated frame's index.",
        )
    for c, cam in enumerate(session.cameras):
        size = report.video_sizes.get(cam)
        if size is None:
            continue
        pts = np.concatenate([clicks.joints_2d[c].reshape(-1, 2), clicks.reference_2d[c]])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        outside = (
            (pts[:, 0] < -0.5)
            | (pts[:, 1] < -0.5)
            | (pts[:, 0] > size[0] - 0.5)
            | (pts[:, 1] > size[1] - 0.5)
        )
        if np.any(outside):
            report.add(
                path,
                cam,
                f"{int(outside.sum())} clicked point(s) lie outside the {size[0]}x{size[1]} "
                "px image.",
                "Re-click them (`jaxpose annotate`).",
            )
    if rig is not None:
        _check_click_geometry(session, clicks, rig, report)
        _check_click_consistency(session, clicks, rig, report)


# a camera shorter than the others by more than this share of the frames is an error, not a
# few damaged frames: tracking would go on without it for much of the recording
MAX_SHORT_FRACTION = 0.1

# a clicked joint this many times less certain along its rays than across them (two views
# whose rays meet at ~17 deg: 3.4x) gets an advice
SPREAD_WARN_RATIO = 3.0


_SPREAD = {}


def _spread(fn):
    """``fn`` vmapped over points and jitted once per process (the checks reuse it)."""
    if "fn" not in _SPREAD:
        import jax

        _SPREAD["fn"] = jax.jit(jax.vmap(fn, in_axes=(None, 0, 1)))
    return _SPREAD["fn"]


def _check_click_geometry(session: Session, clicks, rig, report: _Report) -> None:
    """Advise on clicked joints whose views meet too narrowly to place them in depth."""
    from jaxpose.geometry.triangulate import triangulation_spread
    from jaxpose.vision.cameras import RigArrays

    if tuple(rig.names) != tuple(session.cameras):
        return  # the clicks follow session.toml's camera order
    pts2d = np.asarray(clicks.joints_2d, float)
    # the numpy twin: the core's triangulate traced under vmap took 3 s of every check
    points = RigArrays.from_rig(rig).triangulate(pts2d.reshape(pts2d.shape[0], -1, 2))
    seen = np.all(np.isfinite(pts2d), axis=-1).astype(float)  # (cams, legs, joints)
    worst, best = _spread(triangulation_spread)(
        rig, points.reshape(-1, 3), seen.reshape(seen.shape[0], -1)
    )
    spread = np.asarray(worst).reshape(seen.shape[1:])
    ratio = spread / np.asarray(best).reshape(seen.shape[1:])
    legs = session.animal.legs
    flagged = np.argwhere(np.isfinite(ratio) & (ratio > SPREAD_WARN_RATIO))
    for leg, j in flagged:
        views = [cam for c, cam in enumerate(session.cameras) if seen[c, leg, j] > 0]
        report.add(
            session.init_toml,
            f"{session.cameras[0] if not views else views[0]}.{legs[leg]}",
            f"leg {legs[leg]} joint {j} is clicked in {', '.join(views)} only, whose rays meet "
            f"narrowly: each px of click error moves it up to {spread[leg, j]:.2f} mm along "
            f"them ({ratio[leg, j]:.1f}x more than across).",
            "Click it in a view at a wide angle to these as well (a careful guess where it is "
            "hidden still narrows its depth).",
            "advice",
        )


def _check_click_consistency(session: Session, clicks, rig, report: _Report) -> None:
    """Every clicked joint against where the other views put it: swapped legs, a wrong leg
    (errors: the run would start from them), a joint far off (advice)."""
    from jaxpose.annotate.geometry import RigGeometry
    from jaxpose.io.click_consistency import click_findings

    if tuple(rig.names) != tuple(session.cameras):
        return  # the clicks follow session.toml's camera order
    legs = tuple(session.animal.legs)
    path = session.init_toml
    for f in click_findings(RigGeometry(rig), clicks.joints_2d, session.cameras, legs):
        if f.kind == "swapped":
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: {f.leg} and {f.other} look swapped: their clicks lie "
                f"{f.offset_px:.0f} px (median) from where the other views put them, "
                f"{f.swapped_px:.1f} px once exchanged.",
                f"Exchange the {f.leg} and {f.other} entries under [{f.camera}] in init.toml, "
                f"or re-click them in {f.camera} (`jaxpose annotate`).",
            )
        elif f.kind == "leg":
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: leg {f.leg} looks wrongly clicked: its clicks lie "
                f"{f.offset_px:.0f} px (median) from where the other views put them (worst: "
                f"joint {f.joint}), and no other leg's clicks fit there.",
                f"Re-click leg {f.leg} in {f.camera} (`jaxpose annotate`); is it another leg?",
            )
        elif f.kind == "pair":
            first, second = f.camera.split("+")
            report.add(
                path,
                f"{first}.{f.leg}",
                f"leg {f.leg} joint {f.joint} is clicked in {first} and {second} only, and the "
                f"two clicks' rays miss each other ({f.offset_px:.0f} px off in one view): one "
                "of them is off.",
                f"Check that joint in {first} and {second}, or click it in a third view "
                "(`jaxpose annotate`).",
                "advice",
            )
        else:
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: leg {f.leg} joint {f.joint} is clicked {f.offset_px:.0f} px from "
                "where the other views put it.",
                f"Check that click in {f.camera} (`jaxpose annotate`); a guess where the joint "
                "is hidden may stay.",
                "advice",
            )


def _check_truth(session: Session, report: _Report) -> None:
    truth = session.truth_dir
    if not truth.is_dir():
        return
    rig_path = truth / "calibration.toml"
    if rig_path.is_file():
        _check_rig_file(rig_path, session, report)
    joints_path = truth / "joints.npz"
    if not joints_path.is_file():
        report.add(
            joints_path,
            None,
            "truth/ has no joints.npz.",
            "Add it (joints (frames, legs, joints_per_leg, 3) mm) or remove truth/.",
        )
        return
    try:
        with np.load(joints_path) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as e:  # noqa: BLE001 - any decoding failure is the user's file
        report.add(
            joints_path,
            None,
            f"cannot be read as an npz archive ({type(e).__name__}).",
            "Re-write it with numpy.savez.",
        )
        return
    n_legs, n_joints = len(session.animal.legs), session.animal.joints_per_leg
    joints = arrays.get("joints")
    frames = max(report.frame_counts.values(), default=None)
    if joints is None:
        report.add(
            joints_path,
            "joints",
            "the array 'joints' is missing.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    elif joints.ndim != 4 or joints.shape[1:] != (n_legs, n_joints, 3):
        report.add(
            joints_path,
            "joints",
            f"has shape {list(joints.shape)}, expected [frames, {n_legs}, {n_joints}, 3].",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    elif frames is not None and joints.shape[0] != frames:
        report.add(
            joints_path,
            "joints",
            f"holds {joints.shape[0]} frames but the videos have {frames}.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    reference = arrays.get("reference")
    # the body's marks: the front end's reference points, or, without images, body points
    counts = {session.animal.reference_points}
    if session.keypoints is not None and session.keypoints.body:
        counts.add(len(session.keypoints.body))
    if reference is not None and (
        reference.ndim != 3 or reference.shape[2:] != (3,) or reference.shape[1] not in counts
    ):
        n_ref = " or ".join(str(n) for n in sorted(counts))
        report.add(
            joints_path,
            "reference",
            f"has shape {list(reference.shape)}, expected [frames, {n_ref}, 3].",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    contacts = arrays.get("contacts")
    if contacts is not None and joints is not None and contacts.shape != joints.shape[:2]:
        report.add(
            joints_path,
            "contacts",
            f"has shape {list(contacts.shape)}, expected [frames, legs] = "
            f"{list(joints.shape[:2])}.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )


def keypoint_files(session: Session) -> dict[str, Path]:
    """Camera → its keypoints file, for the cameras that have one."""
    from jaxpose.io.keypoints import keypoint_file

    found = {cam: keypoint_file(session, cam) for cam in session.cameras}
    return {cam: p for cam, p in found.items() if p is not None}


def observation_sources(session: Session) -> list[str]:
    """What the fit can observe: ``"videos"`` (the image front end), ``"keypoints"``."""
    sources = []
    if (session.root / "videos").is_dir():
        sources.append("videos")
    if session.keypoints is not None and keypoint_files(session):
        sources.append("keypoints")
    elif session.keypoints is None and keypoint_files(session):
        from jaxpose.io.node_keypoints import is_skeleton_session

        if is_skeleton_session(session):
            sources.append("keypoints")  # by node: the skeleton's
    return sources


def _check_sources(session: Session, report: _Report) -> None:
    """What `track` would crash on: the image front end without reference marks."""
    if "videos" in observation_sources(session) and session.animal.reference_points < 1:
        report.add(
            session.toml_path,
            "animal.reference_points",
            "is 0, but the image front end carries the roots with the body's reference marks "
            "(at least one).",
            "Set reference_points >= 1 and click the marks (`jaxpose annotate`), or track "
            "from the keypoints alone: move videos/ out of the session.",
        )


def _check_keypoints(session: Session, report: _Report, rig=None) -> None:
    """The DeepLabCut/SLEAP files, read exactly as `track` reads them (one validation)."""
    folder = session.root / "keypoints"
    if session.keypoints is None:
        from jaxpose.io.skeleton_check import check_skeleton

        if check_skeleton(session, report):
            return
        if folder.is_dir() and any(folder.iterdir()):
            report.add(
                session.toml_path,
                "keypoints",
                "keypoints/ holds files but session.toml has no [keypoints] table, so no term "
                "uses them.",
                "Add [keypoints] naming each leg's body parts root to tip, e.g. "
                'L1 = ["L1_coxa", "L1_femur", ...] (or remove keypoints/).',
                "warning",
            )
        return
    from jaxpose.io.keypoints import read_keypoints

    if not keypoint_files(session):
        report.add(
            folder,
            None,
            "session.toml has [keypoints] but no camera has a keypoints file.",
            "Add keypoints/<camera>.csv (DeepLabCut) or remove [keypoints].",
        )
        return
    frames = max(report.frame_counts.values(), default=None)
    sizes = None if rig is None else tuple(tuple(int(v) for v in s) for s in rig.sizes)
    kp = report.guard(folder, lambda: read_keypoints(session, frames, sizes))
    report.keypoints = kp
    for note in getattr(kp, "warnings", ()):
        report.add(folder, None, note, None, "warning")


def _check_rig(session: Session, report: _Report) -> None:
    from jaxpose.calib.sanity import rig_findings

    report.rig = _check_calibration(session, report)
    if report.rig is not None:  # a broken camera's rig is not built upon (clicks, keypoints)
        report.rig = _add_rig_findings(session, report, rig_findings(report.rig))


def _check_rig_detections(session: Session, report: _Report) -> None:
    """Each camera's reprojection of the points the others triangulate from the detections."""
    from jaxpose.io.rig_sanity import detection_findings

    if report.rig is not None:
        found = detection_findings(report.rig, report.keypoints, report.clicks)
        _add_rig_findings(session, report, found)


def _add_rig_findings(session: Session, report: _Report, findings):
    """The calibration sanity findings as problems; the rig, or None where one is an error."""
    for f in findings:
        report.add(session.calibration_toml, f.camera, f.message, f.fix, f.severity)
    return None if any(f.severity == "error" for f in findings) else report.rig


# The checks, in order, each with the area its problems count against (a command heeds only
# the areas it reads: see `blocking`). A check is ``fn(session, report)``: it adds problems and
# may leave facts on the report (frame counts, image sizes, the usable rig) for later checks.
# A new check is a function here and one line below.
CHECKS: tuple[tuple[str, Callable[[Session, _Report], None]], ...] = (
    ("videos", _check_videos),
    ("videos", _check_sources),
    ("board", _check_board_spec),
    ("board", _check_board_images),
    ("rig", _check_rig),
    ("init", lambda session, report: _check_init(session, report, report.rig)),
    ("truth", _check_truth),
    ("keypoints", lambda session, report: _check_keypoints(session, report, report.rig)),
    ("rig", _check_rig_detections),
)


def _few(items: list, n: int = 5) -> str:
    items = list(items)
    text = ", ".join(str(i) for i in items[:n])
    return text + (f" (+{len(items) - n} more)" if len(items) > n else "")
