"""Board detection in the calibration images (OpenCV), parallel, cached, orientation-resolved.

Chessboards: ``findChessboardCorners`` + ``cornerSubPix``, falling back to
``findChessboardCornersSB`` where ``checkChessboard`` sees a board (or the other way round,
``[calibration] detector = "sb"``). ChArUco: ``cv2.aruco.CharucoDetector.detectBoard``
(corners by id).

A chessboard has no printed origin, and OpenCV returns its corners starting from either end.
When ``cols + rows`` (inner corners) is odd, the two squares diagonally outside the first and the
last corner have opposite colours, so the order is made consistent by putting the first corner
next to the *dark* one (the image intensity decides). When ``cols + rows`` is even the board looks
the same turned by 180°; :mod:`jaxpose.calib.extrinsics` then resolves the order from the
geometry of views taken together.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.calib.boards import board_points, charuco_board, validate_board
from jaxpose.calib.config import CalibrationConfig
from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import save_npz
from jaxpose.io.session import BoardSpec, Session

CACHE_NAME = "detections.npz"


@dataclass(frozen=True)
class Detections:
    """Board corners of every camera at every instant.

    Attributes:
        cameras: camera names (session order).
        instants: instant names (image stems shared across cameras), sorted.
        corners: ``(cams, instants, n_corners, 2)`` px, NaN where not detected.
        present: ``(cams, instants)`` an image exists for that camera and instant.
        image_sizes: ``(cams, 2)`` width, height.
        sources: per camera, the image file (or ``video#frame``) of each instant ("" if none).
        board_points: ``(n_corners, 3)`` mm.
        symmetric: the board looks the same turned by 180° (orientation left to geometry).
        deferred: ``(cams, instants)`` images where the classic chessboard detector failed
            but ``checkChessboard`` sees a board, and the sector detector was left for
            :func:`detect_deferred` (``detect_session(..., defer_fallback=True)``), or None.
        keys: per camera, each instant's detection-cache key ("" where none), or None.
    """

    cameras: tuple[str, ...]
    instants: tuple[str, ...]
    corners: np.ndarray
    present: np.ndarray
    image_sizes: np.ndarray
    sources: tuple[tuple[str, ...], ...]
    board_points: np.ndarray
    symmetric: bool
    deferred: np.ndarray | None = None
    keys: tuple[tuple[str, ...], ...] | None = None

    @classmethod
    def of_corners(cls, cameras, corners: np.ndarray, image_sizes, board_points) -> Detections:
        """Known corners ``(cams, instants, n, 2)`` (NaN = unseen) as detections of images that
        all exist (synthetic boards, no files): instants named ``0000``..., no sources."""
        n_cams, n_inst = corners.shape[:2]
        return cls(
            tuple(cameras),
            tuple(f"{i:04d}" for i in range(n_inst)),
            corners,
            np.ones((n_cams, n_inst), bool),
            np.array(image_sizes),
            tuple(tuple("" for _ in range(n_inst)) for _ in range(n_cams)),
            board_points,
            True,
        )

    @property
    def found(self) -> np.ndarray:
        """``(cams, instants)`` a board was detected."""
        return np.any(np.all(np.isfinite(self.corners), axis=-1), axis=-1)


def is_symmetric(spec: BoardSpec) -> bool:
    """A chessboard whose 180° turn looks the same (cols + rows even)."""
    return spec.kind == "chessboard" and sum(spec.inner_corners) % 2 == 0


def _sample(gray: np.ndarray, xy: np.ndarray, radius: float) -> float:
    h, w = gray.shape
    r = max(1, int(round(radius)))
    x, y = int(round(xy[0])), int(round(xy[1]))
    x0, x1 = np.clip([x - r, x + r + 1], 0, w)
    y0, y1 = np.clip([y - r, y + r + 1], 0, h)
    if x1 <= x0 or y1 <= y0:
        return float("nan")
    return float(gray[y0:y1, x0:x1].mean())


def orient_chessboard(gray: np.ndarray, corners: np.ndarray, inner: tuple[int, int]) -> np.ndarray:
    """Reverse the corner order if the square outside the first corner is the lighter one.

    Only meaningful when ``cols + rows`` is odd (the two end squares differ in colour).
    """
    cols, rows = inner
    g = corners.reshape(rows, cols, 2)
    dx0, dy0 = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
    dx1, dy1 = g[-1, -1] - g[-1, -2], g[-1, -1] - g[-2, -1]
    p0 = g[0, 0] - 0.5 * dx0 - 0.5 * dy0
    p1 = g[-1, -1] + 0.5 * dx1 + 0.5 * dy1
    radius = 0.2 * min(np.linalg.norm(dx0), np.linalg.norm(dy0))
    i0, i1 = _sample(gray, p0, radius), _sample(gray, p1, radius)
    if np.isfinite(i0) and np.isfinite(i1) and i0 > i1:
        return corners[::-1].copy()
    return corners


def _refine(gray: np.ndarray, corners: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``cornerSubPix`` with a window that stays inside each corner's own squares."""
    import cv2

    corners = np.ascontiguousarray(corners, dtype=np.float32).reshape(-1, 1, 2)
    grid = corners.reshape(size[1], size[0], 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
        np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
    )
    half = int(np.clip(0.4 * spacing, 2, 10))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)


