"""A seeded, deterministic town: a jittered street grid, buildings along the streets, poles,
street lamps, signs and trees, plus the route the vehicle drives through it.

World frame: x east, y north, z up (metres), ground plane z = 0. Geometry is made of vertical
extrusions of 2-D footprints (wall segments and circles with a height range) so that a level
camera can ray-cast it one image column at a time (see render.py).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from slam.datasets.synthetic import textures as tx
from slam.datasets.synthetic.ground import build_ground

log = logging.getLogger(__name__)

BLOCK = 90.0  # street grid pitch (m)
ROAD_HALF = 4.5  # carriageway half width (m)
SIDEWALK = 3.5  # sidewalk width (m)
FACADE_OFFSET = ROAD_HALF + SIDEWALK  # facade distance from the road centre line (m)
GRID = (5, 4)  # intersections along x and y
# The route as grid nodes: a 3x2-block loop, then its first 1.3 sides again (a ~360 m revisit).
ROUTE_NODES = ((0, 0), (3, 0), (3, 2), (0, 2), (0, 0), (3, 0), (3, 1))

# Object kinds (for shading and for the lidar / tests).
KIND_FACADE, KIND_POLE, KIND_SIGN, KIND_TRUNK, KIND_CANOPY, KIND_CAR = range(6)


@dataclass
class Segments:
    """Vertical rectangles: footprint p0 -> p1 (M, 2), heights zmin/zmax (M,), texture mapping.

    The front side is to the left of p0 -> p1 (normal = rot90(p1 - p0)); one-sided walls are
    invisible from behind (``two_sided`` False). Texture: u = u0 + s / scale (s metres along the
    wall), v = (zmin + TILE * scale - z) / scale.
    """

    p0: np.ndarray
    p1: np.ndarray
    zmin: np.ndarray
    zmax: np.ndarray
    tex: np.ndarray
    u0: np.ndarray
    scale: np.ndarray
    kind: np.ndarray
    two_sided: np.ndarray

    def __len__(self) -> int:
        return len(self.p0)


@dataclass
class Circles:
    """Vertical cylinders: centre (C, 2), radius, height range, texture (u along the perimeter)."""

    centre: np.ndarray
    radius: np.ndarray
    zmin: np.ndarray
    zmax: np.ndarray
    tex: np.ndarray
    scale: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.centre)


@dataclass
class World:
    """Everything the renderer needs. lamps: (L, 3) street-lamp positions (night lighting)."""

    seed: int
    segments: Segments
    circles: Circles
    lamps: np.ndarray
    atlas: tx.Atlas
    ground: tx.GroundMap
    route: np.ndarray  # (P, 2) densely sampled centre line of the route, 0.5 m apart
    route_s: np.ndarray  # (P,) arc length along the route

    @property
    def route_length(self) -> float:
        return float(self.route_s[-1])


def _grid_nodes(rng: np.random.Generator) -> np.ndarray:
    """(GX, GY, 2) intersection positions: a grid jittered so streets are not all axis-aligned."""
    gx, gy = GRID
    ii, jj = np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij")
    nodes = np.stack([ii * BLOCK, jj * BLOCK], axis=-1).astype(np.float64)
    nodes += rng.uniform(-7.0, 7.0, size=nodes.shape)
    return nodes


def _streets(nodes: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    gx, gy = GRID
    out = []
    for i in range(gx):
        for j in range(gy):
            if i + 1 < gx:
                out.append((nodes[i, j], nodes[i + 1, j]))
            if j + 1 < gy:
                out.append((nodes[i, j], nodes[i, j + 1]))
    return out


class _Builder:
    def __init__(self) -> None:
        self.seg: dict[str, list] = {k: [] for k in ("p0", "p1", "zmin", "zmax", "tex", "u0", "scale", "kind", "two")}
        self.cir: dict[str, list] = {k: [] for k in ("c", "r", "zmin", "zmax", "tex", "scale", "kind")}
        self.lamps: list[np.ndarray] = []

    def wall(self, p0, p1, zmin, zmax, tex, u0, scale, kind, two_sided=False) -> None:
        for k, v in zip(self.seg, (p0, p1, zmin, zmax, tex, u0, scale, kind, two_sided)):
            self.seg[k].append(v)

    def box(self, corners: np.ndarray, zmax: float, tex: int, rng, kind=KIND_FACADE, zmin=0.0, scale=tx.TEXEL) -> None:
        """corners (4, 2) counter-clockwise; walls are emitted reversed so that their front faces out."""
        u = rng.uniform(0, tx.TILE)
        for a in range(4):
            p0, p1 = corners[a], corners[(a + 1) % 4]
            self.wall(p1, p0, zmin, zmax, tex, u, scale, kind)  # reversed: front faces outward
            u += np.linalg.norm(p1 - p0) / scale

    def circle(self, c, r, zmin, zmax, tex, scale, kind) -> None:
        for k, v in zip(self.cir, (c, r, zmin, zmax, tex, scale, kind)):
            self.cir[k].append(v)

    def build(self) -> tuple[Segments, Circles]:
        s, c = self.seg, self.cir
        segs = Segments(np.array(s["p0"]), np.array(s["p1"]), np.array(s["zmin"], float), np.array(s["zmax"], float),
                        np.array(s["tex"], np.int32), np.array(s["u0"], float), np.array(s["scale"], float),
                        np.array(s["kind"], np.int32), np.array(s["two"], bool))
        circ = Circles(np.array(c["c"]), np.array(c["r"], float), np.array(c["zmin"], float), np.array(c["zmax"], float),
                       np.array(c["tex"], np.int32), np.array(c["scale"], float), np.array(c["kind"], np.int32))
        return segs, circ


def _street_furniture(b: _Builder, a: np.ndarray, c: np.ndarray, rng: np.random.Generator, trees: bool) -> None:
    """Buildings, poles, lamps, signs and trees along one street a -> c (both sides)."""
    d = c - a
    L = float(np.linalg.norm(d))
    f = d / L
    n = np.array([-f[1], f[0]])  # left of the street direction
    clear = FACADE_OFFSET + 3.0  # keep intersections open
    for side in (1.0, -1.0):
        # Buildings: lots of random width, some gaps (parking, courtyards).
        x = clear + rng.uniform(0, 4)
        while x < L - clear - 6:
            w = min(rng.uniform(7, 26), L - clear - x)
            if w < 5:
                break
            if rng.random() < 0.88:
                depth = rng.uniform(8, 16)
                setback = FACADE_OFFSET + (rng.uniform(0, 2.5) if rng.random() < 0.3 else 0.0)
                front0 = a + f * x + side * n * setback
                front1 = a + f * (x + w) + side * n * setback
                back0, back1 = front0 + side * n * depth, front1 + side * n * depth
                # counter-clockwise in both cases (box() wants CCW corners)
                corners = np.array([front0, front1, back1, back0]) if side > 0 else np.array([front1, front0, back0, back1])
                b.box(corners, rng.uniform(6, 19), int(rng.integers(tx.N_FACADE)), rng)
            x += w + (rng.uniform(0.5, 6) if rng.random() < 0.5 else 0.0)
        # Poles with lamps, some with a sign; trees between them on some streets.
        x = clear + rng.uniform(0, 10)
        while x < L - clear:
            p = a + f * x + side * n * (ROAD_HALF + 0.6)
            h = rng.uniform(5.5, 7.5)
            b.circle(p, 0.13, 0.0, h, tx.T_POLE, tx.TEXEL, KIND_POLE)
            b.lamps.append(np.array([p[0] - side * n[0] * 1.2, p[1] - side * n[1] * 1.2, h]))
            if rng.random() < 0.45:  # a sign facing oncoming traffic, on a short post
                q = p + f * rng.uniform(2, 6)
                b.circle(q, 0.05, 0.0, 2.1, tx.T_POLE, tx.TEXEL, KIND_POLE)
                half = 0.45 * n  # the plate spans across the street direction
                tid = int(tx.T_SIGN0 + rng.integers(tx.N_SIGN))
                # front faces -f*side (towards traffic in that lane), readable from both sides
                b.wall(q - half, q + half, 2.1, 3.0, tid, 0.0, 0.9 / tx.TILE, KIND_SIGN, True)
            if trees and rng.random() < 0.8:
                t = a + f * (x + rng.uniform(8, 14)) + side * n * (ROAD_HALF + 1.6)
                th = rng.uniform(2.2, 3.2)
                b.circle(t, rng.uniform(0.15, 0.3), 0.0, th + 0.3, tx.T_BARK, tx.TEXEL / 2, KIND_TRUNK)
                b.circle(t, rng.uniform(1.3, 2.2), th, th + rng.uniform(2.5, 4.5),
                         int(tx.T_LEAF0 + rng.integers(2)), tx.TEXEL / 2, KIND_CANOPY)
            x += rng.uniform(22, 34)


def _route_steps() -> list[tuple[int, int]]:
    """ROUTE_NODES expanded to every intersection passed (the streets bend at each one)."""
    out = [ROUTE_NODES[0]]
    for (i1, j1) in ROUTE_NODES[1:]:
        i0, j0 = out[-1]
        n = max(abs(i1 - i0), abs(j1 - j0))
        out.extend((i0 + (i1 - i0) * k // n, j0 + (j1 - j0) * k // n) for k in range(1, n + 1))
    return out


def _smooth_route(points: np.ndarray, radius: float = 12.0, step: float = 0.5) -> np.ndarray:
    """Densely sampled polyline through ``points`` with circular-ish corner fillets (quadratic
    Bezier over +-radius at each corner) so heading changes smoothly."""
    out = [points[0]]
    for k in range(1, len(points) - 1):
        p_prev, p, p_next = points[k - 1], points[k], points[k + 1]
        a = p + (p_prev - p) / np.linalg.norm(p_prev - p) * radius
        c = p + (p_next - p) / np.linalg.norm(p_next - p) * radius
        out.append(a)
        t = np.linspace(0, 1, 24)[1:-1, None]
        out.extend((1 - t) ** 2 * a + 2 * (1 - t) * t * p + t**2 * c)
        out.append(c)
    out.append(points[-1])
    poly = np.array(out)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    poly, s = poly[keep], s[keep]
    si = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(si, s, poly[:, 0]), np.interp(si, s, poly[:, 1])], axis=1)


@functools.lru_cache(maxsize=4)
def build_world(seed: int = 0) -> World:
    """The town for ``seed`` (cached: every traversal of one seed in a process shares it, and
    between processes it is read from ``cache.cached``)."""
    from slam.datasets.synthetic.cache import cached

    return cached("world", (int(seed),), lambda: _build_world(int(seed)))


def _build_world(seed: int) -> World:
    rng = np.random.default_rng(seed)
    nodes = _grid_nodes(rng)
    b = _Builder()
    streets = _streets(nodes)
    for a, c in streets:
        _street_furniture(b, a, c, rng, trees=rng.random() < 0.6)
    segs, circ = b.build()
    route = _smooth_route(np.array([nodes[i, j] for i, j in _route_steps()]))
    route_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
    atlas = tx.build_atlas(seed)
    ground = build_ground(seed, nodes, streets, ROAD_HALF, SIDEWALK)
    log.info("synthetic world seed %d: %d walls, %d cylinders, route %.0f m", seed, len(segs), len(circ), route_s[-1])
    return World(seed, segs, circ, np.array(b.lamps), atlas, ground, route, route_s)
