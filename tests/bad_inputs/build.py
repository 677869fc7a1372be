"""The bad-input corpus: a small valid session, and ≥ 30 ways of breaking it.

Each case is a name, a mutation of a freshly built valid session, the command that must refuse
it, and words its message must contain (the file and the fix). Run as a script to write the
whole corpus beside this file's caller for a look::

    python tests/bad_inputs/build.py OUT
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from jaxpose.io.atomic import save_npz, write_text

CAMERAS = ("cam0", "cam1", "cam2")
LEGS = ("L1", "R1")
JOINTS = 3
N_REF = 2
FRAMES = 4
SIZE = (96, 72)  # width, height
FOCAL = 110.0


def _rig_arrays():
    """Three cameras on a ring 300 mm from the origin, looking at it."""
    rvecs, tvecs = [], []
    for i in range(len(CAMERAS)):
        angle = 2 * np.pi * i / len(CAMERAS)
        center = np.array([300 * np.cos(angle), 300 * np.sin(angle), 120.0])
        forward = -center / np.linalg.norm(center)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])
        rvec, _ = cv2.Rodrigues(rot)
        rvecs.append(rvec.ravel())
        tvecs.append(-rot @ center)
    return np.array(rvecs), np.array(tvecs)


def rig_dict() -> dict:
    rvecs, tvecs = _rig_arrays()
    out = {}
    for i, cam in enumerate(CAMERAS):
        out[f"cam_{i}"] = {
            "name": cam,
            "size": list(SIZE),
            "matrix": [[FOCAL, 0.0, SIZE[0] / 2], [0.0, FOCAL, SIZE[1] / 2], [0.0, 0.0, 1.0]],
            "distortions": [0.0, 0.0, 0.0, 0.0, 0.0],
            "rotation": rvecs[i].tolist(),
            "translation": tvecs[i].tolist(),
        }
    out["metadata"] = {"note": "bad-input corpus rig"}
    return out


def truth_points(frames: int = FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """Joints (frames, legs, joints, 3) and reference (frames, n_ref, 3) in mm near the origin."""
    rng = np.random.default_rng(0)
    base = rng.uniform(-20, 20, size=(len(LEGS), JOINTS, 3))
    drift = np.linspace(0, 2, frames)[:, None, None, None] * np.array([1.0, 0.5, 0.0])
    reference = np.array([[0.0, -4.0, 5.0], [0.0, 4.0, 5.0]])
    return base[None] + drift, np.broadcast_to(reference, (frames, N_REF, 3)).copy()


def project(points: np.ndarray) -> np.ndarray:
    """(cams, *n, 2) pixel projections (no distortion) of world points."""
    rvecs, tvecs = _rig_arrays()
    out = []
    for r, t in zip(rvecs, tvecs, strict=True):
        px, _ = cv2.projectPoints(points.reshape(-1, 3), r, t, _k(), np.zeros(5))
        out.append(px.reshape(points.shape[:-1] + (2,)))
    return np.array(out)


def _k() -> np.ndarray:
    return np.array([[FOCAL, 0, SIZE[0] / 2], [0, FOCAL, SIZE[1] / 2], [0, 0, 1.0]])


def session_dict() -> dict:
    return {
        "recording": {"fps": 70.0, "cameras": list(CAMERAS), "root_cameras": ["cam0", "cam1"]},
        "board": {"kind": "chessboard", "inner_corners": [4, 3], "square_mm": 10.0},
        "animal": {"legs": list(LEGS), "joints_per_leg": JOINTS, "reference_points": N_REF},
        "silhouette": {"method": "chroma"},
    }


def init_dict() -> dict:
    joints, reference = truth_points()
    j2d = project(joints[0])
    r2d = project(reference[0])
    out: dict = {"frame": 0}
    for c, cam in enumerate(CAMERAS):
        table = {"reference": r2d[c].tolist()}
        for li, leg in enumerate(LEGS):
            table[leg] = j2d[c, li].tolist()
        out[cam] = table
    return out


def _frame(i: int) -> np.ndarray:
    image = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    image[:] = (200, 60, 30)  # blue background (BGR)
    cv2.circle(image, (SIZE[0] // 2 + i, SIZE[1] // 2), 8, (20, 20, 20), -1)
    return image


def write_mp4(path: Path, frames: int, size: tuple[int, int] = SIZE) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 70.0, size)
    for i in range(frames):
        writer.write(cv2.resize(_frame(i), size))
    writer.release()


def build_valid_session(out: Path) -> Path:
    """A complete, valid, tiny session: 3 cameras (two as PNG folders, one as MP4), 4 frames."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "session.toml", tomli_w.dumps(session_dict()))
    for cam in CAMERAS:
        for instant in ("0000", "0001", "0002"):
            p = out / "calibration" / cam / f"{instant}.png"
            p.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(p), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    for cam in CAMERAS[:2]:
        for i in range(FRAMES):
            p = out / "videos" / cam / f"{i:06d}.png"
            p.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(p), _frame(i))
    write_mp4(out / "videos" / f"{CAMERAS[2]}.mp4", FRAMES)
    write_text(out / "calibration.toml", tomli_w.dumps(rig_dict()))
    write_text(out / "init.toml", tomli_w.dumps(init_dict()))
    write_text(out / "truth" / "calibration.toml", tomli_w.dumps(rig_dict()))
    joints, reference = truth_points()
    save_npz(out / "truth" / "joints.npz", joints=joints, reference=reference)
    return out


