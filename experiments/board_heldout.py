"""The board as referee on instants the calibration did not see (issue 14's real-rig check).

`calibrate` reports the board score in-sample: every instant it scores was also fitted. A
bigger lens model always fits its own corners a little better there, so an in-sample win of
OpenCV's 5-term fit over the model jaxpose chose by held-out error says little. Here each
board instant is left out in turn: jaxpose calibrates on the others (its lens model chosen
afresh by cross-validation), cv2.stereoCalibrate fits the same corners three ways (the usual
two steps, calibrateCamera then the pose with the intrinsics fixed; intrinsics refined with
jaxpose's chosen model; its default 5-term model refined), and each rig triangulates the
left-out instant, to which the printed board is fitted rigidly (RMS, mm). A two-camera rig
only (stereoCalibrate); the session's images are linked, not copied.

    python experiments/board_heldout.py [SESSION]

SESSION defaults to ../shared/data/opencv-stereo. Last line: held-out RMS of jaxpose's rig
against the best of OpenCV's.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _stereo_rig(corners, board_points, size, model_flags, stereo_flags, names):
    """cv2.calibrateCamera per camera, then cv2.stereoCalibrate, on instants both cameras saw."""
    import cv2
    import numpy as np

    from jaxpose.geometry.camera import make_camera

    obj = board_points.astype(np.float32)
    both = np.all(np.isfinite(corners[..., 0]), -1).all(0)
    pts = [
        [corners[c, b].astype(np.float32).reshape(-1, 1, 2) for b in np.flatnonzero(both)]
        for c in range(2)
    ]
    guess = [
        cv2.calibrateCamera([obj] * len(p), p, size, None, None, flags=model_flags)[1:3]
        for p in pts
    ]
    st = cv2.stereoCalibrate(
        [obj] * len(pts[0]), *pts, *guess[0], *guess[1], size, flags=stereo_flags
    )
    k0, d0, k1, d1, rot, t = st[1:7]
    return make_camera(
        [np.zeros(3), cv2.Rodrigues(rot)[0].ravel()],
        [np.zeros(3), t.ravel()],
        [[k0[0, 0], k0[1, 1]], [k1[0, 0], k1[1, 1]]],
        [[k0[0, 2], k0[1, 2]], [k1[0, 2], k1[1, 2]]],
        [d0.ravel()[:5], d1.ravel()[:5]],
        names=names,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "session", nargs="?", type=Path, default=REPO.parent / "shared" / "data" / "opencv-stereo"
    )
    args = ap.parse_args()

    import cv2
    import numpy as np

    from jaxpose.calib.config import CalibrationConfig
    from jaxpose.calib.intrinsics import calibration_flags
    from jaxpose.calib.lens import DISTORTION_LADDER, LensModel
    from jaxpose.calib.pipeline import calibrate_session
    from jaxpose.calib.referee import board_score
    from jaxpose.io.session import load_session

    quiet = CalibrationConfig(progress=False, report_png=False, cache=False)
    src = load_session(args.session)
    cams = src.cameras
    if len(cams) != 2:
        print(f"{args.session}: {len(cams)} cameras; this check is for a stereo pair")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        full = _linked(args.session, Path(tmp) / "all", cams, None)
        whole = calibrate_session(full, quiet)
        corners, points = whole.corners, whole.board_points
        instants = whole.detections.instants
        size = tuple(int(v) for v in whole.detections.image_sizes[0])
        square = src.board.square_mm
        rows = []
        for i, name in enumerate(instants):
            if not np.all(np.isfinite(corners[:, i, :, 0])):
                continue  # not seen by both cameras: nothing to score
            fold = _linked(args.session, Path(tmp) / f"without-{name}", cams, name)
            ours = calibrate_session(fold, quiet)
            rest = np.delete(corners, i, axis=1)
            chosen = set(ours.metadata["lens_model"].values())
            model = next(LensModel(d) for d in DISTORTION_LADDER if LensModel(d).name in chosen)
            flags = calibration_flags(model.apply(quiet))
            rigs = {
                "jaxpose": ours.rig,
                "two-step": _stereo_rig(rest, points, size, flags, cv2.CALIB_FIX_INTRINSIC, cams),
                "refined, same model": _stereo_rig(
                    rest, points, size, flags, flags | cv2.CALIB_USE_INTRINSIC_GUESS, cams
                ),
                "5-term refined": _stereo_rig(
                    rest, points, size, 0, cv2.CALIB_USE_INTRINSIC_GUESS, cams
                ),
            }
            held = corners[:, i : i + 1]
            scores = {k: board_score(r, held, points, square).rms_mm for k, r in rigs.items()}
            rows.append((name, ", ".join(sorted(chosen)), scores))
            print(f"{name}: " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items()), flush=True)
    keys = list(rows[0][2])
    rms = {k: float(np.sqrt(np.mean([r[2][k] ** 2 for r in rows]))) for k in keys}
    print(f"\nheld-out board RMS over {len(rows)} instants (mm):")
    for k in keys:
        print(f"  {k}: {rms[k]:.4f}")
    best = min(rms[k] for k in keys if k != "jaxpose")
    print(f"jaxpose / best OpenCV rig, held out: {rms['jaxpose'] / best:.3f}")
    return 0


def _linked(session: Path, out: Path, cams, leave_out: str | None) -> Path:
    """A session folder of links to ``session``'s files, without one instant's images."""
    out.mkdir(parents=True)
    (out / "session.toml").symlink_to((session / "session.toml").resolve())
    for cam in cams:
        folder = out / "calibration" / cam
        folder.mkdir(parents=True)
        for f in sorted((session / "calibration" / cam).iterdir()):
            if f.is_file() and f.stem != leave_out:
                (folder / f.name).symlink_to(f.resolve())
    return out


if __name__ == "__main__":
    sys.exit(main())
