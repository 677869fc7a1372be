"""Synthetic sessions: layout, ground truth, rendering against independent references."""

from __future__ import annotations

from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import camera_center, project
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.synth.animal import GROUP_A, GROUP_B, link_lengths, simulate_walk
from jaxpose.synth.config import LEGS, KeypointNoise, default_toml_text, load_config
from jaxpose.synth.keypoints import GOOD, MISSING, OUTLIER, OUTSIDE, detect, mirror_partners

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cfg():
    return load_config()


# ---------------------------------------------------------------- config


def test_packaged_default_equals_configs_copy():
    assert (REPO / "configs" / "synthetic_tarantula.toml").read_text() == default_toml_text()


def test_unknown_config_key_is_an_error():
    with pytest.raises(JaxposeError, match="boundary_px"):
        load_config(overrides={"noise": {"boundry_px": 1.0}})
    with pytest.raises(JaxposeError, match="L9"):
        load_config(overrides={"gait": {"hide": [{"leg": "L9", "start": 0, "stop": 3}]}})


def test_overrides_merge_into_nested_tables():
    c = load_config(overrides={"noise": {"boundary_px": 1.0}, "board": {"instants": 7}})
    assert c.noise.boundary_px == 1.0 and c.board.instants == 7
    assert c.noise.hairs == load_config().noise.hairs


# ---------------------------------------------------------------- animal and gait


def test_link_lengths_constant_and_as_configured(cfg):
    m = simulate_walk(300, 3, cfg)
    lengths = np.linalg.norm(np.diff(m.joints, axis=2), axis=-1)
    assert lengths.shape == (300, 8, 4)
    np.testing.assert_allclose(
        lengths, np.broadcast_to(link_lengths(cfg), lengths.shape), atol=1e-9
    )


def test_tetrapod_gait_alternates_and_lifts_tips(cfg):
    m = simulate_walk(400, 1, cfg)
    a = m.contacts[:, [LEGS.index(leg) for leg in GROUP_A]].astype(float)
    b = m.contacts[:, [LEGS.index(leg) for leg in GROUP_B]].astype(float)
    # legs of one group step together, the two groups in antiphase
    within = np.mean([np.corrcoef(a[:, 0], a[:, k])[0, 1] for k in range(1, 4)])
    between = np.mean([np.corrcoef(a[:, k], b[:, k])[0, 1] for k in range(4)])
    assert within > 0.8 and between < -0.2
    # every frame at least three feet on the floor; never all of one group in swing with the other
    assert m.contacts.sum(axis=1).min() >= 3
    tip_z = m.joints[:, :, 4, 2]
    assert np.abs(tip_z[m.contacts]).max() < 1e-9
    swing = ~m.contacts
    assert swing.any()
    for leg in range(8):
        lifted = tip_z[swing[:, leg], leg]
        assert lifted.max() > 0.8 * cfg.gait.swing_height_mm
    # knees up: the femur-patella joint above its neighbours
    j = m.joints
    assert np.all(j[:, :, 2, 2] > j[:, :, 1, 2]) and np.all(j[:, :, 2, 2] > j[:, :, 3, 2])
    # the body walks and turns
    step = np.linalg.norm(m.body_position[-1, :2] - m.body_position[0, :2])
    assert step > 10.0
    heading = np.arctan2(m.body_rotation[:, 1, 0], m.body_rotation[:, 0, 0])
    assert 0.1 < abs(np.unwrap(heading)[-1] - heading[0]) < 3.0


def test_leg_span_and_thickness(cfg):
    m = simulate_walk(1, 0, cfg)
    tips = m.joints[0, :, 4, :2]
    span = max(np.linalg.norm(tips[i] - tips[k]) for i in range(8) for k in range(8))
    assert 100.0 < span < 150.0


# ---------------------------------------------------------------- bad arguments


def test_bad_arguments(tmp_path):
    from jaxpose.synth.writer import write_synthetic_session

    with pytest.raises(JaxposeError, match="frames"):
        write_synthetic_session(tmp_path / "a", frames=0)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(JaxposeError, match="not empty"):
        write_synthetic_session(busy, frames=1)
    assert (busy / "notes.txt").read_text() == "mine"
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(JaxposeError, match="not a folder"):
        write_synthetic_session(afile, frames=1)


