"""`jaxpose annotate`: a local web page for clicking the first frame's joints; writes init.toml.

The page (``static/index.html``) shows the annotated frame of every camera. The user picks a
target (a reference mark, or a leg's joint root→tip), clicks it in each view where it is
visible, and moves to the next. The geometry stays here in Python, on the rig of
``calibration.toml``: for every change the page posts its clicks and gets back the epipolar
curves of the active target from the other views (curves, since the lenses distort) and the
reprojection of every target seen in two views, so a bad click stands out. Saving validates
the clicks as ``jaxpose track`` will, then writes ``init.toml`` atomically.

The server binds 127.0.0.1 only, answers only requests addressed to that host, and accepts
writes only with the random token it put in the page's address.
"""

from __future__ import annotations

import secrets
import sys
import threading
import webbrowser
from dataclasses import dataclass
from http.server import ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.annotate.page_handler import PageHandler
from jaxpose.annotate.request_body import READ_TIMEOUT_S
from jaxpose.errors import JaxposeError
from jaxpose.io.init_file import InitClicks, init_to_dict, parse_init, read_init, write_init
from jaxpose.io.session import Session, load_session

EPIPOLAR_SAMPLES = 64


@dataclass(frozen=True)
class Target:
    """One point to click: a reference mark or a joint of a leg."""

    id: str
    label: str
    leg: int  # -1 for a reference mark
    index: int  # joint index (root = 0) or reference index


def targets_of(session: Session) -> list[Target]:
    """Reference marks first (they carry the roots), then each leg's joints root→tip."""
    out = [
        Target(f"ref:{r}", f"reference {r}", -1, r) for r in range(session.animal.reference_points)
    ]
    n = session.animal.joints_per_leg
    for li, leg in enumerate(session.animal.legs):
        for j in range(n):
            name = "root" if j == 0 else ("tip" if j == n - 1 else f"joint {j}")
            out.append(Target(f"{leg}:{j}", f"{leg} {name}", li, j))
    return out


