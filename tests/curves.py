"""Constructed curves with known topology, shared by the tests (numpy, float64)."""

from __future__ import annotations

import numpy as np


def ring(n: int, center=(0.0, 0.0, 0.0), plane: str = "xy", radius: float = 1.0, sign: int = 1):
    """Regular n-gon of the given radius; 'xy' counter-clockwise seen from +z, 'xz' with
    y-angle orientation (cos t, 0, -sign sin t)."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = radius * np.cos(t), radius * np.sin(t)
    z = np.zeros_like(t)
    pts = np.stack([c, s, z], -1) if plane == "xy" else np.stack([c, z, -sign * s], -1)
    return pts + np.asarray(center, float)


def hopf(n: int = 8):
    """Positive Hopf link: ring a in the xy-plane (ccw from +z) and ring b in the xz-plane
    through a's centre, passing a's disk upwards (+z) there, so Lk = +1."""
    return ring(n), ring(n, center=(1.0, 0.0, 0.0), plane="xz")


def torus_link(k: int, n: int = 96, major: float = 2.0, minor: float = 0.7):
    """T(2, 2k): two (1, k) curves on a torus, half a meridian apart; |Lk| = k."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    comps = []
    for phase in (0.0, np.pi):
        th = k * t + phase
        rad = major + minor * np.cos(th)
        comps.append(np.stack([rad * np.cos(t), rad * np.sin(t), minor * np.sin(th)], -1))
    return comps[0], comps[1]


def whitehead(n: int = 128, h: float = 0.3):
    """Whitehead link: a twisted loop b (figure eight with a vertical clasp of height 2h) and a
    saddle curve a threading both lobes upwards; the lobes are oppositely oriented, Lk = 0."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    b = np.stack([np.sin(t), np.sin(t) * np.cos(t), h * np.cos(t)], -1)
    a = np.stack([0.6 * np.cos(t), 1.2 * np.sin(t), 0.5 * np.sin(2 * t)], -1)
    return a, b


def refine(curve: np.ndarray, k: int, closed: bool = False) -> np.ndarray:
    """Split each segment of a polyline into k equal segments (same geometric curve)."""
    pts = np.concatenate([curve, curve[:1]]) if closed else curve
    out = [pts[i] * (1 - s) + pts[i + 1] * s for i in range(len(pts) - 1) for s in np.arange(k) / k]
    if not closed:
        out.append(pts[-1])
    return np.array(out)


def hanging_arm(base_xy, n: int = 21, length: float = 0.5, top: float = 0.0):
    """A straight arm hanging down from (x, y, top) with n nodes."""
    z = top - np.linspace(0.0, length, n)
    return np.stack([np.full(n, base_xy[0]), np.full(n, base_xy[1]), z], -1)


def coiled_arm(n: int = 41, length: float = 0.5, radius: float = 0.04, turns: float = 1.0):
    """An arm hanging from (radius, 0, 0) that coils `turns` times around the z axis (where a
    straight arm hangs) over the middle half of its height, straight above and below."""
    s = np.linspace(0.0, 1.0, n)
    frac = np.clip((s - 0.25) / 0.5, 0.0, 1.0)
    ang = 2.0 * np.pi * turns * frac
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), -length * s], -1)


def crossing_arm(n: int = 21, length: float = 0.5, offset: float = 0.04, sweep: float = 0.3):
    """An arm hanging from (-sweep/2, offset, 0) that slants across in front (y = offset) of the
    z axis to end at (+sweep/2, offset, -length)."""
    s = np.linspace(0.0, 1.0, n)
    return np.stack([sweep * (s - 0.5), np.full(n, offset), -length * s], -1)
