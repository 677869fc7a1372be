"""The session folder: ``session.toml`` and where each file of a recording lives.

Layout (also in the README's data-set section)::

    session/
      session.toml  calibration/<camera>/NNNN.png  videos/<camera>.mp4 | videos/<camera>/NNNNNN.png
      init.toml  keypoints/<camera>.csv  calibration.toml  truth/  runs/<run-name>/
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from jaxpose.config import parse_section, read_toml, unknown_key_error
from jaxpose.errors import JaxposeError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")


@dataclass(frozen=True)
class RecordingSpec:
    """``[recording]``: the cameras and frame rate."""

    cameras: tuple[str, ...]
    fps: float = 70.0
    root_cameras: tuple[str, ...] = ()


def chessboard_points(inner_corners: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner corners in the board frame (mm, z = 0), in OpenCV's row-major detection order."""
    cols, rows = inner_corners
    jj, ii = np.mgrid[0:rows, 0:cols]
    pts = np.stack([ii.ravel(), jj.ravel(), np.zeros(cols * rows)], axis=1)
    return pts * float(square_mm)


@dataclass(frozen=True)
class BoardSpec:
    """``[board]``: the calibration board.

    ``legacy_pattern``: a ChArUco board printed by OpenCV before 4.6 (and by anipose), whose
    first square is white where the board has an even number of square rows.
    The checks that need OpenCV (dictionary, marker size) are in
    :func:`jaxpose.calib.boards.validate_board`.
    """

    kind: Literal["chessboard", "charuco"] = "chessboard"
    inner_corners: tuple[int, int] = (9, 6)
    square_mm: float = 25.0
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False

    @property
    def n_corners(self) -> int:
        return self.inner_corners[0] * self.inner_corners[1]


@dataclass(frozen=True)
class AnimalSpec:
    """``[animal]``: the legs and joints to track."""

    legs: tuple[str, ...] = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
    joints_per_leg: int = 5
    reference_points: int = 2


@dataclass(frozen=True)
class KeypointsSpec:
    """``[keypoints]``: which DeepLabCut/SLEAP body part is which joint (root→tip per leg),
    and ``body``: detected parts that are on no leg (head, abdomen marks, antenna bases),
    which move rigidly with the body. ``individual``: the animal to read from files that hold
    several (a DeepLabCut multi-animal ``individuals`` row, SLEAP tracks); None = the file's
    only one."""

    parts: dict[str, tuple[str, ...]] = field(default_factory=dict)
    min_likelihood: float = 0.5
    body: tuple[str, ...] = ()
    individual: str | None = None


@dataclass(frozen=True)
class Session:
    """A parsed session folder. Paths are derived, nothing is read beyond session.toml."""

    root: Path
    recording: RecordingSpec
    board: BoardSpec
    animal: AnimalSpec
    silhouette: dict[str, Any] = field(default_factory=dict)
    keypoints: KeypointsSpec | None = None
    animal_given: bool = True
    skeleton: dict[str, Any] | None = None

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.recording.cameras

    @property
    def n_cams(self) -> int:
        return len(self.recording.cameras)

    @property
    def toml_path(self) -> Path:
        return self.root / "session.toml"

    @property
    def calibration_toml(self) -> Path:
        return self.root / "calibration.toml"

    @property
    def init_toml(self) -> Path:
        return self.root / "init.toml"

    @property
    def truth_dir(self) -> Path:
        return self.root / "truth"

    def run_dir(self, name: str) -> Path:
        """``runs/NAME/``; a name that is a path (``/abs``, ``..``, ``a/b``) is refused."""
        return self.root / "runs" / check_run_name(name)

    def calibration_images(self, camera: str) -> list[Path]:
        """Board images of one camera, sorted by name (a name = one instant)."""
        folder = self.root / "calibration" / camera
        if not folder.is_dir():
            return []
        return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)

    def calibration_video(self, camera: str) -> Path | None:
        for suffix in VIDEO_SUFFIXES:
            p = self.root / "calibration" / f"{camera}{suffix}"
            if p.is_file():
                return p
        return None

    def video_source(self, camera: str) -> Path | None:
        """``videos/<camera>.mp4`` (or another video suffix) or the ``videos/<camera>/`` folder."""
        for suffix in VIDEO_SUFFIXES:
            p = self.root / "videos" / f"{camera}{suffix}"
            if p.is_file():
                return p
        folder = self.root / "videos" / camera
        if folder.is_dir():
            return folder
        return None

    def camera_index(self, camera: str) -> int:
        try:
            return self.recording.cameras.index(camera)
        except ValueError:
            raise JaxposeError(
                f"camera '{camera}' is not in [recording] cameras {list(self.cameras)}.",
                file=self.toml_path,
            ) from None


