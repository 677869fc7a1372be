"""The check of truth/: the generator's true rig and joints, shaped as the session is."""

from __future__ import annotations

import numpy as np

from jaxpose.check.problems import Report
from jaxpose.check.rig import check_rig_file
from jaxpose.check.skeleton import check_skeleton_truth, has_skeleton
from jaxpose.io.session import Session


def check_truth(session: Session, report: Report) -> None:
    truth = session.truth_dir
    if not truth.is_dir():
        return
    rig_path = truth / "calibration.toml"
    if rig_path.is_file():
        check_rig_file(rig_path, session, report)
    joints_path = truth / "joints.npz"
    if not joints_path.is_file():
        report.add(
            joints_path,
            None,
            "truth/ has no joints.npz.",
            "Add it (joints (frames, legs, joints_per_leg, 3) mm) or remove truth/.",
        )
        return
    try:
        with np.load(joints_path) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as e:  # noqa: BLE001 - any decoding failure is the user's file
        report.add(
            joints_path,
            None,
            f"cannot be read as an npz archive ({type(e).__name__}).",
            "Re-write it with numpy.savez.",
        )
        return
    if has_skeleton(session):  # one point per node
        check_skeleton_truth(session, arrays, joints_path, report)
        return
    n_legs, n_joints = len(session.animal.legs), session.animal.joints_per_leg
    joints = arrays.get("joints")
    frames = max(report.frame_counts.values(), default=None)
    if joints is None:
        report.add(
            joints_path,
            "joints",
            "the array 'joints' is missing.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    elif joints.ndim != 4 or joints.shape[1:] != (n_legs, n_joints, 3):
        report.add(
            joints_path,
            "joints",
            f"has shape {list(joints.shape)}, expected [frames, {n_legs}, {n_joints}, 3].",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    elif frames is not None and joints.shape[0] != frames:
        report.add(
            joints_path,
            "joints",
            f"holds {joints.shape[0]} frames but the videos have {frames}.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    reference = arrays.get("reference")
    # the body's marks: the front end's reference points, or, without images, body points
    counts = {session.animal.reference_points}
    if session.keypoints is not None and session.keypoints.body:
        counts.add(len(session.keypoints.body))
    if reference is not None and (
        reference.ndim != 3 or reference.shape[2:] != (3,) or reference.shape[1] not in counts
    ):
        n_ref = " or ".join(str(n) for n in sorted(counts))
        report.add(
            joints_path,
            "reference",
            f"has shape {list(reference.shape)}, expected [frames, {n_ref}, 3].",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
    contacts = arrays.get("contacts")
    if contacts is not None and joints is not None and contacts.shape != joints.shape[:2]:
        report.add(
            joints_path,
            "contacts",
            f"has shape {list(contacts.shape)}, expected [frames, legs] = "
            f"{list(joints.shape[:2])}.",
            "Re-write the truth (the generator writes it) or remove truth/.",
        )