class Annotation:
    """The session, its rig in session camera order, and the geometry the page asks for."""

    def __init__(self, session_dir: str | Path):
        from jaxpose.io.rigfile import read_rig

        self.session = load_session(session_dir)
        path = self.session.calibration_toml
        if not path.is_file():
            raise JaxposeError(
                "the annotation page needs the camera rig, and calibration.toml is missing.",
                file=path,
                fix=f"Run `jaxpose calibrate {self.session.root}` first (or copy a "
                "calibration.toml there); the epipolar guides and triangulation need it.",
            )
        rig, _ = read_rig(path)
        missing = [c for c in self.session.cameras if c not in rig.names]
        if missing:
            raise JaxposeError(
                f"has no camera {missing} of session.toml.",
                file=path,
                fix=f"Re-run `jaxpose calibrate {self.session.root}`.",
            )
        from jaxpose.geometry import stack_cameras

        self.rig = stack_cameras([rig[list(rig.names).index(c)] for c in self.session.cameras])
        self.targets = targets_of(self.session)
        self.frame = 0
        self.initial: InitClicks | None = None
        if self.session.init_toml.is_file():
            try:
                self.initial = read_init(self.session.init_toml, self.session)
                self.frame = self.initial.frame
            except JaxposeError:
                self.initial = None  # an invalid file is replaced on save, not a reason to stop
        self._images: dict[str, bytes] = {}
        self._sizes: dict[str, tuple[int, int]] = {}
        self._lock = threading.Lock()
        self._build_geometry()

    # -- images ------------------------------------------------------------------------------

    def frame_png(self, cam: str) -> bytes:
        """The annotated frame of one camera, PNG-encoded (read once)."""
        import cv2

        from jaxpose.report.overlays import iter_frames

        with self._lock:
            if cam not in self._images:
                source = self.session.video_source(cam)
                if source is None:
                    raise JaxposeError(
                        f"no video for camera '{cam}'.",
                        file=self.session.root / "videos",
                        fix="Run `jaxpose check` to see what is missing.",
                    )
                image = None
                for t, frame in enumerate(iter_frames(source)):
                    if t == self.frame:
                        image = frame
                        break
                if image is None:
                    raise JaxposeError(
                        f"frame {self.frame} of camera '{cam}' cannot be read.",
                        file=source,
                        fix="Run `jaxpose check` on the session.",
                    )
                ok, data = cv2.imencode(".png", image)
                self._images[cam] = data.tobytes()
                self._sizes[cam] = (int(image.shape[1]), int(image.shape[0]))
            return self._images[cam]

    # -- geometry ----------------------------------------------------------------------------

    def _build_geometry(self) -> None:
        from jaxpose.geometry.numpy_twin import RigGeometry

        self.geometry = RigGeometry(self.rig)

    def clicks_array(self, clicks: dict) -> np.ndarray:
        """Page clicks ``{cam: {target: [x, y] | null}}`` → ``(cams, targets, 2)``, NaN unseen."""
        out = np.full((self.session.n_cams, len(self.targets), 2), np.nan)
        index = {t.id: k for k, t in enumerate(self.targets)}
        for cam, table in (clicks or {}).items():
            if cam not in self.session.cameras or not isinstance(table, dict):
                continue
            c = self.session.cameras.index(cam)
            for tid, xy in table.items():
                if tid in index and isinstance(xy, (list, tuple)) and len(xy) == 2:
                    try:
                        out[c, index[tid]] = [float(xy[0]), float(xy[1])]
                    except (TypeError, ValueError):
                        continue
        return out

    def solve(self, clicks: dict, active: str | None) -> dict[str, Any]:
        """Triangulated reprojections of all targets and epipolar curves of the active one."""
        pts = self.clicks_array(clicks)
        points_3d = self.geometry.triangulate(pts)
        proj = self.geometry.project(points_3d)
        finite = np.all(np.isfinite(points_3d), axis=-1)
        cams = self.session.cameras
        reprojection: dict[str, dict[str, list[float]]] = {c: {} for c in cams}
        errors: dict[str, dict[str, float]] = {c: {} for c in cams}
        for k, t in enumerate(self.targets):
            if not finite[k]:
                continue
            for c, cam in enumerate(cams):
                if not np.all(np.isfinite(proj[c, k])):
                    continue
                reprojection[cam][t.id] = [float(v) for v in proj[c, k]]
                if np.all(np.isfinite(pts[c, k])):
                    errors[cam][t.id] = float(np.linalg.norm(proj[c, k] - pts[c, k]))
        epipolar: dict[str, list[dict]] = {c: [] for c in cams}
        ids = [t.id for t in self.targets]
        if active in ids:
            k = ids.index(active)
            for a, cam_a in enumerate(cams):
                if not np.all(np.isfinite(pts[a, k])):
                    continue
                curves = self.geometry.epipolar_curves(a, pts[a, k], EPIPOLAR_SAMPLES)
                for b, cam_b in enumerate(cams):
                    if len(curves[b]):
                        epipolar[cam_b].append({"from": cam_a, "points": curves[b].tolist()})
        return {"reprojection": reprojection, "errors": errors, "epipolar": epipolar}

    # -- init.toml ---------------------------------------------------------------------------

    def to_init(self, clicks: dict) -> InitClicks:
        """The page's clicks as InitClicks, validated exactly as init.toml is when read."""
        pts = self.clicks_array(clicks)
        n_legs, n_joints = len(self.session.animal.legs), self.session.animal.joints_per_leg
        n_ref = self.session.animal.reference_points
        joints = np.full((self.session.n_cams, n_legs, n_joints, 2), np.nan)
        reference = np.full((self.session.n_cams, n_ref, 2), np.nan)
        for k, t in enumerate(self.targets):
            if t.leg < 0:
                reference[:, t.index] = pts[:, k]
            else:
                joints[:, t.leg, t.index] = pts[:, k]
        clicks_obj = InitClicks(self.frame, joints, reference)
        parse_init(init_to_dict(clicks_obj, self.session), self.session, self.session.init_toml)
        return clicks_obj

    def save(self, clicks: dict) -> Path:
        """Validate and write init.toml (atomically)."""
        return write_init(self.session.init_toml, self.to_init(clicks), self.session)

    def state(self) -> dict[str, Any]:
        """What the page needs to start: cameras, sizes, targets, the clicks of an init.toml."""
        for cam in self.session.cameras:
            self.frame_png(cam)
        clicks: dict[str, dict[str, list[float]]] = {c: {} for c in self.session.cameras}
        if self.initial is not None:
            for c, cam in enumerate(self.session.cameras):
                for t in self.targets:
                    xy = (
                        self.initial.reference_2d[c, t.index]
                        if t.leg < 0
                        else self.initial.joints_2d[c, t.leg, t.index]
                    )
                    if np.all(np.isfinite(xy)):
                        clicks[cam][t.id] = [float(xy[0]), float(xy[1])]
        return {
            "session": self.session.root.name,
            "frame": self.frame,
            "cameras": [
                {"name": c, "width": self._sizes[c][0], "height": self._sizes[c][1]}
                for c in self.session.cameras
            ],
            "legs": list(self.session.animal.legs),
            "targets": [{"id": t.id, "label": t.label, "leg": t.leg} for t in self.targets],
            "clicks": clicks,
            "init_file": str(self.session.init_toml),
        }


