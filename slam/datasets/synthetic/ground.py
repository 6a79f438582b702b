"""The town's ground map: asphalt with patches, cracks, manholes and lane markings, kerbs,
paved sidewalks, grass/dirt lots; plus a fine periodic grain tile for close range."""

from __future__ import annotations

import numpy as np

from slam.datasets.synthetic.textures import DETAIL_TILE, GROUND_RES, GroundMap, fractal

MARGIN = 35.0
LEVELS = 5
DETAIL_LEVELS = 6


def _noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Smooth non-periodic noise (std ~0.6) with features ``cell`` pixels apart."""
    import cv2

    h, w = shape
    gh, gw = h // cell + 4, w // cell + 4
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    if cell == 1:
        return g[:h, :w]
    interp = cv2.INTER_CUBIC if cell > 16 else cv2.INTER_LINEAR
    big = cv2.resize(g, (gw * cell, gh * cell), interpolation=interp)
    return big[cell:cell + h, cell:cell + w]


def _px(p: np.ndarray, x0: float, y0: float) -> tuple[int, int]:
    """World (x, y) -> cv2 point with 4 fractional bits (shift=4)."""
    return int(round((p[0] - x0) / GROUND_RES * 16)), int(round((p[1] - y0) / GROUND_RES * 16))


def build_ground(seed: int, nodes: np.ndarray, streets, road_half: float, sidewalk: float) -> GroundMap:
    import cv2

    rng = np.random.default_rng([seed, 2])
    lo = nodes.reshape(-1, 2).min(axis=0) - MARGIN
    hi = nodes.reshape(-1, 2).max(axis=0) + MARGIN
    x0, y0 = float(lo[0]), float(lo[1])
    W, H = int(np.ceil((hi[0] - x0) / GROUND_RES)) + 1, int(np.ceil((hi[1] - y0) / GROUND_RES)) + 1
    shape = (H, W)
    px = lambda p: _px(p, x0, y0)  # noqa: E731
    r = lambda m: max(1, int(round(m / GROUND_RES)))  # noqa: E731

    # Lots: grass and dirt with strong multi-scale variation.
    img = 100 + 25 * _noise(rng, shape, 200) + 14 * _noise(rng, shape, 40) + 20 * _noise(rng, shape, 4)

    sw = np.zeros(shape, np.uint8)
    kerb = np.zeros(shape, np.uint8)
    road = np.zeros(shape, np.uint8)
    for a, c in streets:
        cv2.line(sw, px(a), px(c), 255, 2 * r(road_half + sidewalk), cv2.LINE_8, 4)
        cv2.line(kerb, px(a), px(c), 255, 2 * r(road_half + 0.25), cv2.LINE_8, 4)
        cv2.line(road, px(a), px(c), 255, 2 * r(road_half), cv2.LINE_8, 4)
    for p in nodes.reshape(-1, 2):
        cv2.circle(kerb, px(p), 16 * r(road_half * 1.5 + 0.25), 255, -1, cv2.LINE_8, 4)
        cv2.circle(road, px(p), 16 * r(road_half * 1.5), 255, -1, cv2.LINE_8, 4)
    # Sidewalk: 0.6 m pavers, each with its own shade, with dark joints.
    cell = r(0.6)
    table = (rng.normal(150, 14, size=(H // cell + 1, W // cell + 1))).astype(np.float32)
    pav = cv2.resize(table, (table.shape[1] * cell, table.shape[0] * cell), interpolation=cv2.INTER_NEAREST)[:H, :W]
    joints = (np.arange(H) % cell == 0)[:, None] | (np.arange(W) % cell == 0)[None, :]
    pav = pav - np.float32(35) * joints
    m = sw > 0
    img[m] = pav[m]
    img[kerb > 0] = 175
    # Asphalt: grain, repairs, oil stains, cracks, manholes.
    asph = 82 + 10 * _noise(rng, shape, 60) + 12 * _noise(rng, shape, 3)
    layer = np.zeros(shape, np.float32)
    for a, c in streets:
        d = c - a
        L = float(np.linalg.norm(d))
        f, n = d / L, np.array([-d[1], d[0]]) / L
        for _ in range(int(L / 12)):
            ctr = a + f * rng.uniform(0, L) + n * rng.uniform(-road_half, road_half)
            rect = (((ctr[0] - x0) / GROUND_RES, (ctr[1] - y0) / GROUND_RES),
                    (r(rng.uniform(0.8, 4)), r(rng.uniform(0.6, 3))), rng.uniform(0, 180))
            box = cv2.boxPoints(rect)
            cv2.fillPoly(layer, [box.astype(np.int32)], rng.uniform(-22, 22))
        for _ in range(int(L / 20)):
            ctr = a + f * rng.uniform(0, L) + n * rng.uniform(-road_half, road_half)
            cv2.ellipse(layer, px(ctr), (r(rng.uniform(0.3, 1.2)) * 16, r(rng.uniform(0.2, 0.8)) * 16),
                        rng.uniform(0, 180), 0, 360, -rng.uniform(10, 30), -1, cv2.LINE_AA, 4)
        for _ in range(int(L / 15)):
            p0 = a + f * rng.uniform(0, L) + n * rng.uniform(-road_half, road_half)
            pts = p0 + np.cumsum(rng.normal(0, 0.35, size=(12, 2)), axis=0)
            cv2.polylines(layer, [np.array([px(p) for p in pts], np.int32)], False, -35, 1, cv2.LINE_AA, 4)
        for _ in range(int(L / 30)):
            ctr = a + f * rng.uniform(0, L) + n * rng.uniform(-road_half + 1, road_half - 1)
            cv2.circle(layer, px(ctr), r(0.35) * 16, -40, -1, cv2.LINE_AA, 4)
            cv2.circle(layer, px(ctr), r(0.28) * 16, 15, 1, cv2.LINE_AA, 4)
    asph += layer
    # Markings: dashed centre line, edge lines, zebra crossings near each intersection.
    paint = np.zeros(shape, np.float32)
    clear = road_half + sidewalk + 2.0
    for a, c in streets:
        d = c - a
        L = float(np.linalg.norm(d))
        f, n = d / L, np.array([-d[1], d[0]]) / L
        for s in np.arange(clear + 5.0, L - clear - 3.0, 8.0):
            cv2.line(paint, px(a + f * s), px(a + f * (s + 3.0)), 1.0, 2, cv2.LINE_AA, 4)
        for side in (-1, 1):
            e = n * side * (road_half - 0.35)
            cv2.line(paint, px(a + f * clear + e), px(a + f * (L - clear) + e), 1.0, 1, cv2.LINE_AA, 4)
        for s0, sgn in ((road_half + sidewalk - 1.0, 1), (L - road_half - sidewalk + 1.0, -1)):
            for w in np.arange(-road_half + 0.5, road_half - 0.4, 1.0):
                p = a + f * s0 + n * w
                cv2.line(paint, px(p), px(p + f * sgn * 3.0), 1.0, r(0.5), cv2.LINE_8, 4)
    asph = asph * (1 - paint) + 225 * paint
    m = road > 0
    img[m] = asph[m]
    img = np.clip(img, 0, 255).astype(np.uint8)
    pyr = [img]
    for _ in range(1, LEVELS):
        pyr.append(cv2.pyrDown(pyr[-1]))
    drng = np.random.default_rng([seed, 3])
    det = 128 + 18 * fractal(drng, DETAIL_TILE, octaves=(16, 64, 256, 512)) + 10 * drng.standard_normal(
        (DETAIL_TILE, DETAIL_TILE)).astype(np.float32)
    det_pyr = [np.clip(det, 0, 255).astype(np.uint8)]
    for _ in range(1, DETAIL_LEVELS):
        det_pyr.append(cv2.pyrDown(det_pyr[-1], borderType=cv2.BORDER_WRAP))
    return GroundMap(pyr, road > 0, x0, y0, det_pyr)
