"""ImageNet backbones from torchvision (``torchvision:NAME``), an optional extra.

torchvision does not run beside the pinned CPU torch here (see DESIGN.md); this module works
where it imports and says so clearly where it does not. Export the network to ONNX and use
``onnx:PATH`` to run it without torchvision.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class TorchvisionDescriptor:
    """images (H, W[, 3]) uint8 RGB -> (dim,) float32: global-average-pooled backbone features.

    name: a torchvision.models builder (resnet18, resnet50, vgg16, mobilenet_v3_large ...);
    weights: torchvision weights name ("DEFAULT", "IMAGENET1K_V1") or None for random;
    size: input side in pixels; normalize: L2 the output; device: torch device.
    """

    def __init__(self, name: str, weights: str | None = "DEFAULT", size: int = 224, normalize: bool = True,
                 device: str = "cpu", batch_size: int = 32) -> None:
        import importlib.util

        try:
            if importlib.util.find_spec("torchvision") is None:  # fail fast, before importing torch
                raise ImportError("No module named 'torchvision'")
            import torch
            import torchvision
        except Exception as exc:  # ImportError, or torchvision's own op-loading RuntimeError
            raise ImportError(
                f"torchvision:{name} needs torchvision, which does not import here ({type(exc).__name__}: {exc}); "
                "install a torch/torchvision pair that matches, or export the network to ONNX and use onnx:PATH"
            ) from None
        try:
            builder = torchvision.models.get_model_builder(name)
        except ValueError:
            raise ValueError(f"torchvision: unknown model {name!r}; see torchvision.models.list_models()") from None
        net = builder(weights=weights)
        # Drop the classifier: keep the convolutional trunk, pool globally.
        trunk = getattr(net, "features", None)
        if trunk is None:
            trunk = torch.nn.Sequential(*list(net.children())[:-2])
        self._net = torch.nn.Sequential(trunk, torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten()).eval().to(device)
        self._torch, self.device = torch, device
        self.model, self.weights, self.size = name, weights, int(size)
        self.normalize, self.batch_size = bool(normalize), max(1, int(batch_size))
        self.name = f"torchvision:{name}"
        self.dim = int(self.compute(np.zeros((self.size, self.size, 3), np.uint8)).shape[0])

    @property
    def config(self) -> dict:
        return {"name": "torchvision", "model": self.model, "weights": self.weights, "size": self.size,
                "normalize": self.normalize}

    def compute_batch(self, images: list[np.ndarray]) -> np.ndarray:
        import cv2

        torch = self._torch
        mean = np.asarray(IMAGENET_MEAN, np.float32)
        std = np.asarray(IMAGENET_STD, np.float32)
        out = []
        for a in range(0, len(images), self.batch_size):
            xs = []
            for im in images[a : a + self.batch_size]:
                im = np.asarray(im)
                if im.ndim == 2:
                    im = np.repeat(im[:, :, None], 3, axis=2)
                im = cv2.resize(im[:, :, :3], (self.size, self.size), interpolation=cv2.INTER_LINEAR)
                xs.append(((im.astype(np.float32) / 255.0 - mean) / std).transpose(2, 0, 1))
            with torch.no_grad():
                y = self._net(torch.from_numpy(np.stack(xs)).to(self.device)).cpu().numpy()
            out.append(y.astype(np.float32))
        y = np.concatenate(out) if out else np.zeros((0, getattr(self, "dim", 0)), np.float32)
        if self.normalize and len(y):
            y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
        return y

    def compute(self, image: np.ndarray) -> np.ndarray:
        return self.compute_batch([image])[0]
