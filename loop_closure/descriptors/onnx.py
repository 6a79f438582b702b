"""Any exported descriptor network on ONNX Runtime (``onnx:PATH``), preprocessing from config.

Defaults fit ``../shared/data/models/mobilenet_v1_imagenet_embedding.onnx`` (see its README):
RGB, NCHW, 224 x 224 bilinear, raw 0..255 pixel values (the graph normalises itself).
For an ImageNet-style network trained on 0..1 inputs use e.g. ``scale=1/255,
mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225)``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np

log = logging.getLogger(__name__)

LAYOUTS = ("nchw", "nhwc")
CHANNEL_ORDERS = ("rgb", "bgr")


class OnnxDescriptor:
    """images (H, W) or (H, W, 3) uint8 RGB -> (dim,) float32, L2-normalised by default.

    path: the .onnx file; width, height: network input size (resized, aspect not kept);
    scale, mean, std: x = (pixel * scale - mean) / std per channel; channel_order: rgb | bgr;
    layout: nchw | nhwc; input_name / output_name: default the graph's first; normalize: L2 the
    output; batch_size: images per run; threads: ONNX Runtime intra-op threads (0 = its default).
    """

    def __init__(
        self,
        path: str | Path,
        width: int = 224,
        height: int = 224,
        scale: float = 1.0,
        mean: Sequence[float] = (0.0, 0.0, 0.0),
        std: Sequence[float] = (1.0, 1.0, 1.0),
        channel_order: str = "rgb",
        layout: str = "nchw",
        input_name: str | None = None,
        output_name: str | None = None,
        normalize: bool = True,
        batch_size: int = 32,
        threads: int = 0,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path).expanduser()
        if not self.path.is_file():
            raise FileNotFoundError(f"onnx descriptor: model file not found: {self.path} (expected an exported .onnx network)")
        if layout not in LAYOUTS:
            raise ValueError(f"onnx descriptor: layout must be one of {LAYOUTS}, got {layout!r}")
        if channel_order not in CHANNEL_ORDERS:
            raise ValueError(f"onnx descriptor: channel_order must be one of {CHANNEL_ORDERS}, got {channel_order!r}")
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise ValueError(f"onnx descriptor: mean and std need 3 values (std > 0); got {mean}, {std}")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
        try:
            self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ValueError(f"onnx descriptor: cannot load {self.path}: {exc}") from None
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        self.input_name = input_name or inputs[0].name
        self.output_name = output_name or outputs[0].name
        self.width, self.height = int(width), int(height)
        self.scale = float(scale)
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        self.channel_order, self.layout = channel_order, layout
        self.normalize = bool(normalize)
        self.batch_size = max(1, int(batch_size))
        self.name = f"onnx:{self.path.name}"
        out_shape = next(o.shape for o in outputs if o.name == self.output_name)
        d = out_shape[-1] if out_shape and isinstance(out_shape[-1], int) else None
        self.dim = int(d) if d else int(self.compute(np.zeros((self.height, self.width, 3), np.uint8)).shape[0])

    def _digest(self) -> str:
        """sha256 (16 hex) of the model file, hashed again only when its size or mtime changes. The
        cache key holds the content, not the mtime: a copied or re-mounted model (the same bytes at a
        new mtime) keeps its cached descriptors, and a changed one at the same mtime does not."""
        import hashlib

        st = self.path.stat()
        stamp = (st.st_size, st.st_mtime_ns)
        if getattr(self, "_digest_of", None) != stamp:
            h = hashlib.sha256()
            with open(self.path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            self._digest_of, self._sha256 = stamp, h.hexdigest()[:16]
        return self._sha256

    @property
    def config(self) -> dict:
        return {
            "name": "onnx", "file": str(self.path.resolve()), "sha256": self._digest(),
            "width": self.width, "height": self.height, "scale": self.scale, "mean": self.mean.tolist(),
            "std": self.std.tolist(), "channel_order": self.channel_order, "layout": self.layout,
            "input": self.input_name, "output": self.output_name, "normalize": self.normalize,
        }

    def preprocess(self, image: np.ndarray) -> np.ndarray:
        """One image -> (3, height, width) or (height, width, 3) float32 network input."""
        import cv2

        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)  # grey -> 3 equal channels
        elif img.ndim != 3 or img.shape[2] not in (3, 4):
            raise ValueError(f"onnx descriptor: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
        img = img[:, :, :3]
        if img.shape[:2] != (self.height, self.width):
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        if self.channel_order == "bgr":
            img = img[:, :, ::-1]
        x = (img.astype(np.float32) * self.scale - self.mean) / self.std
        return np.ascontiguousarray(x.transpose(2, 0, 1) if self.layout == "nchw" else x)

    def compute_batch(self, images: list[np.ndarray]) -> np.ndarray:
        """A list of images -> (N, dim) float32."""
        out = []
        for a in range(0, len(images), self.batch_size):
            x = np.stack([self.preprocess(im) for im in images[a : a + self.batch_size]])
            y = np.asarray(self._session.run([self.output_name], {self.input_name: x})[0], np.float32)
            out.append(y.reshape(len(x), -1))
        if not out:
            return np.zeros((0, getattr(self, "dim", 0)), np.float32)
        y = np.concatenate(out)
        if self.normalize:
            y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
        return y

    def compute(self, image: np.ndarray) -> np.ndarray:
        return self.compute_batch([image])[0]