def _classic(gray: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
    import cv2

    # no CALIB_CB_NORMALIZE_IMAGE: with the adaptive threshold it found the same boards (660
    # rendered and 26 real images; corners within 6e-4 px) in half the time; an image too dim
    # for it still gets the sector detector, which normalizes
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FAST_CHECK
    ok, corners = cv2.findChessboardCorners(gray, size, flags=flags)
    return _refine(gray, corners, size) if ok else None


def _sector(gray: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
    import cv2

    # without CALIB_CB_ACCURACY (which upsamples the image: twice the time), refined like the
    # classic corners: on the rendered boards the classic detector missed, 0.04 px mean
    # against 0.65 px with ACCURACY (one board 6.9 px off), in 0.14 s against 0.26 s
    ok, corners = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    return _refine(gray, corners, size) if ok else None


def detect_chessboard(
    gray: np.ndarray, inner: tuple[int, int], first: str = "classic", fallback: bool = True
) -> np.ndarray | None:
    """Inner corners ``(cols*rows, 2)`` of a chessboard in a grayscale image, or None.

    ``first = "classic"``: ``findChessboardCorners`` + ``cornerSubPix`` (window sized to the
    squares), then ``findChessboardCornersSB`` where that fails; ``"sb"``: the other way round.
    On rendered boards with known corners the classic path was 3x more accurate than the sector
    detector with ``CALIB_CB_ACCURACY`` (mean 0.04 px against 0.10 px) and 20x faster; the
    sector detector's corners are refined by ``cornerSubPix`` like the classic ones.
    """
    import cv2

    size = (int(inner[0]), int(inner[1]))
    methods = (_classic, _sector) if first == "classic" else (_sector, _classic)
    corners = methods[0](gray, size)
    # the sector detector takes ~1 s to give up on an image without a whole board: ask the
    # cheap checkChessboard (~10 ms) first
    if corners is None and fallback and (first != "classic" or cv2.checkChessboard(gray, size)):
        corners = methods[1](gray, size)
    if corners is None:
        return None
    corners = np.asarray(corners, dtype=float).reshape(-1, 2)
    if sum(inner) % 2 == 1:
        corners = orient_chessboard(gray, corners, inner)
    return corners


def detect_charuco(gray: np.ndarray, spec: BoardSpec, min_corners: int) -> np.ndarray | None:
    """ChArUco corners ``(n_corners, 2)`` (NaN where not seen), or None."""
    import cv2

    board = charuco_board(spec)
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < max(min_corners, 4):
        return None
    n = spec.n_corners
    out = np.full((n, 2), np.nan)
    ids = np.asarray(ids).ravel()
    out[ids] = np.asarray(corners, dtype=float).reshape(-1, 2)
    return out


def detect_image(
    gray: np.ndarray,
    spec: BoardSpec,
    min_corners: int = 6,
    first: str = "classic",
    fallback: bool = True,
) -> np.ndarray:
    """Corners ``(n_corners, 2)`` of one grayscale image; all NaN if no board."""
    if spec.kind == "charuco":
        out = detect_charuco(gray, spec, min_corners)
    else:
        out = detect_chessboard(gray, spec.inner_corners, first, fallback)
    if out is None:
        return np.full((spec.n_corners, 2), np.nan)
    return out


def _dictionary_families() -> dict[str, list[tuple[int, str]]]:
    """Predefined dictionaries grouped by marker family, each family's sizes ascending (the
    smaller dictionaries of a family are the first markers of the larger ones)."""
    from jaxpose.calib.boards import aruco_dictionaries, dictionary_size

    families: dict[str, list[tuple[int, str]]] = {}
    for name in aruco_dictionaries():
        if name != name.upper():
            continue  # DICT_APRILTAG_16h5 is DICT_APRILTAG_16H5 under another name
        families.setdefault(dictionary_family(name), []).append((dictionary_size(name), name))
    return {f: sorted(v) for f, v in families.items()}


def dictionary_family(name: str) -> str:
    """The marker family of a predefined dictionary (``DICT_4X4_1000`` -> ``DICT_4X4``)."""
    head, _, tail = name.rpartition("_")
    return head if tail.isdigit() and head.count("_") == 1 else name


def holds_markers_of(dictionary: str, found: str) -> bool:
    """Whether ``dictionary`` holds every marker of ``found``: the same family, at least as
    large (a family's smaller dictionaries are the first markers of its larger ones)."""
    from jaxpose.calib.boards import dictionary_size

    if dictionary == found:
        return True
    return dictionary_family(dictionary) == dictionary_family(found) and dictionary_size(
        dictionary
    ) >= dictionary_size(found)


def guess_dictionary(images: list[np.ndarray], min_markers: int = 4) -> tuple[str, int] | None:
    """The predefined ArUco dictionary whose markers appear in the images, and how many.

    For each family the largest dictionary is searched, and the smallest of the family that
    holds every id seen is named. None when no family shows ``min_markers`` in one image.
    """
    import cv2

    best: tuple[int, str] | None = None
    for sizes in _dictionary_families().values():
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, sizes[-1][1]))
        detector = cv2.aruco.ArucoDetector(dictionary)
        top, most = -1, 0
        for gray in images:
            _, ids, _ = detector.detectMarkers(gray)
            if ids is not None and len(ids) >= min_markers:
                most, top = len(ids), int(np.max(ids))
                break  # ~0.2 s an image and family: one clear image is enough
        if most and (best is None or most > best[0]):
            name = next(n for size, n in sizes if size > top)
            best = (most, name)
    return None if best is None else (best[1], best[0])


