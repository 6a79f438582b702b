"""OpenSeqSLAM / pySeqSLAM's own preprocessing, as a descriptor (``openseqslam``) for reproductions.

The original codes store each patch-normalised thumbnail as uint8 ``127 + round(z)``: z-scores
rounded to integers, and a flat patch (0 / 0 = NaN, e.g. a tunnel or saturated sky) cast to 0,
i.e. -127 here. Those flat patches then differ from every normal frame; the published numbers on
Nordland come from exactly this. ``patchnorm`` (float z-scores, flat patches 0) is the better
descriptor; this one exists to reproduce the originals.
"""

from __future__ import annotations

import numpy as np

from loop_closure.descriptors.patchnorm import PatchNorm

# pySeqSLAM's rgb2gray weights (float result, not rounded).
GREY_WEIGHTS = (0.2989, 0.5870, 0.1140)


def pyseqslam_grey(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) RGB -> (...) float64 grey with pySeqSLAM's weights."""
    x = np.asarray(rgb, dtype=np.float64)
    return GREY_WEIGHTS[0] * x[..., 0] + GREY_WEIGHTS[1] * x[..., 1] + GREY_WEIGHTS[2] * x[..., 2]


def openseqslam_patchnorm(images: np.ndarray, patch: int = 8) -> np.ndarray:
    """OpenSeqSLAM / pySeqSLAM preprocessing of thumbnails -> (N, H*W) float32 descriptors.

    images: (N, H, W) grey or (N, H, W, 3) RGB, already at the thumbnail size (Nordland: 32 x 64).
    As pySeqSLAM: grey = 0.2989 R + 0.5870 G + 0.1140 B (float, not rounded), each patch's
    z-scores (sample std) rounded to integers, as its uint8 images store 127 + round(z); a flat
    patch divides 0 by 0 and the NaN is stored as 0, i.e. -127 here (returned minus 127).
    Same numbers as the original up to the layout inside a patch (which no method sees: they
    compare pixel by pixel).
    """
    x = np.asarray(images, dtype=np.float64)
    if x.ndim == 4 and x.shape[3] == 3:
        x = pyseqslam_grey(x)
    if x.ndim != 3 or x.shape[1] % patch or x.shape[2] % patch:
        raise ValueError(f"openseqslam_patchnorm: need (N, H, W[, 3]) images with H, W multiples of {patch}; got {x.shape}")
    n, h, w = x.shape
    ph, pw = h // patch, w // patch
    # Each patch as one contiguous row of patch*patch values in column-major order (the original's
    # flatten), reduced by numpy like its per-patch np.mean / np.std: a flat patch gives exactly
    # 0/0 (NaN) only when numpy's sum of its identical values is exact, else z = +-0.99 -> +-1.
    b = np.ascontiguousarray(x.reshape(n, ph, patch, pw, patch).transpose(0, 1, 3, 4, 2)).reshape(n, ph * pw, -1)
    mean = np.mean(b, axis=2, keepdims=True)
    std = np.std(b, axis=2, ddof=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.round((b - mean) / std)
    z[~np.isfinite(z)] = -127.0
    z = z.reshape(n, ph, pw, patch, patch).transpose(0, 1, 4, 2, 3)  # back to image layout
    return np.ascontiguousarray(z).reshape(n, h * w).astype(np.float32)


class OpenSeqSLAMPatchNorm(PatchNorm):
    """images (H, W) or (H, W, 3|4) uint8 RGB -> (height * width,) float32, as pySeqSLAM computes it.

    width, height, patch: as ``patchnorm`` (default 64 x 32, patch 8). Colour images are greyed
    with pySeqSLAM's float weights before resizing (``patchnorm`` uses OpenCV's rounded grey);
    images of another size are shrunk with INTER_AREA on the float grey (the originals ran on
    Nordland's 64 x 32 frames, which need no resizing). Values: rounded z-scores, flat patches -127.
    """

    name = "openseqslam"

    def thumbnail(self, image: np.ndarray) -> np.ndarray:
        """Grey thumbnail (height, width) float64 of an image (H, W) or (H, W, 3|4)."""
        import cv2

        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] in (3, 4):
            img = pyseqslam_grey(img[:, :, :3])
        elif img.ndim != 2:
            raise ValueError(f"{self.name}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
        img = img.astype(np.float64)
        if img.shape != (self.height, self.width):
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return img

    def normalise(self, thumb: np.ndarray) -> np.ndarray:
        """Thumbnail (height, width) -> (height * width,) float32 (see ``openseqslam_patchnorm``)."""
        return openseqslam_patchnorm(np.asarray(thumb)[None], self.patch)[0]

    def compute_batch(self, images: list[np.ndarray]) -> np.ndarray:
        """A list of images -> (N, dim) float32 (one vectorised normalisation for the batch)."""
        if not len(images):
            return np.zeros((0, self.dim), np.float32)
        return openseqslam_patchnorm(np.stack([self.thumbnail(im) for im in images]), self.patch)
