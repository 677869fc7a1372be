"""Exports of a run's poses to the field's formats: NWB, C3D, netCDF (movement), joint angles.

One module per format; each writes one file from an :class:`~jaxpose.export.common.ExportData`
(the run's joints with their names, the skeleton, the rig and the frame rate).
"""

from jaxpose.export.common import FORMATS, ExportData, export_run, load_export_data

__all__ = ["FORMATS", "ExportData", "export_run", "load_export_data"]
