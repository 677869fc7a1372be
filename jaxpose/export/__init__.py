"""Exports of a run's poses to the field's formats: NWB, C3D, netCDF (movement), joint angles.

One module per format; each writes one file from an :class:`~jaxpose.export.common.ExportData`
(the run's joints with their names, the skeleton, the rig and the frame rate);
:mod:`~jaxpose.export.transaction` writes the formats of one export together, or none.
"""

from jaxpose.export.common import FORMATS, ExportData, load_export_data
from jaxpose.export.transaction import ExportResult, export_files, export_run

__all__ = [
    "FORMATS",
    "ExportData",
    "ExportResult",
    "export_files",
    "export_run",
    "load_export_data",
]
