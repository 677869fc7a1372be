"""The board as referee: the truth-free score in mm, against an independent NumPy/OpenCV/SciPy
version, and what it sees of a wrong rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from jaxpose.calib.referee import adjacent_pairs, board_score
from jaxpose.geometry.camera import make_camera
from jaxpose.synth.board_corners import ring_rig, synthetic_boards


@pytest.fixture(scope="module")
def boards():
    rig = ring_rig(4, seed=3)
    return synthetic_boards(rig, 12, inner_corners=(7, 5), square_mm=20.0, noise_px=0.2, seed=4)


def _kmat(cam):
    fx, fy = np.asarray(cam.focal)
    cx, cy = np.asarray(cam.center)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _reference(rig, corners, board_points):
    """cv2.undistortPoints, an SVD DLT refined to the least reprojection error by scipy's
    least_squares, then the board placed by scipy's Rotation.align_vectors."""
    n_cams, n_inst, n_corners, _ = corners.shape
    cams = [rig[c] for c in range(n_cams)]
    ks = [_kmat(c) for c in cams]
    ds = [np.asarray(c.dist) for c in cams]
    rvs = [np.asarray(c.rvec) for c in cams]
    tvs = [np.asarray(c.tvec) for c in cams]
    projs = [k @ np.c_[cv2.Rodrigues(r)[0], t] for k, r, t in zip(ks, rvs, tvs, strict=True)]
    out = np.full((n_inst, n_corners), np.nan)
    for b in range(n_inst):
        seen = np.all(np.isfinite(corners[:, b]), axis=-1)  # (cams, corners)
        idx = np.nonzero(seen.sum(0) >= 2)[0]
        pts = np.full((n_corners, 3), np.nan)
        if len(idx) < 4:
            continue
        for j in idx:
            rows, uv = [], {}
            for c in np.nonzero(seen[:, j])[0]:
                u = cv2.undistortPoints(corners[c, b, j].reshape(1, 1, 2), ks[c], ds[c], P=ks[c])
                x, y = uv[c] = u.ravel()
                rows += [x * projs[c][2] - projs[c][0], y * projs[c][2] - projs[c][1]]
            h = np.linalg.svd(np.array(rows))[2][-1]
            # the maximum-likelihood point (in undistorted pixels) from the linear start
            views = np.nonzero(seen[:, j])[0]
            obs = np.array([uv[c] for c in views])

            def resid(x, views=views, obs=obs):
                hom = np.array([projs[c] @ np.r_[x, 1.0] for c in views])
                return (hom[:, :2] / hom[:, 2:] - obs).ravel()

            pts[j] = least_squares(resid, h[:3] / h[3], xtol=1e-12, ftol=1e-12).x
        ok = np.all(np.isfinite(pts), axis=1)
        if ok.sum() < 4:
            continue
        src = board_points[ok] - board_points[ok].mean(0)
        dst = pts[ok] - pts[ok].mean(0)
        rot, _ = Rotation.align_vectors(dst, src)
        placed = rot.apply(src) + pts[ok].mean(0)
        out[b, ok] = np.linalg.norm(pts[ok] - placed, axis=1)
    return out


def test_board_score_matches_an_independent_reference(boards):
    sb = synthetic_boards(boards.rig, 12, inner_corners=(7, 5), square_mm=20.0, noise_px=0.05)
    score = board_score(sb.rig, sb.corners, sb.board_points, 20.0)
    ref = _reference(sb.rig, sb.corners, sb.board_points)
    assert score.instants == int(np.any(np.isfinite(ref), axis=1).sum()) >= 8
    np.testing.assert_array_equal(np.isfinite(score.residuals_mm), np.isfinite(ref))
    np.testing.assert_allclose(score.residuals_mm, ref, atol=2e-3, equal_nan=True)
    r = ref[np.isfinite(ref)]
    assert abs(score.rms_mm / np.sqrt(np.mean(r**2)) - 1) < 0.01
    assert abs(score.median_mm / np.median(r) - 1) < 0.02
    assert score.per_instant[0].rms_mm == max(s.rms_mm for s in score.per_instant)


def test_noise_free_corners_score_zero(boards):
    exact = synthetic_boards(
        boards.rig, 12, inner_corners=(7, 5), square_mm=20.0, noise_px=0.0, seed=4
    )
    score = board_score(exact.rig, exact.corners, exact.board_points, 20.0)
    assert score.rms_mm < 1e-6 and abs(score.square_error_mm) < 1e-6


def test_a_wrong_rig_scores_worse(boards):
    """A rig 1% too wide (every translation scaled) keeps the pixels but misses the ruler."""
    good = board_score(boards.rig, boards.corners, boards.board_points, 20.0)
    r = boards.rig
    wide = make_camera(r.rvec, np.asarray(r.tvec) * 1.01, r.focal, r.center, r.dist, names=r.names)
    bad = board_score(wide, boards.corners, boards.board_points, 20.0)
    assert bad.square_bias_mm > 0.15 and abs(good.square_bias_mm) < 0.02
    assert bad.rms_mm > good.rms_mm


def test_adjacent_pairs_of_a_chessboard():
    from jaxpose.calib.boards import chessboard_points

    pairs = adjacent_pairs(chessboard_points((4, 3), 10.0), 10.0)
    assert len(pairs) == 3 * 3 + 4 * 2  # row neighbours + column neighbours


def test_report_3d_panel_ticks_apart_and_labels_inside(boards):
    """Issue 16: the rig panel's ticks overlapped and 'z (mm)' was clipped at the edge."""
    from types import SimpleNamespace

    from jaxpose.calib.report import report_figure

    rig = boards.rig
    names = rig.names
    result = SimpleNamespace(
        rig=rig,
        camera_rms_px=dict.fromkeys(names, 0.1),
        views_per_camera=dict.fromkeys(names, 10),
        rms_px=0.1,
        rejected=[],
        detections=None,
        view_rms_px=np.full((len(names), 12), 0.1),
        board_poses=boards.board_poses,
        board_points=boards.board_points,
        metadata={"reference_camera": names[0]},
        board_score=board_score(rig, boards.corners, boards.board_points, 20.0),
    )
    fig = report_figure(result)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    page = fig.bbox
    ax3d = next(a for a in fig.axes if a.name == "3d")
    for axis in (ax3d.xaxis, ax3d.yaxis, ax3d.zaxis):
        label = axis.label.get_window_extent(renderer)
        assert page.x0 <= label.x0 and label.x1 <= page.x1, axis.label.get_text()
        assert page.y0 <= label.y0 and label.y1 <= page.y1, axis.label.get_text()
        boxes = [t.get_window_extent(renderer) for t in axis.get_ticklabels() if t.get_text()]
        boxes = [b for b in boxes if b.width > 0]
        assert len(boxes) >= 2
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                assert not boxes[i].overlaps(boxes[j]), axis.label.get_text()
    import matplotlib.pyplot as plt

    plt.close(fig)