# ---------------------------------------------------------------- the written session


def test_session_layout(synth_session):
    s = load_session(synth_session)
    assert s.cameras == tuple(f"cam{i}" for i in range(6))
    assert s.recording.root_cameras == ("cam0", "cam1")
    assert s.recording.fps == 70.0 and s.silhouette["method"] == "chroma"
    rig, meta = read_rig(synth_session / "truth" / "calibration.toml")
    assert rig.names == s.cameras and all(sz == (659, 494) for sz in rig.sizes)
    truth = np.load(synth_session / "truth" / "joints.npz")
    assert truth["joints"].shape == (12, 8, 5, 3) and truth["reference"].shape == (12, 2, 3)
    assert truth["contacts"].shape == (12, 8)
    clicks = read_init(synth_session / "init.toml", s)
    assert clicks.joints_2d.shape == (6, 8, 5, 2)
    names = None
    for cam in s.cameras:
        frames = sorted(p.name for p in (synth_session / "videos" / cam).iterdir())
        assert frames == [f"{f:06d}.png" for f in range(12)]
        boards = [p.name for p in s.calibration_images(cam)]
        assert len(boards) >= 100
        names = names or boards
        assert boards == names
    img = cv2.imread(str(synth_session / "videos" / "cam2" / "000000.png"))
    assert img.shape == (494, 659, 3)


def _np_camera(rig, i):
    r = cv2.Rodrigues(np.asarray(rig.rvec[i], dtype=float))[0]
    t = np.asarray(rig.tvec[i], dtype=float)
    fx, fy = np.asarray(rig.focal[i])
    cx, cy = np.asarray(rig.center[i])
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    return r, t, k, np.asarray(rig.dist[i], dtype=float)


def _cv_project(rig, i, points):
    r, t, k, d = _np_camera(rig, i)
    out, _ = cv2.projectPoints(
        np.asarray(points, float).reshape(-1, 1, 3), cv2.Rodrigues(r)[0], t, k, d
    )
    return out.reshape(np.shape(points)[:-1] + (2,))


def test_rig_is_plausible(synth_session):
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    for i in range(6):
        r, t, k, (k1, k2, p1, p2, _) = _np_camera(rig, i)
        fx, fy = k[0, 0], k[1, 1]
        assert 700 <= fx <= 900 and abs(fy / fx - 1) < 0.006
        off = k[:2, 2] - [329.0, 246.5]
        assert np.all(np.abs(off) >= 3.0)
        assert -0.25 <= k1 <= -0.1 and 0.05 <= k2 <= 0.15 and max(abs(p1), abs(p2)) < 1e-3
        c = -r.T @ t
        axis = r[2]
        dist = np.linalg.norm(c - [0, 0, 10])
        assert 200 < dist < 320
        if i < 2:
            assert c[2] < 0 and axis[2] > 0.9  # below the floor, looking up
        else:
            assert c[2] > 0 and axis[2] < -0.2  # above, looking down


def test_init_clicks_near_truth(synth_session):
    s = load_session(synth_session)
    clicks = read_init(synth_session / "init.toml", s)
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    truth = np.load(synth_session / "truth" / "joints.npz")
    for c in range(6):
        true = _cv_project(rig, c, truth["joints"][0])
        d = np.linalg.norm(clicks.joints_2d[c] - true, axis=-1)
        ok = np.isfinite(d)
        assert ok.sum() > 10
        assert np.nanmax(d) < 6.0
    # the reference marks are clicked in the floor views
    assert np.all(np.isfinite(clicks.reference_2d[:2]))


def _chroma_mask(img: np.ndarray) -> np.ndarray:
    b, g, r = (img[..., k].astype(float) for k in range(3))
    return (b - np.maximum(g, r)) < 40.0


