"""The marker a synthetic session leaves in ``truth/synth.toml``: the generator's arguments and
every file it wrote (`jaxpose synth --force` deletes these and nothing else)."""

from __future__ import annotations

from pathlib import Path

import tomli_w

from jaxpose.config import to_dict
from jaxpose.io.atomic import write_text
from jaxpose.synth.config import SynthConfig

MARKER = "truth/synth.toml"


def write_marker(tmp: Path, cfg: SynthConfig, seed: int, frames: int) -> Path:
    """The marker of the session built in ``tmp``, listing every file there (and itself)."""
    files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
    synth = {
        "seed": seed,
        "frames": frames,
        "scale": cfg.scale,
        "config": to_dict(cfg),
        "files": sorted({*files, MARKER}),
    }
    return write_text(tmp / MARKER, tomli_w.dumps(synth))
