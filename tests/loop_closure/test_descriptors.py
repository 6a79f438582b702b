"""Descriptors: patch-normalised values, the registry, the on-disk cache, ONNX, NetVLAD."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from conftest import shared_path  # noqa: E402

from loop_closure.descriptors import compute_descriptors, create_descriptor  # noqa: E402
from loop_closure.descriptors.cache import cache_dir_for  # noqa: E402


def test_patchnorm_zero_mean_unit_std_per_patch(rng):
    img = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    d = create_descriptor("patchnorm", width=64, height=32, patch=8)
    x = d.compute(img)
    assert x.shape == (2048,) and x.dtype == np.float32 and d.dim == 2048
    blocks = x.reshape(4, 8, 8, 8)
    np.testing.assert_allclose(blocks.mean(axis=(1, 3)), 0.0, atol=1e-5)
    np.testing.assert_allclose(blocks.std(axis=(1, 3)), 1.0, atol=1e-4)
    # Invariant to brightness and contrast changes patch by patch (what it is for).
    grey = d.thumbnail(img)
    np.testing.assert_allclose(d.normalise(3.0 * grey + 40.0), x, atol=1e-4)
    flat = d.compute(np.full((32, 64), 7, np.uint8))
    assert np.all(flat == 0.0)  # a flat patch (tunnel) gives zeros, not NaN


def test_patchnorm_rejects_bad_sizes():
    with pytest.raises(ValueError, match="divide"):
        create_descriptor("patchnorm", width=60, height=32, patch=8)
    with pytest.raises(ValueError, match="unknown descriptor"):
        create_descriptor("sift")
    with pytest.raises(ValueError, match="patchnorm"):
        create_descriptor("patchnorm", colour=True)


def test_openseqslam_descriptor_is_the_reproduction_preprocessing(rng, tmp_path):
    from loop_closure.descriptors.openseqslam import openseqslam_patchnorm, pyseqslam_grey
    from loop_closure.seqslam import openseqslam_patchnorm as from_seqslam

    assert from_seqslam is openseqslam_patchnorm  # one implementation
    imgs = rng.integers(0, 256, (3, 32, 64, 3), dtype=np.uint8)
    imgs[0, :8, :8] = 0  # a flat patch (tunnel): -127 as the original's uint8 NaN cast leaves it
    d = create_descriptor("openseqslam", width=64, height=32, patch=8)
    assert d.name == "openseqslam" and d.dim == 2048
    x = d.compute_batch(list(imgs))
    assert x.dtype == np.float32 and x.shape == (3, 2048)
    np.testing.assert_array_equal(x, openseqslam_patchnorm(imgs))
    np.testing.assert_array_equal(d.compute(imgs[1]), x[1])
    np.testing.assert_array_equal(d.compute(pyseqslam_grey(imgs[2])), x[2])  # float grey in, same out
    assert np.all(x[0].reshape(32, 64)[:8, :8] == -127) and np.all(x == np.round(x))
    assert d.compute(imgs[0].repeat(2, 0).repeat(2, 1)).shape == (2048,)  # larger frames are shrunk
    # Not the same numbers as patchnorm, so never the same cache entry.
    pn = create_descriptor("patchnorm", width=64, height=32, patch=8)
    assert not np.allclose(pn.compute(imgs[1]), x[1], atol=0.1)
    assert cache_dir_for(tmp_path, "seq", 3, d) != cache_dir_for(tmp_path, "seq", 3, pn)
    y = compute_descriptors(d, list(imgs).__getitem__, 3, tmp_path, "seq")
    np.testing.assert_array_equal(y, x)
    assert json.loads((cache_dir_for(tmp_path, "seq", 3, d) / "meta.json").read_text())["descriptor"]["name"] == "openseqslam"
    with pytest.raises(ValueError, match="openseqslam: patch 5 must divide"):
        create_descriptor("openseqslam", patch=5)


class _Counting:
    """Wraps a descriptor and counts the images it computes."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0
        self.name, self.dim = inner.name, inner.dim

    @property
    def config(self):
        return self.inner.config

    def compute_batch(self, images):
        self.calls += len(images)
        return self.inner.compute_batch(images)


def test_cache_round_trip_resume_and_invalidation(tmp_path, rng):
    images = [rng.integers(0, 256, (32, 64), dtype=np.uint8) for _ in range(25)]
    d = _Counting(create_descriptor("patchnorm"))
    x = compute_descriptors(d, images.__getitem__, 25, tmp_path, "nordland:/data/summer", chunk=10)
    assert d.calls == 25 and x.shape == (25, 2048)
    folder = cache_dir_for(tmp_path, "nordland:/data/summer", 25, d)
    assert (folder / "descriptors.npy").exists() and not list(folder.glob("chunk_*"))
    assert json.loads((folder / "meta.json").read_text())["descriptor"]["patch"] == 8
    y = compute_descriptors(d, images.__getitem__, 25, tmp_path, "nordland:/data/summer", chunk=10)
    assert d.calls == 25  # read back, nothing recomputed
    np.testing.assert_array_equal(x, y)
    # Another parameter -> another key -> recomputed.
    d4 = _Counting(create_descriptor("patchnorm", patch=4))
    z = compute_descriptors(d4, images.__getitem__, 25, tmp_path, "nordland:/data/summer", chunk=10)
    assert d4.calls == 25 and not np.allclose(z, x)
    # Another dataset -> recomputed too.
    compute_descriptors(d, images.__getitem__, 25, tmp_path, "nordland:/data/winter", chunk=10)
    assert d.calls == 50


