"""Ray–primitive intersections, vectorized over rays (numpy, float64).

A leg link is a tapered capsule ("round cone": two spheres and the cone tangent to both);
body parts are ellipsoids. Each function returns the ray parameter ``t`` (distance along
unit rays; ``inf`` where missed), the unit surface normal, and a local coordinate for texturing.
"""

from __future__ import annotations

import numpy as np


def round_cone(
    ro: np.ndarray, rd: np.ndarray, pa: np.ndarray, pb: np.ndarray, ra: float, rb: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays ``ro + t rd`` (``ro`` (3,), ``rd`` (n, 3) unit) against the round cone pa–pb.

    Returns ``t`` (n,), normals (n, 3) and the axial coordinate in [0, 1] (n,).
    After Inigo Quilez's closed form for the rounded cone.
    """
    ba = pb - pa
    oa = ro - pa
    ob = ro - pb
    rr = ra - rb
    m0 = ba @ ba
    m1 = ba @ oa
    m2 = rd @ ba
    m3 = rd @ oa
    m5 = oa @ oa
    m6 = rd @ ob
    m7 = ob @ ob
    d2 = m0 - rr * rr
    k2 = d2 - m2 * m2
    k1 = d2 * m3 - m1 * m2 + m2 * rr * ra
    k0 = d2 * m5 - m1 * m1 + m1 * rr * ra * 2.0 - m0 * ra * ra
    h = k1 * k1 - k0 * k2
    hit = h >= 0.0
    sq = np.sqrt(np.where(hit, h, 0.0))
    k2s = np.where(np.abs(k2) < 1e-12, 1e-12, k2)
    t_body = (-sq - k1) / k2s
    y = m1 - ra * rr + t_body * m2
    body = hit & (y > 0.0) & (y < d2)
    h1 = m3 * m3 - m5 + ra * ra
    h2 = m6 * m6 - m7 + rb * rb
    t1 = np.where(h1 > 0.0, -m3 - np.sqrt(np.maximum(h1, 0.0)), np.inf)
    t2 = np.where(h2 > 0.0, -m6 - np.sqrt(np.maximum(h2, 0.0)), np.inf)
    t_cap = np.minimum(t1, t2)
    t = np.where(body, t_body, np.where(hit, t_cap, np.inf))
    t = np.where(t > 0.0, t, np.inf)
    p = ro + t[:, None] * rd
    p = np.where(np.isfinite(t)[:, None], p, pa)
    n_body = d2 * (p - pa) - ba[None] * y[:, None]
    n_cap = np.where((t1 <= t2)[:, None], (p - pa) / ra, (p - pb) / rb)
    n = np.where(body[:, None], n_body, n_cap)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    s = np.clip(((p - pa) @ ba) / m0, 0.0, 1.0)
    return t, n, s


def ellipsoid(
    ro: np.ndarray, rd: np.ndarray, center: np.ndarray, rot: np.ndarray, axes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays against the ellipsoid ``center + rot @ (axes * unit sphere)``.

    Returns ``t`` (n,), world normals (n, 3) and the hit point on the unit sphere (n, 3).
    """
    ro_l = (rot.T @ (ro - center)) / axes
    rd_l = (rd @ rot) / axes
    a = np.sum(rd_l * rd_l, axis=1)
    b = rd_l @ ro_l
    c = ro_l @ ro_l - 1.0
    disc = b * b - a * c
    hit = disc >= 0.0
    t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / a
    t = np.where(hit & (t > 0.0), t, np.inf)
    q = ro_l + np.where(np.isfinite(t), t, 0.0)[:, None] * rd_l
    n = (q / axes) @ rot.T
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return t, n, q