_SECTIONS = ("recording", "board", "animal", "silhouette", "keypoints", "skeleton")
_RUN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")


def check_run_name(name: str, *, file: Path | None = None, key: str = "--run") -> str:
    """``name`` if it is a plain folder name, else a JaxposeError: a run name is a name.

    Runs are written to ``SESSION/runs/NAME/`` and a fresh run clears that folder's outputs, so
    a name that is a path would reach outside the session.
    """
    if isinstance(name, str) and _RUN_NAME.fullmatch(name):
        return name
    raise JaxposeError(
        f"run name {name!r} is not a plain folder name: runs go to SESSION/runs/NAME/ and a "
        "name may use only letters, digits, '_', '-' and '.' (not first), at most 100.",
        file=file,
        key=key,
        fix="Choose a name such as 'first' or 'lr-0.1'.",
    )


def parse_session(data: dict[str, Any], root: Path) -> Session:
    """Build a Session from the parsed TOML of ``root/session.toml``."""
    file = root / "session.toml"
    for key in data:
        if key not in _SECTIONS:
            raise unknown_key_error(key, list(_SECTIONS), file, "")
    if "recording" not in data:
        raise JaxposeError(
            "the [recording] table is missing.",
            file=file,
            key="recording",
            fix="Add [recording] with cameras = [...].",
        )
    recording = parse_section(RecordingSpec, data["recording"], file=file, section="recording")
    if not recording.fps > 0:
        raise JaxposeError(
            f"must be a positive frame rate, got {recording.fps}.", file=file, key="recording.fps"
        )
    if not recording.cameras:
        raise JaxposeError("no cameras listed.", file=file, key="recording.cameras")
    if len(set(recording.cameras)) != len(recording.cameras):
        raise JaxposeError("a camera is listed twice.", file=file, key="recording.cameras")
    for cam in recording.root_cameras:
        if cam not in recording.cameras:
            raise JaxposeError(
                f"root camera '{cam}' is not one of the cameras {list(recording.cameras)}.",
                file=file,
                key="recording.root_cameras",
            )
    board = parse_section(BoardSpec, data.get("board"), file=file, section="board")
    if min(board.inner_corners) < 2 or board.square_mm <= 0:
        raise JaxposeError(
            f"inner_corners {list(board.inner_corners)} / square_mm {board.square_mm} is no board.",
            file=file,
            key="board",
        )
    if board.kind == "charuco" and board.marker_mm is None:
        raise JaxposeError("a charuco board needs marker_mm.", file=file, key="board.marker_mm")
    animal = parse_section(AnimalSpec, data.get("animal"), file=file, section="animal")
    twice = sorted({leg for leg in animal.legs if animal.legs.count(leg) > 1})
    if twice:
        raise JaxposeError(
            f"lists leg {', '.join(repr(leg) for leg in twice)} twice: each leg is one chain "
            "with its own name.",
            file=file,
            key="animal.legs",
            fix="Remove the repeated name, or rename it (e.g. L1, L2, R1, R2).",
        )
    if animal.joints_per_leg < 2:
        raise JaxposeError(
            "needs at least 2 joints per leg.", file=file, key="animal.joints_per_leg"
        )
    silhouette = data.get("silhouette", {})
    if not isinstance(silhouette, dict):
        raise JaxposeError("must be a table.", file=file, key="silhouette")
    keypoints = None
    if "keypoints" in data:
        if not isinstance(data["keypoints"], dict):
            raise JaxposeError("must be a table of legs.", file=file, key="keypoints")
        table = dict(data["keypoints"])
        min_likelihood = table.pop("min_likelihood", 0.5)
        body = table.pop("body", [])
        individual = {"individual": table.pop("individual")} if "individual" in table else {}
        for leg in table:
            if leg not in animal.legs:
                raise unknown_key_error(
                    leg,
                    list(animal.legs) + ["min_likelihood", "body", "individual"],
                    file,
                    "keypoints",
                )
        parsed = parse_section(
            KeypointsSpec,
            {"parts": table, "min_likelihood": min_likelihood, "body": body, **individual},
            file=file,
            section="keypoints",
        )
        if parsed.individual is not None and not parsed.individual.strip():
            raise JaxposeError(
                "is empty; it names the animal to read from files that hold several.",
                file=file,
                key="keypoints.individual",
                fix='Write the individual\'s name, e.g. individual = "mouse1", or remove the key.',
            )
        on_legs = _legs_of_parts(parsed.parts, file)
        for part in parsed.body:
            if part in on_legs or parsed.body.count(part) > 1:
                where = f"leg {on_legs[part]}" if part in on_legs else "body twice"
                raise JaxposeError(
                    f"lists '{part}', which is already listed for {where}: a body part is "
                    "either a leg's joint or a body point, once.",
                    file=file,
                    key="keypoints.body",
                )
        for leg, parts in parsed.parts.items():
            if len(parts) != animal.joints_per_leg:
                raise JaxposeError(
                    f"lists {len(parts)} body parts, expected {animal.joints_per_leg}.",
                    file=file,
                    key=f"keypoints.{leg}",
                )
        keypoints = parsed
    skeleton = data.get("skeleton")
    if skeleton is not None and not isinstance(skeleton, dict):
        raise JaxposeError(
            "must be a table (preset, nodes, edges, rigid, symmetry, limbs, priors).",
            file=file,
            key="skeleton",
        )
    return Session(
        root, recording, board, animal, dict(silhouette), keypoints, "animal" in data,
        None if skeleton is None else dict(skeleton),
    )  # fmt: skip


