"""Procedural textures: a facade / prop atlas (albedo + a night emission mask) and the town's
ground map (roads, markings, sidewalks, lots) with a fine detail tile.

Hand-written because no library ships seeded procedural textures; OpenCV does the drawing and
resampling. Every texture has corners at many scales (blocks, windows, shop signs, text, paving,
patches, cracks, noise) so that feature trackers find non-repetitive structure at any distance.
"""

from __future__ import annotations

import functools
import string
from dataclasses import dataclass

import numpy as np

TILE = 512  # texels per tile side
TEXEL = 0.04  # metres per facade texel (a tile covers 20.48 m)
LEVELS = 5  # mip levels of the atlas
N_FACADE = 24
T_POLE, T_BARK, T_LEAF0 = N_FACADE, N_FACADE + 1, N_FACADE + 2
T_SIGN0, N_SIGN = N_FACADE + 4, 6
N_TILES = T_SIGN0 + N_SIGN
GROUND_RES = 0.10  # metres per ground-map pixel
DETAIL_RES = 0.02  # metres per detail-tile texel
DETAIL_TILE = 1024


@dataclass
class Atlas:
    """All mip levels side by side in one image, so one cv2.remap samples any mix of levels.

    strip: (N_TILES * (TILE + 1), sum(ts + 1), 2) uint8, channel 0 albedo, 1 emission. Level L
    (tile size ts = TILE >> L) starts at column xoff[L]; tile i of it at row i * (ts + 1). Each
    tile carries one extra row and column (copies of its first) so bilinear sampling wraps.
    """

    strip: np.ndarray
    xoff: np.ndarray


@dataclass
class GroundMap:
    """pyramid[L]: ground albedo at GROUND_RES * 2**L m/px; world (x0, y0) is the centre of level-0
    pixel (0, 0). road: (H, W) bool at level 0 (the carriageway). detail_levels[L]: the periodic
    fine grain tile (DETAIL_RES * 2**L m/texel), multiplied in as value / 128."""

    pyramid: list[np.ndarray]
    road: np.ndarray
    x0: float
    y0: float
    detail_levels: list[np.ndarray]


def _lowpass(size: int, cells: float, aniso: float) -> np.ndarray:
    fy = np.fft.fftfreq(size)[:, None] * size / aniso
    fx = np.fft.rfftfreq(size)[None, :] * size
    return np.exp(-(fx**2 + fy**2) / (0.5 * cells) ** 2)


