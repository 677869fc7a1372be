"""Benchmark and accuracy report of the image front end on synthetic sessions.

Usage:
    python experiments/bench_frontend.py [SESSION] [--frames N] [--noisy SESSION ...]

Without SESSION a 100-frame synthetic session is generated into a temporary folder. With
``--noisy`` further synthetic sessions (e.g. written with ``{"noise": {"boundary_px": 1.0}}``
or ``{"noise": {"hairs": 300}}``) are scored for the DCE-versus-raw comparison.

Prints: milliseconds per stage and per frame (1 and 2 worker threads), beside the time of one
exact distance transform of a full image measured in the same run (the machine's speed);
per-view tips found within 3 px and other endpoints, DCE-pruned beside raw ``skeletonize``;
3D tips within 1 mm; roots (absolute and drift since frame 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from jaxpose.geometry.numpy_twin import RigArrays
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.synth.drawn_spider import add_hairs, boundary_noise
from jaxpose.vision.config import FrontendConfig
from jaxpose.vision.frames import FrameReader
from jaxpose.vision.frontend import FrontEnd
from jaxpose.vision.silhouette import clean_mask
from jaxpose.vision.skeleton import dce_skeleton, raw_skeleton, skeleton_graph_points


def baseline_ms(repeats: int = 20) -> float:
    """One exact L2 distance transform of a 659x494 image (the machine's yardstick)."""
    img = np.full((494, 659), 255, np.uint8)
    img[200:260, 300:360] = 0
    cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    t = time.perf_counter()
    for _ in range(repeats):
        cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return (time.perf_counter() - t) / repeats * 1e3


def _score(ends: np.ndarray, tips: np.ndarray, radius: float = 3.0) -> tuple[int, int]:
    if len(tips) == 0:
        return 0, len(ends)
    if len(ends) == 0:
        return 0, 0
    found = int((cKDTree(ends).query(tips)[0] <= radius).sum())
    others = int((cKDTree(tips).query(ends)[0] > radius).sum())
    return found, others


def other_extremities(truth, rig: RigArrays, frame: int, cam: int) -> np.ndarray:
    """Projected pedipalp tips and abdomen end (both pitch signs) of one frame in one view."""
    palps = truth["pedipalps"][frame, :, -1]
    rot, pos = truth["body_rotation"][frame], truth["body_position"][frame]
    pitch = np.deg2rad(8.0)
    ends = [[-15.0 - 14.0 * np.cos(pitch), 0.0, 1.5 + s * 14.0 * np.sin(pitch)] for s in (1, -1)]
    abdomen = np.array(ends) @ rot.T + pos
    return rig.project(cam, np.concatenate([palps, abdomen]))


def _classify(ends, tips, extra, radius=3.0, extra_radius=12.0):
    """(tips found, endpoints at pedipalps/abdomen, other endpoints) of one view."""
    found, _ = _score(ends, tips, radius)
    if len(ends) == 0:
        return found, 0, 0
    d_tip = cKDTree(tips).query(ends)[0] if len(tips) else np.full(len(ends), np.inf)
    d_ext = cKDTree(extra).query(ends)[0]
    not_tip = d_tip > radius
    body = not_tip & (d_ext <= extra_radius)
    return found, int(body.sum()), int((not_tip & ~body).sum())


def run_session(root: Path, n_frames: int | None, workers: int) -> dict:
    session = load_session(root)
    rig, _ = read_rig(session.truth_dir / "calibration.toml")
    clicks = read_init(session.init_toml, session)
    truth = np.load(session.truth_dir / "joints.npz")
    front = FrontEnd(session, rig, FrontendConfig(workers=workers), clicks)
    obs, wall = [], []
    with FrameReader(session) as reader:
        n = min(len(reader), n_frames or len(reader))
        for i in range(n):
            images = reader[i]
            t = time.perf_counter()
            o = front.process(i, images)
            wall.append((time.perf_counter() - t) * 1e3)
            # keep what the reports read; holding every frame's distance maps (~25 MB) would
            # make each new frame fault in fresh memory, as a tracking run does not
            obs.append(
                dataclasses.replace(o, skeleton_dt=None, silhouette_dt=None, skeleton_nearest=None)
            )
    front.close()
    return {
        "session": session,
        "truth": truth,
        "obs": obs,
        "wall": np.array(wall),
        "rig": RigArrays.from_rig(rig),
        "silhouette_config": front.sil_config,
    }


def timing_report(res: dict, label: str) -> None:
    obs, wall = res["obs"], res["wall"][1:]  # frame 0 compiles numba / warms caches
    keys = ["silhouette_sum", "skeleton_sum", "distance_maps_sum", "views", "tips", "roots"]
    means = {k: np.mean([o.timings_ms[k] for o in obs[1:]]) for k in keys}
    n_cams = obs[0].view_ok.size
    print(
        f"  {label}: {np.mean(wall):7.1f} ms/frame (median {np.median(wall):.1f}, {n_cams} views)"
    )
    print(
        f"      per view: silhouette {means['silhouette_sum'] / n_cams:.1f}, skeleton "
        f"{means['skeleton_sum'] / n_cams:.1f}, distance maps "
        f"{means['distance_maps_sum'] / n_cams:.1f} ms;"
        f" all views {means['views']:.1f}, tips {means['tips']:.1f}, roots {means['roots']:.1f} ms"
    )


def endpoint_report(res: dict, raw: bool = True) -> tuple[float, float, float]:
    truth, obs = res["truth"], res["obs"]
    rig = res["rig"]
    hit = seen = body = others = views = raw_hit = raw_others = raw_count = ends_count = 0
    for o in obs:
        for c, ends in enumerate(o.endpoints_2d):
            if not o.view_ok[c]:
                continue
            vis = truth["visible"][c, o.frame, :, -1]
            tips = truth["joints_2d"][c, o.frame, :, -1][vis]
            extra = other_extremities(truth, rig, o.frame, c)
            f, b, s = _classify(ends, tips, extra)
            hit, body, others = hit + f, body + b, others + s
            seen, views, ends_count = seen + len(tips), views + 1, ends_count + len(ends)
            if raw:
                raw_ends, _, _ = skeleton_graph_points(raw_skeleton(o.silhouettes[c]))
                rf, _, rs = _classify(raw_ends.astype(float), tips, extra)
                raw_hit, raw_others = raw_hit + rf, raw_others + rs
                raw_count += len(raw_ends)
    print(
        f"  2D tips within 3 px: DCE {hit / seen:.1%} of {seen} visible (raw skeletonize "
        f"{raw_hit / seen:.1%})"
    )
    print(
        f"  endpoints per view: DCE {ends_count / views:.2f} (at pedipalps/abdomen end "
        f"{body / views:.2f}, spurious {others / views:.2f}); raw skeletonize "
        f"{raw_count / views:.2f} (spurious {raw_others / views:.2f})"
    )
    return hit / seen, others / views, raw_others / views


def tips_roots_report(res: dict) -> None:
    truth, obs = res["truth"], res["obs"]
    n = len(obs)
    tips = np.stack([o.tips for o in obs])
    err = np.linalg.norm(tips - truth["joints"][:n, :, -1], axis=-1)
    found = np.stack([o.tip_found for o in obs])
    print(
        f"  3D tips: {np.mean(err < 1.0):.1%} within 1 mm over {n} frames x {err.shape[1]} legs;"
        f" median {np.median(err):.3f}, p95 {np.quantile(err, 0.95):.3f} mm; found "
        f"{found.mean():.1%}; found and within 1 mm {np.mean(err[found] < 1.0):.1%}"
    )
    roots = np.stack([o.roots for o in obs])
    true = truth["joints"][:n, :, 0]
    absolute = np.linalg.norm(roots - true, axis=-1)
    # tracking error: the change of the error in the body frame (a wrong first-frame root
    # is carried with the body, so its world-frame error turns as the animal turns)
    rot = truth["body_rotation"][:n]
    body_err = np.einsum("fji,flj->fli", rot, roots - true)
    drift = np.linalg.norm(body_err - body_err[:1], axis=-1)
    print(
        f"  roots: absolute {np.mean(absolute < 0.5):.1%} within 0.5 mm (median "
        f"{np.median(absolute):.3f}, max {absolute.max():.3f}; set by the frame-0 clicks); "
        f"tracking (change of the body-frame error since frame 0) "
        f"{np.mean(drift < 0.5):.1%} within 0.5 mm (median {np.median(drift):.3f}, "
        f"max {drift.max():.3f})"
    )
    ref = np.stack([o.reference for o in obs])
    ref_err = np.linalg.norm(ref - truth["reference"][:n], axis=-1)
    print(f"  reference marks: median {np.median(ref_err):.3f} mm, max {ref_err.max():.3f}")
    flags = sum(len(o.flags) for o in obs)
    print(f"  flags raised: {flags} over {n} frames")


def mask_noise_report(res: dict, n_frames: int = 10) -> None:
    """Noise added to the session's own silhouettes: DCE against raw skeletons.

    Once on the noisy masks as they are (DCE alone), once after the front end's cleanup.
    """
    truth, obs, rig = res["truth"], res["obs"][:n_frames], res["rig"]
    cleanup = res["silhouette_config"]
    for label, noisy in (
        ("boundary 1 px", lambda m, s: boundary_noise(m, 1.0, s)),
        ("300 hairs", lambda m, s: add_hairs(m, 300, seed=s)),
    ):
        for cleaned in (False, True):
            hit = seen = others = raw_hit = raw_others = views = 0
            for o in obs:
                for c in range(o.view_ok.size):
                    vis = truth["visible"][c, o.frame, :, -1]
                    tips = truth["joints_2d"][c, o.frame, :, -1][vis]
                    extra = other_extremities(truth, rig, o.frame, c)
                    mask = noisy(o.silhouettes[c], 7 * o.frame + c)
                    if cleaned:
                        mask = clean_mask(mask, cleanup)
                    ends = dce_skeleton(mask, FrontendConfig().dce_vertices, vertex_open_px=1)
                    f, _, s = _classify(ends.endpoints, tips, extra)
                    raw_ends = skeleton_graph_points(raw_skeleton(mask))[0].astype(float)
                    rf, _, rs = _classify(raw_ends, tips, extra)
                    hit, others, raw_hit, raw_others = (
                        hit + f,
                        others + s,
                        raw_hit + rf,
                        raw_others + rs,
                    )
                    seen, views = seen + len(tips), views + 1
            how = "then the front end's cleanup" if cleaned else "(no cleanup)"
            print(
                f"  {label} added to the masks {how}: DCE keeps {hit / seen:.1%} of tips, "
                f"{others / views:.2f} spurious/view; raw keeps {raw_hit / seen:.1%}, "
                f"{raw_others / views:.2f} spurious/view"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", type=Path)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--noisy", type=Path, nargs="*", default=[])
    parser.add_argument("--timing-frames", type=int, default=20, help="frames of the 1-thread run")
    args = parser.parse_args()
    tmp = None
    root = args.session
    if root is None:
        from jaxpose.synth.writer import write_synthetic_session

        tmp = tempfile.TemporaryDirectory()
        root = write_synthetic_session(
            Path(tmp.name) / "session",
            frames=args.frames,
            seed=0,
            overrides={"board": {"instants": 2}},
        )
    print(
        f"front end on {root.name}; one exact 659x494 distance transform = "
        f"{baseline_ms():.2f} ms on this machine now"
    )
    timing_ms = {}
    for workers in (1, 2):
        res = run_session(root, args.frames if workers == 2 else args.timing_frames, workers)
        timing_report(res, f"{workers} worker(s)")
        timing_ms[workers] = np.mean(res["wall"][1:])
    print(
        f"  speed-up with 2 workers: {timing_ms[1] / timing_ms[2]:.2f}x; frame time = "
        f"{timing_ms[2] / baseline_ms():.1f} distance transforms"
    )
    endpoint_report(res)
    tips_roots_report(res)
    mask_noise_report(res)
    for noisy in args.noisy:
        print(f"noisy session {noisy.name}:")
        res_n = run_session(noisy, args.frames, 2)
        endpoint_report(res_n)
        tips_roots_report(res_n)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