def _sphere_outlines(eye, centers, radii, n=20):
    """Contour generators ``(k, n, 3)`` of spheres ``(k, 3)``, ``(k,)`` seen from ``eye``: the
    circles where the viewing rays touch each sphere."""
    v = centers - eye
    d = np.linalg.norm(v, axis=1, keepdims=True)
    u = v / d
    helper = np.where(np.abs(u[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    r = radii[:, None]
    rho = r * np.sqrt(np.maximum(1 - (r / d) ** 2, 0.0))
    base = centers - (r * r / d) * u
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(a)[None, :, None] * e1[:, None] + np.sin(a)[None, :, None] * e2[:, None]
    return base[:, None] + rho[..., None] * ring


def _swept(pa, pb, ra, rb, step=0.25):
    n = int(np.linalg.norm(pb - pa) / step) + 2
    s = np.linspace(0, 1, n)[:, None]
    return pa + s * (pb - pa), ra + s[:, 0] * (rb - ra)


def _reference_silhouette(cam, truth, f, cfg, scale=4):
    """Independent silhouette: the union of projected outlines of spheres swept along every
    leg link and pedipalp and of the exact outlines of the body ellipsoids, projected with
    jaxpose.geometry.project and filled at 4x, then area-averaged."""
    from jaxpose.synth.render_animal import leg_radii

    w, h = cam.sizes[0]
    eye = np.asarray(camera_center(cam))
    joints = truth["joints"][f]
    radii = leg_radii(cfg, joints)
    centers, rads = [], []
    for leg in range(8):
        for link in range(4):
            c, r = _swept(
                joints[leg, link], joints[leg, link + 1], radii[leg, link], radii[leg, link + 1]
            )
            centers.append(c)
            rads.append(r)
    palps = truth["pedipalps"][f]
    for p in range(2):
        for link in range(3):
            r0 = 0.85 - 0.12 * link
            c, r = _swept(palps[p, link], palps[p, link + 1], r0, r0 - 0.12)
            centers.append(c)
            rads.append(r)
    polys = list(_sphere_outlines(eye, np.concatenate(centers), np.concatenate(rads)))
    a = cfg.animal
    rot_b, pos_b = truth["body_rotation"][f], truth["body_position"][f]
    pitch = np.radians(a.abdomen_pitch_deg)
    r_pitch = np.array(
        [[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]]
    )
    for c_b, r_l, axes in (
        (a.cephalothorax_center_mm, np.eye(3), a.cephalothorax_axes_mm),
        (a.abdomen_center_mm, r_pitch, a.abdomen_axes_mm),
    ):
        center = pos_b + rot_b @ np.asarray(c_b)
        m = (rot_b @ r_l) * np.asarray(axes)  # unit sphere -> world (an affine map keeps tangency)
        eye_unit = np.linalg.solve(m, eye - center)
        outline = _sphere_outlines(eye_unit, np.zeros((1, 3)), np.ones(1), n=180)[0]
        polys.append(center + outline @ m.T)
    sizes = [len(q) for q in polys]
    px = np.asarray(project(cam, jnp.asarray(np.concatenate(polys))))
    canvas = np.zeros((h * scale, w * scale), np.uint8)
    q = np.round((px + 0.5) * scale - 0.5).astype(np.int32)
    start = 0
    for n in sizes:
        cv2.fillConvexPoly(canvas, q[start : start + n], 1)
        start += n
    cover = cv2.resize(canvas.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    return cover >= 0.5


@pytest.mark.slow
def test_silhouette_iou_against_independent_projection(synth_session, cfg):
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    truth = np.load(synth_session / "truth" / "joints.npz")
    for f in (0, 11):
        for c in range(6):
            img = cv2.imread(str(synth_session / "videos" / f"cam{c}" / f"{f:06d}.png"))
            rendered = _chroma_mask(img)
            ref = _reference_silhouette(rig[c], truth, f, cfg)
            iou = (rendered & ref).sum() / (rendered | ref).sum()
            assert iou >= 0.9, f"cam{c} frame {f}: IoU {iou:.3f}"


@pytest.mark.slow
def test_board_corners_found_where_projected(synth_session):
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    boards = np.load(synth_session / "truth" / "boards.npz")
    world = boards["corners_world"]
    cosine = boards["facing_cosine"]  # (cams, instants)
    errors, tried, found = [], 0, 0
    for c in range(6):
        proj_all = np.asarray(project(rig[c], jnp.asarray(world)))  # (instants, n, 2)
        inside = np.all((proj_all > 5) & (proj_all < np.array([654, 489])), axis=(1, 2))
        good = np.nonzero(inside & (np.abs(cosine[c]) > 0.6))[0][:2]
        for k in good:
            img = cv2.imread(str(synth_session / "calibration" / f"cam{c}" / f"{k:04d}.png"), 0)
            ok, corners = cv2.findChessboardCornersSB(img, (9, 6), flags=cv2.CALIB_CB_ACCURACY)
            tried += 1
            if not ok:
                continue
            found += 1
            d = np.linalg.norm(corners.reshape(-1, 1, 2) - proj_all[k][None], axis=-1).min(axis=1)
            errors.append(d)
    assert tried >= 10 and found >= 0.8 * tried
    assert np.median(np.concatenate(errors)) < 0.3


def test_reference_marks_distinguishable(synth_session):
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    truth = np.load(synth_session / "truth" / "joints.npz")
    for c in (0, 1):
        img = cv2.imread(str(synth_session / "videos" / f"cam{c}" / "000000.png"), 0)
        p = _cv_project(rig, c, truth["reference"][0])
        tpl = [
            img[int(round(y)) - 4 : int(round(y)) + 4, int(round(x)) - 4 : int(round(x)) + 4]
            for x, y in p
        ]
        same = [cv2.matchTemplate(t, t, cv2.TM_CCOEFF_NORMED)[0, 0] for t in tpl]
        cross = cv2.matchTemplate(tpl[0], tpl[1], cv2.TM_CCOEFF_NORMED)[0, 0]
        assert min(same) > 0.99 and cross < 0.7
        # both marks are brighter than the dark body around them
        assert all(t.max() > 140 for t in tpl)


def test_dataclass_defaults_match_packaged_toml():
    from jaxpose.synth.config import SynthConfig

    assert SynthConfig() == load_config()


def test_tiny_session_with_defects_hidden_leg_and_rewrite(tmp_path):
    """Bad frames, a hidden leg and outline noise in a tiny session; rewriting it in place."""
    from jaxpose.synth.writer import write_synthetic_session

    over = {
        "rig": {"lateral_cameras": 2, "lateral_azimuth_deg": [60.0, 240.0]},
        "render": {"workers": 1},
        "board": {"instants": 2},
        "gait": {"hide": [{"leg": "R3", "start": 1, "stop": 3}]},
        "output": {"keypoints": True},
        "noise": {
            "boundary_px": 1.0,
            "hairs": 50,
            "bad_frames": [
                {"camera": "cam2", "start": 1, "stop": 2, "kind": "missing"},
                {"camera": "cam3", "start": 0, "stop": 1, "kind": "black"},
            ],
        },
    }
    out = write_synthetic_session(tmp_path / "tiny", frames=2, seed=2, overrides=over)
    assert load_session(out).cameras == ("cam0", "cam1", "cam2", "cam3")
    assert not (out / "videos" / "cam2" / "000001.png").exists()
    assert (out / "videos" / "cam2" / "000000.png").exists()
    assert cv2.imread(str(out / "videos" / "cam3" / "000000.png")).max() == 0
    truth = np.load(out / "truth" / "joints.npz")
    r3 = LEGS.index("R3")
    assert truth["hidden"][1:, r3].all() and not truth["hidden"][0].any()
    assert not truth["visible"][:, 1:, r3].any()
    assert truth["visible"][:, 0, r3].sum() >= 2
    # the network sees nothing of the hidden leg nor of the black frame
    kind = np.load(out / "truth" / "keypoints.npz")["kind"]  # cams, frames, legs, J
    assert np.all(kind[:, 1:, r3] == MISSING) and np.all(kind[3, 0] == MISSING)
    assert np.all(kind[2, 1] == MISSING)  # cam2's missing file
    assert (kind[:2, 0] == GOOD).mean() > 0.6
    # the same folder again, with force: the previous synthetic session is replaced
    out2 = write_synthetic_session(out, frames=1, seed=2, overrides=over, force=True)
    assert sorted(p.name for p in (out2 / "videos" / "cam0").iterdir()) == ["000000.png"]


def test_hidden_leg_and_outline_noise_change_the_silhouette(cfg):
    from jaxpose.synth.animal import hidden_legs
    from jaxpose.synth.compose import add_hairs, jitter_outline
    from jaxpose.synth.rays import cameras_from_arrays, pixel_rays
    from jaxpose.synth.render_animal import FrameGeometry, leg_radii, render_animal
    from jaxpose.synth.rig import make_rig, rig_arrays

    rig = make_rig(cfg, 0)
    cam = cameras_from_arrays(rig_arrays(rig), rig.sizes)[2]
    rays = pixel_rays(cam, 1)
    m = simulate_walk(1, 0, cfg)
    radii = leg_radii(cfg, m.joints[0])
    layers = []
    for hide in (np.zeros(8, bool), np.eye(8, dtype=bool)[0]):
        geo = FrameGeometry(
            m.joints[0], radii, hide, m.pedipalps[0], m.body_position[0], m.body_rotation[0]
        )
        layers.append(render_animal(cam, rays, 1, geo, cfg))
    ids_full, ids_hidden = layers[0].ids, layers[1].ids
    l1_ids = set(range(1, 5))
    assert np.isin(ids_full, list(l1_ids)).sum() > 50
    assert not np.isin(ids_hidden, list(l1_ids)).any()
    assert hidden_legs(
        load_config(overrides={"gait": {"hide": [{"leg": "L1", "start": 2, "stop": 4}]}}), 6
    )[:, 0].tolist() == [0, 0, 1, 1, 0, 0]
    color, alpha = layers[0].full()
    rng = np.random.default_rng(0)
    mask = alpha > 0.5
    jc, ja = jitter_outline(color, alpha, 1.0, rng)
    changed = (ja > 0.5) != mask
    assert 0.05 * mask.sum() < changed.sum() < 0.8 * mask.sum()
    # the outline moves, the texture inside (reference marks included) stays where it was
    inside = (alpha > 0.999) & (ja > 0.999)
    assert inside.sum() > 0.5 * mask.sum()
    np.testing.assert_allclose(jc[inside], color[inside], atol=0.01 * float(color.max()))
    smooth = jitter_outline(color, alpha, 1.0, np.random.default_rng(0), scale_px=3.0)[1]
    assert 0.02 * mask.sum() < ((smooth > 0.5) != mask).sum() < changed.sum()
    hc, ha = add_hairs(color, alpha, 200, (4.0, 8.0), cfg.render.leg_bgr, rng)
    added = (ha > 0.5) & ~mask
    assert added.sum() > 200
    # hairs are thin: an opening by a 3x3 square removes them
    opened = cv2.morphologyEx(
        (ha > 0.5).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)
    )
    assert (opened.astype(bool) & added).sum() < 0.1 * added.sum()


# ---------------------------------------------------------------- keypoints, scale


def test_keypoint_noise_model():
    """Fractions, distances and swaps of the detections against the truth they came from."""
    rng = np.random.default_rng(0)
    n_cams, n_frames = 3, 400
    sizes = np.array([[640, 480]] * n_cams)
    truth = rng.uniform([50, 50], [590, 430], (n_cams, n_frames, 8, 5, 2))
    truth[0, :10, 0, 0] = [-5.0, 100.0]  # outside the image
    noise = KeypointNoise(jitter_px=0.5, missing=0.1, outliers=0.05, swap=0.02)
    det = detect(truth, sizes, noise, rng, mirror_partners(LEGS))
    kind = det.kind
    assert np.all(kind[0, :10, 0, 0] == OUTSIDE)
    assert np.all(det.points[0, :10, 0, 0, 0] == 0.0)  # written on the border
    assert abs((kind == MISSING).mean() - 0.1) < 0.01
    assert abs((kind == OUTLIER).mean() - 0.05 * 0.9) < 0.01
    assert np.all(det.likelihood[(kind == MISSING) | (kind == OUTSIDE)] < 0.5)
    assert np.all(det.likelihood[(kind == GOOD) | (kind == OUTLIER)] >= 0.8)
    # a swapped leg holds its mirror leg's joints, both legs of the pair at once
    partner = mirror_partners(LEGS)
    assert partner.tolist() == [4, 5, 6, 7, 0, 1, 2, 3]
    assert np.array_equal(det.swapped, det.swapped[..., partner])
    assert abs(det.swapped.mean() - 0.02) < 0.006
    source = np.where(det.swapped[..., None, None], truth[:, :, partner], truth)
    err = np.linalg.norm(det.points - source, axis=-1)
    good = kind == GOOD
    assert abs(np.sqrt(np.mean(err[good] ** 2) / 2) - 0.5) < 0.02
    out = err[kind == OUTLIER]
    assert out.min() > 18.0 and out.max() < 62.0
    assert np.array_equal(np.isnan(det.kept()[..., 0]), det.likelihood < 0.5)


KEYPOINTS_ONLY = {
    "output": {"videos": False, "boards": False, "init": False, "keypoints": True},
    "animal": {"reference_mm": []},
}


@pytest.fixture(scope="module")
def keypoint_sessions(tmp_path_factory):
    """Two keypoints-only sessions of one seed: scale 1 and the fly-sized scale 0.05."""
    from jaxpose.synth.writer import write_synthetic_session

    root = tmp_path_factory.mktemp("keypoints")
    return {
        s: write_synthetic_session(
            root / f"s{s}", frames=6, seed=4, overrides={**KEYPOINTS_ONLY, "scale": s}
        )
        for s in (1.0, 0.05)
    }


def test_keypoints_only_session(keypoint_sessions):
    import pandas as pd

    from jaxpose.io.keypoints import read_keypoints, read_part_table

    out = keypoint_sessions[0.05]
    assert sorted(p.name for p in out.iterdir()) == [
        "calibration.toml",
        "keypoints",
        "session.toml",
        "truth",
    ]
    s = load_session(out)
    assert s.animal.reference_points == 0 and s.keypoints is not None
    assert s.keypoints.parts["R2"] == ("R2_j0", "R2_j1", "R2_j2", "R2_j3", "R2_j4")
    rig, meta = read_rig(out / "calibration.toml")
    true_rig, _ = read_rig(out / "truth" / "calibration.toml")
    assert meta["source"] == "truth"
    for key in ("rvec", "tvec", "focal", "center", "dist"):
        np.testing.assert_array_equal(getattr(rig, key), getattr(true_rig, key))
    # DeepLabCut's own way of reading its CSVs agrees with jaxpose's reader
    frame = pd.read_csv(out / "keypoints" / "cam1.csv", header=[0, 1, 2], index_col=0)
    assert frame.columns.names == ["scorer", "bodyparts", "coords"]
    table = read_part_table(out / "keypoints" / "cam1.csv")
    np.testing.assert_allclose(frame.to_numpy().reshape(6, 40, 3), table.values, atol=0, rtol=0)
    kp = read_keypoints(s)
    truth = np.load(out / "truth" / "joints.npz")
    det = np.load(out / "truth" / "keypoints.npz")
    good = np.moveaxis((det["kind"] == GOOD) & ~det["swapped"][..., None], 1, 0)
    d = np.linalg.norm(kp.points - np.moveaxis(truth["joints_2d"], 1, 0), axis=-1)
    assert good.mean() > 0.8 and np.all(d[good] < 3.0)
    dropped = np.moveaxis(det["likelihood"] < 0.5, 1, 0)
    assert np.array_equal(np.isnan(kp.points[..., 0]), dropped)


def test_scale_shrinks_rig_and_animal_together(keypoint_sessions):
    """The fly-sized session: every mm times 0.05, every pixel the same (OpenCV projects)."""
    big, small = keypoint_sessions[1.0], keypoint_sessions[0.05]
    tb, ts = np.load(big / "truth" / "joints.npz"), np.load(small / "truth" / "joints.npz")
    np.testing.assert_allclose(ts["joints"], 0.05 * tb["joints"], rtol=1e-12)
    np.testing.assert_array_equal(ts["joints_2d"], tb["joints_2d"])
    for cam in ("cam0", "cam4"):
        assert (small / "keypoints" / f"{cam}.csv").read_bytes() == (
            big / "keypoints" / f"{cam}.csv"
        ).read_bytes()
    rig_b, _ = read_rig(big / "calibration.toml")
    rig_s, meta = read_rig(small / "calibration.toml")
    assert meta["scale"] == 0.05
    for c in range(6):
        centre_b = np.asarray(camera_center(rig_b[c]))
        np.testing.assert_allclose(np.asarray(camera_center(rig_s[c])), 0.05 * centre_b)
        px = _cv_project(rig_s, c, ts["joints"])
        np.testing.assert_allclose(px, ts["joints_2d"][c], atol=1e-6)
    # px per mm: a femur spans 20x the pixels per mm
    femur = np.linalg.norm(np.diff(ts["joints"][0, 0, 1:3], axis=0))
    femur_px = np.linalg.norm(np.diff(ts["joints_2d"][2, 0, 0, 1:3], axis=0))
    femur_b = np.linalg.norm(np.diff(tb["joints"][0, 0, 1:3], axis=0))
    np.testing.assert_allclose(femur_px / femur, 20 * femur_px / femur_b)
    assert load_session(small).board.square_mm == pytest.approx(0.05 * 12.0)


# ---------------------------------------------------------------- over an existing session


TINY = {**KEYPOINTS_ONLY, "output": {**KEYPOINTS_ONLY["output"], "keypoints": False}}


def test_synth_over_a_synthetic_session_is_refused_without_force(tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app
    from jaxpose.synth.writer import write_synthetic_session

    over = {"rig": {"lateral_cameras": 2, "lateral_azimuth_deg": [60.0, 240.0]}}
    over |= {"render": {"workers": 1}, "board": {"instants": 2}}
    out = write_synthetic_session(tmp_path / "s", frames=1, overrides=over)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(JaxposeError, match="force") as e:
        write_synthetic_session(out, frames=1, overrides=over)
    assert str(out) in str(e.value)
    result = CliRunner().invoke(app, ["synth", str(out), "--frames", "1", "--no-videos"])
    assert result.exit_code == 2 and "--force" in result.output
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_force_deletes_only_what_synth_wrote(tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app
    from jaxpose.synth.writer import MARKER, write_synthetic_session

    out = write_synthetic_session(tmp_path / "s", frames=3, overrides=TINY)
    theirs = {
        "runs/default/poses.npz": b"a run",
        "keypoints/cam0.csv": b"a network's output",
        "notes.txt": b"mine",
        "truth/mine.txt": b"also mine",
    }
    for name, data in theirs.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(data)
    # the true rig synth wrote as calibration.toml goes, once synth writes boards instead
    tiny = tmp_path / "tiny.toml"
    tiny.write_text("[board]\ninstants = 3\n[render]\nworkers = 1\n")
    keypoints = {"output": {"keypoints": True, "videos": False}}
    result = CliRunner().invoke(
        app,
        ["synth", str(out), "--frames", "2", "--config", str(tiny), "--no-videos", "--no-init"]
        + ["--force"],
    )
    assert result.exit_code == 0, result.output
    assert {n: (out / n).read_bytes() for n in theirs} == theirs
    assert not (out / "calibration.toml").exists() and not (out / "init.toml").exists()
    assert len(list((out / "calibration" / "cam0").iterdir())) == 3
    assert np.load(out / "truth" / "joints.npz")["joints"].shape[0] == 2
    # a file synth would write but did not write before is refused, and nothing changes
    with pytest.raises(JaxposeError, match="keypoints/cam0.csv"):
        write_synthetic_session(out, frames=2, config=tiny, overrides=keypoints, force=True)
    assert (out / "keypoints" / "cam0.csv").read_bytes() == theirs["keypoints/cam0.csv"]
    assert np.load(out / "truth" / "joints.npz")["joints"].shape[0] == 2
    # a session of an older writer (no list of files): its fixed layout is what synth wrote
    marker = (out / MARKER).read_text()
    (out / MARKER).write_text(marker[: marker.index("files = ")])
    (out / "calibration" / "cam0" / "notes.txt").write_text("mine")
    write_synthetic_session(out, frames=1, overrides=TINY, force=True)
    assert (out / "calibration" / "cam0" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (out / "calibration" / "cam0").iterdir()) == ["notes.txt"]
    assert (out / "calibration.toml").is_file()
    assert {n: (out / n).read_bytes() for n in theirs} == theirs


def test_keypoint_scene_is_what_the_session_holds(keypoint_sessions):
    """The benchmarks' in-memory detections are those a keypoints session writes."""
    from jaxpose.synth.keypoints import keypoint_scene

    out = keypoint_sessions[0.05]
    scene = keypoint_scene(6, 4, overrides={**KEYPOINTS_ONLY, "scale": 0.05})
    det = np.load(out / "truth" / "keypoints.npz")
    truth = np.load(out / "truth" / "joints.npz")
    np.testing.assert_array_equal(scene.detections.points, det["points"])
    np.testing.assert_array_equal(scene.detections.kind, det["kind"])
    np.testing.assert_array_equal(scene.joints, truth["joints"])
    rig, _ = read_rig(out / "calibration.toml")
    np.testing.assert_allclose(np.asarray(scene.rig.tvec), np.asarray(rig.tvec), rtol=1e-12)


def _clicks_of(cfg, visible_cams):
    """init.toml's clicks of 40 joints in 4 views, each joint visible in ``visible_cams``;
    in view 3 every joint of leg 0 projects outside the image."""
    from jaxpose.synth.writer import _init_clicks

    rng = np.random.default_rng(1)
    j2 = rng.uniform([20, 20], [600, 450], (4, 1, 8, 5, 2))
    j2[3, 0, 0] = [-40.0, 100.0]
    visible = np.zeros((4, 1, 8, 5), bool)
    visible[list(visible_cams)] = True
    vis = {
        "joints_2d": j2,
        "visible": visible,
        "reference_2d": rng.uniform(20, 400, (4, 1, 2, 2)),
        "reference_visible": np.ones((4, 1, 2), bool),
    }
    clicks, _ = _init_clicks(vis, cfg, seed=3)
    return clicks - j2[:, 0]


def test_the_default_annotator_guesses_hidden_joints_in_every_view():
    """Visible joints clicked with 1 px of noise, hidden ones guessed with 2 px wherever they
    fall inside the image; configs/floor_clicks.toml's annotator leaves them out."""
    err = _clicks_of(load_config(), (0, 1))
    assert np.all(np.isfinite(err[:3])) and np.all(np.isfinite(err[3, 1:]))
    assert np.all(np.isnan(err[3, 0]))  # outside the image: not guessed
    assert 0.8 < err[:2].std() < 1.2
    assert 1.6 < np.nanstd(err[2:]) < 2.4
    floor = load_config(overrides={"noise": {"hidden_click_px": 0.0}})
    err = _clicks_of(floor, (0, 1))
    assert np.all(np.isfinite(err[:2])) and np.all(np.isnan(err[2:]))


def test_init_without_videos_or_reference_marks(tmp_path):
    """No videos: frame 0's clicks come from its depth buffer alone; no marks: none clicked."""
    from jaxpose.synth.writer import write_synthetic_session

    over = {
        "rig": {"lateral_cameras": 2, "lateral_azimuth_deg": [60.0, 240.0]},
        "animal": {"reference_mm": []},
        "output": {"videos": False, "boards": False},
    }
    out = write_synthetic_session(tmp_path / "s", frames=2, seed=1, overrides=over)
    s = load_session(out)
    clicks = read_init(out / "init.toml", s)
    assert clicks.reference_2d.shape == (4, 0, 2)
    truth = np.load(out / "truth" / "joints.npz")
    assert "visible" not in truth and truth["in_image"].shape == (4, 2, 8, 5)
    d = np.linalg.norm(clicks.joints_2d - truth["joints_2d"][:, 0], axis=-1)
    assert np.all(np.isfinite(d).sum(axis=0) >= 2) and np.nanmax(d) < 10.0


def test_sixth_order_distortion_is_drawn_only_where_asked():
    """``[rig] k3``: a range per camera, drawn inside it; left at [0, 0] nothing is drawn
    (k3 = 0; drawing it moves every later draw, so a rig without k3 keeps the stream it had
    before the setting existed); a reversed range is refused naming the key."""
    from jaxpose.synth.rig import make_rig

    base = np.asarray(make_rig(load_config(), 0).dist)
    assert np.all(base[:, 4] == 0.0)
    d = np.asarray(make_rig(load_config(overrides={"rig": {"k3": [0.8, 1.2]}}), 0).dist)
    assert np.all((d[:, 4] >= 0.8) & (d[:, 4] <= 1.2))
    assert not np.allclose(d[:, :4], base[:, :4])  # the draws after it moved on
    with pytest.raises(JaxposeError, match=r"rig\.k3"):
        load_config(overrides={"rig": {"k3": [1.0, 0.5]}})
    with pytest.raises(JaxposeError, match=r"rig\.tangential"):
        load_config(overrides={"rig": {"tangential": -1e-3}})