@functools.lru_cache(maxsize=32)
def _spectrum(size: int, octaves: tuple, gain: float, aniso: float) -> np.ndarray:
    spec = np.zeros((size, size // 2 + 1))
    amp = 1.0
    for c in octaves:
        band = _lowpass(size, c, aniso) - (_lowpass(size, c / 2.0, aniso) if c > 2 else 0.0)
        spec += amp * band / np.sqrt((band**2).sum() + 1e-12)
        amp *= gain
    return spec.astype(np.float32)


def periodic_noise(rng: np.random.Generator, size: int, cells: int, aniso: float = 1.0) -> np.ndarray:
    """(size, size) float32 smooth noise (unit std) that tiles exactly, with about ``cells``
    features per side (``aniso`` scales the count along y): low-passed white noise via the FFT."""
    return fractal(rng, size, (cells,), aniso=aniso)


def fractal(rng: np.random.Generator, size: int, octaves=(4, 16, 64), gain: float = 0.6, aniso: float = 1.0) -> np.ndarray:
    """Sum of periodic noise octaves (amplitude gain**i), one FFT, normalised to unit std."""
    from scipy import fft

    white = fft.rfft2(rng.standard_normal((size, size), np.float32))
    out = fft.irfft2(white * _spectrum(size, tuple(octaves), gain, aniso), s=(size, size))
    return (out / (out.std() + 1e-12)).astype(np.float32)


def _text(rng: np.random.Generator, n: int) -> str:
    return "".join(rng.choice(list(string.ascii_uppercase + string.digits + "  "), n))


def _facade(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    S = TILE
    yy, xx = np.mgrid[0:S, 0:S]
    base = rng.uniform(85, 195)
    img = base + 14 * fractal(rng, S) + 7 * rng.standard_normal((S, S)).astype(np.float32)
    style = rng.integers(4)
    if style < 3:  # blocks / panels / stones in running bond, each with its own shade
        bh, bw = [(8, 16), (16, 32), (32, 64)][style]
        row = yy // bh
        col = (xx + (row % 2) * (bw // 2)) // bw
        shade = rng.normal(0, 14, size=(S // bh + 1, S // bw + 2)).astype(np.float32)
        img += shade[row, col % (S // bw)]
        mortar = (yy % bh == 0) | ((xx + (row % 2) * (bw // 2)) % bw == 0)
        img[mortar] -= rng.uniform(25, 45)
    img *= 1 + 0.12 * periodic_noise(rng, S, 3)  # weathering stains
    emis = np.zeros((S, S), np.uint8)
    n_floors = int(rng.integers(5, 8))
    n_cols = int(rng.integers(4, 9))
    fh, cw = S / n_floors, S / n_cols
    ww, wh = cw * rng.uniform(0.38, 0.7), fh * rng.uniform(0.4, 0.62)
    frame_v = float(np.clip(base + rng.choice([-60, 55]), 20, 240))
    for f in range(n_floors - 1):  # the bottom floor (largest rows) is the shop floor
        y1 = int(f * fh + fh * 0.22)
        for c in range(n_cols):
            if rng.random() < 0.07:
                continue
            x1 = int(c * cw + (cw - ww) / 2)
            x2, y2 = int(x1 + ww), int(y1 + wh)
            cv2.rectangle(img, (x1 - 3, y1 - 3), (x2 + 3, y2 + 3), frame_v, -1)
            glass = rng.uniform(25, 75) + 40 * np.linspace(0, 1, x2 - x1)[None, :] * rng.uniform(-1, 1)
            img[y1:y2, x1:x2] = glass + 8 * rng.standard_normal((y2 - y1, x2 - x1))
            if rng.random() < 0.45:  # blinds / curtains
                yb = int(y1 + (y2 - y1) * rng.uniform(0.2, 0.8))
                img[y1:yb, x1:x2] = rng.uniform(120, 220) + 6 * rng.standard_normal((yb - y1, x2 - x1))
            if rng.random() < 0.5:  # mullions
                cv2.line(img, ((x1 + x2) // 2, y1), ((x1 + x2) // 2, y2), frame_v, 2)
            cv2.rectangle(img, (x1 - 5, y2 + 3), (x2 + 5, y2 + 7), frame_v * 0.8 + 30, -1)  # sill
            if rng.random() < 0.3:
                emis[y1:y2, x1:x2] = int(rng.uniform(150, 255))
    # Shop floor: display windows, doors, a sign board with text, posters, graffiti.
    g0 = int((n_floors - 1) * fh)
    x = int(rng.uniform(0, 20))
    while x < S - 40:
        w = int(rng.uniform(40, 110))
        kind = rng.random()
        if kind < 0.45:
            cv2.rectangle(img, (x, g0 + 18), (min(x + w, S - 1), S - 8), rng.uniform(20, 60), -1)
            for _ in range(int(rng.integers(3, 9))):  # goods on display
                cx_, cy_ = int(rng.uniform(x, x + w)), int(rng.uniform(g0 + 25, S - 12))
                cv2.circle(img, (cx_, cy_), int(rng.uniform(2, 7)), rng.uniform(80, 240), -1)
            emis[g0 + 18:S - 8, x:min(x + w, S - 1)] = 200 if rng.random() < 0.6 else 0
        elif kind < 0.7:
            cv2.rectangle(img, (x, g0 + 25), (x + 26, S - 1), rng.uniform(30, 110), -1)  # door
            cv2.rectangle(img, (x + 4, g0 + 30), (x + 22, g0 + 60), rng.uniform(120, 200), 2)
        else:
            ph = int(rng.uniform(18, 40))
            py = int(rng.uniform(g0 + 20, S - ph - 10))
            patch = rng.uniform(40, 230) + 60 * periodic_noise(rng, 64, 8)[: ph, : min(w, 64, S - x)]
            img[py:py + patch.shape[0], x:x + patch.shape[1]] = patch
        x += w + int(rng.uniform(6, 30))
    board_v = rng.uniform(20, 235)
    cv2.rectangle(img, (0, g0 + 2), (S - 1, g0 + 15), board_v, -1)
    cv2.putText(img, _text(rng, 24), (4, g0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 255 - board_v, 1, cv2.LINE_AA)
    for _ in range(int(rng.integers(0, 4))):
        pts = np.cumsum(rng.normal(0, 6, size=(8, 2)), axis=0) + [rng.uniform(0, S), rng.uniform(g0, S - 20)]
        cv2.polylines(img, [pts.astype(np.int32)], False, rng.uniform(0, 255), int(rng.integers(1, 4)), cv2.LINE_AA)
    if rng.random() < 0.5:  # a drain pipe
        xp = int(rng.uniform(0, S))
        cv2.line(img, (xp, 0), (xp, S - 1), frame_v, 3)
    cv2.line(img, (0, S - 1), (S - 1, S - 1), base * 0.6, 6)  # plinth
    return np.clip(img, 0, 255).astype(np.uint8), emis


def _prop(rng: np.random.Generator, tile: int) -> np.ndarray:
    import cv2

    S = TILE
    if tile == T_POLE:
        img = 120 + 10 * fractal(rng, S) + 25 * periodic_noise(rng, S, 128, aniso=0.1)
        for _ in range(30):  # stickers and bands
            x, y = int(rng.uniform(0, S)), int(rng.uniform(0, S))
            cv2.rectangle(img, (x, y), (x + int(rng.uniform(4, 15)), y + int(rng.uniform(4, 20))), rng.uniform(20, 240), -1)
    elif tile == T_BARK:
        img = 75 + 30 * periodic_noise(rng, S, 64, aniso=0.08) + 15 * fractal(rng, S)
    elif tile in (T_LEAF0, T_LEAF0 + 1):
        img = 55 + 15 * fractal(rng, S)
        for _ in range(2500):
            cv2.ellipse(img, (int(rng.uniform(0, S)), int(rng.uniform(0, S))),
                        (int(rng.uniform(3, 10)), int(rng.uniform(2, 6))), rng.uniform(0, 180), 0, 360,
                        rng.uniform(40, 170), -1)
    else:  # a traffic sign face: border, shape and a symbol or number
        img = np.full((S, S), rng.uniform(40, 90), np.float32)
        fg = rng.choice([215.0, 30.0])
        shape = (tile - T_SIGN0) % 3
        if shape == 0:
            cv2.circle(img, (S // 2, S // 2), S // 2 - 10, 230, -1)
            cv2.circle(img, (S // 2, S // 2), S // 2 - 60, 250 - fg * 0.3, -1)
        elif shape == 1:
            cv2.fillPoly(img, [np.array([[S // 2, 15], [S - 15, S - 25], [15, S - 25]], np.int32)], 230)
            cv2.fillPoly(img, [np.array([[S // 2, 90], [S - 80, S - 60], [80, S - 60]], np.int32)], 250 - fg * 0.3)
        else:
            cv2.rectangle(img, (15, 60), (S - 15, S - 60), 230, -1)
            cv2.rectangle(img, (40, 85), (S - 40, S - 85), 40 + fg * 0.3, -1)
        cv2.putText(img, str(int(rng.integers(1, 99))), (S // 2 - 110, S // 2 + 60), cv2.FONT_HERSHEY_DUPLEX,
                    5.0, fg, 14, cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.uint8)


def wrap_strip(levels: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Square periodic images (N, s, s, C) per level -> (strip, xoff) with wrap rows/columns."""
    n, s0 = levels[0].shape[0], levels[0].shape[1]
    widths = [lv.shape[2] + 1 for lv in levels]
    xoff = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int32)
    strip = np.zeros((n * (s0 + 1), sum(widths)) + levels[0].shape[3:], np.uint8)
    for lv, x0 in zip(levels, xoff):
        ts = lv.shape[1]
        padded = np.concatenate([lv, lv[:, :1]], axis=1)
        padded = np.concatenate([padded, padded[:, :, :1]], axis=2)
        strip[: n * (ts + 1), x0:x0 + ts + 1] = padded.reshape((n * (ts + 1), ts + 1) + lv.shape[3:])
    return strip, xoff


def _pyramid_tiles(tiles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tiles (N, S, S, 2) -> the mip strip of the atlas (see Atlas)."""
    import cv2

    levels = [tiles]
    for _ in range(1, LEVELS):
        levels.append(np.stack([cv2.pyrDown(t, borderType=cv2.BORDER_WRAP) for t in levels[-1]]))
    return wrap_strip(levels)


def build_atlas(seed: int) -> Atlas:
    rng = np.random.default_rng([seed, 1])
    tiles = np.zeros((N_TILES, TILE, TILE, 2), np.uint8)
    for i in range(N_FACADE):
        tiles[i, :, :, 0], tiles[i, :, :, 1] = _facade(rng)
    for i in range(N_FACADE, N_TILES):
        tiles[i, :, :, 0] = _prop(rng, i)
    return Atlas(*_pyramid_tiles(tiles))
