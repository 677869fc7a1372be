"""What a finished run writes besides its poses (:mod:`jaxpose.record.poses`): the run report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.io.atomic import write_text


def json_ready(value: Any) -> Any:
    """Plain JSON values (NaN/inf as null, numpy as Python)."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def write_report(run_dir: Path, report: dict) -> Path:
    """report.json, atomically."""
    return write_text(run_dir / "report.json", json.dumps(json_ready(report), indent=1))


def read_report(run_dir: Path) -> dict:
    f = run_dir / "report.json"
    return json.loads(f.read_text()) if f.is_file() else {}
