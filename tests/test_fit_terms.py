"""Loss terms: derivatives against finite differences, zero at the truth, sampling vs scipy.

On the toy scene (2 cameras, 2 chains of 5 joints, rendered distance maps): every test of a
term holds on any rig, and the toy compiles in a fraction of the spider's time."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from toy_scene import toy_frame, toy_model, toy_start_from

from jaxpose.errors import JaxposeError
from jaxpose.fit.config import FitConfig, parse_fit_config
from jaxpose.fit.data import leg_contexts, make_frame_data, select_leg
from jaxpose.fit.sampling import bilinear, distance_at_points
from jaxpose.fit.terms import REGISTRY, build_loss
from jaxpose.geometry import project_rig
from jaxpose.solvers import robust_loss


@pytest.fixture(scope="module")
def scene():
    rig, truth, prev, _ = toy_frame(3)
    uv = np.asarray(project_rig(rig, jnp.asarray(truth)))  # cams, legs, J, 2
    data = toy_start_from(prev, keypoints_2d=uv, keypoint_conf=np.full(uv.shape[:-1], 0.8))
    return rig, truth, data, toy_model()


def leg_ctx(scene, leg, prev=None):
    rig, truth, data, model = scene
    if prev is not None:
        data = toy_start_from(
            prev, keypoints_2d=data.keypoints_2d, keypoint_conf=data.keypoint_conf
        )
    return select_leg(leg_contexts(data, rig, model), leg)


def test_bilinear_matches_scipy():
    """Bilinear sampling equals scipy's map_coordinates (order 1, edges clamped)."""
    rng = np.random.default_rng(0)
    image = rng.normal(size=(40, 50))
    xy = np.stack([rng.uniform(-5, 55, 500), rng.uniform(-5, 45, 500)], axis=-1)
    ours = np.asarray(jax.jit(bilinear)(jnp.asarray(image), jnp.asarray(xy)))
    ref = map_coordinates(image, [xy[:, 1], xy[:, 0]], order=1, mode="nearest")
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_distance_at_points_forward_equals_reverse(scene):
    """The sampled skeleton distance's custom derivative: forward mode equals reverse mode
    (and is not zero)."""
    rig, truth, data, _ = scene
    pts = jnp.asarray(truth[0]) + 0.37

    def f(p):
        return distance_at_points(rig, data.skeleton_dt, p, "linearized")

    fwd, rev = jax.jit(lambda p: (jax.jacfwd(f)(p), jax.jacrev(f)(p)))(pts)
    assert np.abs(np.asarray(fwd)).max() > 0
    np.testing.assert_allclose(np.asarray(fwd), np.asarray(rev), atol=1e-10)


def test_every_term_jacobian_matches_finite_differences(scene):
    """Every registered term's Jacobian (jacfwd) equals central finite differences, and is
    finite and non-zero, at a pose off the truth where each term is active."""
    config = FitConfig(robust="huber", robust_scale=0.3, max_bend_deg=20.0)
    terms = {name: make(config) for name, make in REGISTRY.items()}
    ctx = leg_ctx(scene, 1)
    # 0.4 mm (~3 px) off the truth: outside the silhouette, off the skeleton, bends beyond 20
    # degrees
    joints = jnp.asarray(scene[1][1]) + jnp.asarray(np.random.default_rng(1).normal(0, 0.4, (5, 3)))

    def all_terms(j):
        return jnp.concatenate([t(j, ctx) for t in terms.values()])

    jac = np.asarray(jax.jit(jax.jacfwd(all_terms))(joints))
    h = 1e-6
    eye = jnp.eye(15).reshape(15, 5, 3) * h
    fd = jax.jit(jax.vmap(lambda e: (all_terms(joints + e) - all_terms(joints - e)) / (2 * h)))(eye)
    fd = np.moveaxis(np.asarray(fd), 0, -1).reshape(jac.shape)
    start = 0
    for name, t in terms.items():
        n = jax.eval_shape(t, joints, ctx).shape[0]
        block = jac[start : start + n]
        assert np.all(np.isfinite(block)) and np.abs(block).max() > 0, name
        np.testing.assert_allclose(block, fd[start : start + n], atol=2e-5, rtol=1e-4, err_msg=name)
        start += n


