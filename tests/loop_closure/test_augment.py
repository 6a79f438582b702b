"""loop_closure.deepseqslam.augment: the per-grey-level lookup is the per-pixel formula, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from loop_closure.deepseqslam.augment import AugmentParams, augment_image, augmented_descriptors  # noqa: E402


def _per_pixel(image: np.ndarray, rng: np.random.Generator, p: AugmentParams = AugmentParams()) -> np.ndarray:
    """The augmentation written out on every pixel (the release before the lookup table)."""
    x = np.asarray(image).astype(np.float32) / 255.0
    x = x ** np.exp(rng.uniform(np.log(p.gamma[0]), np.log(p.gamma[1])))
    x = x * rng.uniform(*p.contrast) + rng.uniform(*p.brightness)
    s = rng.uniform(0.0, p.blur)
    if s > 0.3:
        x = cv2.GaussianBlur(x, (0, 0), s)
    dx = int(rng.integers(-p.shift, p.shift + 1))
    dy = int(rng.integers(-(p.shift // 3), p.shift // 3 + 1))
    x = cv2.warpAffine(x, np.float32([[1, 0, dx], [0, 1, dy]]), (x.shape[1], x.shape[0]), borderMode=cv2.BORDER_REPLICATE)
    x = x * 255.0 + rng.normal(0.0, p.noise, x.shape)
    return np.clip(x, 0, 255).astype(np.uint8).reshape(np.shape(image))


@pytest.mark.parametrize("shape", [(48, 64), (48, 64, 3)])
def test_the_lookup_table_gives_the_per_pixel_result(shape):
    image = (np.random.default_rng(3).random(shape) * 255).astype(np.uint8)
    for seed in range(12):  # blur on and off, every shift
        a = augment_image(image, np.random.default_rng(seed))
        b = _per_pixel(image, np.random.default_rng(seed))
        assert a.dtype == np.uint8 and a.shape == image.shape
        assert np.array_equal(a, b), seed
    assert not np.array_equal(augment_image(image, np.random.default_rng(0)), image)  # it changes the image


def test_augmented_descriptors_are_seeded_and_shaped():
    images = [(np.random.default_rng(i).random((24, 32)) * 255).astype(np.uint8) for i in range(5)]

    class Mean:
        def compute_batch(self, ims):
            return np.array([[im.mean(), im.std()] for im in ims])

    a = augmented_descriptors(Mean(), images, 3, seed=1)
    assert a.shape == (3, 5, 2) and a.dtype == np.float32
    assert np.array_equal(a, augmented_descriptors(Mean(), images, 3, seed=1))
    assert not np.array_equal(a, augmented_descriptors(Mean(), images, 3, seed=2))
    assert augmented_descriptors(Mean(), images, 0) is None