def _legs_of_parts(parts: dict[str, tuple[str, ...]], file: Path) -> dict[str, str]:
    """Body part → its leg; a part on two legs (or twice on one) is refused.

    One detection cannot be two joints: read twice, it would pose one leg exactly on the
    other. (Shared nodes would need a skeleton that says so; there is none yet.)
    """
    on_legs: dict[str, str] = {}
    for leg, names in parts.items():
        for part in names:
            if names.count(part) > 1:
                raise JaxposeError(
                    f"lists body part '{part}' twice on leg {leg}: each joint is its own "
                    "body part.",
                    file=file,
                    key=f"keypoints.{leg}",
                    fix="List each joint's body part once, root to tip.",
                )
            first = on_legs.get(part)
            if first is not None:
                same = tuple(parts[first]) == tuple(names)
                raise JaxposeError(
                    f"lists body part '{part}' on leg {first} and on leg {leg}"
                    + (f" (leg {leg} repeats leg {first}'s list)" if same else "")
                    + ": one detection cannot be two joints, the one leg would be posed "
                    "exactly on the other.",
                    file=file,
                    key=f"keypoints.{leg}",
                    fix=f"Give leg {leg} its own body parts (or remove it from [animal] legs).",
                )
            on_legs[part] = leg
    return on_legs


def load_session(root: str | Path) -> Session:
    """Read and validate ``root/session.toml``."""
    root = Path(root)
    if not root.is_dir():
        raise JaxposeError("session folder not found.", file=root, fix="Check the path.")
    file = root / "session.toml"
    if not file.is_file():
        raise JaxposeError(
            "session.toml is missing.",
            file=file,
            fix="Every session folder needs one; see the data-set layout in the README.",
        )
    return parse_session(read_toml(file), root)


def session_to_dict(session: Session) -> dict[str, Any]:
    """The TOML data of a Session (for writers such as the synthetic generator)."""
    from jaxpose.config import to_dict

    out: dict[str, Any] = {
        "recording": to_dict(session.recording),
        "board": to_dict(session.board),
        "animal": to_dict(session.animal),
    }
    if session.silhouette:
        out["silhouette"] = dict(session.silhouette)
    if session.keypoints is not None:
        out["keypoints"] = {
            **session.keypoints.parts,
            "min_likelihood": session.keypoints.min_likelihood,
        }
        if session.keypoints.body:
            out["keypoints"]["body"] = list(session.keypoints.body)
        if session.keypoints.individual is not None:
            out["keypoints"]["individual"] = session.keypoints.individual
    if session.skeleton is not None:
        out["skeleton"] = dict(session.skeleton)
    return out


__all__ = [
    "AnimalSpec",
    "BoardSpec",
    "KeypointsSpec",
    "RecordingSpec",
    "Session",
    "check_run_name",
    "load_session",
    "parse_session",
    "session_to_dict",
]
