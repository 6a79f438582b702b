"""Train DeepSeqSLAM on a reference traversal (the library behind ``slam train``).

Also the torchrun entry point: ``torchrun --nproc-per-node 2 -m slam.train_entry --sequence REF
...`` (or ``python -m torch.distributed.run ...``) runs the same command on every rank with
DistributedDataParallel (gloo on CPU, nccl on GPU). Rank 0 writes the outputs:
``OUTPUT/model.pt``, ``OUTPUT/checkpoints/{epoch_NNN,last}.pt``, ``OUTPUT/train.json``.
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from slam.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class TrainRequest:
    """What to train. ``params``: extra DeepSeqSLAM settings (label_sigma, whiten, ...);
    ``augment``: number of augmented copies of the reference images (0 = none); ``frames``:
    use only the first N frames (None = all)."""

    sequence: str
    output: Path
    data_root: str | None = None
    descriptor: str = "patchnorm"
    descriptor_params: dict[str, Any] = field(default_factory=dict)
    ds: int = 10
    positions: str = "odometry"
    epochs: int = 30
    lr: float = 1e-3
    batch_size: int = 64
    seed: int = 0
    device: str = "cpu"
    resume: bool = False
    augment: int = 0
    frames: int | None = None
    cache_dir: str | None = None
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrainOutcome:
    model_path: Path
    epochs: int
    loss: float
    train_accuracy: float
    seconds: float
    world_size: int
    ranks_agree: bool | None  # under DDP: every rank ended with the same weights


def _check_device(device: str) -> None:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {device}: no CUDA device is available to torch here; use --device cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        raise ConfigError(f"--device {device!r}: use cpu or cuda")


def reference_inputs(req: TrainRequest):
    """(dataset, descriptors (N, D), PositionInput, augmented (A, N, D) | None) of the reference."""
    from slam.datasets.registry import open_sequence
    from slam.positions import make_positions
    from slam.vpr_run import VprOptions, reference_augmentation, traversal_descriptors

    ds = open_sequence(req.sequence, req.data_root)
    n = len(ds) if req.frames is None else min(int(req.frames), len(ds))
    opts = VprOptions(reference=req.sequence, query=req.sequence, method="deepseqslam", ds=req.ds,
                      descriptor=req.descriptor, descriptor_params=req.descriptor_params, data_root=req.data_root,
                      cache_dir=req.cache_dir)
    desc = traversal_descriptors(ds, req.sequence, opts, n)
    pos = make_positions(req.positions, ds, seed=req.seed) if req.positions != "none" else make_positions("none")
    if pos.positions is not None:
        pos = type(pos)(pos.mode, pos.positions[:n], pos.frame, pos.sigma)
    aug = reference_augmentation(ds, req.descriptor, req.descriptor_params, n, req.augment, req.seed)
    return ds, desc, pos, aug


def _weights_agree(net) -> bool | None:
    """All-gather a checksum of the weights across ranks (None outside DDP)."""
    import torch
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()):
        return None
    flat = torch.cat([p.detach().reshape(-1).double().cpu() for p in net.parameters()])
    mine = torch.tensor([flat.sum().item(), (flat * torch.arange(len(flat), dtype=torch.float64)).sum().item()])
    dev = next(net.parameters()).device
    mine = mine.to(dev)
    out = [torch.zeros_like(mine) for _ in range(dist.get_world_size())]
    dist.all_gather(out, mine)
    return all(torch.allclose(o, out[0], rtol=0, atol=1e-9 * float(abs(out[0]).max() + 1)) for o in out)


def train_reference(req: TrainRequest) -> TrainOutcome:
    """Train on ``req.sequence``; rank 0 writes model.pt, checkpoints/ and train.json to ``req.output``."""
    from loop_closure.deepseqslam import DeepSeqSLAM
    from slam.fileio import atomic_write_json

    _check_device(req.device)
    if req.ds < 1 or req.epochs < 1:
        raise ConfigError(f"--ds and --epochs must be >= 1 (got {req.ds}, {req.epochs})")
    _, desc, pos, aug = reference_inputs(req)
    model = DeepSeqSLAM(ds=req.ds, epochs=req.epochs, lr=req.lr, batch_size=req.batch_size, seed=req.seed,
                        device=req.device, position_frame=pos.frame, checkpoint_dir=req.output / "checkpoints",
                        resume=req.resume, **req.params)
    res = model.fit(desc, pos.positions, aug)
    agree = _weights_agree(model.net)
    rank = int(os.environ.get("RANK", 0))
    world = int(os.environ.get("WORLD_SIZE", 1))
    path = req.output / "model.pt"
    if rank == 0:
        model.save(path)
        summary = {"model": str(path), "epochs": res.epochs, "loss": res.loss, "train_accuracy": res.train_accuracy,
                   "train_seconds": res.seconds, "history": res.history, "world_size": world, "ranks_agree": agree,
                   "places": int(desc.shape[0]), "positions": pos.label, "request": _jsonable(asdict(req))}
        atomic_write_json(req.output / "train.json", summary)
    return TrainOutcome(path, res.epochs, res.loss, res.train_accuracy, res.seconds, world, agree)


def _jsonable(d: dict) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


def main(argv: list[str] | None = None) -> int:
    """torchrun entry: the ``slam train`` command on this rank."""
    from slam.cli import main as cli_main

    return cli_main(["train", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