# -- mutations -------------------------------------------------------------------------------


def _edit_toml(name: str, fn: Callable[[dict], None]) -> Callable[[Path], None]:
    import tomllib

    def mutate(root: Path) -> None:
        path = root / name
        data = tomllib.loads(path.read_text())
        fn(data)
        path.write_text(tomli_w.dumps(data))

    return mutate


def _replace_text(name: str, old: str, new: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        path = root / name
        text = path.read_text()
        assert old in text, (old, name)
        path.write_text(text.replace(old, new, 1))

    return mutate


def _remove(rel: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        p = root / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    return mutate


def _write_bytes(rel: str, data: bytes) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        (root / rel).write_bytes(data)

    return mutate


def _write_text(rel: str, text: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        (root / rel).write_text(text)

    return mutate


def _truncate(rel: str, keep: float) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        p = root / rel
        data = p.read_bytes()
        p.write_bytes(data[: int(len(data) * keep)])

    return mutate


def _set(path_keys: tuple, value) -> Callable[[dict], None]:
    def fn(data: dict) -> None:
        d = data
        for k in path_keys[:-1]:
            d = d[k]
        d[path_keys[-1]] = value

    return fn


def _delete(path_keys: tuple) -> Callable[[dict], None]:
    def fn(data: dict) -> None:
        d = data
        for k in path_keys[:-1]:
            d = d[k]
        del d[path_keys[-1]]

    return fn


def _rename_key(path_keys: tuple, new: str) -> Callable[[dict], None]:
    def fn(data: dict) -> None:
        d = data
        for k in path_keys[:-1]:
            d = d[k]
        d[new] = d.pop(path_keys[-1])

    return fn


def _both(*fns: Callable[[Path], None]) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        for fn in fns:
            fn(root)

    return mutate


def _extra_frame(root: Path) -> None:
    cv2.imwrite(str(root / "videos" / "cam0" / f"{FRAMES:06d}.png"), _frame(FRAMES))


def _gap_in_frames(root: Path) -> None:
    (root / "videos" / "cam1" / "000002.png").rename(root / "videos" / "cam1" / "000009.png")


def _wrong_size_frame(root: Path) -> None:
    cv2.imwrite(str(root / "videos" / "cam0" / "000001.png"), np.zeros((50, 60, 3), np.uint8))


def _wrong_size_camera(root: Path) -> None:
    for p in (root / "videos" / "cam1").iterdir():
        cv2.imwrite(str(p), np.zeros((SIZE[1] * 2, SIZE[0] * 2, 3), np.uint8))


def _short_video(root: Path) -> None:
    write_mp4(root / "videos" / "cam2.mp4", FRAMES - 1)


def _empty_videos(root: Path) -> None:
    shutil.rmtree(root / "videos")
    (root / "videos").mkdir()


def _board_instant_missing(root: Path) -> None:
    (root / "calibration" / "cam1" / "0001.png").unlink()


def _board_size_differs(root: Path) -> None:
    for p in (root / "calibration" / "cam2").iterdir():
        cv2.imwrite(str(p), np.zeros((SIZE[1] // 2, SIZE[0] // 2), np.uint8))


def _truth_shape(root: Path) -> None:
    joints, reference = truth_points()
    save_npz(root / "truth" / "joints.npz", joints=joints[:, :, :2], reference=reference)


def _truth_frames(root: Path) -> None:
    joints, reference = truth_points(FRAMES + 3)
    save_npz(root / "truth" / "joints.npz", joints=joints, reference=reference)


def _keypoints(parts: tuple[str, ...], frames: int) -> Callable[[Path], None]:
    """[keypoints] L1 = parts, and DeepLabCut CSVs with body parts L1_a, L1_b, L1_c."""

    def mutate(root: Path) -> None:
        _edit_toml("session.toml", _set(("keypoints",), {"L1": list(parts)}))(root)
        names = ("L1_a", "L1_b", "L1_c")
        header = "scorer" + ",dlc" * 9 + "\nbodyparts," + ",".join(n for n in names for _ in "xyl")
        header += "\ncoords" + ",x,y,likelihood" * 3 + "\n"
        rows = "".join(f"{i}" + ",1,1,0.9" * 3 + "\n" for i in range(frames))
        (root / "keypoints").mkdir()
        for cam in CAMERAS:
            (root / "keypoints" / f"{cam}.csv").write_text(header + rows)

    return mutate


def _keypoint_line(cam: str, line: int, text: str) -> Callable[[Path], None]:
    """Line ``line`` (1-based) of keypoints/<cam>.csv replaced by ``text``."""

    def mutate(root: Path) -> None:
        path = root / "keypoints" / f"{cam}.csv"
        lines = path.read_text().splitlines()
        lines[line - 1] = text
        path.write_text("\n".join(lines) + "\n")

    return mutate


def _two_individuals(root: Path) -> None:
    """keypoints/cam0.csv as a DeepLabCut multi-animal file of mice m1 and m2."""
    names = ("L1_a", "L1_b", "L1_c")
    cols = [(a, n) for a in ("m1", "m2") for n in names]
    header = "scorer" + ",dlc" * 18 + "\nindividuals," + ",".join(a for a, _ in cols for _ in "xyl")
    header += "\nbodyparts," + ",".join(n for _, n in cols for _ in "xyl")
    header += "\ncoords" + ",x,y,likelihood" * 6 + "\n"
    rows = "".join(f"{i}" + ",1,1,0.9" * 6 + "\n" for i in range(FRAMES))
    (root / "keypoints" / "cam0.csv").write_text(header + rows)


def _outside_click(root: Path) -> None:
    _edit_toml("init.toml", _set(("cam0", "L1"), [[500.0, 10.0], [10.0, 10.0], [11.0, 12.0]]))(root)


def _swap_rig_names(root: Path) -> None:
    def fn(data: dict) -> None:
        data["cam_0"]["name"], data["cam_1"]["name"] = data["cam_1"]["name"], data["cam_0"]["name"]

    _edit_toml("calibration.toml", fn)(root)


def _half_the_frames(root: Path) -> None:
    for i in range(FRAMES // 2, FRAMES):
        (root / "videos" / "cam1" / f"{i:06d}.png").unlink()


@dataclass(frozen=True)
class Case:
    """One bad input: how to make it, which command must refuse it, what the message says."""

    name: str
    mutate: Callable[[Path], None]
    expect: tuple[str, ...]
    args: tuple[str, ...] = ("check", "{session}")
    needs: str | None = None  # a module the command needs (the case is skipped without it)
    # damaged frames: usable (exit 0, the frames named); `track` leaves those views out of them
    usable: bool = False

    def argv(self, session: Path) -> list[str]:
        return [a.format(session=session) for a in self.args]


def _nothing(root: Path) -> None:
    pass


def _bad_experiment_config(root: Path) -> None:
    (root / "exp.toml").write_text("[track]\nchunk_sise = 5\n")


def _nan_in_rig(root: Path) -> None:
    _edit_toml("calibration.toml", _set(("cam_1", "translation"), [0.0, float("nan"), 300.0]))(root)


_NAN = float("nan")
_TWO_OF_THREE = [[10.0, 10.0], [10.0, 10.0], [_NAN, _NAN]]
_HALF_NAN = [[_NAN, 3.0], [1.0, 2.0]]

CASES: tuple[Case, ...] = (
    Case("no_session_toml", _remove("session.toml"), ("session.toml", "missing")),
    Case(
        "session_toml_syntax",
        _write_bytes("session.toml", b"[recording\ncameras = 1"),
        ("session.toml", "not valid TOML"),
    ),
    Case(
        "misspelled_session_key",
        _edit_toml("session.toml", _rename_key(("recording", "cameras"), "camras")),
        ("session.toml", "camras", "cameras"),
    ),
    Case(
        "unknown_session_table",
        _edit_toml("session.toml", _set(("tracking",), {"a": 1})),
        ("session.toml", "tracking"),
    ),
    Case(
        "negative_fps",
        _edit_toml("session.toml", _set(("recording", "fps"), -70.0)),
        ("session.toml", "fps"),
    ),
    Case(
        "fps_is_text",
        _edit_toml("session.toml", _set(("recording", "fps"), "seventy")),
        ("session.toml", "recording.fps", "number"),
    ),
    Case(
        "duplicate_camera",
        _edit_toml("session.toml", _set(("recording", "cameras"), ["cam0", "cam0", "cam2"])),
        ("session.toml", "twice"),
    ),
    Case(
        "root_camera_unknown",
        _edit_toml("session.toml", _set(("recording", "root_cameras"), ["cam7"])),
        ("session.toml", "cam7"),
    ),
    Case(
        "wrong_board_size",
        _edit_toml("session.toml", _set(("board", "inner_corners"), [1, 6])),
        ("session.toml", "board"),
    ),
    Case(
        "board_kind_unknown",
        _edit_toml("session.toml", _set(("board", "kind"), "checker")),
        ("session.toml", "board.kind", "chessboard"),
    ),
    Case(
        "one_joint_per_leg",
        _edit_toml("session.toml", _set(("animal", "joints_per_leg"), 1)),
        ("session.toml", "joints_per_leg"),
    ),
    Case("missing_camera_folder", _remove("videos/cam1"), ("videos", "cam1")),
    Case(
        "camera_renamed_in_session",
        _edit_toml("session.toml", _set(("recording", "cameras"), ["cam0", "camX", "cam2"])),
        ("camX",),
    ),
    Case("empty_videos_folder", _empty_videos, ("videos", "cam0")),
    # without videos/ a session with board images is a calibration-only one (check: a
    # warning), which track refuses; without board images too, check refuses it
    Case(
        "no_videos_folder", _both(_remove("videos"), _remove("calibration")), ("videos", "missing")
    ),
    Case(
        "no_videos_folder_for_track",
        _remove("videos"),
        ("videos",),
        args=("track", "{session}"),
        needs="jaxpose.track.pipeline",
    ),
    Case(
        "empty_frame_folder",
        _both(_remove("videos/cam0"), lambda r: (r / "videos" / "cam0").mkdir()),
        ("videos/cam0", "no images"),
    ),
    Case(
        "unreadable_image",
        _write_bytes("videos/cam0/000002.png", b"not a png at all"),
        ("000002.png", "cannot be read"),
        usable=True,
    ),
    Case(
        "zero_byte_image",
        _write_bytes("videos/cam1/000003.png", b""),
        ("000003.png", "cannot be read"),
        usable=True,
    ),
    Case(
        "truncated_last_image",
        _truncate("videos/cam1/000003.png", 0.4),
        ("000003.png", "cannot be read"),
        usable=True,
    ),
    Case("truncated_video", _truncate("videos/cam2.mp4", 0.5), ("cam2.mp4",)),
    Case("garbage_video", _write_bytes("videos/cam2.mp4", b"\x00" * 64), ("cam2.mp4", "opened")),
    Case("frame_counts_differ", _extra_frame, ("frame counts", "cam0: 5")),
    Case("shorter_video", _short_video, ("frame counts", "cam2: 3")),
    Case("frame_numbers_gap", _gap_in_frames, ("videos/cam1", "contiguous"), usable=True),
    Case("wrong_image_size_one_frame", _wrong_size_frame, ("000001.png", "60x50"), usable=True),
    Case("wrong_image_size_camera", _wrong_size_camera, ("calibration.toml", "192x144")),
    Case("board_instant_missing", _board_instant_missing, ("calibration/cam1", "0001")),
    Case("board_size_differs", _board_size_differs, ("calibration/cam2", "48x36")),
    Case(
        "no_board_images_no_rig",
        _both(_remove("calibration"), _remove("calibration.toml")),
        ("calibration", "calibration.toml"),
    ),
    Case("nan_in_rig", _nan_in_rig, ("calibration.toml", "cam_1.translation", "NaN")),
    Case(
        "rig_camera_missing",
        _edit_toml("calibration.toml", _set(("cam_2", "name"), "cam9")),
        ("calibration.toml", "cam2"),
    ),
    Case(
        "rig_unknown_key",
        _edit_toml("calibration.toml", _set(("cam_0", "focus"), 1.0)),
        ("calibration.toml", "focus"),
    ),
    Case(
        "rig_bad_matrix",
        _edit_toml("calibration.toml", _set(("cam_0", "matrix"), [[1.0, 0.0], [0.0, 1.0]])),
        ("calibration.toml", "cam_0.matrix", "shape"),
    ),
    Case(
        "init_wrong_joint_count",
        _edit_toml("init.toml", _set(("cam0", "L1"), [[1.0, 2.0], [3.0, 4.0]])),
        ("init.toml", "cam0.L1", "3 points"),
    ),
    Case(
        "init_joint_in_one_view_only",
        _both(
            _edit_toml("init.toml", _set(("cam1", "R1"), _TWO_OF_THREE)),
            _edit_toml("init.toml", _set(("cam2", "R1"), _TWO_OF_THREE)),
        ),
        ("init.toml", "R1", "joint 2", "cam0", "another view"),
    ),
    Case(
        "init_unknown_leg",
        _edit_toml("init.toml", _rename_key(("cam0", "L1"), "L9")),
        ("init.toml", "L9"),
    ),
    Case(
        "init_unknown_camera",
        _edit_toml("init.toml", _rename_key(("cam0",), "cam7")),
        ("init.toml", "cam7"),
    ),
    Case(
        "init_frame_negative", _edit_toml("init.toml", _set(("frame",), -1)), ("init.toml", "frame")
    ),
    Case(
        "init_frame_past_end",
        _edit_toml("init.toml", _set(("frame",), 99)),
        ("init.toml", "frame", "99"),
    ),
    Case("init_click_outside_image", _outside_click, ("init.toml", "cam0", "outside")),
    Case(
        "init_half_nan_point",
        _edit_toml("init.toml", _set(("cam0", "reference"), _HALF_NAN)),
        ("init.toml",),
    ),
    Case("truth_wrong_shape", _truth_shape, ("joints.npz", "shape")),
    Case("truth_frames_differ", _truth_frames, ("joints.npz", "frames")),
    Case(
        "truth_not_npz",
        _write_bytes("truth/joints.npz", b"PK\x03\x04broken"),
        ("joints.npz", "npz"),
    ),
    Case(
        "keypoints_missing_part",
        _keypoints(("L1_a", "L1_b", "L1_d"), FRAMES),
        ("cam0.csv", "L1_d", "session.toml"),
    ),
    Case(
        "keypoints_rows_differ",
        _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES - 1),
        ("cam0.csv", "cam0.csv: 3", "every frame"),
    ),
    Case(
        "keypoints_not_dlc",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _write_bytes("keypoints/cam1.csv", b"x,y\n1,2\n"),
        ),
        ("cam1.csv", "DeepLabCut"),
    ),
    Case(
        "keypoints_frame_twice",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _keypoint_line("cam1", 6, "1" + ",1,1,0.9" * 3),
        ),
        ("cam1.csv", "frame 1", "line 5", "line 6"),
    ),
    Case(
        "keypoints_index_not_a_frame",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _keypoint_line("cam2", 5, "frame one" + ",1,1,0.9" * 3),
        ),
        ("cam2.csv", "line 5", "frame number"),
    ),
    Case(
        "keypoints_likelihood_above_one",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _keypoint_line("cam1", 6, "2,1,1,0.9,1,1,37.5,1,1,0.9"),
        ),
        ("cam1.csv", "L1_b", "likelihood", "37.5", "line 6"),
    ),
    Case(
        "keypoints_two_individuals",
        _both(_keypoints(("L1_a", "L1_b", "L1_c"), FRAMES), _two_individuals),
        ("cam0.csv", "'m1', 'm2'", "keypoints.individual"),
    ),
    Case(
        "keypoints_unknown_individual",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _two_individuals,
            _edit_toml("session.toml", _set(("keypoints", "individual"), "m3")),
        ),
        ("cam0.csv", "'m3'", "'m1', 'm2'"),
    ),
    Case(
        "keypoints_part_on_two_legs",
        _both(
            _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES),
            _edit_toml("session.toml", _set(("keypoints", "R1"), ["L1_c", "L1_d", "L1_e"])),
        ),
        ("session.toml", "keypoints.R1", "'L1_c'", "leg L1", "leg R1"),
    ),
    Case(
        "animal_leg_listed_twice",
        _edit_toml("session.toml", _set(("animal", "legs"), [*LEGS, LEGS[0]])),
        ("session.toml", "animal.legs", "twice"),
    ),
    # the other commands refuse bad input as clearly, and write nothing
    Case(
        "track_without_init",
        _remove("init.toml"),
        ("init.toml", "annotate"),
        ("track", "{session}"),
        "jaxpose.track.pipeline",
    ),
    Case(
        "track_without_rig",
        _remove("calibration.toml"),
        ("calibration.toml", "calibrate"),
        ("track", "{session}"),
        "jaxpose.track.pipeline",
    ),
    Case(
        "track_unknown_config_key",
        _bad_experiment_config,
        ("exp.toml", "chunk_sise", "chunk_size"),
        ("track", "{session}", "--config", "{session}/exp.toml"),
        "jaxpose.track.pipeline",
    ),
    Case(
        "track_config_missing",
        _nothing,
        ("nothere.toml",),
        ("track", "{session}", "--config", "{session}/nothere.toml"),
        "jaxpose.track.pipeline",
    ),
    Case(
        "annotate_without_rig",
        _remove("calibration.toml"),
        ("calibration.toml", "calibrate"),
        ("annotate", "{session}", "--no-browser"),
    ),
    Case(
        "plot_unknown_run", _nothing, ("poses.npz", "track"), ("plot", "{session}", "--run", "nope")
    ),
    Case(
        "evaluate_unknown_run",
        _nothing,
        ("nope", "track"),
        ("evaluate", "{session}", "--run", "nope"),
        "jaxpose.experiment.evaluate",
    ),
    Case("run_config_missing", _nothing, ("missing.toml",), ("run", "{session}/missing.toml")),
    Case("synth_zero_frames", _nothing, ("--frames",), ("synth", "{session}/new", "--frames", "0")),
    Case(
        "calibrate_blank_boards",
        _remove("calibration.toml"),
        ("calibration",),
        ("calibrate", "{session}"),
        "jaxpose.calib.pipeline",
    ),
    Case("check_no_folder", _nothing, ("nowhere", "not found"), ("check", "{session}/nowhere")),
    # numbers that are no numbers
    Case(
        "fps_infinite",
        _edit_toml("session.toml", _set(("recording", "fps"), float("inf"))),
        ("session.toml", "recording.fps", "finite"),
    ),
    Case(
        "board_square_infinite",
        _edit_toml("session.toml", _set(("board", "square_mm"), float("-inf"))),
        ("session.toml", "board.square_mm", "finite"),
    ),
    Case(
        "track_config_infinite",
        _write_text("exp.toml", "[track]\nflag_rms_px = inf\n"),
        ("exp.toml", "track.flag_rms_px", "finite"),
        ("track", "{session}", "--config", "{session}/exp.toml"),
        "jaxpose.track.pipeline",
    ),
    # check and track give one verdict (the same words, both refuse); swapped clicks: the
    # corpus's legs are a few px apart, tests/test_check.py swaps them on the default session
    *(
        Case(f"{prefix}{name}", mutate, expect, (command, "{session}"), needs)
        for prefix, command, needs in (
            ("", "check", None),
            ("track_", "track", "jaxpose.track.pipeline"),
        )
        for name, mutate, expect in (
            ("rig_cameras_swapped", _swap_rig_names, ("calibration.toml", "order", "swapped")),
            ("camera_with_half_the_frames", _half_the_frames, ("frame counts", "cam1", "10%")),
        )
    ),
    # a run name is a name: never a path out of SESSION/runs/
    *(
        Case(
            f"{command}_run_name_{kind}",
            _nothing,
            ("--run", "plain folder name"),
            (command, "{session}", "--run", name),
            None if command == "plot" else "jaxpose.track.pipeline",
        )
        for command in ("track", "evaluate", "plot")
        for kind, name in (("absolute", "{session}/../elsewhere"), ("parent", "../../x"))
    ),
)


def build_case(case: Case, out: Path) -> Path:
    """A valid session at ``out`` with ``case``'s mutation applied."""
    build_valid_session(out)
    case.mutate(out)
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__)
        return 2
    out = Path(argv[0])
    for case in CASES:
        build_case(case, out / case.name)
    build_valid_session(out / "valid")
    print(f"wrote {len(CASES)} bad sessions and one valid one under {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