class _Stop(Exception):
    pass


def test_cache_resumes_from_whole_chunks(tmp_path, rng):
    images = [rng.integers(0, 256, (32, 64), dtype=np.uint8) for _ in range(30)]
    d = _Counting(create_descriptor("patchnorm"))

    interrupted: list[int] = []

    def flaky(i):
        if i == 25 and not interrupted:
            interrupted.append(i)
            raise _Stop  # the run is stopped in the third chunk
        return images[i]

    with pytest.raises(_Stop):
        compute_descriptors(d, flaky, 30, tmp_path, "seq", chunk=10)
    assert d.calls == 20
    x = compute_descriptors(d, flaky, 30, tmp_path, "seq", chunk=10)
    assert d.calls == 30  # only the missing chunk
    np.testing.assert_allclose(x, create_descriptor("patchnorm").compute_batch(images), atol=1e-6)


def test_onnx_mobilenet_matches_manual_preprocessing(rng):
    model = shared_path("models", "mobilenet_v1_imagenet_embedding.onnx")
    d = create_descriptor(f"onnx:{model}", threads=1)
    assert d.dim == 1024
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    x = d.compute_batch([img, img[:, ::-1]])
    assert x.shape == (2, 1024)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    import cv2
    import onnxruntime as ort

    ref_in = cv2.resize(img, (224, 224), interpolation=cv2.INTER_LINEAR).astype(np.float32).transpose(2, 0, 1)[None]
    raw = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"]).run(None, {"image": ref_in})[0][0]
    np.testing.assert_allclose(x[0], raw / np.linalg.norm(raw), atol=1e-5)
    assert d.compute(img[:, :, 0]).shape == (1024,)  # grey input works


def test_onnx_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="model file not found"):
        create_descriptor(f"onnx:{tmp_path / 'nope.onnx'}")
    model = shared_path("models", "mobilenet_v1_imagenet_embedding.onnx")
    with pytest.raises(ValueError, match="layout"):
        create_descriptor(f"onnx:{model}", layout="chw")


def test_torchvision_is_a_clear_optional_extra():
    try:
        import torchvision  # noqa: F401
    except Exception:
        with pytest.raises(ImportError, match="onnx:PATH"):
            create_descriptor("torchvision:resnet18", weights=None)
    else:
        d = create_descriptor("torchvision:resnet18", weights=None, size=64)
        assert d.compute(np.zeros((64, 64, 3), np.uint8)).shape == (d.dim,)


def test_netvlad_pooling():
    torch = pytest.importorskip("torch")
    from loop_closure.descriptors.netvlad import NetVLAD

    torch.manual_seed(0)
    layer = NetVLAD(clusters=4, dim=8)
    layer.init_from_features(np.random.default_rng(0).normal(size=(300, 8)))
    x = torch.randn(3, 8, 5, 6)
    y = layer(x)
    assert y.shape == (3, 32)
    np.testing.assert_allclose(y.norm(dim=1).detach().numpy(), 1.0, atol=1e-5)
    # Orderless pooling: shuffling the spatial positions changes nothing.
    perm = torch.randperm(30)
    xs = x.reshape(3, 8, 30)[:, :, perm].reshape(3, 8, 5, 6)
    np.testing.assert_allclose(layer(xs).detach().numpy(), y.detach().numpy(), atol=1e-5)
    # Intra-normalisation: each cluster's block has unit norm before the final L2 (here 1/sqrt(K)).
    blocks = y.detach().reshape(3, 4, 8).norm(dim=2).numpy()
    np.testing.assert_allclose(blocks, 0.5, atol=1e-5)
    with pytest.raises(ValueError, match="expects"):
        layer(torch.randn(1, 7, 2, 2))


def test_netvlad_loads_user_weights(tmp_path):
    torch = pytest.importorskip("torch")
    from loop_closure.descriptors.netvlad import NetVLAD

    a = NetVLAD(4, 8)
    torch.save({f"pool.{k}": v for k, v in a.state_dict().items()}, tmp_path / "w.pt")
    b = NetVLAD.from_checkpoint(tmp_path / "w.pt", 4, 8, key="pool")
    x = torch.randn(2, 8, 3, 3)
    np.testing.assert_allclose(b(x).detach().numpy(), a(x).detach().numpy(), atol=1e-6)
    torch.save({"other": torch.zeros(1)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="missing"):
        NetVLAD.from_checkpoint(tmp_path / "bad.pt", 4, 8)


def test_onnx_cache_key_is_the_models_content_not_its_mtime(tmp_path):
    """A re-mounted or copied model (the same bytes at a new mtime) keeps its cached descriptors;
    changed bytes at the same mtime do not."""
    import os
    import shutil

    src = shared_path("models", "mobilenet_v1_imagenet_embedding.onnx")
    model = tmp_path / "m.onnx"
    shutil.copyfile(src, model)
    d = create_descriptor(f"onnx:{model}", threads=1)
    before = d.config
    os.utime(model, (1_000_000_000, 1_000_000_000))  # touched: same bytes
    assert d.config == before and create_descriptor(f"onnx:{model}", threads=1).config == before
    st = model.stat()
    with open(model, "r+b") as f:  # one byte of the file changed, size and mtime restored
        f.seek(st.st_size - 1)
        last = f.read(1)
        f.seek(st.st_size - 1)
        f.write(bytes([last[0] ^ 1]))
    os.utime(model, ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    assert d.config["sha256"] != before["sha256"]
