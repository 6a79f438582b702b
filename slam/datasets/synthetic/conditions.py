"""Appearance of a rendered view under each condition (day, night, snow, rain): lighting,
weather, sensor effects. Input: the geometry buffers of render.py; output: a uint8 grey image.

- day: sun-shaded facades, bright sky with clouds, mild sensor noise.
- night: dark; light only from the car's headlights (cone with distance falloff), street lamps
  (inverse-square point lights with glow sprites) and lit windows; strong sensor noise.
- snow: white ground (slushy grey road), snow-capped roofs and trees, flat overcast light, fog,
  falling flakes: low contrast.
- rain: wet darkening with a sheen on the road, grey sky, fog, blur, rain streaks, lens droplets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.datasets.synthetic import textures as tx
from slam.datasets.synthetic.render import KIND_GROUND, KIND_SKY, ViewBuffers
from slam.datasets.synthetic.world import KIND_CANOPY, KIND_FACADE, World

HEADLIGHT_HEIGHT = 0.7


@dataclass
class ViewInfo:
    """Where a view was rendered from: origin (3,) world, yaw (rad), ray dirs (W, 2), slopes (H,)."""

    origin: np.ndarray
    yaw: float
    dirs: np.ndarray
    slopes: np.ndarray


def sky_panorama(seed: int, condition: str) -> np.ndarray:
    """(256, 2048) float32 sky brightness over (elevation 0..60 deg, azimuth 0..360 deg) (kept
    between processes: ``cache.cached``)."""
    from slam.datasets.synthetic.cache import cached

    return cached("sky", (int(seed), condition), lambda: _sky_panorama(int(seed), condition))


def _sky_panorama(seed: int, condition: str) -> np.ndarray:
    from slam.datasets.synthetic.textures import periodic_noise

    rng = np.random.default_rng([seed, 20, ("day", "night", "snow", "rain").index(condition)])
    n = 0.6 * periodic_noise(rng, 2048, 16) + 0.4 * periodic_noise(rng, 2048, 64)
    n = n[:256]
    elev = np.linspace(0, 1, 256)[:, None]
    if condition == "day":
        clouds = np.clip(n * 1.4 + 0.2, 0, 1)
        return (175 + 45 * elev) * (1 - clouds) + 238 * clouds
    if condition == "night":
        return 34 + 16 * np.exp(-elev * 5) + 3 * n  # light pollution: brighter than unlit walls
    if condition == "snow":
        return 208 + 6 * n
    return 150 + 18 * n - 15 * elev


def _paint_sky(img: np.ndarray, sky: np.ndarray, view: ViewInfo, pano: np.ndarray) -> None:
    """Sky pixels from the panorama by world azimuth (column) and elevation (row), in place."""
    rows = np.nonzero(sky.any(axis=1))[0]
    if not len(rows):
        return
    az = np.mod(np.arctan2(view.dirs[:, 1], view.dirs[:, 0]), 2 * np.pi) / (2 * np.pi) * pano.shape[1]
    r0, r1 = rows[0], rows[-1] + 1
    el = np.arctan(view.slopes[r0:r1] / np.linalg.norm(view.dirs, axis=1).mean())
    row = np.clip(el / np.radians(60) * pano.shape[0], 0, pano.shape[0] - 1).astype(int)
    col = np.clip(az.astype(int), 0, pano.shape[1] - 1)
    band = pano[row[:, None], col[None, :]].astype(np.float32)
    img[r0:r1] = np.where(sky[r0:r1], band, img[r0:r1])


def _fog(img, vb: ViewBuffers, dist_scale: float, colour: float):
    f = np.exp(np.minimum(vb.dist, np.float32(1e6)) * np.float32(-1.0 / dist_scale))  # transmittance
    return img * f + np.float32(colour) * (1 - f)


def _wall_light(vb: ViewBuffers, sun_xy: np.ndarray, ambient: float, direct: float) -> np.ndarray:
    lam = np.clip(vb.normal[0] * float(sun_xy[0]) + vb.normal[1] * float(sun_xy[1]), 0, 1)
    light = ambient + direct * lam
    return np.where(vb.kind == KIND_GROUND, np.float32(ambient + direct * 0.8), light)


def _sun(seed: int) -> np.ndarray:
    a = np.random.default_rng([seed, 21]).uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a)])


def _night_light(vb: ViewBuffers, view: ViewInfo, world: World) -> np.ndarray:
    """Irradiance from headlights and street lamps, computed at 1/4 resolution (it is smooth)."""
    import cv2

    H, W = vb.depth.shape
    sub = vb.xyz[2::4, 2::4].astype(np.float64)
    nrm = np.moveaxis(vb.normal[:, 2::4, 2::4], 0, -1).astype(np.float64)
    ground = (vb.kind[2::4, 2::4] == KIND_GROUND)[..., None]
    o = view.origin
    fwd = np.array([np.cos(view.yaw), np.sin(view.yaw)])
    right = np.array([np.sin(view.yaw), -np.cos(view.yaw)])
    rel = sub - np.array([o[0], o[1], HEADLIGHT_HEIGHT])
    fz = rel[..., :2] @ fwd
    lat = rel[..., :2] @ right
    d = np.linalg.norm(rel, axis=-1) + 1e-3
    th, tv = np.arctan2(lat, np.maximum(fz, 1e-3)), np.arctan2(rel[..., 2], np.maximum(fz, 1e-3))
    cone = np.exp(-((th / 0.5) ** 2)) * np.exp(-(((tv + 0.04) / 0.14) ** 2)) * (fz > 0)
    light = 0.05 + 1.0 * cone * np.minimum(1.0, (9.0 / d) ** 2)
    lamps = world.lamps[np.linalg.norm(world.lamps[:, :2] - o[:2], axis=1) < 70.0]
    if len(lamps):  # all lamps at once: (h, w, L, 3)
        v = (lamps[None, None, :, :] - sub[:, :, None, :]).astype(np.float32)
        d2 = np.einsum("hwlc,hwlc->hwl", v, v)
        dl = np.sqrt(d2) + np.float32(1e-3)
        facing = np.where(ground, v[..., 2], np.einsum("hwlc,hwc->hwl", v[..., :2], nrm.astype(np.float32)))
        light = light + (np.float32(20.0) * np.clip(facing / dl, 0, 1) / (d2 + np.float32(4.0))).sum(-1)
    return cv2.resize(light.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)


def _lamp_glow(img: np.ndarray, vb: ViewBuffers, view: ViewInfo, K: np.ndarray, world: World) -> None:
    H, W = img.shape
    fwd = np.array([np.cos(view.yaw), np.sin(view.yaw)])
    right = np.array([np.sin(view.yaw), -np.cos(view.yaw)])
    rel = world.lamps - view.origin
    z = rel[:, :2] @ fwd
    x = rel[:, :2] @ right
    y = -rel[:, 2]
    sel = (z > 1.0) & (z < 90.0)
    for xi, yi, zi in zip(x[sel], y[sel], z[sel]):
        u, v = K[0, 0] * xi / zi + K[0, 2], K[1, 1] * yi / zi + K[1, 2]
        if not (-20 < u < W + 20 and -20 < v < H + 20):
            continue
        ui, vi = int(np.clip(round(u), 0, W - 1)), int(np.clip(round(v), 0, H - 1))
        dz = vb.depth[vi, ui]
        if 0 < dz < zi - 0.5:  # hidden behind something nearer
            continue
        r = max(1.5, 60.0 / zi)
        x0, x1, y0, y1 = int(max(0, u - 4 * r)), int(min(W, u + 4 * r + 1)), int(max(0, v - 4 * r)), int(min(H, v + 4 * r + 1))
        if x1 <= x0 or y1 <= y0:
            continue
        gy, gx = np.ogrid[y0:y1, x0:x1]
        g = np.exp(-((gx - u) ** 2 + (gy - v) ** 2) / (2 * r * r))
        img[y0:y1, x0:x1] += 230.0 * g


# Weather particles (flakes, streaks, lens droplets) are drawn on the grid of this reference
# camera (the dataset's native 512 x 384) and area-resampled to the render size, so a flake covers
# the same angle at every resolution. Drawn straight at the render size, a 256 x 192 view had
# flakes of twice the angular size and four times the density of the 512 x 384 view: a different
# weather, not a coarser picture of the same one.
PARTICLE_GRID_WIDTH = 512


def _particle_grid(W: int, H: int) -> tuple[int, int]:
    """(width, height) of the particle canvas: the reference pixel pitch over the render's field."""
    return PARTICLE_GRID_WIDTH, max(1, round(H * PARTICLE_GRID_WIDTH / W))


