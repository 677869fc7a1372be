"""A finished run's chunks read back one at a time: their poses placed into the recording's
arrays as each is read, the rest (solver figures, residuals, timings, flags: what the report
needs) kept without the poses, so the end of a long run holds no more than its output arrays."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path

from jaxpose.record.chunks import Chunk, read_chunk
from jaxpose.record.poses import Names, Poses
from jaxpose.track.chunk_tracking import MAIN_METHODS
from jaxpose.track.summary import assemble


def without_poses(chunk: Chunk) -> Chunk:
    """The chunk less its pose arrays (and its front-end state): what the report reads."""
    light = dataclasses.replace(
        chunk, methods={}, method_covs={}, joints=None, cov=None, frontend={}
    )
    if chunk.sequence is not None:
        light = dataclasses.replace(light, sequence=without_poses(chunk.sequence))
    return light


def assemble_streamed(
    run_dir: Path,
    n_chunks: int,
    fit_tags: list[str],
    n_total: int,
    names: Names,
    methods: list[str],
    variants: list[str],
    fold: Callable[[int, Chunk], Chunk] | None = None,
) -> tuple[Poses, list[Chunk]]:
    """:func:`jaxpose.track.summary.assemble` of the run's ``n_chunks`` chunks, each read
    once (``fold(k, chunk)``: the chunk with a later stage's folded in), and the chunks without
    their poses (:func:`without_poses`) for :func:`jaxpose.track.summary.run_report`."""
    kept: list[Chunk] = []

    def each() -> Iterator[Chunk]:
        for k in range(n_chunks):
            chunk = read_chunk(run_dir, k, fit_tags, MAIN_METHODS)
            if fold is not None:
                chunk = fold(k, chunk)
            yield chunk
            kept.append(without_poses(chunk))

    poses = assemble(each(), n_total, names, methods, variants)
    return poses, kept


__all__ = ["assemble_streamed", "without_poses"]
