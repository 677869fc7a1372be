"""Ray-cast rendering of the synthetic tarantula through a true, distorted camera.

Every sub-pixel of a supersampled grid has its undistorted ray (see :mod:`rays`); each body
part is intersected only with the rays near its projection (the bounding band of its
projected axis), and a depth buffer keeps the nearest hit, so legs occlude each other and the
body exactly. Shading: two lights (above and below the transparent floor), a specular lobe,
hair-like texture along the legs, light rings at two joints, the two reference marks on the
underside. The result is area-downsampled to anti-alias the outline.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jaxpose.synth.config import SynthConfig
from jaxpose.synth.raycast import ellipsoid, round_cone
from jaxpose.synth.rays import CameraNp

KEY_LIGHT = np.array([0.35, -0.3, 1.0]) / np.linalg.norm([0.35, -0.3, 1.0])
FILL_LIGHT = np.array([-0.3, 0.25, -1.0]) / np.linalg.norm([-0.3, 0.25, -1.0])
ID_CEPHALOTHORAX = 40
ID_ABDOMEN = 41
ID_PEDIPALP = 33


@dataclass(frozen=True)
class FrameGeometry:
    """What is rendered at one instant (world frame, mm)."""

    joints: np.ndarray  # (8, 5, 3)
    radii: np.ndarray  # (8, 5) leg radius at each joint
    hidden: np.ndarray  # (8,) bool
    pedipalps: np.ndarray  # (2, 4, 3)
    body_position: np.ndarray  # (3,)
    body_rotation: np.ndarray  # (3, 3)


@dataclass(frozen=True)
class AnimalLayer:
    """The rendered animal of one view before compositing.

    Attributes:
        color: ``(H, W, 3)`` float32 premultiplied BGR.
        alpha: ``(H, W)`` float32 coverage in [0, 1].
        depth: ``(h*ss, w*ss)`` float32 ray distance of the nearest hit (inf = background).
        ids: ``(h*ss, w*ss)`` int16 primitive id of the nearest hit (0 = background).
        origin: ``(x, y)`` image pixel of the crop's top-left corner; all arrays above cover
            only the crop around the animal (``color``/``alpha`` at image scale ``h, w``).
        size: the full image size ``(W, H)``.
    """

    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    ids: np.ndarray
    origin: tuple[int, int]
    size: tuple[int, int]

    def full(self) -> tuple[np.ndarray, np.ndarray]:
        """Color and alpha pasted into full-size images."""
        w, h = self.size
        color = np.zeros((h, w, 3), np.float32)
        alpha = np.zeros((h, w), np.float32)
        x0, y0 = self.origin
        ch, cw = self.alpha.shape
        color[y0 : y0 + ch, x0 : x0 + cw] = self.color
        alpha[y0 : y0 + ch, x0 : x0 + cw] = self.alpha
        return color, alpha


def leg_radii(cfg: SynthConfig, joints: np.ndarray) -> np.ndarray:
    """Radius ``(8, 5)`` at each joint: linear taper over the leg's length, root to tip."""
    a = cfg.animal
    seg = np.linalg.norm(np.diff(joints, axis=-2), axis=-1)
    cum = np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)
    frac = cum / cum[..., -1:]
    return 0.5 * (a.thickness_root_mm + (a.thickness_tip_mm - a.thickness_root_mm) * frac)


def _textures() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(12345)
    leg = rng.random((512, 48)).astype(np.float32)
    leg = cv2.GaussianBlur(leg, (0, 0), sigmaX=0.6, sigmaY=3.0, borderType=cv2.BORDER_REFLECT)
    body = rng.random((128, 256)).astype(np.float32)
    body = 0.6 * cv2.GaussianBlur(body, (0, 0), 1.2) + 0.4 * cv2.GaussianBlur(body, (0, 0), 4.0)
    for t in (leg, body):
        t -= t.mean()
        t /= 4.0 * t.std()
    return leg, body