def test_terms_are_zero_at_the_truth(scene):
    """The geometric and keypoint terms vanish at the true pose (started from it)."""
    truth = scene[1]
    config = FitConfig(max_bend_deg=179.0)
    # the synthetic legs are planar and their coxae keep their elevation to the body
    names = ["length", "tip", "root", "smooth", "keypoints", "angle_limits", "plane", "coxa"]
    ctx = leg_ctx(scene, 0, prev=truth)
    out = jax.jit(lambda j: {n: REGISTRY[n](config)(j, ctx) for n in names})(jnp.asarray(truth[0]))
    for n in names:
        np.testing.assert_allclose(np.asarray(out[n]), 0.0, atol=1e-9, err_msg=n)


def test_plane_and_coxa_terms_measure_what_they_say(scene):
    """The plane term is a joint's distance off the leg's plane, the coxa term the change of
    the coxa end's height along the body's up axis, both in fractions of the mean link."""
    truth = jnp.asarray(scene[1][1])
    ctx = leg_ctx(scene, 1)
    config = FitConfig()
    plane, coxa = REGISTRY["plane"](config), REGISTRY["coxa"](config)
    root, mid, tip = np.asarray(truth[0]), np.asarray(truth[2]), np.asarray(truth[4])
    normal = np.cross(mid - root, tip - root)
    normal /= np.linalg.norm(normal)
    # a joint pushed 0.7 mm off the leg's plane: its residual is that distance in fractions
    # of the animal's mean link, the rest 0
    scale = float(np.mean(np.asarray(scene[3].lengths)))
    assert float(ctx.length_scale) == pytest.approx(scale)
    off = truth.at[3].add(0.7 * normal)
    r = np.asarray(jax.jit(plane)(off, ctx))
    np.testing.assert_allclose(np.abs(r) * scale, [0, 0, 0, 0.7, 0], atol=1e-9)
    # the coxa raised by 10 degrees about the horizontal axis across it: residual l0 * d(cos)
    v = np.asarray(truth[1] - truth[0])
    up = np.asarray(ctx.body_up)
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-9)  # the synthetic body stays level
    axis = np.cross(v, up)
    axis /= np.linalg.norm(axis)
    a = np.radians(10.0)
    v_new = v * np.cos(a) + np.cross(axis, v) * np.sin(a) + axis * (axis @ v) * (1 - np.cos(a))
    raised = truth.at[1].set(truth[0] + v_new)
    expected = np.linalg.norm(v) / scale * (v_new @ up - v @ up) / np.linalg.norm(v)
    np.testing.assert_allclose(np.asarray(jax.jit(coxa)(raised, ctx)), [expected], rtol=1e-9)
    assert abs(expected * scale) > 0.1  # mm: the toy's coxa is 0.94 mm long


def test_image_terms_small_at_truth_large_off_it(scene):
    """The skeleton and silhouette terms are near 0 at the truth and grow when the leg moves
    across itself."""
    truth = scene[1]
    config = FitConfig(robust="none")
    ctx = leg_ctx(scene, 0)
    for name in ("skeleton", "silhouette"):
        term = jax.jit(lambda j, t=REGISTRY[name](config): t(j, ctx))
        at = np.asarray(term(jnp.asarray(truth[0])))
        # 0.5 mm up, across the leg in both views: ~4 px, beyond the silhouette's 2 px radius
        off = np.asarray(term(jnp.asarray(truth[0]) + jnp.array([0.0, 0.0, 0.5])))
        assert np.sqrt(np.mean(at**2)) < (0.2 if name == "skeleton" else 1e-6)
        assert np.sqrt(np.mean(off**2)) > 5 * np.sqrt(np.mean(at**2)) + 0.05


