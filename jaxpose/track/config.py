"""``[track]``: how the tracking loop walks through a recording."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrackConfig:
    """Settings of the tracking loop.

    Attributes:
        chunk_size: frames per chunk; each finished chunk is saved, a re-run resumes after the
            last one saved.
        start_frame: first frame to track (default: the frame of init.toml).
        end_frame: one past the last frame to track (default: the end of the recording).
        progress: show a progress bar.
        flag_rms_px: frames whose skeleton reprojection RMS (px) exceeds this and twice the
            run's median are flagged in the report.
        time_methods: also run the fit stopped after FABRIK and after the paper's correction
            on every frame, to report each method's time per frame (costs their compiles).
    """

    chunk_size: int = 25
    start_frame: int | None = None
    end_frame: int | None = None
    progress: bool = True
    flag_rms_px: float = 3.0
    time_methods: bool = False
