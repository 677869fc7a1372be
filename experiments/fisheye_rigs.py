"""Fisheye rigs at two scales against their truth: the generator's field rig
(configs/synth/fisheye_field.toml: four wide lenses metres apart, scale 20) and small arena
(configs/synth/fisheye_arena.toml: four wide lenses 125 mm from the target, scale 0.5).

Each rig's board corners are projected through the true lenses at the generator's board poses
and disturbed by Gaussian noise (``--noise`` px per coordinate; the board images need not be
rendered), then calibrated as `jaxpose calibrate` does from detections (lens cross-validation,
intrinsics, chaining, bundle adjustment). Printed per rig: the lens model chosen per camera,
the fisheye and best pinhole held-out RMS, the RMS under the calibrated rig and under the true
one (same corners, board poses fitted), the camera centres' largest error after a similarity
alignment in mm and as a fraction of the rig's size (its largest centre-to-centre distance),
and the seconds per step. Exit 1 where a camera is not given the fisheye model or a centre is
off by more than 0.1% of the rig's size.

    python experiments/fisheye_rigs.py [--instants 60] [--noise 0.05] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RIGS = ("fisheye_field", "fisheye_arena")


def calibrate_rig(name: str, instants: int, noise: float, seed: int) -> bool:
    from jaxpose.calib import pipeline
    from jaxpose.calib.config import CalibrationConfig
    from jaxpose.calib.detect import Detections
    from jaxpose.calib.lens import FISHEYE
    from jaxpose.geometry.align import align_rig, rig_centres
    from jaxpose.io.session import load_session
    from jaxpose.synth.board_corners import board_corners
    from jaxpose.synth.config import load_config

    cfg = load_config(REPO / "configs" / "synth" / f"{name}.toml")
    cfg = dataclasses.replace(cfg, board=dataclasses.replace(cfg.board, instants=instants))
    t0 = time.perf_counter()
    bc = board_corners(cfg, seed, noise)
    n_inst = bc.corners.shape[1]
    det = Detections.of_corners(bc.rig.names, bc.corners, bc.rig.sizes, bc.board_points)
    pipeline.detect_session = lambda session, cfg, **kw: det
    root = Path(tempfile.mkdtemp()) / "session"
    root.mkdir()
    (root / "session.toml").write_text(
        f"[recording]\ncameras = {list(bc.rig.names)!r}\n".replace("'", '"')
        + f"[board]\ninner_corners = [9, 6]\nsquare_mm = {cfg.board.square_mm * cfg.scale}\n"
    )
    planned = time.perf_counter() - t0
    result = pipeline.calibrate(
        load_session(root), CalibrationConfig(progress=False, report_png=False)
    )
    truth_rms = pipeline.rig_rms_on(bc.rig, result.corners, result.board_points)
    centres = np.asarray(rig_centres(bc.rig))
    size = float(np.max(np.linalg.norm(centres[:, None] - centres[None], axis=-1)))
    a = align_rig(result.rig, bc.rig, with_scale=True, use_orientations=False)
    views = np.isfinite(bc.corners[..., 0, 0]).sum(1)
    print(
        f"\n{name}: scale {cfg.scale:g}, rig size {size:.1f} mm, {n_inst} instants, views "
        f"{views.tolist()}, noise {noise} px per coordinate (planned in {planned:.1f} s)"
    )
    ok = True
    for cam in bc.rig.names:
        model = result.metadata["lens_model"][cam]
        rms = result.metadata["lens_heldout_rms_px"][cam]
        pin = min(v for k, v in rms.items() if not k.startswith("fisheye"))
        ok &= model == FISHEYE.name
        print(
            f"  {cam}: {model}; held out: fisheye {rms[FISHEYE.name]:.4f} px, best pinhole "
            f"{pin:.4f}"
        )
    rel = float(a.centre_errors_mm.max()) / size
    ok &= rel < 1e-3
    print(
        f"  RMS {result.rms_px:.4f} px (true rig on the same corners {truth_rms:.4f}; "
        f"sqrt(2) x noise {np.sqrt(2) * noise:.4f})"
    )
    print(f"  centres: max {a.centre_errors_mm.max():.3f} mm = {100 * rel:.4f}% of the rig")
    print(f"  seconds: {result.metadata['seconds']}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instants", type=int, default=60, help="board instants per rig")
    ap.add_argument("--noise", type=float, default=0.05, help="px per coordinate")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ok = [calibrate_rig(n, args.instants, args.noise, args.seed) for n in RIGS]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
