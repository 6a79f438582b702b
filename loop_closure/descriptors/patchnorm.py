"""SeqSLAM-style descriptor: a downsampled grey thumbnail, normalised patch by patch.

Patch normalisation (zero mean, unit standard deviation in each ``patch`` x ``patch`` block)
removes the local brightness and contrast that change with season and time of day; it is what
makes SeqSLAM work across conditions on tiny images.
"""

from __future__ import annotations

import numpy as np


class PatchNorm:
    """images (H, W) or (H, W, 3) uint8 -> (height * width,) float32 patch-normalised thumbnail.

    width, height: thumbnail size (default 64 x 32, Nordland's frame size); patch: side of the
    normalisation blocks in pixels (OpenSeqSLAM: 8); it must divide width and height. Flat patches
    (std 0, e.g. tunnels) become zeros.
    """

    name = "patchnorm"

    def __init__(self, width: int = 64, height: int = 32, patch: int = 8) -> None:
        if width <= 0 or height <= 0 or patch <= 0:
            raise ValueError(f"{self.name}: width, height and patch must be positive; got {width}, {height}, {patch}")
        if width % patch or height % patch:
            raise ValueError(f"{self.name}: patch {patch} must divide the thumbnail size {width}x{height}")
        self.width, self.height, self.patch = int(width), int(height), int(patch)
        self.dim = self.width * self.height

    @property
    def config(self) -> dict:
        """Everything that changes the output (the cache key hashes it)."""
        return {"name": self.name, "width": self.width, "height": self.height, "patch": self.patch}

    def thumbnail(self, image: np.ndarray) -> np.ndarray:
        """Grey thumbnail (height, width) float32 of an image (H, W) or (H, W, 3|4) uint8."""
        import cv2

        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] in (3, 4):
            img = cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY if img.shape[2] == 4 else cv2.COLOR_RGB2GRAY)
        elif img.ndim != 2:
            raise ValueError(f"{self.name}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
        if img.shape != (self.height, self.width):
            # INTER_AREA averages when shrinking (what a downsampled thumbnail should be).
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return img.astype(np.float32)

    def normalise(self, thumb: np.ndarray) -> np.ndarray:
        """Patch-normalise a thumbnail (height, width) -> (height * width,) float32."""
        p = self.patch
        h, w = thumb.shape
        blocks = thumb.reshape(h // p, p, w // p, p).astype(np.float64)
        mean = blocks.mean(axis=(1, 3), keepdims=True)
        std = blocks.std(axis=(1, 3), keepdims=True)
        out = np.divide(blocks - mean, std, out=np.zeros_like(blocks), where=std > 1e-6)
        return out.reshape(h, w).astype(np.float32).ravel()

    def compute(self, image: np.ndarray) -> np.ndarray:
        return self.normalise(self.thumbnail(image))

    def compute_batch(self, images: list[np.ndarray]) -> np.ndarray:
        """A list of images -> (N, dim) float32."""
        return np.stack([self.compute(im) for im in images]) if len(images) else np.zeros((0, self.dim), np.float32)
