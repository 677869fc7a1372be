"""The front end's state between frames as a value: previous tips, marks, 2D roots (flat
numpy arrays through ``to_arrays`` / ``from_arrays``), so a run can stop after any frame and
go on later or elsewhere."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from jaxpose.vision.roots import MarkTrackerState
from jaxpose.vision.tips import TipTrackerState


@dataclass(frozen=True)
class FrontEndState:
    """Everything a :class:`FrontEnd` carries from one frame to the next.

    The rest (the rig, the settings, the first frame's triangulated clicks) is given to the
    constructor again; a front end made with the same arguments and this state continues
    exactly as the one it was taken from.

    Attributes:
        last_frame: the frame processed last (-1: none yet).
        frames_done: frames processed so far.
        roots: (legs, 3) mm; reference: (n_ref, 3) mm; roots_2d: (root cams, legs, 2) px.
        marks_init: (root cams, n_ref, 2) px, the first frame's marks (as refined).
        tips: the tip tracker's state.
        marks: per root camera the mark tracker's state (None: not started, its view was
            unusable on the first frame).
        backgrounds: per camera the background model (``background`` method), or None.
    """

    last_frame: int
    frames_done: int
    roots: np.ndarray
    reference: np.ndarray
    roots_2d: np.ndarray
    marks_init: np.ndarray
    tips: TipTrackerState
    marks: tuple[MarkTrackerState | None, ...]
    backgrounds: tuple[np.ndarray | None, ...] | None = None

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat ``name -> array`` (for ``np.savez``); :meth:`from_arrays` reads it back."""
        out = {
            "last_frame": np.array(self.last_frame, np.int64),
            "frames_done": np.array(self.frames_done, np.int64),
            "roots": np.asarray(self.roots, float),
            "reference": np.asarray(self.reference, float),
            "roots_2d": np.asarray(self.roots_2d, float),
            "marks_init": np.asarray(self.marks_init, float),
            "marks_started": np.array([m is not None for m in self.marks], bool),
        }
        for f in fields(TipTrackerState):
            out[f"tips.{f.name}"] = np.asarray(getattr(self.tips, f.name))
        for k, m in enumerate(self.marks):
            for f in fields(MarkTrackerState) if m is not None else ():
                out[f"marks.{k}.{f.name}"] = np.asarray(getattr(m, f.name))
        if self.backgrounds is not None:
            given = [b is not None for b in self.backgrounds]
            out["backgrounds_given"] = np.array(given, bool)
            for c, b in enumerate(self.backgrounds):
                if b is not None:
                    out[f"backgrounds.{c}"] = np.asarray(b)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> FrontEndState:
        """The state written by :meth:`to_arrays`.

        Raises:
            KeyError: an array is missing (the state was cut or is of another version).
        """
        tips = {f.name: np.asarray(arrays[f"tips.{f.name}"]) for f in fields(TipTrackerState)}
        tips["body_scale"] = float(tips["body_scale"])
        marks = tuple(
            MarkTrackerState(
                **{
                    f.name: np.asarray(arrays[f"marks.{k}.{f.name}"])
                    for f in fields(MarkTrackerState)
                }
            )
            if started
            else None
            for k, started in enumerate(np.asarray(arrays["marks_started"], bool))
        )
        backgrounds = None
        if "backgrounds_given" in arrays:
            backgrounds = tuple(
                np.asarray(arrays[f"backgrounds.{c}"]) if given else None
                for c, given in enumerate(np.asarray(arrays["backgrounds_given"], bool))
            )
        return cls(
            last_frame=int(arrays["last_frame"]),
            frames_done=int(arrays["frames_done"]),
            roots=np.asarray(arrays["roots"], float),
            reference=np.asarray(arrays["reference"], float),
            roots_2d=np.asarray(arrays["roots_2d"], float),
            marks_init=np.asarray(arrays["marks_init"], float),
            tips=TipTrackerState(**tips),
            marks=marks,
            backgrounds=backgrounds,
        )
