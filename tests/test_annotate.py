"""The annotation page end to end in headless Chromium: click the true joints, save, check.

The clicks are the truth projected with OpenCV (an independent camera model); the written
init.toml must hold them, and triangulating it must give back the true joints.
"""

from __future__ import annotations

import shutil
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
_JITTED: dict = {}


def _jitted(name: str):
    """One jitted jaxpose.geometry function per test run (jit compiles far faster than eager)."""
    if name not in _JITTED:
        import jax

        import jaxpose.geometry

        _JITTED[name] = jax.jit(getattr(jaxpose.geometry, name))
    return _JITTED[name]


ZOOM = 1  # sub-pixel clicks all the same (pointer events carry fractions)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


@pytest.fixture(scope="module")
def session(tmp_path_factory, request) -> Path:
    """A synthetic session whose calibration.toml is the true rig, without init.toml."""
    out = tmp_path_factory.mktemp("annotate") / "session"
    try:
        import jaxpose.synth.writer  # noqa: F401

        source = request.getfixturevalue("synth_session")
        # board images are not needed here (and are most of the folder)
        shutil.copytree(source, out, ignore=shutil.ignore_patterns("runs", "calibration"))
    except ImportError:
        from bad_inputs.build import build_valid_session

        build_valid_session(out)
    shutil.copy(out / "truth" / "calibration.toml", out / "calibration.toml")
    (out / "init.toml").unlink(missing_ok=True)
    return out


def _true_clicks(session: Path):
    """Per camera, per target id: the OpenCV projection of the true point, when in the image."""
    s = load_session(session)
    rig, _ = read_rig(session / "calibration.toml")
    with np.load(session / "truth" / "joints.npz") as z:
        joints, reference = z["joints"][0], z["reference"][0]
    points = {f"ref:{r}": reference[r] for r in range(s.animal.reference_points)}
    for li, leg in enumerate(s.animal.legs):
        for j in range(s.animal.joints_per_leg):
            points[f"{leg}:{j}"] = joints[li, j]
    clicks: dict[str, dict[str, np.ndarray]] = {}
    for cam in s.cameras:
        c = list(rig.names).index(cam)
        k = np.array(
            [
                [rig.focal[c, 0], 0, rig.center[c, 0]],
                [0, rig.focal[c, 1], rig.center[c, 1]],
                [0, 0, 1.0],
            ]
        )
        width, height = rig.sizes[c]
        rot, _ = cv2.Rodrigues(np.asarray(rig.rvec[c]))
        clicks[cam] = {}
        for tid, xyz in points.items():
            if (rot @ xyz + np.asarray(rig.tvec[c]))[2] <= 0:
                continue
            px, _ = cv2.projectPoints(
                xyz[None],
                np.asarray(rig.rvec[c]),
                np.asarray(rig.tvec[c]),
                k,
                np.asarray(rig.dist[c]),
            )
            u, v = px.ravel()
            if 2 <= u <= width - 3 and 2 <= v <= height - 3:
                clicks[cam][tid] = np.array([u, v])
    return s, points, clicks


def test_page_geometry_matches_the_jax_core(session):
    """The page's OpenCV/numpy geometry against jaxpose.geometry on the session's rig."""
    from jaxpose.geometry import stack_cameras
    from jaxpose.geometry.numpy_twin import RigGeometry

    s = load_session(session)
    rig, _ = read_rig(session / "calibration.toml")
    rig = stack_cameras([rig[list(rig.names).index(c)] for c in s.cameras])
    geometry = RigGeometry(rig)
    with np.load(session / "truth" / "joints.npz") as z:
        # the shape of every target of the page: the browser test then reuses the compile
        points = np.concatenate([z["reference"][0], z["joints"][0].reshape(-1, 3)])
    pixels = geometry.project(points)
    np.testing.assert_allclose(pixels, np.asarray(_jitted("project_rig")(rig, points)), atol=1e-6)
    pixels[0, :5] = np.nan  # unseen in one view
    np.testing.assert_allclose(geometry.triangulate(pixels), points, atol=1e-6)
    # clicks are 1 px off: the page and the core must still give the same points
    clicked = pixels + np.random.default_rng(0).normal(size=pixels.shape)
    np.testing.assert_allclose(
        geometry.triangulate(clicked), np.asarray(_jitted("triangulate")(rig, clicked)), atol=1e-6
    )
    # the true point's image lies on the epipolar curve of its image in another view
    curves = geometry.epipolar_curves(1, pixels[1, 7], samples=200)
    for c in range(2, s.n_cams):
        assert _distance_to_polyline(pixels[c, 7], curves[c]) < 0.05, c


