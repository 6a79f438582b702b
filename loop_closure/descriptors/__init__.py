"""Global image descriptors behind one interface, and their on-disk cache.

``create_descriptor(spec, **params)``: ``patchnorm`` (SeqSLAM thumbnails), ``openseqslam`` (the
same thumbnails rounded and stored as OpenSeqSLAM / pySeqSLAM do: to reproduce the original
codes), ``onnx:PATH`` (any exported network on ONNX Runtime), ``torchvision:NAME`` (optional
extra). Every descriptor has ``name``, ``dim``, ``config`` (the parameters that change its output), ``compute(image)`` and
``compute_batch(images) -> (N, dim) float32``. NetVLAD pooling is in
``loop_closure.descriptors.netvlad`` (torch). Heavy libraries load only when a descriptor is made.
"""

from __future__ import annotations

from loop_closure.descriptors.cache import compute_descriptors

DESCRIPTOR_SPECS = ("patchnorm", "openseqslam", "onnx:PATH", "torchvision:NAME")


def create_descriptor(spec: str, **params):
    """Build a descriptor from its spec string; unknown specs and parameters are ValueErrors."""
    kind, _, arg = spec.partition(":")
    try:
        if kind == "patchnorm" and not arg:
            from loop_closure.descriptors.patchnorm import PatchNorm

            return PatchNorm(**params)
        if kind == "openseqslam" and not arg:
            from loop_closure.descriptors.openseqslam import OpenSeqSLAMPatchNorm

            return OpenSeqSLAMPatchNorm(**params)
        if kind == "onnx" and arg:
            from loop_closure.descriptors.onnx import OnnxDescriptor

            return OnnxDescriptor(arg, **params)
        if kind == "torchvision" and arg:
            from loop_closure.descriptors.torchvision import TorchvisionDescriptor

            return TorchvisionDescriptor(arg, **params)
    except TypeError as exc:  # an unknown keyword parameter
        raise ValueError(f"descriptor {spec!r}: {exc}") from None
    raise ValueError(f"unknown descriptor {spec!r}; use one of {', '.join(DESCRIPTOR_SPECS)}")


__all__ = ["DESCRIPTOR_SPECS", "compute_descriptors", "create_descriptor"]
