"""The lens model of each camera, chosen by the data: cross-validation over board instants.

A model is the lens (pinhole, or OpenCV's fisheye with k1..k4), the set of free distortion
terms of a pinhole lens (k1; k1 k2; k1 k2 p1 p2; k1 k2 p1 p2 k3) and whether the principal
point is free. For each model, ``cv2.calibrateCamera`` (``cv2.fisheye.calibrate``) is fitted on
all instants but one fold and judged on the held-out views (each view's board pose fitted by
``solvePnP`` with the model's intrinsics: the pose is a nuisance, the lens is what is judged).
A term the lens does not have only fits noise and gains nothing on held-out views; a term it
has lowers their error. The simplest model whose held-out error is within one standard error
of the best (paired over the held-out views; the "one-standard-error rule") is chosen.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from jaxpose.calib import fisheye_cv
from jaxpose.calib.config import CalibrationConfig
from jaxpose.calib.intrinsics import CRITERIA, usable_views, view_points

DISTORTION_LADDER: tuple[tuple[str, ...], ...] = (
    ("k1",),
    ("k1", "k2"),
    ("k1", "k2", "p1", "p2"),
    ("k1", "k2", "p1", "p2", "k3"),
)
FISHEYE_TERMS = ("k1", "k2", "k3", "k4")
# a model whose fit failed (OpenCV raised) loses to every one that ran: px² per view
FAILED_ERROR = 1e12
# the fisheye lens is compared with the pinhole ladder for cameras whose field of view, as
# OpenCV's first estimate reads it, is at least this wide: ordinary lenses (the synthetic
# rigs' 49-60 degrees) need no Kannala-Brandt model and skip its slow fits; 160-175 degree
# fisheye lenses read 84-101 degrees here; `[calibration] fisheye = true` forces it anywhere
FISHEYE_MIN_FOV_DEG = 70.0


@dataclass(frozen=True)
class LensModel:
    """The lens (``fisheye``: OpenCV's, with ``FISHEYE_TERMS``), its free distortion terms and
    whether the principal point stays at the image centre."""

    distortion: tuple[str, ...]
    fix_principal_point: bool = False
    fisheye: bool = False

    @property
    def name(self) -> str:
        return (
            ("fisheye " if self.fisheye else "")
            + " ".join(self.distortion)
            + (", centred principal point" if self.fix_principal_point else "")
        )

    @property
    def n_free(self) -> int:
        """Free intrinsics besides the focal lengths."""
        return len(self.distortion) + (0 if self.fix_principal_point else 2)

    def apply(self, config: CalibrationConfig) -> CalibrationConfig:
        """The config with this model's settings."""
        import dataclasses

        return dataclasses.replace(
            config,
            distortion=self.distortion,
            fix_principal_point=self.fix_principal_point,
            fisheye=self.fisheye,
        )


@dataclass(frozen=True)
class LensChoice:
    """The chosen model and every candidate's held-out RMS (px)."""

    model: LensModel
    heldout_rms_px: dict[str, float]
    folds: int

    def summary(self) -> dict:
        return {"model": self.model.name, "heldout_rms_px": self.heldout_rms_px}


FISHEYE = LensModel(FISHEYE_TERMS, fisheye=True)


def model_of_config(config: CalibrationConfig) -> LensModel:
    """The lens model a config sets (a fisheye one frees all four of its terms)."""
    if config.fisheye:
        return LensModel(FISHEYE_TERMS, config.fix_principal_point, True)
    return LensModel(tuple(config.distortion), config.fix_principal_point)


def model_of_distortion(dist) -> LensModel:
    """The ladder's smallest model (free principal point) holding every nonzero term of
    ``dist`` (OpenCV's order k1 k2 p1 p2 k3): the true model of a known lens."""
    terms = ("k1", "k2", "p1", "p2", "k3")
    used = {t for t, v in zip(terms, np.asarray(dist, float)[:5], strict=True) if v != 0.0}
    for ladder in DISTORTION_LADDER:
        if used <= set(ladder):
            return LensModel(ladder)
    raise ValueError(f"no model of the ladder holds {sorted(used)}")


def candidates() -> list[LensModel]:
    """The models compared: the distortion ladder and the fisheye lens with a free principal
    point, and each with the principal point at the image centre."""
    return [
        m
        for fixed in (False, True)
        for m in [LensModel(d, fixed) for d in DISTORTION_LADDER]
        + [LensModel(FISHEYE_TERMS, fixed, True)]
    ]


def _flags(model: LensModel) -> int:
    import cv2

    from jaxpose.calib.intrinsics import calibration_flags

    return calibration_flags(model.apply(CalibrationConfig())) | cv2.CALIB_USE_INTRINSIC_GUESS


def _initial_matrix(size: tuple[int, int], obj, img) -> np.ndarray:
    import cv2

    k = cv2.initCameraMatrix2D(obj, img, (int(size[0]), int(size[1])))
    k[0, 2], k[1, 2] = (size[0] - 1) / 2, (size[1] - 1) / 2
    return k


def heldout_errors(
    model: LensModel,
    obj: list[np.ndarray],
    img: list[np.ndarray],
    size: tuple[int, int],
    folds: np.ndarray,
) -> np.ndarray:
    """``(views,)`` summed squared held-out corner error (px²) of each view under a model
    (``FAILED_ERROR`` everywhere where OpenCV cannot fit it)."""
    import cv2

    if model.fisheye:
        return _fisheye_heldout_errors(model, obj, img, size, folds)
    out = np.zeros(len(obj))
    flags = _flags(model)
    wh = (int(size[0]), int(size[1]))
    k0 = _initial_matrix(size, obj, img)
    for f in np.unique(folds):
        train = np.nonzero(folds != f)[0]
        try:
            _, k, d, _, _ = cv2.calibrateCamera(
                [obj[i] for i in train],
                [img[i] for i in train],
                wh,
                k0.copy(),
                np.zeros(5),
                flags=flags,
                criteria=CRITERIA,
            )
        except cv2.error:
            return np.full(len(obj), FAILED_ERROR)
        for i in np.nonzero(folds == f)[0]:
            _, r, t = cv2.solvePnP(obj[i], img[i], k, d)
            # refine the held-out pose on its own corners (the lens stays as trained)
            r, t = cv2.solvePnPRefineLM(obj[i], img[i], k, d, r, t)
            proj, _ = cv2.projectPoints(obj[i], r, t, k, d)
            out[i] = float(np.sum((proj.reshape(-1, 2) - img[i].reshape(-1, 2)) ** 2))
    return out


def _fisheye_heldout_errors(model: LensModel, obj, img, size, folds) -> np.ndarray:
    import cv2

    out = np.zeros(len(obj))
    for f in np.unique(folds):
        train = np.nonzero(folds != f)[0]
        try:
            _, k, d, _, _ = fisheye_cv.calibrate_fisheye(
                [obj[i] for i in train], [img[i] for i in train], size, model.fix_principal_point
            )
            for i in np.nonzero(folds == f)[0]:
                r, t = fisheye_cv.view_pose(obj[i], img[i], k, d, True)
                out[i] = len(obj[i]) * fisheye_cv.view_rms(obj[i], img[i], r, t, k, d, True) ** 2
        except cv2.error:
            return np.full(len(obj), FAILED_ERROR)
    return np.where(np.isfinite(out), out, FAILED_ERROR)


def choose_lens_model(
    corners: np.ndarray,
    board_points: np.ndarray,
    image_size: tuple[int, int],
    config: CalibrationConfig | None = None,
    n_folds: int = 5,
    models: list[LensModel] | None = None,
    pool: Executor | None = None,
) -> LensChoice:
    """Choose one camera's lens model by cross-validation over its board views.

    Args:
        corners: ``(instants, n_corners, 2)`` px, NaN where not detected.
        board_points: ``(n_corners, 3)`` mm.
        image_size: ``(width, height)``.
        config: ``min_corners``.
        n_folds: folds over the views (interleaved in instant order).
        models: the candidates (default: the distortion ladder and the fisheye lens with a
            free principal point, then the chosen one with a centred one).
        pool: threads to fit the models on (OpenCV releases the GIL), else one by one.
    """
    config = config or CalibrationConfig()
    views = usable_views(corners, config.min_corners)
    obj, img = view_points(corners, board_points, views)
    n_folds = int(min(n_folds, len(views)))
    folds = np.arange(len(views)) % n_folds
    n_points = sum(len(o) for o in obj)
    cache: dict[LensModel, np.ndarray] = {}

    def fit(todo: list[LensModel]) -> None:
        todo = [m for m in todo if m not in cache]
        run = pool.map if pool is not None else map
        found = run(lambda m: heldout_errors(m, obj, img, image_size, folds), todo)
        cache.update(zip(todo, found, strict=True))

    def errors_of(m: LensModel) -> np.ndarray:
        fit([m])
        return cache[m]

    if models is None:
        # the distortion ladder and (for a wide lens) the fisheye lens with a free principal
        # point, then the chosen one with the principal point at the centre (a centred point
        # is a claim to test, not a default)
        wide = field_of_view_deg(obj, img, image_size) >= FISHEYE_MIN_FOV_DEG
        free = [LensModel(d) for d in DISTORTION_LADDER] + ([FISHEYE] if wide else [])
        fit(free)
        rung = _one_se_choice(free, [errors_of(m) for m in free])
        models = free + [LensModel(rung.distortion, True, rung.fisheye)]
    fit(models)
    errs = [errors_of(m) for m in models]
    chosen = _one_se_choice(models, errs)
    rms = {m.name: float(np.sqrt(e.sum() / n_points)) for m, e in zip(models, errs, strict=True)}
    return LensChoice(chosen, rms, n_folds)


def field_of_view_deg(obj, img, size: tuple[int, int]) -> float:
    """The diagonal field of view (degrees) of a pinhole camera with the focal length OpenCV
    estimates from the board views' homographies (``initCameraMatrix2D``). For a fisheye lens
    it reads narrower than the lens is (its centre's focal length), never wider."""
    k = _initial_matrix(size, obj, img)
    half_diagonal = float(np.hypot(size[0], size[1])) / 2
    return float(np.degrees(2 * np.arctan(half_diagonal / max(k[0, 0], k[1, 1]))))


def _one_se_choice(models: list[LensModel], errs: list[np.ndarray]) -> LensModel:
    """The simplest model within one standard error (paired over views) of the best."""
    errs_a = np.stack(errs)
    best = int(np.argmin(errs_a.sum(1)))
    diff = errs_a - errs_a[best]
    # the standard error of a sum of paired differences over the views
    se = diff.std(axis=1, ddof=1) * np.sqrt(errs_a.shape[1])
    order = sorted(range(len(models)), key=lambda m: (models[m].n_free, errs_a[m].sum()))
    return models[next(m for m in order if diff[m].sum() <= se[m])]


def lens_summary(metadata: dict) -> str:
    """'cam0 fisheye k1 k2 k3 k4, cam1 k1 k2 (cross-validation over instants)' for the console."""
    models = ", ".join(f"{cam} {m}" for cam, m in metadata.get("lens_model", {}).items())
    return f"{models} ({metadata.get('lens_model_chosen_by', '')})"