def detection_key(spec: BoardSpec, config: CalibrationConfig) -> str:
    """What a cached detection depends on: every board field, the detector settings, OpenCV,
    and the detection code's own version (the last field: raise it with any change to what
    the detectors return).

    (A ChArUco board's corners are interpolated from its markers with the board's geometry,
    so even ``square_mm`` changes them.)
    """
    import cv2

    board = sorted(dataclasses.asdict(spec).items())
    settings = (config.detector, config.fallback, config.min_corners)
    text = f"{board}|{settings}|{cv2.__version__}|v3"
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _file_key(path: Path, root: Path, board_key: str, extra: str = "") -> str:
    st = path.stat()
    rel = path.relative_to(root).as_posix()
    return f"{rel}{extra}|{st.st_mtime_ns}|{st.st_size}|{board_key}"


def _load_cache(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if not path.is_file():
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            keys, corners, sizes = z["keys"], z["corners"], z["sizes"]
    except (OSError, KeyError, ValueError):
        return {}  # a damaged cache is only a cache: detect again
    return {str(k): (c, s) for k, c, s in zip(keys, corners, sizes, strict=False)}


def _read_gray(path: Path, camera: str) -> np.ndarray:
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise JaxposeError(
            f"camera '{camera}': the image cannot be read.",
            file=path,
            fix="Replace or remove the file (it is empty, truncated or not an image).",
        )
    return gray


def _video_frames(path: Path, camera: str, step: int):
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise JaxposeError(f"camera '{camera}': the video cannot be opened.", file=path)
    i = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if i % step == 0:
                yield i, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            i += 1
    finally:
        cap.release()


def _deferring(spec: BoardSpec, config: CalibrationConfig) -> bool:
    return spec.kind == "chessboard" and config.detector == "classic" and config.fallback


def _classic_or_candidate(gray: np.ndarray, spec: BoardSpec) -> tuple[np.ndarray, bool]:
    """The classic detector's corners (all NaN if it fails), and whether the sector detector
    is worth a try later (``checkChessboard`` sees a board)."""
    import cv2

    corners = detect_chessboard(gray, spec.inner_corners, "classic", fallback=False)
    if corners is not None:
        return corners, False
    size = (int(spec.inner_corners[0]), int(spec.inner_corners[1]))
    return np.full((spec.n_corners, 2), np.nan), bool(cv2.checkChessboard(gray, size))


def detect_session(
    session: Session, config: CalibrationConfig | None = None, defer_fallback: bool = False
) -> Detections:
    """Detect the board in every calibration image (or video frame) of every camera.

    Uses ``config.workers`` threads (OpenCV releases the GIL), shows a progress bar, and keeps
    results in ``calibration/.cache/detections.npz`` keyed by file, mtime, size and board, so a
    second run detects nothing again.

    ``defer_fallback``: for chessboard images (not video frames), the sector detector (about
    0.14 s an image, 11 boards found in 55 tries on the default session: most of the others
    run off the image's edge) is not run here; the images it would be tried on are marked
    ``deferred`` for :func:`detect_deferred`, which tries it where the rig, calibrated from
    the other views, shows the whole board inside the image.

    Raises:
        JaxposeError: a camera has no images, or an image cannot be read.
    """
    config = config or CalibrationConfig()
    spec = validate_board(session.board, session.toml_path)
    root = session.root / "calibration"
    cache_path = root / ".cache" / CACHE_NAME
    board_key = detection_key(spec, config)
    cache = _load_cache(cache_path) if config.cache else {}

    # jobs: (cam index, instant name, source label, key, loader)
    jobs = []
    for c, cam in enumerate(session.cameras):
        images = session.calibration_images(cam)
        video = session.calibration_video(cam)
        if images:
            for p in images:
                key = _file_key(p, session.root, board_key)
                jobs.append((c, p.stem, str(p), key, (lambda p=p, cam=cam: _read_gray(p, cam))))
        elif video is not None:
            for i, gray in _video_frames(video, cam, config.video_step):
                key = _file_key(video, session.root, board_key, f"#{i}")
                jobs.append((c, f"{i:06d}", f"{video}#{i}", key, (lambda g=gray: g)))
        else:
            raise JaxposeError(
                f"camera '{cam}' has no calibration images.",
                file=root / cam,
                fix=f"Put board images in calibration/{cam}/ (png or jpg, one name per instant) "
                f"or a video calibration/{cam}.mp4.",
            )

    defer = defer_fallback and _deferring(spec, config)

    def deferrable(job) -> bool:  # an image file (not a video frame): the sector detector waits
        return defer and "#" not in job[2]

    def work(job):
        c, inst, label, key, load = job
        if deferrable(job):
            if key + "|classic" in cache:
                corners, size = cache[key + "|classic"]
                return corners, size, key + "|candidate" in cache
            gray = load()
            corners, candidate = _classic_or_candidate(gray, spec)
            return corners, np.array([gray.shape[1], gray.shape[0]]), candidate
        if key in cache:
            return (*cache[key], False)
        gray = load()
        corners = detect_image(gray, spec, config.min_corners, config.detector, config.fallback)
        return corners, np.array([gray.shape[1], gray.shape[0]]), False

    todo = [j for j in jobs if (j[3] + "|classic" if deferrable(j) else j[3]) not in cache]
    results = [None] * len(jobs)
    from rich.progress import Progress

    with Progress(disable=not config.progress or not todo, transient=True) as bar:
        task = bar.add_task(f"detecting boards in {len(todo)} images", total=len(jobs))
        workers = config.workers or os.cpu_count() or 1
        with ThreadPoolExecutor(max_workers=min(workers, max(len(todo), 1))) as pool:
            for k, res in enumerate(pool.map(work, jobs)):
                results[k] = res
                bar.advance(task)

    instants = tuple(sorted({j[1] for j in jobs}))
    inst_index = {name: i for i, name in enumerate(instants)}
    n_cams, n_inst, n_corners = session.n_cams, len(instants), spec.n_corners
    corners = np.full((n_cams, n_inst, n_corners, 2), np.nan)
    present = np.zeros((n_cams, n_inst), bool)
    sources = [[""] * n_inst for _ in range(n_cams)]
    sizes: list[dict[tuple[int, int], str]] = [{} for _ in range(n_cams)]
    deferred = np.zeros((n_cams, n_inst), bool)
    keys = [[""] * n_inst for _ in range(n_cams)]
    for job, (cn, size, candidate) in zip(jobs, results, strict=False):
        c, inst, label = job[0], inst_index[job[1]], job[2]
        corners[c, inst] = cn
        present[c, inst] = True
        sources[c][inst] = label
        deferred[c, inst] = candidate
        keys[c][inst] = job[3]
        sizes[c].setdefault((int(size[0]), int(size[1])), label)
    image_sizes = np.zeros((n_cams, 2), int)
    for c, cam in enumerate(session.cameras):
        if len(sizes[c]) > 1:
            listed = "; ".join(f"{w}x{h} ({f})" for (w, h), f in sizes[c].items())
            raise JaxposeError(
                f"camera '{cam}': calibration images differ in size: {listed}.",
                file=root / cam,
                fix="All images of one camera must come from the same sensor mode.",
            )
        image_sizes[c] = next(iter(sizes[c]))

    if config.cache and todo:
        entries: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for job, (cn, size, candidate) in zip(jobs, results, strict=True):
            key = job[3]
            if deferrable(job):
                entries[key + "|classic"] = (cn, size)
                if candidate:
                    entries[key + "|candidate"] = (np.full_like(cn, np.nan), size)
                if key + "|sector" in cache:  # the sector detector's answer stays cached
                    entries[key + "|sector"] = cache[key + "|sector"]
            else:
                entries[key] = (cn, size)
        _save_cache(cache_path, entries)
    return Detections(
        tuple(session.cameras),
        instants,
        corners,
        present,
        image_sizes,
        tuple(tuple(s) for s in sources),
        board_points(spec),
        is_symmetric(spec),
        deferred if defer else None,
        tuple(tuple(k) for k in keys),
    )


def _save_cache(path: Path, entries: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    save_npz(
        path,
        keys=np.array(list(entries)),
        corners=np.stack([v[0] for v in entries.values()]),
        sizes=np.stack([np.asarray(v[1]) for v in entries.values()]),
    )


def detect_deferred(
    session: Session, det: Detections, config: CalibrationConfig, todo: np.ndarray
) -> Detections:
    """Run the sector detector on the deferred images marked in ``todo`` ``(cams,
    instants)``; returns the detections with the boards it found (cached like the others)."""
    config = config or CalibrationConfig()
    spec = session.board
    cache_path = session.root / "calibration" / ".cache" / CACHE_NAME
    cache = _load_cache(cache_path) if config.cache else {}
    views = [(int(c), int(b)) for c, b in zip(*np.nonzero(todo), strict=True)]

    def work(view):
        c, b = view
        key = det.keys[c][b] + "|sector"
        if key in cache:
            return cache[key][0], False
        gray = _read_gray(Path(det.sources[c][b]), det.cameras[c])
        corners = detect_chessboard(gray, spec.inner_corners, "sb", fallback=False)
        if corners is None:
            corners = np.full((spec.n_corners, 2), np.nan)
        return corners, True

    workers = config.workers or os.cpu_count() or 1
    with ThreadPoolExecutor(max_workers=min(workers, max(len(views), 1))) as pool:
        found = list(pool.map(work, views))
    corners = det.corners.copy()
    for (c, b), (cn, _) in zip(views, found, strict=True):
        corners[c, b] = cn
    if config.cache and any(new for _, new in found):
        for (c, b), (cn, _) in zip(views, found, strict=True):
            cache[det.keys[c][b] + "|sector"] = (cn, det.image_sizes[c])
        _save_cache(cache_path, cache)
    return dataclasses.replace(det, corners=corners)
