"""Per-joint uncertainty outputs: the coverage of covariance ellipsoids in `evaluate`, and the
covariance's standard deviations in poses.csv."""

from __future__ import annotations

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from jaxpose.experiment.evaluate import coverage
from jaxpose.geometry.align import Similarity
from jaxpose.record.poses import Names, Poses, poses_csv_text


def _gaussian_run(seed: int = 0, shape=(60, 4, 5)):
    """Poses in a run frame scaled and rotated from the truth's, errors drawn from each joint's
    own (anisotropic) covariance."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(*shape, 3, 3))
    cov_true = a @ np.swapaxes(a, -1, -2) * 0.05 + 0.01 * np.eye(3)
    truth = rng.normal(0, 20, (*shape, 3))
    err = np.einsum("...ij,...j->...i", np.linalg.cholesky(cov_true), rng.normal(size=(*shape, 3)))
    sim = Similarity(1.7, Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix(), np.array([5, 1, 2]))
    # the run's frame: x_run = sim⁻¹(x_true); its covariance C_run = R' C R / s²
    inv_r = sim.rotation.T
    pred = ((truth + err) - sim.translation) @ inv_r.T / sim.scale
    cov_run = np.einsum("ij,...jk,lk->...il", inv_r, cov_true, inv_r) / sim.scale**2
    return pred, cov_run, truth, sim


def test_coverage_of_calibrated_covariances_is_the_level():
    pred, cov, truth, sim = _gaussian_run()
    out = coverage(pred, cov, truth, sim)
    n = pred.shape[0] * pred.shape[1] * pred.shape[2]
    assert out["n"] == n
    assert abs(out["all"] - 0.9) < 3 * np.sqrt(0.09 / n)
    assert abs(out["median_mahalanobis2"] - stats.chi2.median(3)) < 0.25
    assert set(out["per_joint"]) == {"0", "1", "2", "3", "4"}
    # one joint index with covariances 10x too small: only its coverage drops
    small = cov.copy()
    small[:, :, 3] /= 10
    per = coverage(pred, small, truth, sim)["per_joint"]
    assert abs(per["3"] - stats.chi2.cdf(stats.chi2.ppf(0.9, 3) / 10, 3)) < 0.08
    assert all(abs(per[j] - 0.9) < 0.08 for j in "0124")
    # covariances 4x too large: the truth is inside more often, as the chi-square law says
    wide = coverage(pred, 4 * cov, truth, sim)["all"]
    assert abs(wide - stats.chi2.cdf(4 * stats.chi2.ppf(0.9, 3), 3)) < 3 * np.sqrt(0.01 / n)


def test_coverage_skips_joints_without_covariance():
    pred, cov, truth, sim = _gaussian_run(1, (10, 2, 3))
    cov[:, 0] = np.nan
    pred[0, 1, 2] = np.nan
    out = coverage(pred, cov, truth, sim)
    assert out["n"] == 10 * 3 - 1
    assert np.isnan(coverage(pred, np.full_like(cov, np.nan), truth, sim)["all"])


def test_csv_standard_deviations_are_the_covariance_diagonal():
    poses = Poses.empty(2, Names.of(("L1",), 2), ["joint"])
    poses.joints[:] = 1.0
    poses.cov[:] = np.diag([0.04, 0.09, 0.16])
    rows = poses_csv_text(poses).splitlines()
    head = rows[0].split(",")
    first = dict(zip(head, rows[1].split(","), strict=True))
    assert [float(first[k]) for k in ("std_x", "std_y", "std_z")] == [0.2, 0.3, 0.4]
    assert head[:7] == ["frame", "leg", "joint", "x", "y", "z", "status"]


def test_covariances_are_not_a_method():
    from jaxpose.experiment.evaluate import methods_in

    arrays = Poses.empty(2, Names.of(("L1",), 2), ["fabrik", "joint"]).to_arrays()
    assert "joints_cov" in arrays
    assert methods_in(Poses.from_arrays(arrays)) == ["fabrik", "joint"]
