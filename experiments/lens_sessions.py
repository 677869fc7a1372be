"""The lens model chosen by the data, on rendered board images: three synthetic sessions whose
six cameras see the board through known lenses (k1 only; all five terms; a strong fisheye-like
k1 k2), each calibrated by `jaxpose calibrate` from its rendered images alone, then compared
with the generator's rig: the model chosen per camera against the true one, and the camera
centres' error after a similarity alignment (mm); and each centre's error from the reference
camera against the standard error the calibration predicts for it (``centre_sd_mm``).

    python experiments/lens_sessions.py [--out DIR] [--seed N] [--instants N]

Sessions are written under DIR (default out/lens_sessions at the repository root) and reused
on a second run. The true model of a camera is the generator's: its nonzero distortion terms
(the ladder k1; k1 k2; k1 k2 p1 p2; k1 k2 p1 p2 k3 is nested, so a nonzero term implies those
before it), with a free principal point (the generator offsets it by 4-8 px). Exit status 1
where a chosen model differs from the true one or a centre is more than 0.03 mm off.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# the generator's [rig] overrides per lens (ranges drawn per camera)
LENSES = {
    "k1": {"k1": [-0.25, -0.1], "k2": [0.0, 0.0], "tangential": 0.0},
    "5-term": {"k1": [-0.25, -0.1], "k2": [0.05, 0.15], "tangential": 1e-3, "k3": [0.8, 1.2]},
    "fisheye-like": {"k1": [-0.45, -0.35], "k2": [0.15, 0.25], "tangential": 0.0},
}
TARGET_MM = 0.03


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "out" / "lens_sessions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--instants", type=int, default=110, help="board instants per session")
    args = ap.parse_args()

    import numpy as np

    from jaxpose.calib.config import CalibrationConfig
    from jaxpose.calib.lens import model_of_distortion
    from jaxpose.calib.pipeline import calibrate_session
    from jaxpose.geometry.align import align_rig, centre_errors_from_camera
    from jaxpose.io.rigfile import read_rig
    from jaxpose.synth.writer import write_synthetic_session

    failed = False
    rows, ratios = [], []
    for lens, rig_over in LENSES.items():
        folder = args.out / f"{lens}-seed{args.seed}-{args.instants}"
        t0 = time.perf_counter()
        if not (folder / "truth" / "calibration.toml").is_file():
            over = {
                "rig": rig_over,
                "board": {"instants": args.instants},
                "output": {"videos": False, "init": False},
            }
            write_synthetic_session(folder, frames=1, seed=args.seed, overrides=over, force=True)
        t1 = time.perf_counter()
        result = calibrate_session(folder, CalibrationConfig(progress=False, report_png=False))
        t2 = time.perf_counter()
        truth = read_rig(folder / "truth" / "calibration.toml")[0]
        al = align_rig(result.rig, truth, with_scale=True, use_orientations=False)
        centres = al.centre_errors_mm
        # in the calibration's own frame (the reference camera's, at the board's scale), where
        # its predicted standard errors live
        ref = truth.names.index(result.metadata["reference_camera"])
        in_ref = centre_errors_from_camera(result.rig, truth, ref)
        sd = np.asarray(result.precision.centre_sd_mm)
        chosen = result.metadata["lens_model"]
        for c, name in enumerate(truth.names):
            want = model_of_distortion(np.asarray(truth.dist)[c]).name
            ok = chosen[name] == want and centres[c] <= TARGET_MM
            failed |= not ok
            rows.append((lens, name, want, chosen[name], centres[c], in_ref[c], sd[c], ok))
        ratios.extend(in_ref[sd > 0] / sd[sd > 0])
        print(
            f"{lens}: rendered in {t1 - t0:.1f} s, calibrated in {t2 - t1:.1f} s, "
            f"RMS {result.rms_px:.4f} px, board score {result.board_score.rms_mm:.4f} mm RMS, "
            f"centres max {centres.max():.4f} mm",
            flush=True,
        )
    print()
    print(
        f"| lens | camera | true model | chosen | centre error (mm) | ok (<= {TARGET_MM} mm) "
        "| error from the reference camera (mm) | its predicted sd (mm) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for lens, cam, want, got, err, in_ref, sd, ok in rows:
        print(
            f"| {lens} | {cam} | {want} | {got} | {err:.4f} | {'yes' if ok else 'NO'} "
            f"| {in_ref:.4f} | {sd:.4f} |"
        )
    r = np.array(ratios)
    print(
        f"\nerror from the reference camera / predicted sd, {len(r)} cameras: RMS "
        f"{np.sqrt(np.mean(r**2)):.2f}, median {np.median(r):.2f}, max {r.max():.2f} "
        "(1 where the corners' noise is independent and the only error)"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
