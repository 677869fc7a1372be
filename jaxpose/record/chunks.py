"""A tracking run's chunks: the one writer and the one reader of ``chunks/chunk_NNNNNN.npz``.

A chunk holds the frames ``a..b`` of one stage of a run (the tracking, or a later stage such as
``sequence`` under ``chunks/STAGE/``): per fit of the run its solver figures, its timings and
the pose the next chunk starts from; the poses of each method; the reprojection residuals of
each scored pose; the front end's state. The file's keys are those jaxpose has always written
(``status_<fit>``, ``joints_<method>``, ``rsq_<pose>``...), so a run made before this module
resumes: :func:`read_chunk` looks each one up by the names of the run's fits and methods.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxpose.io.atomic import save_npz

STAGE_TIMES = ("read", "frontend", "prepare")  # a stage's own seconds per frame
MAIN = "main"  # the main fit's name in a chunk
FINAL = "final"  # the main fit's final pose, as scored
SKELETON, KEYPOINTS = "skeleton", "keypoints"  # what a residual measures the distance to
_RESIDUAL_KEYS = {SKELETON: ("rsq", "rcnt"), KEYPOINTS: ("ksq", "kcnt")}
_FRONTEND = "frontend_"  # the front end's own state, saved under this prefix


@dataclass(frozen=True)
class FitChunk:
    """One fit's frames of a chunk.

    Attributes:
        status, steps, cost: ``(n, legs)`` the solver's status (0 = solved), steps, cost.
        time_s: ``(n,)`` seconds of the fit per frame.
        carry: ``(legs, J, 3)`` the pose the next chunk's first frame starts from.
        carry_cov: ``(legs, J, 3, 3)`` its covariance (None: a keypoint run, or an older run).
        time_only_s: method -> ``(n,)`` seconds of the same fit stopped after that method
            (``[track] time_methods``).
    """

    status: np.ndarray
    steps: np.ndarray
    cost: np.ndarray
    time_s: np.ndarray
    carry: np.ndarray | None = None
    carry_cov: np.ndarray | None = None
    time_only_s: Mapping[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Residuals:
    """Per frame and camera, the sum of squared reprojection errors (px²) of one scored pose
    and their number; ``source`` is what they measure the distance to (:data:`SKELETON`, the
    image front end's skeletons, or :data:`KEYPOINTS`, the detections)."""

    sq: np.ndarray
    count: np.ndarray
    source: str


@dataclass(frozen=True)
class Chunk:
    """The frames ``frames`` of one stage of a run.

    Attributes:
        frames: ``(n,)`` the frame indices.
        fits: fit name -> :class:`FitChunk` (the main fit first as :data:`MAIN`, then each
            variant; a later stage's fit under the stage's name).
        methods: method -> joints ``(n, legs, J, 3)`` (the main fit's methods, then each
            variant's final pose under its name).
        method_covs: variant -> the covariance of its final pose.
        residuals: scored pose -> :class:`Residuals` (the main fit's methods and its final
            pose as :data:`FINAL`, each variant under its name).
        joints, cov: the main fit's final pose and its covariance (None in a later stage).
        times_s: the stage's own seconds per frame (:data:`STAGE_TIMES`).
        flags: frame -> what the front end or the reader flagged.
        frontend: the front end's state after the last frame (empty in a keypoint run).
        evidence: ``(n, legs)`` what held each leg-frame (:mod:`jaxpose.record.evidence`:
            0 observed, a reason code where the priors alone placed it; None: not kept).
        sequence: the same frames' chunk of the ``sequence`` stage, once folded in
            (:meth:`with_sequence`): then the run's answer.
    """

    frames: np.ndarray
    fits: Mapping[str, FitChunk]
    methods: Mapping[str, np.ndarray] = field(default_factory=dict)
    method_covs: Mapping[str, np.ndarray] = field(default_factory=dict)
    residuals: Mapping[str, Residuals] = field(default_factory=dict)
    joints: np.ndarray | None = None
    cov: np.ndarray | None = None
    times_s: Mapping[str, np.ndarray] = field(default_factory=dict)
    flags: Mapping[int, list[str]] = field(default_factory=dict)
    frontend: Mapping[str, np.ndarray] = field(default_factory=dict)
    evidence: np.ndarray | None = None
    sequence: Chunk | None = None

    @property
    def first_frame(self) -> int:
        return int(self.frames[0])

    @property
    def last_frame(self) -> int:
        return int(self.frames[-1])

    def with_sequence(self, stage: Chunk, name: str) -> Chunk:
        """This chunk with the same frames' chunk of the later stage ``name`` folded in."""
        if not np.array_equal(self.frames, stage.frames):
            raise ValueError("the stage's chunk holds other frames")
        return dataclasses.replace(self, sequence=stage)

    @property
    def answer_fit(self) -> str:
        """The fit whose poses are the run's answer: the main fit, or the later stage's."""
        return MAIN if self.sequence is None else next(iter(self.sequence.fits))

    @property
    def final_joints(self) -> np.ndarray:
        return self.joints if self.sequence is None else self.sequence.methods[self.answer_fit]

    @property
    def final_cov(self) -> np.ndarray | None:
        if self.sequence is None:
            return self.cov
        return self.sequence.method_covs.get(self.answer_fit)

    def all_methods(self) -> dict[str, np.ndarray]:
        """Every method's joints, a later stage's after this chunk's own."""
        later = {} if self.sequence is None else self.sequence.methods
        return {**self.methods, **later}

    def all_fits(self) -> dict[str, FitChunk]:
        later = {} if self.sequence is None else self.sequence.fits
        return {**self.fits, **later}

    def all_residuals(self) -> dict[str, Residuals]:
        """Every scored pose's residuals; :data:`FINAL` is the run's answer's."""
        if self.sequence is None:
            return dict(self.residuals)
        later = self.sequence.residuals
        out = {**self.residuals, **later}
        out[FINAL] = later[self.answer_fit]
        return out

    def timings_s(self) -> dict[str, np.ndarray]:
        """Seconds per frame of each step: the stage's (:data:`STAGE_TIMES`), each fit's
        (``fit_<fit>``, ``fit_<fit>_<method>_only``), then a later stage's, its own steps named
        ``<step>_<stage>``."""
        out = dict(self.times_s)
        for name, fit in self.fits.items():
            out[f"fit_{name}"] = fit.time_s
            for m, t in fit.time_only_s.items():
                out[f"fit_{name}_{m}_only"] = t
        if self.sequence is not None:
            stage = self.answer_fit
            later = self.sequence.timings_s()
            out.update({(f"{k}_{stage}" if k in STAGE_TIMES else k): v for k, v in later.items()})
        return out


def stage_dir(run_dir: Path, stage: str = "") -> Path:
    """Where a stage of the run keeps its files: ``chunks/`` (the tracking), ``chunks/STAGE/``
    (a later stage, e.g. ``sequence``)."""
    return Path(run_dir) / "chunks" / stage if stage else Path(run_dir) / "chunks"


def chunk_path(run_dir: Path, index: int, stage: str = "") -> Path:
    return stage_dir(run_dir, stage) / f"chunk_{index:06d}.npz"


def chunk_files(run_dir: Path) -> list[Path]:
    """Every chunk file of a run, of every stage."""
    chunks = stage_dir(run_dir)
    if not chunks.is_dir():
        return []
    return [*chunks.glob("chunk_*.npz"), *chunks.glob("*/chunk_*.npz")]


def finished_chunks(run_dir: Path, n_chunks: int, stage: str = "") -> int:
    """How many chunks from the first on are finished and readable (the resume point)."""
    for k in range(n_chunks):
        path = chunk_path(run_dir, k, stage)
        if not path.is_file():
            return k
        try:
            with np.load(path, allow_pickle=False) as z:
                z.files  # noqa: B018  (opens the archive's directory)
        except (OSError, ValueError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)
            return k
    return n_chunks


def chunk_arrays(chunk: Chunk) -> dict[str, np.ndarray]:
    """A chunk file's arrays (the keys jaxpose has always written)."""
    out: dict[str, np.ndarray] = {"frames": np.asarray(chunk.frames)}
    for name, fit in chunk.fits.items():
        out[f"status_{name}"] = fit.status
        out[f"steps_{name}"] = fit.steps
        out[f"cost_{name}"] = fit.cost
    if chunk.joints is not None:
        out["joints"] = chunk.joints
    if chunk.cov is not None:
        out["joints_cov"] = chunk.cov
    for m, joints in chunk.methods.items():
        out[f"joints_{m}"] = joints
    for m, cov in chunk.method_covs.items():
        out[f"cov_{m}"] = cov
    for name, r in chunk.residuals.items():
        sq, count = _RESIDUAL_KEYS[r.source]
        out[f"{sq}_{name}"], out[f"{count}_{name}"] = r.sq, r.count
    for k, v in chunk.times_s.items():
        out[f"time_{k}"] = v
    for name, fit in chunk.fits.items():
        out[f"time_fit_{name}"] = fit.time_s
        for m, t in fit.time_only_s.items():
            out[f"time_fit_{name}_{m}_only"] = t
    for name, fit in chunk.fits.items():
        if fit.carry is not None:
            out[f"carry_{name}"] = fit.carry
        if fit.carry_cov is not None:
            out[f"carrycov_{name}"] = fit.carry_cov
    for k, v in chunk.frontend.items():
        out[_FRONTEND + k] = v
    if chunk.evidence is not None:
        out["evidence"] = np.asarray(chunk.evidence, np.int8)
    return out


def write_chunk(run_dir: Path, index: int, chunk: Chunk, stage: str = "") -> Path:
    """Write one finished chunk atomically (its flags and frame range ride along as JSON)."""
    meta = {
        "first_frame": chunk.first_frame,
        "last_frame": chunk.last_frame,
        "flags": {str(t): list(f) for t, f in chunk.flags.items()},
    }
    path = chunk_path(run_dir, index, stage)
    return save_npz(path, **chunk_arrays(chunk), _meta=np.array(json.dumps(meta)))


def load_chunk(run_dir: Path, index: int, stage: str = "") -> tuple[dict[str, np.ndarray], dict]:
    """One chunk file as it is stored: its arrays and its metadata (what :func:`read_chunk`
    reads; for comparing two runs' files)."""
    with np.load(chunk_path(run_dir, index, stage), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "_meta"}
        meta = json.loads(str(z["_meta"])) if "_meta" in z.files else {}
    return arrays, meta


def read_chunk(
    run_dir: Path, index: int, fits: Sequence[str], methods: Sequence[str], stage: str = ""
) -> Chunk:
    """One finished chunk of ``stage``, written by :func:`write_chunk` or by a jaxpose
    before it.

    Args:
        fits: the run's fit names (:data:`MAIN` and each variant; the stage's name in a later
            stage).
        methods: the main fit's methods (``fabrik``, ``paper``, ``joint``).

    Raises:
        KeyError: an array of one of ``fits`` is missing (the chunk is of another run).
    """
    arrays, meta = load_chunk(run_dir, index, stage)
    others = [f for f in fits if f != MAIN]
    fit_chunks = {name: _fit_chunk(arrays, name, methods) for name in fits}
    scored = [*methods, FINAL, *others] if MAIN in fits else others
    residuals = {}
    for name in scored:
        for source, (sq, count) in _RESIDUAL_KEYS.items():
            if f"{sq}_{name}" in arrays:
                residuals[name] = Residuals(
                    arrays[f"{sq}_{name}"], arrays[f"{count}_{name}"], source
                )
    pose_methods = [*methods, *others] if MAIN in fits else others
    return Chunk(
        frames=arrays["frames"],
        fits=fit_chunks,
        methods={m: arrays[f"joints_{m}"] for m in pose_methods if f"joints_{m}" in arrays},
        method_covs={m: arrays[f"cov_{m}"] for m in others if f"cov_{m}" in arrays},
        residuals=residuals,
        joints=arrays.get("joints"),
        cov=arrays.get("joints_cov"),
        times_s={k: arrays[f"time_{k}"] for k in STAGE_TIMES if f"time_{k}" in arrays},
        flags={int(t): list(f) for t, f in meta.get("flags", {}).items()},
        frontend={k[len(_FRONTEND) :]: v for k, v in arrays.items() if k.startswith(_FRONTEND)},
        evidence=arrays.get("evidence"),
    )


def _fit_chunk(arrays: Mapping[str, np.ndarray], name: str, methods: Sequence[str]) -> FitChunk:
    only = {m: f"time_fit_{name}_{m}_only" for m in methods}
    return FitChunk(
        status=arrays[f"status_{name}"],
        steps=arrays[f"steps_{name}"],
        cost=arrays[f"cost_{name}"],
        time_s=arrays[f"time_fit_{name}"],
        carry=arrays.get(f"carry_{name}"),
        carry_cov=arrays.get(f"carrycov_{name}"),
        time_only_s={m: arrays[k] for m, k in only.items() if k in arrays},
    )
