"""Photometric / geometric image augmentation that mimics season and illumination changes.

Used to build augmented copies of the reference traversal before the descriptor (cheap for
``patchnorm``): gamma, contrast, brightness, blur, a small shift (the camera is never at exactly
the same spot) and sensor noise. The query traversal is never seen in training.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentParams:
    """gamma: range of the gamma exponent (log-uniform); contrast, brightness: ranges of the affine
    change on [0, 1] intensities; blur: max Gaussian sigma (px); shift: max shift (px, x; y is a
    third of it); noise: std of additive noise (grey levels)."""

    gamma: tuple[float, float] = (0.5, 2.0)
    contrast: tuple[float, float] = (0.6, 1.4)
    brightness: tuple[float, float] = (-0.2, 0.2)
    blur: float = 1.2
    shift: int = 3
    noise: float = 6.0


def augment_image(image: np.ndarray, rng: np.random.Generator, p: AugmentParams = AugmentParams()) -> np.ndarray:
    """One random augmentation of an (H, W) or (H, W, 3) uint8 image (same shape, uint8)."""
    import cv2

    image = np.asarray(image)
    gamma = np.exp(rng.uniform(np.log(p.gamma[0]), np.log(p.gamma[1])))
    if image.dtype == np.uint8:
        # gamma, contrast and brightness act per grey level: applied to the 256 levels once and
        # looked up (the same float64 values, bit for bit, as on every pixel; 61 -> 37 ms a
        # 640 x 480 colour frame)
        levels = np.arange(256, dtype=np.float32) / 255.0
        x = (levels ** gamma * rng.uniform(*p.contrast) + rng.uniform(*p.brightness))[image]
    else:
        x = (image.astype(np.float32) / 255.0) ** gamma * rng.uniform(*p.contrast) + rng.uniform(*p.brightness)
    s = rng.uniform(0.0, p.blur)
    if s > 0.3:
        x = cv2.GaussianBlur(x, (0, 0), s)
    dx = int(rng.integers(-p.shift, p.shift + 1))
    dy = int(rng.integers(-(p.shift // 3), p.shift // 3 + 1))
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    x = cv2.warpAffine(x, m, (x.shape[1], x.shape[0]), borderMode=cv2.BORDER_REPLICATE)
    x = x * 255.0 + rng.normal(0.0, p.noise, x.shape)
    return np.clip(x, 0, 255).astype(np.uint8).reshape(image.shape)


def augmented_descriptors(descriptor, images: list[np.ndarray], copies: int, seed: int = 0) -> np.ndarray | None:
    """(copies, N, D) float32 descriptors of ``copies`` random augmentations of every image, for
    ``DeepSeqSLAM.fit(..., augmented=...)``; None when copies is 0. ``descriptor`` has
    ``compute_batch(list of images) -> (N, D)``."""
    if copies <= 0:
        return None
    rng = np.random.default_rng([seed, 7])
    return np.stack([np.asarray(descriptor.compute_batch([augment_image(im, rng) for im in images]), np.float32)
                     for _ in range(copies)])