def test_image_terms_from_a_later_joint_ignore_the_root(scene):
    """``image_first_joint = 1``: the root and the coxa's samples leave the image terms (the
    residuals do not move with the root, and are the full term's without them)."""
    import dataclasses

    truth = jnp.asarray(scene[1][0])
    ctx = leg_ctx(scene, 0)
    moved = truth.at[0].add(jnp.array([0.3, -0.2, 0.1]))
    for name in ("skeleton", "silhouette"):
        full = REGISTRY[name](FitConfig(robust="none", silhouette_samples_per_link=2))
        late = dataclasses.replace(full, first_joint=1)
        built = REGISTRY[name](
            FitConfig(robust="none", silhouette_samples_per_link=2, image_first_joint=1)
        )
        assert built == late
        both = jax.jit(lambda j, full=full, late=late: (full(j, ctx), late(j, ctx)))
        (f_truth, a), (f_moved, b) = both(truth), both(moved)
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(np.asarray(f_truth), np.asarray(f_moved))
        # the residuals of joints 1.. and links 1.. as the full term orders them: joints
        # first, then each link's samples, per view
        n_cams, n_j, k = ctx.skeleton_dt.shape[0], truth.shape[0], 2
        f = np.asarray(f_truth).reshape(n_cams, -1)
        keep = [*range(1, n_j), *range(n_j + k, n_j + k * (n_j - 1))]
        # each term weighs its points as many as its joints
        per_point = lambda j, p: np.sqrt(j / p)  # noqa: E731
        scale = per_point(n_j - 1, n_j - 1 + k * (n_j - 2)) / per_point(n_j, n_j + k * (n_j - 1))
        np.testing.assert_allclose(a.reshape(n_cams, -1), f[:, keep] * scale, rtol=1e-12)


def test_linearized_sampling_is_closer_to_zero_on_the_skeleton(scene):
    """On the skeleton, the linearized reading of the distance map is nearer 0 than the
    bilinear one."""
    rig, truth, data, _ = scene
    pts = jnp.asarray(truth.reshape(-1, 3))
    f = jax.jit(distance_at_points, static_argnums=3)
    lin = np.asarray(f(rig, data.skeleton_dt, pts, "linearized"))
    bil = np.asarray(f(rig, data.skeleton_dt, pts, "bilinear"))
    assert lin.mean() < 0.6 * bil.mean()


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_robust_reweighting_gives_rho(kind):
    """The reweighted residual groups' squared norms are the robust loss ρ(|r|²); its
    Jacobian is finite at 0."""
    r = jnp.asarray(np.random.default_rng(2).normal(0, 4, (50, 2)))
    s = 1.5
    out = jax.jit(robust_loss(kind, s))(r)
    z = np.sum(np.asarray(r) ** 2, axis=-1)
    if kind == "huber":
        rho = np.where(z <= s**2, z, 2 * s * np.sqrt(z) - s**2)
    else:
        rho = s**2 * np.log1p(z / s**2)
    np.testing.assert_allclose(np.sum(np.asarray(out) ** 2, axis=-1), rho, rtol=1e-12)
    assert np.all(np.isfinite(jax.jit(jax.jacfwd(robust_loss(kind, s)))(jnp.zeros((1, 2)))))


def test_weighted_sum_is_the_weighted_total(scene):
    """The weighted sum's squared residuals total its per-term costs; weight 0 drops a term."""
    ctx = leg_ctx(scene, 1)
    config = FitConfig(terms={"keypoints": 2.0, "smooth": 0.5})
    loss = build_loss(config)
    joints = jnp.asarray(scene[1][1]) + 0.2
    residuals, parts = jax.jit(lambda j: (loss(j, ctx), loss.costs(j, ctx)))(joints)
    total = float(jnp.sum(residuals**2))
    assert set(parts) == {n for n, w in config.term_weights().items() if w > 0}
    np.testing.assert_allclose(total, sum(float(v) for v in parts.values()), rtol=1e-12)
    assert "angle_limits" not in loss.names  # weight 0 drops a term


