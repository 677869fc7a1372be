"""Settings of the image front end: session.toml's ``[silhouette]`` and the ``[frontend]`` table."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from jaxpose.config import parse_section
from jaxpose.errors import JaxposeError


@dataclass(frozen=True)
class SilhouetteConfig:
    """How the animal is cut out of each image (session.toml ``[silhouette]``).

    Attributes:
        method: ``chroma`` (dark animal on a blue box), ``threshold`` (plain grey level) or
            ``background`` (difference to a per-camera median of sampled frames).
        chroma_ratio: a pixel is background where ``B / (B + G + R)`` exceeds this ...
        chroma_margin: ... and blue exceeds both green and red by this many grey levels.
        threshold: ``threshold`` method: grey level between animal and background.
        dark_animal: ``threshold`` method: the animal is darker than the background.
        background_frames: ``background`` method: frames sampled for the median.
        background_diff: ``background`` method: grey-level difference that makes a pixel animal.
        smooth_px: the key is smoothed by a Gaussian-weighted majority vote of this sigma
            (a pixel is animal where more than half of the weight around it is): it heals
            1-px tears of thin leg tips and removes speckle and 1-px hairs; 0 = off.
        open_px: radius of a morphological opening after the vote (0 = none): removes 2-px
            hairs too, but also cuts thin or torn leg tips.
        close_px: radius of the closing (fills cracks).
        min_area_px: a view whose largest component is smaller has no animal.
        keep_fraction: other components are kept when at least this fraction of the largest.
        attach_px: smaller components within this many px of the kept ones are kept too,
            bridged to them (leg tips broken off by the key or the opening); 0 drops them.
        max_hole_px: holes smaller than this are filled.
    """

    method: Literal["chroma", "threshold", "background"] = "chroma"
    chroma_ratio: float = 0.45
    chroma_margin: float = 25.0
    threshold: float = 90.0
    dark_animal: bool = True
    background_frames: int = 15
    background_diff: float = 40.0
    smooth_px: float = 1.2
    open_px: int = 0
    close_px: int = 1
    min_area_px: int = 150
    keep_fraction: float = 0.02
    attach_px: int = 4
    max_hole_px: float = 60.0


@dataclass(frozen=True)
class FrontendConfig:
    """The experiment TOML's ``[frontend]`` table: skeletons, tips, roots, threads.

    Attributes:
        dce_vertices: DCE stops at this many contour vertices (the key setting of the pruning).
        dce_max_relevance: or when the least relevance exceeds this.
        retract_tips: move branch ends back from the contour to the centre of the tip cap.
        epipolar_px: two endpoints pair up when each is this close to the other's epipolar line.
        support_px: a view supports a 3D candidate when an endpoint lies this close to its
            projection.
        min_views: candidates supported by fewer views are dropped.
        cluster_mm: candidates closer than this merge.
        max_motion_mm: largest plausible tip motion between frames (assignment gate).
        lost_frames: after this many frames without a match a tip's velocity is reset.
        reacquire_deg: a leg without a tip takes a left-over candidate within its reach and
            within this angle (about the body's up axis) of its predicted direction; 0 = off.
        reacquire_frames: a leg found again after this many frames unseen restarts its fit
            from the rest pose carried by the body.
        template_px: side of the reference-mark templates (12 rather than the usual 8: on the
            synthetic sessions the roots' tracking error is a median 0.084 / 0.060 mm against
            0.128 / 0.080 mm with 8).
        search_px: side of the window searched around the previous position.
        min_correlation: below this normalized correlation a mark is lost in that view.
        refresh_correlation: the template is refreshed when the match is at least this good ...
        refresh_shift_px: ... and the mark moved this far since the template was taken.
        refresh_blend: weight of the first frame's template in a refreshed template.
        refine_marks_px: the clicked marks move to the bright blob's centre within this radius
            (0 = take the clicks as they are).
        root_model: how the marks carry the roots: ``rigid`` = the marks' 3D motion (level
            rotation of the mark axis plus translation) moves the first frame's 3D roots;
            ``similarity`` = per root view the 2-point similarity moves the 2D roots, which are
            then triangulated (exact only for motion parallel to the image plane).
        vertex_open_px: find the DCE vertices on the silhouette opened by a disc of this
            radius, so hairs cannot hold a vertex (0 = on the silhouette itself).
        workers: threads for the per-view work (OpenCV releases the GIL).
        nearest_map: also give the dense map of the nearest skeleton pixel per pixel
            (``skeleton_nearest``) for the seed's snapping; without it the snapping follows
            the skeleton distance map's gradient (the same errors on the default session:
            paper 0.911 vs 0.905 mm) and the front end is ~15% faster.
    """

    dce_vertices: int = 32
    dce_max_relevance: float = 1e9
    retract_tips: bool = True
    vertex_open_px: int = 0
    epipolar_px: float = 4.0
    support_px: float = 4.0
    min_views: int = 3
    cluster_mm: float = 2.5
    max_motion_mm: float = 10.0
    lost_frames: int = 5
    reacquire_deg: float = 18.0
    reacquire_frames: int = 3
    template_px: int = 12
    search_px: int = 28
    min_correlation: float = 0.5
    refresh_correlation: float = 0.9
    refresh_shift_px: float = 2.0
    refresh_blend: float = 0.5
    refine_marks_px: int = 6
    root_model: Literal["rigid", "similarity"] = "rigid"
    workers: int = 2
    nearest_map: bool = False


def silhouette_config(table: dict[str, Any] | None, file: Path | None = None) -> SilhouetteConfig:
    """Parse session.toml's ``[silhouette]`` table (unknown keys are errors)."""
    cfg = parse_section(SilhouetteConfig, table, file=file, section="silhouette")
    if not 0.0 < cfg.chroma_ratio < 1.0:
        raise JaxposeError(
            f"must be between 0 and 1, got {cfg.chroma_ratio}.",
            file=file,
            key="silhouette.chroma_ratio",
        )
    if cfg.smooth_px < 0 or cfg.open_px < 0 or cfg.close_px < 0 or cfg.background_frames < 1:
        raise JaxposeError(
            "smooth_px, open_px and close_px must be >= 0 and background_frames >= 1.",
            file=file,
            key="silhouette",
        )
    return cfg


def frontend_config(table: dict[str, Any] | None, file: Path | None = None) -> FrontendConfig:
    """Parse the ``[frontend]`` table of an experiment config (unknown keys are errors)."""
    cfg = parse_section(FrontendConfig, table, file=file, section="frontend")
    if cfg.dce_vertices < 4:
        raise JaxposeError(
            f"must be at least 4, got {cfg.dce_vertices}.", file=file, key="frontend.dce_vertices"
        )
    if cfg.min_views < 2:
        raise JaxposeError(
            f"must be at least 2, got {cfg.min_views}.", file=file, key="frontend.min_views"
        )
    if cfg.template_px < 3 or cfg.search_px <= cfg.template_px:
        raise JaxposeError(
            "needs template_px >= 3 and search_px > template_px.", file=file, key="frontend"
        )
    if cfg.workers < 1:
        raise JaxposeError("must be at least 1.", file=file, key="frontend.workers")
    return cfg


__all__ = ["FrontendConfig", "SilhouetteConfig", "frontend_config", "silhouette_config"]
