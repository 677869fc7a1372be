"""netCDF that xarray opens as a ``movement`` poses dataset.

Dims ``(time, space, keypoints, individuals)``; ``position`` in mm (world frame of
calibration.toml), ``confidence`` NaN (the run has none; movement's value for "not given");
``position_std`` (mm, where the run kept each joint's covariance); time in seconds at the
capture rate; attrs ``fps``, ``time_unit``, ``source_software``,
``ds_type`` as movement writes them. ``xarray.open_dataset(path)`` gives the dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.export.common import ExportData


def to_dataset(data: ExportData):
    """The run's poses as a movement-style ``xarray.Dataset``."""
    import xarray as xr

    flat = data.flat()  # (frames, keypoints, 3)
    position = flat.transpose(0, 2, 1)[..., None]  # (time, space, keypoints, individuals)
    n = len(flat)
    position_da = xr.DataArray(
        position, dims=("time", "space", "keypoints", "individuals"), attrs={"units": "mm"}
    )
    confidence_da = xr.DataArray(
        np.full((n, position.shape[2], 1), np.nan), dims=("time", "keypoints", "individuals")
    )
    data_vars = {"position": position_da, "confidence": confidence_da}
    cov = data.flat_cov()
    if cov is not None:
        with np.errstate(invalid="ignore"):
            std = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))  # (frames, keypoints, 3)
        data_vars["position_std"] = xr.DataArray(
            std.transpose(0, 2, 1)[..., None],
            dims=("time", "space", "keypoints", "individuals"),
            attrs={"units": "mm", "description": "standard deviation of each coordinate"},
        )
    return xr.Dataset(
        data_vars=data_vars,
        coords={
            "time": np.arange(n, dtype=np.float64) / data.fps,
            "space": ["x", "y", "z"],
            "keypoints": data.keypoints,
            "individuals": [data.session_name],
        },
        attrs={
            "source_software": "jaxpose",
            "ds_type": "poses",
            "fps": data.fps,
            "time_unit": "seconds",
            "space_unit": "mm",
            "reference_frame": "world frame of the session's calibration.toml",
            "run": data.run_name,
            "method": data.method,
        },
    )


def write(data: ExportData, path: str | Path) -> Path:
    """Write ``data`` as a netCDF (HDF5, h5netcdf engine) at ``path`` (as given:
    ``export_run`` moves it into place)."""
    path = Path(path)
    # built in memory, then one plain write: HDF5 writing to a full disk can crash the
    # process (measured: a segfault from h5netcdf), a plain write raises OSError (ENOSPC)
    image = to_dataset(data).to_netcdf(engine="h5netcdf")
    with open(path, "wb") as f:
        f.write(image)
    return path