def test_config_rejects_unknown_term_and_method():
    """Unknown term names and methods are errors naming them."""
    with pytest.raises(JaxposeError, match="skeleton"):
        parse_fit_config({"terms": {"skeletn": 1.0}}, file="exp.toml")
    with pytest.raises(JaxposeError, match="method"):
        parse_fit_config({"methods": ["fabrik", "magic"]})
    config = parse_fit_config({"terms": {"keypoints": 1.5}, "solver": "optimistix_lm"})
    assert config.term_weights()["keypoints"] == 1.5 and config.term_weights()["skeleton"] == 1.0


def test_body_up_turns_with_the_roots_and_a_nan_root_spoils_nothing():
    """The spider's 8 legs (the body's axis needs 3 roots or more; nothing rendered)."""
    from scipy.spatial.transform import Rotation
    from test_fit_scene import rest_model, world

    from jaxpose.fit.data import body_up_axis

    rig, motion = world()
    truth, model = motion.joints[3], rest_model()
    skeleton_dt = np.zeros((rig.n_cams, 2, 2))
    rest = np.asarray(model.rest_joints)
    up0 = np.asarray(body_up_axis(jnp.asarray(rest)))
    rot = Rotation.from_euler("xyz", [12.0, -7.0, 40.0], degrees=True).as_matrix()
    centre = rest[:, 0].mean(axis=0)
    roots = (rest[:, 0] - centre) @ rot.T + centre + [3.0, 1.0, -2.0]
    ctx = leg_contexts(make_frame_data(truth, skeleton_dt=skeleton_dt, roots=roots), rig, model)
    np.testing.assert_allclose(np.asarray(ctx.body_up), rot @ up0, atol=1e-9)
    # an unknown root keeps the previous pose's; the shared body axis stays finite
    bad = roots.copy()
    bad[3] = np.nan
    d = make_frame_data(truth, skeleton_dt=skeleton_dt, roots=bad)
    np.testing.assert_allclose(np.asarray(d.roots[3]), truth[3, 0])
    assert np.all(np.isfinite(np.asarray(leg_contexts(d, rig, model).body_up)))


def test_robust_reprojection_matches_the_dense_formula_and_refuses_camera_derivatives(scene):
    """The structured robust reprojection equals the dense formula in value and joint
    Jacobian (unseen points 0), and refuses a derivative with respect to the cameras."""
    from jaxpose.fit.sampling import robust_reprojection
    from jaxpose.geometry.camera import project

    rig, truth = scene[0], jnp.asarray(scene[1][1])
    rng = np.random.default_rng(4)
    obs = np.asarray(project_rig(rig, truth)) + rng.normal(0, 3.0, (rig.n_cams, 5, 2))
    weight = rng.uniform(0.2, 1.0, obs.shape[:-1])
    obs[0, 2], weight[0, 2] = np.nan, 0.0  # unseen: NaN observation, weight 0
    weight[1, 3] = 0.0
    cauchy = robust_loss("cauchy", 1.5)

    def dense(j):  # the plain formula, differentiated through everything
        uv = jax.vmap(project, in_axes=(0, None))(rig, j)
        seen = weight > 0
        diff = jnp.where(seen[..., None], uv - jnp.where(seen[..., None], obs, 0.0), 0.0)
        return cauchy(diff) * weight[..., None]

    def structured(j):
        return robust_reprojection(cauchy, rig, j, jnp.asarray(obs), jnp.asarray(weight))

    joints = truth + 0.1
    values = jax.jit(
        lambda j: (structured(j), dense(j), jax.jacfwd(structured)(j), jax.jacfwd(dense)(j))
    )
    got, want, jac, jac_dense = map(np.asarray, values(joints))
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert np.all(got[[0, 1], [2, 3]] == 0)
    assert np.all(np.isfinite(jac)) and np.abs(jac).max() > 0
    np.testing.assert_allclose(jac, jac_dense, atol=1e-9)
    with pytest.raises(NotImplementedError, match="cameras"):
        jax.jit(jax.jacfwd(lambda r: robust_reprojection(cauchy, r, joints, obs, weight)))(rig)