def _to_render_size(layer: np.ndarray, W: int, H: int) -> np.ndarray:
    """A (PH, PW) float32 particle layer resampled to (H, W); area-averaged when shrinking."""
    import cv2

    if layer.shape == (H, W):
        return layer
    interp = cv2.INTER_AREA if W < layer.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(layer, (W, H), interpolation=interp)


def _road_mask(vb: ViewBuffers, world: World) -> np.ndarray:
    g = world.ground
    m = vb.kind == KIND_GROUND
    out = np.zeros(m.shape, bool)
    gx = np.clip(np.round((vb.xyz[..., 0][m] - g.x0) / tx.GROUND_RES).astype(int), 0, g.road.shape[1] - 1)
    gy = np.clip(np.round((vb.xyz[..., 1][m] - g.y0) / tx.GROUND_RES).astype(int), 0, g.road.shape[0] - 1)
    out[m] = g.road[gy, gx]
    return out


def apply_condition(condition: str, vb: ViewBuffers, view: ViewInfo, K: np.ndarray, world: World,
                    pano: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The (H, W) uint8 grey image of ``vb`` under ``condition``."""
    import cv2

    sky = vb.kind == KIND_SKY
    alb = vb.albedo
    H, W = alb.shape
    if condition == "day":
        img = alb * _wall_light(vb, _sun(world.seed), 0.72, 0.4)
        img = _fog(img, vb, 450.0, 200.0)
        _paint_sky(img, sky, view, pano)
        img += rng.standard_normal(img.shape, np.float32) * np.float32(1.5)
    elif condition == "night":
        img = alb * _night_light(vb, view, world) + 70.0 * vb.emission * (vb.kind == KIND_FACADE)
        _paint_sky(img, sky, view, pano)
        _lamp_glow(img, vb, view, K, world)
        img += rng.standard_normal(img.shape, np.float32) * np.sqrt(16.0 + 0.3 * img)
    elif condition == "snow":
        road = _road_mask(vb, world)
        ground = vb.kind == KIND_GROUND
        a = alb.copy()
        a[ground & ~road] = 222 + 0.08 * (alb[ground & ~road] - 130)
        a[road] = 180 + 0.22 * (alb[road] - 90)  # slush: markings barely show
        cap = (vb.kind == KIND_FACADE) & (vb.ztop - vb.xyz[..., 2] < 0.35)
        a[cap] = 235
        tree = vb.kind == KIND_CANOPY
        a[tree] = 0.45 * alb[tree] + 0.55 * 230
        img = a * _wall_light(vb, _sun(world.seed), 0.86, 0.08)
        img = 0.7 * img + 0.3 * 190
        img = _fog(img, vb, 38.0, 205.0)
        _paint_sky(img, sky, view, pano)
        n = 1100
        PW, PH = _particle_grid(W, H)
        fx, fy = rng.uniform(0, PW, n), rng.uniform(0, PH, n)
        flakes = np.zeros((PH, PW), np.float32)
        rad = rng.choice([0, 1, 1, 2], n)
        for x, y, r in zip(fx.astype(int), fy.astype(int), rad):
            cv2.circle(flakes, (int(x), int(y)), int(r), 1.0, -1)
        flakes = _to_render_size(cv2.GaussianBlur(flakes, (0, 0), 0.8), W, H)
        img = img * (1 - flakes) + 245 * flakes
        img += rng.standard_normal(img.shape, np.float32) * np.float32(2.0)
    elif condition == "rain":
        ground = vb.kind == KIND_GROUND
        img = alb * _wall_light(vb, _sun(world.seed), 0.62, 0.1)
        img[ground] = alb[ground] * 0.5
        sheen = np.exp(-np.clip(vb.dist, 0, 1e4) / 25.0)
        img = np.where(ground, img + 70 * (1 - sheen), img)  # grazing reflection of the grey sky
        img = _fog(img, vb, 75.0, 150.0)
        _paint_sky(img, sky, view, pano)
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.7)
        PW, PH = _particle_grid(W, H)
        streaks = np.zeros((PH, PW), np.float32)
        for _ in range(400):
            x, y = rng.uniform(0, PW), rng.uniform(0, PH)
            L, ang = rng.uniform(8, 28), np.radians(rng.uniform(70, 85))
            cv2.line(streaks, (int(x), int(y)), (int(x + L * np.cos(ang)), int(y + L * np.sin(ang))), 1.0, 1, cv2.LINE_AA)
        streaks = _to_render_size(streaks, W, H)
        img = img * (1 - 0.3 * streaks) + 210 * 0.3 * streaks
        blurred = cv2.GaussianBlur(img, (0, 0), 6.0 * W / PW)
        m = np.zeros((PH, PW), np.uint8)
        for _ in range(int(rng.integers(10, 22))):  # lens droplets: a defocused, brightened view
            cv2.circle(m, (int(rng.uniform(0, PW)), int(rng.uniform(0, PH))), int(rng.uniform(6, 30)), 1, -1, cv2.LINE_AA)
        m = _to_render_size(m.astype(np.float32), W, H)
        img = np.where(m > 0.5, 0.85 * blurred + 25, img)
        img += rng.standard_normal(img.shape, np.float32) * np.float32(2.5)
    else:
        raise ValueError(f"unknown synthetic condition {condition!r}; use one of day, night, snow, rain")
    return np.clip(img, 0, 255).astype(np.uint8)
