"""NWB through pynwb + ndx-pose: one 3D PoseEstimationSeries per joint, the skeleton, the rig.

Layout: ``processing["behavior"]`` holds a ``Skeletons`` container and a
``MultiCameraPoseEstimation`` named "PoseEstimation" (the name movement's NWB loader reads)
whose series are named by keypoint (``L1_0`` ..), data ``(frames, 3)`` in mm in the world
frame of calibration.toml, at the capture rate; its ``pose_estimations`` hold one
``PoseEstimation`` per camera view, linked to that camera's ``CalibratedCamera`` device (K,
world-to-camera R and t, OpenCV distortion). NaN = a joint not estimated in that frame. The
fit gives no confidence (a probability), so the series have none; where the run kept each
joint's covariance (``joints_cov``) it is the TimeSeries ``behavior/PoseCovariance`` (mm²).
"""

from __future__ import annotations

import datetime as dt
import io
from pathlib import Path

from jaxpose.export.common import ExportData


def _what(data: ExportData) -> str:
    if data.skeleton is not None:
        return f"the {len(data.keypoints)} nodes of the animal's skeleton"
    return f"{len(data.legs)} legs"


def _describe(data: ExportData, kp: str) -> str:
    if data.skeleton is not None:
        return f"node {kp} of the skeleton"
    return f"joint {kp.rsplit('_', 1)[1]} (0 = root) of leg {kp.rsplit('_', 1)[0]}"


def write(data: ExportData, path: str | Path) -> Path:
    """Write ``data`` as an NWB file at ``path`` (as given: ``export_run`` moves it into place)."""
    import h5py
    import pynwb
    from ndx_pose import (
        CalibratedCamera,
        MultiCameraPoseEstimation,
        PoseEstimation,
        PoseEstimationSeries,
        Skeleton,
        Skeletons,
    )

    path = Path(path)
    # the run's time (the NWB schema asks for a session start; the recording's is not known)
    start = dt.datetime.fromtimestamp(data.source.stat().st_mtime, tz=dt.timezone.utc)
    nwbfile = pynwb.NWBFile(
        session_description=(
            f"jaxpose run '{data.run_name}' of session '{data.session_name}' "
            f"({data.method}): 3D joints of {_what(data)}"
        ),
        identifier=f"{data.session_name}.{data.run_name}",
        session_start_time=start,
        source_script="jaxpose export",
        source_script_file_name="jaxpose/export/nwb.py",
    )
    devices = []
    for name, cam in (data.rig or {}).items():
        devices.append(
            CalibratedCamera(
                name=name,
                intrinsic_matrix=cam["K"],
                rotation_matrix=cam["R"],
                translation_vector=cam["t"],
                distortion_coefficients=cam["dist"],
                description=(
                    f"{int(cam['size'][0])}x{int(cam['size'][1])} px; world to camera "
                    "x_cam = R X + t (mm); OpenCV distortion k1 k2 p1 p2 k3"
                ),
            )
        )
        nwbfile.add_device(devices[-1])
    # a skeleton run's NWB skeleton is the animal's (its nodes and edges); else the legs
    named = "animal" if data.skeleton is not None else "legs"
    skeleton = Skeleton(name=named, nodes=data.keypoints, edges=data.edges)
    flat = data.flat()
    series = [
        PoseEstimationSeries(
            name=kp,
            description=_describe(data, kp),
            data=flat[:, k],
            unit="mm",
            reference_frame="the world frame of the session's calibration.toml (mm)",
            rate=data.fps,
            starting_time=0.0,
        )
        for k, kp in enumerate(data.keypoints)
    ]
    # one PoseEstimation per camera view links its CalibratedCamera (the 3D series are shared)
    views = [
        PoseEstimation(
            name=device.name,
            description=f"the view of camera {device.name}",
            device=device,
            skeleton=skeleton,
            source_software="jaxpose",
        )
        for device in devices
    ]
    estimation = MultiCameraPoseEstimation(
        # movement's NWB loader reads the series of the object of this name
        name="PoseEstimation",
        pose_estimation_series=series,
        pose_estimations=views or None,
        description="multi-view 3D pose fit (jaxpose)",
        source_software="jaxpose",
        source_software_version=_version(),
        skeleton=skeleton,
        scorer=data.method,
    )
    behavior = nwbfile.create_processing_module(name="behavior", description="3D poses")
    behavior.add(Skeletons(skeletons=[skeleton]))
    behavior.add(estimation)
    cov = data.flat_cov()
    if cov is not None:
        behavior.add(
            pynwb.TimeSeries(
                name="PoseCovariance",
                data=cov,
                unit="mm^2",
                rate=data.fps,
                starting_time=0.0,
                description=(
                    "covariance (frames, keypoints, 3, 3) of each joint's 3D position, in the "
                    "order of the skeleton's nodes: " + " ".join(data.keypoints)
                ),
            )
        )
    # the HDF5 file is built in memory and written with one plain write: HDF5 writing to a
    # full disk can crash the process, a plain write raises OSError (ENOSPC)
    image = io.BytesIO()
    with h5py.File(image, "w") as h5, pynwb.NWBHDF5IO(mode="w", file=h5) as nwb_io:
        nwb_io.write(nwbfile)
    with open(path, "wb") as f:
        f.write(image.getbuffer())
    return path


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxpose")
    except PackageNotFoundError:
        return "unknown"


__all__ = ["write"]
