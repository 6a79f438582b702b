"""Column ray casting of the synthetic town for level pinhole cameras and a spinning LiDAR.

The town is made of vertical extrusions (walls, cylinders with a height range) over a ground plane,
so for a camera with no roll or pitch every image column is one vertical plane of rays: a 2-D ray
per column is intersected with all footprints once (K nearest hits kept), then each pixel picks
the first hit whose height range its ray passes through, or the ground plane, or the sky. Exact
pinhole geometry, numpy-vectorised; textures are sampled bilinearly from mip levels with
cv2.remap. Hand-written because no installed library ray-casts textured scenes on CPU this fast
(Open3D's offscreen renderer needs Vulkan here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.datasets.synthetic import textures as tx
from slam.datasets.synthetic.world import World

K_HITS = 6  # hits kept per column: enough for poles, signs, trees and two rows of roofs
NEAR = 0.05
KIND_GROUND, KIND_SKY = 6, -1


@dataclass
class ColumnHits:
    """Per ray column (C) the K nearest footprint hits, sorted by t (distance in units of the ray
    direction's length; inf = no hit). u: texel coordinate along the surface; normal: (C, K, 2)."""

    t: np.ndarray
    zmin: np.ndarray
    zmax: np.ndarray
    tex: np.ndarray
    u: np.ndarray
    scale: np.ndarray
    kind: np.ndarray
    cos: np.ndarray
    normal: np.ndarray


@dataclass
class ViewBuffers:
    """One rendered view (H, W): albedo 0..255 float32, emission 0..1 (lit windows), depth (t along
    the ray direction; camera z-depth for cameras) 0 where nothing within range, kind (int8: world
    KIND_*, KIND_GROUND, KIND_SKY), xyz (H, W, 3) world points, normal: wall normals (x, y)
    (0 for ground) as two planes (2, H, W), dist (H, W) Euclidean range (inf for sky), ztop (H, W) top of the object hit
    (0 for ground and sky)."""

    albedo: np.ndarray
    emission: np.ndarray
    depth: np.ndarray
    kind: np.ndarray
    xyz: np.ndarray
    normal: np.ndarray
    dist: np.ndarray
    ztop: np.ndarray


def cast_columns(world: World, origin: np.ndarray, dirs: np.ndarray, max_range: float,
                 forward: np.ndarray | None = None, xn_range: tuple[float, float] | None = None) -> ColumnHits:
    """Intersect 2-D rays origin + t * dirs (C, 2) with every wall and cylinder footprint.
    forward (2,) and xn_range (lateral/forward slopes of the outer rays) cull to a camera's view."""
    S, Ci = world.segments, world.circles
    o = np.asarray(origin[:2], dtype=np.float64)
    # Cull by range (and to the half-plane in front of a camera).
    e = S.p1 - S.p0
    w = S.p0 - o
    ee = np.einsum("ij,ij->i", e, e)
    a_near = np.clip(-np.einsum("ij,ij->i", w, e) / ee, 0, 1)
    dist = np.linalg.norm(w + a_near[:, None] * e, axis=1)
    keep = dist < max_range
    if forward is not None:
        f0, f1 = w @ forward, (S.p1 - o) @ forward
        keep &= np.maximum(f0, f1) > 0
        if xn_range is not None:  # both ends in front: their lateral slopes must overlap the fan
            right = np.array([forward[1], -forward[0]])
            both = (f0 > 0.1) & (f1 > 0.1)
            with np.errstate(divide="ignore", invalid="ignore"):
                x0, x1 = (w @ right) / f0, ((S.p1 - o) @ right) / f1
            out = (np.minimum(x0, x1) > xn_range[1]) | (np.maximum(x0, x1) < xn_range[0])
            keep &= ~(both & out)
    si = np.nonzero(keep)[0]
    f = o - Ci.centre
    ci = np.nonzero(np.linalg.norm(f, axis=1) < max_range)[0]
    if forward is not None:
        ci = ci[(-f[ci] @ forward) > -Ci.radius[ci]]
    d0, d1 = dirs[:, 0:1], dirs[:, 1:2]
    # Walls: o + t d = p0 + a e (float32: coordinates are relative to the camera, metres).
    es, ws = e[si].astype(np.float32), w[si].astype(np.float32)
    dx32, dy32 = d0.astype(np.float32), d1.astype(np.float32)
    denom = dx32 * es[:, 1] - dy32 * es[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_s = (ws[:, 0] * es[:, 1] - ws[:, 1] * es[:, 0]) / denom
        a_s = (ws[:, 0] * dy32 - ws[:, 1] * dx32) / denom
    front = denom > 0
    ok = (t_s > NEAR) & (a_s >= 0) & (a_s <= 1) & (front | S.two_sided[si])
    t_s = np.where(ok, t_s, np.inf)
    # Cylinders: |o + t d - c|^2 = r^2, nearer root.
    fc, rc = f[ci], Ci.radius[ci]
    A = (dirs**2).sum(axis=1)[:, None]
    B = d0 * fc[:, 0] + d1 * fc[:, 1]
    disc = B**2 - A * ((fc**2).sum(axis=1) - rc**2)
    with np.errstate(invalid="ignore"):
        t_c = (-B - np.sqrt(disc)) / A
    t_c = np.where((disc > 0) & (t_c > NEAR), t_c, np.inf)
    t_all = np.concatenate([t_s.astype(np.float64), t_c], axis=1)
    n_s = len(si)
    K = min(K_HITS, t_all.shape[1])
    if t_all.shape[1] > K:
        part = np.argpartition(t_all, K - 1, axis=1)[:, :K]
    else:
        part = np.broadcast_to(np.arange(t_all.shape[1]), (len(dirs), t_all.shape[1]))
    tk = np.take_along_axis(t_all, part, axis=1)
    order = np.argsort(tk, axis=1)
    idx = np.take_along_axis(part, order, axis=1)
    t = np.take_along_axis(tk, order, axis=1)
    is_s = idx < n_s
    gs = si[np.where(is_s, idx, 0)]
    gc = ci[np.where(is_s, 0, idx - n_s)] if len(ci) else np.zeros_like(idx)
    rows = np.arange(len(dirs))[:, None]
    if n_s:
        a_hit = a_s[rows, np.where(is_s, idx, 0)]
    else:
        a_hit = np.zeros_like(t)
    tf = np.where(np.isfinite(t), t, 0.0)
    hit_xy = o + tf[..., None] * dirs[:, None, :]
    # Surface coordinate and normal.
    seg_len = np.sqrt(ee[gs])
    u_s = S.u0[gs] + a_hit * seg_len / S.scale[gs]
    n_seg = np.stack([-e[gs][..., 1], e[gs][..., 0]], axis=-1) / seg_len[..., None]
    if len(ci):
        rel = hit_xy - Ci.centre[gc]
        n_cyl = rel / Ci.radius[gc][..., None]
        u_c = np.arctan2(rel[..., 1], rel[..., 0]) * Ci.radius[gc] / Ci.scale[gc]
    else:
        n_cyl = np.zeros_like(n_seg)
        u_c = np.zeros_like(t)
    normal = np.where(is_s[..., None], n_seg, n_cyl)
    dn = np.linalg.norm(dirs, axis=1)[:, None]
    cos = np.abs((normal * dirs[:, None, :]).sum(-1)) / dn
    normal = np.where((normal * dirs[:, None, :]).sum(-1, keepdims=True) > 0, -normal, normal)  # face the ray
    pick = lambda a, b: np.where(is_s, a[gs], b[gc] if len(ci) else 0)  # noqa: E731
    return ColumnHits(t, pick(S.zmin, Ci.zmin), pick(S.zmax, Ci.zmax), pick(S.tex, Ci.tex),
                      np.where(is_s, u_s, u_c), pick(S.scale, Ci.scale), pick(S.kind, Ci.kind), cos, normal)


def resolve_rows(hits: ColumnHits, slopes: np.ndarray, h0: float) -> tuple[np.ndarray, np.ndarray]:
    """For rays of vertical slope ``slopes`` (R,) (dz per unit t) from height h0: the first hit
    index per (R, C) (0 where none) and whether it exists. A ray meets hit k at height h0 + s * t_k."""
    fin = np.isfinite(hits.t)
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(fin, (hits.zmin - h0) / hits.t, np.inf).astype(np.float32)
        hi = np.where(fin, (hits.zmax - h0) / hits.t, -np.inf).astype(np.float32)
    s = slopes.astype(np.float32)[:, None]
    k = np.zeros((len(slopes), hits.t.shape[0]), np.int64)
    anyv = np.zeros(k.shape, bool)
    for j in range(hits.t.shape[1] - 1, -1, -1):  # far to near: the nearest valid hit wins
        v = (s >= lo[:, j]) & (s <= hi[:, j])
        k[v] = j
        anyv |= v
    return k, anyv


@dataclass(frozen=True)
class CameraRays:
    """The ray fan of a level pinhole camera, independent of its pose: xn (W,) = (u - cx) / fx,
    slopes (H,) = -(v - cy) / fy (rise per metre of depth), norm (H, W) = |(xn, slope, 1)|,
    pixel_angle (rad per pixel) for mip selection."""

    xn: np.ndarray
    slopes: np.ndarray
    norm: np.ndarray
    pixel_angle: float

    @staticmethod
    def from_K(K: np.ndarray, width: int, height: int) -> "CameraRays":
        xn = (np.arange(width) - K[0, 2]) / K[0, 0]
        slopes = -(np.arange(height) - K[1, 2]) / K[1, 1]
        norm = np.sqrt(1.0 + xn[None, :] ** 2 + slopes[:, None] ** 2).astype(np.float32)
        return CameraRays(xn, slopes, norm, 1.0 / float(K[0, 0]))

    def dirs(self, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal ray directions (W, 2) with unit forward component, and forward (2,)."""
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        right = np.array([np.sin(yaw), -np.cos(yaw)])
        return fwd[None, :] + self.xn[:, None] * right[None, :], fwd


def _remap(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.remap(img, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def _mip(footprint: np.ndarray, texel: float, n_levels: int, bias: float = 0.0) -> np.ndarray:
    with np.errstate(divide="ignore"):
        lv = np.log2(np.maximum(footprint, 1e-9) / texel) + bias
    return np.clip(np.floor(lv + 0.5), 0, n_levels - 1).astype(np.int32)


def render_view(world: World, origin: np.ndarray, yaw: float, rays: CameraRays, max_range: float) -> ViewBuffers:
    """Render a level camera at ``origin`` (3,) looking along ``yaw`` into (H, W) buffers.
    Every per-pixel quantity is a gather from per-hit (C, K) or per-row (H,) tables, and the
    textures are sampled by one cv2.remap per texture strip (walls, ground, ground grain)."""
    import cv2

    dirs, fwd = rays.dirs(yaw)
    h0 = float(origin[2])
    slopes = rays.slopes
    H, C = len(slopes), len(dirs)
    hits = cast_columns(world, origin, dirs, max_range, fwd, (rays.xn[0], rays.xn[-1]))
    K = hits.t.shape[1]
    k, hit = resolve_rows(hits, slopes, h0)
    fi = k + (np.arange(C) * K)[None, :]
    # Per-hit table (9, C * K), gathered once per pixel: t, kind, wall texture column, the row
    # mapping v = a - z * b + row0 at the hit's mip level, ztop, normal. No object is taller than
    # a tile, so only u wraps. Level-L texel j is centred on level-0 texel j * 2**L (cv2.pyrDown
    # keeps the even samples); the level is picked from the footprint, stretched by obliquity.
    at = world.atlas
    sc = hits.scale
    tfin = np.where(np.isfinite(hits.t), hits.t, 0.0)
    fp = tfin * np.linalg.norm(dirs, axis=1)[:, None] * rays.pixel_angle / np.sqrt(np.maximum(hits.cos, 0.05))
    lv = np.clip(np.floor(np.log2(np.maximum(fp / sc, 1e-9)) + 0.8), 0, tx.LEVELS - 1).astype(np.int32)
    inv = 1.0 / (1 << lv)
    ts = (tx.TILE >> lv).astype(np.float64)
    table = np.stack([
        hits.t, hits.kind, np.mod(hits.u * inv, ts) + at.xoff[lv],
        ((hits.zmin + tx.TILE * sc) / sc) * inv, inv / sc, hits.tex * (ts + 1), hits.zmax,
        hits.normal[..., 0], hits.normal[..., 1]]).astype(np.float32).reshape(9, C * K)
    px = np.take(table, fi, axis=1)  # (9, H, W), one contiguous plane per quantity
    with np.errstate(divide="ignore"):
        t_gnd = np.where(slopes < 0, -h0 / slopes, np.inf).astype(np.float32)
    t = np.where(hit, px[0], t_gnd[:, None])
    dist = t * rays.norm
    inside = dist < max_range
    obj = hit & inside
    gnd = inside & ~hit
    kind = np.where(obj, px[1], np.float32(KIND_SKY)).astype(np.int8)
    kind[gnd] = KIND_GROUND
    tz = np.where(inside, t, np.float32(0))
    d32 = dirs.astype(np.float32)
    x = np.float32(origin[0]) + tz * d32[None, :, 0]
    y = np.float32(origin[1]) + tz * d32[None, :, 1]
    z = np.where(obj, h0 + slopes[:, None].astype(np.float32) * tz, np.float32(0))
    vpix = px[3] - z * px[4] + px[5]
    wall = _remap(at.strip, np.where(obj, px[2], 0), np.where(obj, vpix, 0))
    # Ground: mip level per row (footprint at the image centre column, stretched by grazing);
    # rows of one level form a band, sampled with that level's own image (no per-pixel mod).
    gm = world.ground
    galb = np.zeros((H, C), np.float32)
    det = np.full((H, C), 128.0, np.float32)
    rows = np.nonzero(gnd.any(axis=1))[0]
    if len(rows):
        tg = t_gnd[rows]
        fpg = tg * np.sqrt(1 + slopes[rows] ** 2) * rays.pixel_angle * np.sqrt(np.maximum(tg / h0, 1.0))
        lg = _mip(fpg, tx.GROUND_RES, len(gm.pyramid))
        ld = _mip(fpg, tx.DETAIL_RES, len(gm.detail_levels) + 1)
        for lvls, imgs, res, origin_xy, border, out in (
                (lg, gm.pyramid, tx.GROUND_RES, (gm.x0, gm.y0), cv2.BORDER_REPLICATE, galb),
                (ld, gm.detail_levels, tx.DETAIL_RES, (0.0, 0.0), cv2.BORDER_WRAP, det)):
            for L in np.unique(lvls):
                if L >= len(imgs):
                    continue  # beyond the coarsest grain level: flat
                band = rows[lvls == L]
                r0, r1 = band[0], band[-1] + 1
                f = np.float32(1.0 / (res * (1 << L)))
                bx = (x[r0:r1] - np.float32(origin_xy[0])) * f
                by = (y[r0:r1] - np.float32(origin_xy[1])) * f
                out[r0:r1] = cv2.remap(imgs[L], bx, by, cv2.INTER_LINEAR, borderMode=border)
    albedo = np.where(obj, wall[..., 0].astype(np.float32), galb * det * np.float32(1 / 128))
    albedo = np.where(inside, albedo, np.float32(0))
    emission = np.where(obj, wall[..., 1].astype(np.float32) * np.float32(1 / 255), np.float32(0))
    normal = np.where(obj[None], px[7:9], np.float32(0))
    ztop = np.where(obj, px[6], np.float32(0))
    xyz = np.stack([x, y, z], axis=-1)
    depth = np.where(inside, t, np.float32(0)).astype(np.float32)
    return ViewBuffers(albedo, emission, depth, kind, xyz, normal, np.where(inside, dist, np.inf).astype(np.float32), ztop)