def _distance_to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    t = np.clip(np.sum((p - a) * (b - a), axis=1) / np.sum((b - a) ** 2, axis=1), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)))


def test_missing_rig_is_a_clear_error(tmp_path):
    from bad_inputs.build import build_valid_session

    from jaxpose.annotate.server import start_server

    session = build_valid_session(tmp_path / "s")
    (session / "calibration.toml").unlink()
    with pytest.raises(JaxposeError, match="calibration.toml") as info:
        start_server(session)
    assert "jaxpose calibrate" in info.value.message


@pytest.mark.browser
@pytest.mark.slow
def test_click_save_triangulate(session):
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no chromium binary (apt-get install chromium)")
    playwright = pytest.importorskip("playwright.sync_api")
    from jaxpose.annotate.server import start_server

    s, points, clicks = _true_clicks(session)
    server = start_server(session)
    try:
        # writes need the page's token; other hosts are refused
        request = urllib.request.Request(
            server.url.split("?")[0] + "api/save", data=b"{}", method="POST"
        )
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=10)
        assert refused.value.code == 403
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 2400, "height": 1150})
            page.goto(server.url)
            page.wait_for_selector("body[data-ready=yes]", timeout=60_000)
            page.select_option("#zoom", str(ZOOM))
            boxes = {cam: page.locator(f"#canvas-{cam}").bounding_box() for cam in s.cameras}
            for k, tid in enumerate(points):
                if k:
                    page.keyboard.press("n")  # next target (the list starts at the first)
                active = page.get_attribute("#targets li.active", "data-target")
                assert active == tid
                for cam in s.cameras:
                    if tid in clicks[cam]:
                        u, v = clicks[cam][tid]
                        box = boxes[cam]
                        page.mouse.click(box["x"] + (u + 0.5) * ZOOM, box["y"] + (v + 0.5) * ZOOM)
            page.click("#save")
            page.wait_for_selector("body[data-saved]", timeout=30_000)
            status = page.inner_text("#status")
            browser.close()
    finally:
        server.close()
    assert "saved" in status, status
    init = read_init(session / "init.toml", s)
    ids = list(points)
    written = np.full((s.n_cams, len(ids), 2), np.nan)
    expected = np.full_like(written, np.nan)
    for c, cam in enumerate(s.cameras):
        for k, tid in enumerate(ids):
            leg, j = tid.split(":")
            j = int(j)
            written[c, k] = (
                init.reference_2d[c, j]
                if leg == "ref"
                else init.joints_2d[c, s.animal.legs.index(leg), j]
            )
            if tid in clicks[cam]:
                expected[c, k] = clicks[cam][tid]
    np.testing.assert_array_equal(np.isnan(written), np.isnan(expected))
    np.testing.assert_allclose(
        written[np.isfinite(written)], expected[np.isfinite(expected)], atol=0.05
    )
    rig, _ = read_rig(session / "calibration.toml")
    order = [list(rig.names).index(c) for c in s.cameras]
    from jaxpose.geometry import stack_cameras

    rig = stack_cameras([rig[i] for i in order])
    recovered = np.asarray(_jitted("triangulate")(rig, written))
    truth = np.array([points[t] for t in ids])
    error = np.linalg.norm(recovered - truth, axis=-1)
    assert np.all(error < 1.0), error.max()