LEG_TEXTURE, BODY_TEXTURE = _textures()


def _shade(n: np.ndarray, rd: np.ndarray, base: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    r = cfg.render
    diffuse = 0.8 * np.maximum(n @ KEY_LIGHT, 0.0) + 0.55 * np.maximum(n @ FILL_LIGHT, 0.0)
    # rim light: animals on a bright backdrop show a light edge
    rim = 0.45 * (1.0 - np.abs(np.sum(n * rd, axis=1))) ** 3
    shade = r.ambient + (1.0 - r.ambient) * diffuse + rim
    h = KEY_LIGHT[None] - rd
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    spec = np.maximum(np.sum(n * h, axis=1), 0.0) ** 12
    return base * shade[:, None] + (r.specular * 255.0 * spec)[:, None]


def _leg_color(
    n: np.ndarray,
    s: np.ndarray,
    pa: np.ndarray,
    pb: np.ndarray,
    link: int,
    seed: int,
    cfg: SynthConfig,
) -> np.ndarray:
    r = cfg.render
    axis = pb - pa
    length = np.linalg.norm(axis)
    axis = axis / length
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    theta = np.arctan2(n @ e2, n @ e1)
    i = ((s * length * 8.0).astype(int) + 97 * seed) % LEG_TEXTURE.shape[0]
    j = ((theta / (2 * np.pi) + 0.5) * LEG_TEXTURE.shape[1]).astype(int) % LEG_TEXTURE.shape[1]
    tex = 1.0 + 2.0 * r.texture * LEG_TEXTURE[i, j]
    # segments lighten a little towards their distal end, as hairy tarantula legs do
    base = np.asarray(r.leg_bgr)[None] * (tex * (0.9 + 0.25 * s))[:, None]
    if link in (1, 2):
        w = np.clip((s - 0.86) / 0.06, 0.0, 1.0) * np.clip((0.99 - s) / 0.03, 0.0, 1.0)
        base = base + w[:, None] * (np.asarray(r.band_bgr)[None] - base)
    return base


def _body_color(q: np.ndarray, which: int, cfg: SynthConfig) -> np.ndarray:
    r = cfg.render
    lon = np.arctan2(q[:, 1], q[:, 0])
    lat = np.arcsin(np.clip(q[:, 2], -1.0, 1.0))
    i = ((lat / np.pi + 0.5) * (BODY_TEXTURE.shape[0] - 1)).astype(int)
    j = ((lon / (2 * np.pi) + 0.5) * BODY_TEXTURE.shape[1]).astype(int) % BODY_TEXTURE.shape[1]
    tex = 1.0 + 2.0 * r.texture * BODY_TEXTURE[i, j]
    base = np.asarray(r.body_bgr)[None] * tex[:, None]
    if which == ID_CEPHALOTHORAX:
        # a darker radial stripe pattern on the carapace, as many tarantulas have
        stripes = 0.85 + 0.15 * np.cos(8 * lon) * np.clip(q[:, 2], 0.0, 1.0)
        base = base * stripes[:, None]
    else:
        base = base * (0.9 + 0.2 * np.clip(q[:, 2], 0.0, 1.0))[:, None]
    return base


def _marks(points_body: np.ndarray, shaded: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """Paint the two reference marks (bright paint, nearly unshaded) over the shaded body."""
    a, r = cfg.animal, cfg.render
    rad = a.reference_radius_mm
    under = points_body[:, 2] < a.cephalothorax_center_mm[2]
    out = shaded
    for k, (x, y) in enumerate(a.reference_mm):
        d = np.hypot(points_body[:, 0] - x, points_body[:, 1] - y)
        # mark 0: a filled disc; mark 1: a ring (so an 8x8 template tells them apart)
        inside = under & (d < rad) if k == 0 else under & (d < rad) & (d > 0.55 * rad)
        out = np.where(inside[:, None], np.asarray(r.reference_bgr[k])[None], out)
    return out


def _segment_band(
    gx: np.ndarray, gy: np.ndarray, a2: np.ndarray, b2: np.ndarray, width: float
) -> np.ndarray:
    ab = b2 - a2
    l2 = max(float(ab @ ab), 1e-9)
    u = np.clip(((gx - a2[0]) * ab[0] + (gy - a2[1]) * ab[1]) / l2, 0.0, 1.0)
    dx = gx - (a2[0] + u * ab[0])
    dy = gy - (a2[1] + u * ab[1])
    return dx * dx + dy * dy <= width * width


class _Canvas:
    """Buffers over the sub-pixel crop ``[gx0, gx1) x [gy0, gy1)`` of the supersampled grid."""

    def __init__(self, gx0: int, gy0: int, gx1: int, gy1: int):
        h, w = gy1 - gy0, gx1 - gx0
        self.depth = np.full((h, w), np.inf, dtype=np.float32)
        self.ids = np.zeros((h, w), dtype=np.int16)
        self.color = np.zeros((h, w, 3), dtype=np.float32)
        self.gx0, self.gy0, self.w, self.h = gx0, gy0, w, h

    def box(self, lo: np.ndarray, hi: np.ndarray):
        """A box in canvas coordinates from grid coordinates (None if empty)."""
        x0, y0 = np.maximum(np.floor(lo).astype(int) - [self.gx0, self.gy0], 0)
        x1, y1 = np.minimum(np.ceil(hi).astype(int) + 1 - [self.gx0, self.gy0], [self.w, self.h])
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1


def render_animal(
    cam: CameraNp, rays: np.ndarray, ss: int, geo: FrameGeometry, cfg: SynthConfig
) -> AnimalLayer:
    """Render the animal of one frame in one view (see :class:`AnimalLayer`)."""
    w, h = cam.size
    ro = cam.position
    fss = float(np.mean(cam.focal)) * ss

    def to_grid(p):
        return (p + 0.5) * ss - 0.5

    cv = _animal_canvas(cam, ss, geo, cfg)
    if cv is None:
        return _empty_layer(cam, ss)
    rays = rays[cv.gy0 : cv.gy0 + cv.h, cv.gx0 : cv.gx0 + cv.w]

    def draw(pid, box, sel, t, n_fn):
        x0, y0, x1, y1 = box
        sub_d = cv.depth[y0:y1, x0:x1]
        ys, xs = np.nonzero(sel)
        closer = t < sub_d[ys, xs]
        if not np.any(closer):
            return
        ys, xs, t = ys[closer], xs[closer], t[closer]
        colors = n_fn(closer)
        sub_d[ys, xs] = t
        cv.ids[y0:y1, x0:x1][ys, xs] = pid
        cv.color[y0:y1, x0:x1][ys, xs] = colors

    # -- tapered capsules: leg links and pedipalps
    cones = []
    for leg in range(geo.joints.shape[0]):
        if geo.hidden[leg]:
            continue
        for link in range(4):
            cones.append(
                (
                    1 + leg * 4 + link,
                    geo.joints[leg, link],
                    geo.joints[leg, link + 1],
                    geo.radii[leg, link],
                    geo.radii[leg, link + 1],
                    link,
                    leg,
                )
            )
    if cfg.animal.pedipalps:
        for p in range(2):
            for link in range(3):
                r0 = 0.85 - 0.12 * link
                cones.append(
                    (
                        ID_PEDIPALP + 3 * p + link,
                        geo.pedipalps[p, link],
                        geo.pedipalps[p, link + 1],
                        r0,
                        r0 - 0.12,
                        link + 1,
                        8 + p,
                    )
                )
    if cones:
        ends = np.array([[c[1], 0.5 * (c[1] + c[2]), c[2]] for c in cones]).reshape(-1, 3)
        px = to_grid(cam.project(ends)).reshape(len(cones), 3, 2)
        dep = cam.depth(ends).reshape(len(cones), 3)
    for k, (pid, pa, pb, ra, rb, link, seed) in enumerate(cones):
        if np.any(dep[k] <= 1.0):
            continue
        # the band around the projected axis: radius plus a little for the distortion's bow
        rad_px = fss * max(ra, rb) / dep[k].min() + 1.0 + 0.5 * ss
        lo = px[k].min(axis=0) - rad_px
        hi = px[k].max(axis=0) + rad_px
        box = cv.box(lo, hi)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        gy, gx = np.arange(y0, y1)[:, None], np.arange(x0, x1)[None, :]
        pk = px[k] - [cv.gx0, cv.gy0]
        sel = _segment_band(gx, gy, pk[0], pk[1], rad_px) | _segment_band(
            gx, gy, pk[1], pk[2], rad_px
        )
        if not np.any(sel):
            continue
        rd = rays[y0:y1, x0:x1][sel].astype(np.float64)
        t, n, s = round_cone(ro, rd, pa, pb, ra, rb)
        hit = np.isfinite(t)
        if not np.any(hit):
            continue
        sel[sel] = hit
        rd, t, n, s = rd[hit], t[hit], n[hit], s[hit]

        def colors(closer, rd=rd, n=n, s=s, pa=pa, pb=pb, link=link, seed=seed):
            base = _leg_color(n[closer], s[closer], pa, pb, link, seed, cfg)
            return _shade(n[closer], rd[closer], base, cfg)

        draw(pid, box, sel, t, colors)

    # -- body ellipsoids
    a = cfg.animal
    rot_b, pos_b = geo.body_rotation, geo.body_position
    pitch = np.radians(a.abdomen_pitch_deg)
    r_pitch = np.array(
        [[np.cos(pitch), 0.0, np.sin(pitch)], [0.0, 1.0, 0.0], [-np.sin(pitch), 0.0, np.cos(pitch)]]
    )
    parts = [
        (
            ID_CEPHALOTHORAX,
            np.asarray(a.cephalothorax_center_mm),
            np.eye(3),
            np.asarray(a.cephalothorax_axes_mm),
        ),
        (ID_ABDOMEN, np.asarray(a.abdomen_center_mm), r_pitch, np.asarray(a.abdomen_axes_mm)),
    ]
    sphere = _fibonacci_sphere(96)
    for pid, c_body, r_local, axes in parts:
        center = pos_b + rot_b @ c_body
        rot = rot_b @ r_local
        surf = center + (sphere * axes) @ rot.T
        if np.any(cam.depth(surf) <= 1.0):
            continue
        p2 = to_grid(cam.project(surf))
        box = cv.box(p2.min(axis=0) - 3 * ss, p2.max(axis=0) + 3 * ss)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        rd = rays[y0:y1, x0:x1].reshape(-1, 3).astype(np.float64)
        t, n, q = ellipsoid(ro, rd, center, rot, axes)
        hit = np.isfinite(t)
        if not np.any(hit):
            continue
        sel = hit.reshape(y1 - y0, x1 - x0)
        rd, t, n, q = rd[hit], t[hit], n[hit], q[hit]

        def colors(closer, rd=rd, n=n, q=q, pid=pid, c_body=c_body, r_local=r_local, axes=axes):
            base = _body_color(q[closer], pid, cfg)
            shaded = _shade(n[closer], rd[closer], base, cfg)
            if pid == ID_CEPHALOTHORAX:
                points_body = c_body + (q[closer] * axes) @ r_local.T
                shaded = _marks(points_body, shaded, cfg)
            return shaded

        draw(pid, box, sel, t, colors)

    cover = (cv.ids > 0).astype(np.float32)
    color = cv.color * cover[..., None]
    if ss > 1:
        size = (cv.w // ss, cv.h // ss)
        color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(cover, size, interpolation=cv2.INTER_AREA)
    else:
        alpha = cover
    return AnimalLayer(color, alpha, cv.depth, cv.ids, (cv.gx0 // ss, cv.gy0 // ss), (w, h))


def _animal_canvas(cam: CameraNp, ss: int, geo: FrameGeometry, cfg: SynthConfig):
    """The crop (aligned to whole image pixels) that holds the animal's projection."""
    w, h = cam.size
    a = cfg.animal
    pts = [geo.joints[~geo.hidden].reshape(-1, 3), geo.pedipalps.reshape(-1, 3)]
    for c_body, axes in (
        (a.cephalothorax_center_mm, a.cephalothorax_axes_mm),
        (a.abdomen_center_mm, a.abdomen_axes_mm),
    ):
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        local = np.asarray(c_body) + corners * (max(axes) + 1.0)
        pts.append(geo.body_position + local @ geo.body_rotation.T)
    pts = np.concatenate(pts)
    if np.any(cam.depth(pts) <= 1.0):
        gx0, gy0, gx1, gy1 = 0, 0, w, h
    else:
        p = cam.project(pts)
        pad = float(np.mean(cam.focal)) * a.thickness_root_mm / cam.depth(pts).min() + 4.0
        gx0, gy0 = np.floor(p.min(axis=0) - pad).astype(int)
        gx1, gy1 = np.ceil(p.max(axis=0) + pad).astype(int)
        gx0, gy0 = max(gx0, 0), max(gy0, 0)
        gx1, gy1 = min(gx1, w), min(gy1, h)
    if gx1 <= gx0 or gy1 <= gy0:
        return None
    return _Canvas(gx0 * ss, gy0 * ss, gx1 * ss, gy1 * ss)


def _empty_layer(cam: CameraNp, ss: int) -> AnimalLayer:
    return AnimalLayer(
        np.zeros((0, 0, 3), np.float32),
        np.zeros((0, 0), np.float32),
        np.zeros((0, 0), np.float32),
        np.zeros((0, 0), np.int16),
        (0, 0),
        cam.size,
    )


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], -1)


def joint_visibility(
    cam: CameraNp, layer: AnimalLayer, ss: int, geo: FrameGeometry, reference: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which joints and marks the view shows, from the depth buffer.

    Returns ``joints_2d`` (8, 5, 2), ``joint_visible`` (8, 5), ``reference_2d`` (n_ref, 2),
    ``reference_visible`` (n_ref,). A joint counts as visible where it projects into the
    image and the nearest surface on its ray lies no nearer than its own leg's surface.
    """
    w, h = cam.size
    pts = np.concatenate([geo.joints.reshape(-1, 3), reference], axis=0)
    p2 = cam.project(pts)
    inside = (p2[:, 0] >= 0) & (p2[:, 0] <= w - 1) & (p2[:, 1] >= 0) & (p2[:, 1] <= h - 1)
    inside &= cam.depth(pts) > 1.0
    g = np.round((p2 + 0.5) * ss - 0.5).astype(int) - np.asarray(layer.origin) * ss
    dh, dw = layer.depth.shape
    in_crop = (g[:, 0] >= 0) & (g[:, 0] < dw) & (g[:, 1] >= 0) & (g[:, 1] < dh)
    g = np.clip(g, 0, [max(dw - 1, 0), max(dh - 1, 0)])
    t_hit = np.full(len(pts), np.inf)
    if dh and dw:
        t_hit = np.where(in_crop, layer.depth[g[:, 1], g[:, 0]], np.inf)
    t_pt = np.linalg.norm(pts - cam.position, axis=1)
    n_j = geo.joints.shape[0] * geo.joints.shape[1]
    slack = np.concatenate([1.6 * geo.radii.ravel() + 0.3, np.full(len(reference), 0.5)])
    visible = inside & (t_hit >= t_pt - slack)
    visible[:n_j] &= ~np.repeat(geo.hidden, geo.joints.shape[1])
    shape = geo.joints.shape[:2]
    return p2[:n_j].reshape(shape + (2,)), visible[:n_j].reshape(shape), p2[n_j:], visible[n_j:]