# -- HTTP ---------------------------------------------------------------------------------------


class AnnotationServer(ThreadingHTTPServer):
    """The page's HTTP server on 127.0.0.1; ``url`` includes the write token."""

    daemon_threads = True

    def __init__(self, annotation: Annotation, port: int = 0, read_timeout: float = READ_TIMEOUT_S):
        super().__init__(("127.0.0.1", port), PageHandler)
        self.annotation = annotation
        self.read_timeout = read_timeout
        self.token = secrets.token_urlsafe(16)
        self.saved = threading.Event()
        self.quit = threading.Event()
        self._thread: threading.Thread | None = None

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A failure outside a handler's answer: one line, no traceback (a client that went
        away, none)."""
        error = sys.exc_info()[1]
        if isinstance(error, (ConnectionError, TimeoutError)):
            return
        what = f"{type(error).__name__}: {' '.join(str(error).split())[:200]}"
        print(f"annotation page: a request failed ({what})", file=sys.stderr)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/?token={self.token}"

    def start(self) -> AnnotationServer:
        """Serve in a background thread (for tests and embedding)."""
        self._thread = threading.Thread(target=self.serve_forever, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self.shutdown()
        self.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)


def start_server(session_dir: str | Path, port: int = 0) -> AnnotationServer:
    """Build the annotation and start its server in a background thread."""
    annotation = Annotation(session_dir)
    try:
        return AnnotationServer(annotation, port).start()
    except OSError as e:
        raise JaxposeError(
            f"cannot listen on 127.0.0.1:{port} ({e.strerror or e}).",
            key="port",
            fix="Pick another --port, or 0 for any free one.",
        ) from e


def serve(session_dir: str | Path, port: int = 0, open_browser: bool = True) -> None:
    """Run the annotation page until the user quits it (button) or presses Ctrl-C."""
    server = start_server(session_dir, port)
    print(f"annotation page: {server.url}")
    print("click the joints, save, then press 'Save and quit' (or Ctrl-C here).")
    if open_browser:
        webbrowser.open(server.url)
    try:
        while not server.quit.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    if server.saved.is_set():
        print(f"wrote {server.annotation.session.init_toml}")
    else:
        print("nothing saved; init.toml is unchanged.")
