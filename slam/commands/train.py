"""`slam train --sequence REF`: train DeepSeqSLAM on a reference traversal (checkpoints, resumable).

Under torchrun (``torchrun --nproc-per-node N -m slam.train_entry --sequence REF ...``) every rank
runs this command with DistributedDataParallel; rank 0 writes the outputs.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from slam.commands.common import DataRootOption, console, metrics_table


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train(
        sequence: str = typer.Option(..., "--sequence", "-s", help="Reference sequence name or LOADER:PATH."),
        descriptor: Optional[str] = typer.Option(None, "--descriptor", help="patchnorm | openseqslam | onnx:PATH | torchvision:NAME (default: config)."),
        ds: Optional[int] = typer.Option(None, "--ds", help="Window length in frames (default: config)."),
        epochs: Optional[int] = typer.Option(None, "--epochs", help="Epochs (default: config)."),
        positions: Optional[str] = typer.Option(None, "--positions", help="gt | gps:SIGMA | odometry | none (default: config; never gt)."),
        output: Optional[Path] = typer.Option(None, "--output", "-o", help="Output folder (default: results/<sequence>/train)."),
        device: Optional[str] = typer.Option(None, "--device", help="cpu | cuda (default: config)."),
        resume: bool = typer.Option(False, "--resume", help="Continue from OUTPUT/checkpoints/last.pt."),
        lr: Optional[float] = typer.Option(None, "--lr", help="Adam learning rate (default: config)."),
        batch_size: Optional[int] = typer.Option(None, "--batch-size"),
        seed: Optional[int] = typer.Option(None, "--seed"),
        augment: int = typer.Option(-1, "--augment", help="Augmented copies of the reference images (-1: config param 'augment', else 8 for patchnorm, 0 otherwise)."),
        frames: Optional[int] = typer.Option(None, "--frames", help="Use only the first N frames."),
        param: List[str] = typer.Option([], "--param", "-p", help="DeepSeqSLAM setting KEY=VALUE (repeatable)."),
        config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML config (training, descriptor, place_recognition)."),
        data_root: Optional[Path] = DataRootOption,
        quiet: bool = typer.Option(False, "--quiet", "-q"),
    ) -> None:
        """Train DeepSeqSLAM on one reference traversal; writes model.pt, checkpoints/, train.json."""
        import os

        from slam.commands.common import parse_params
        from slam.config import SlamConfig, load_config
        from slam.train_entry import TrainRequest, train_reference

        cfg = load_config(config) if config else SlamConfig()
        tr, pr = cfg.training, cfg.place_recognition
        params = {**tr.params, **parse_params(param)}
        desc_name = descriptor or cfg.descriptor.name
        default_aug = 8 if desc_name == "patchnorm" else 0  # cheap descriptor: augmented copies pay off
        n_aug = int(params.pop("augment", default_aug)) if augment < 0 else augment
        params.pop("augment", None)
        req = TrainRequest(
            sequence=sequence,
            output=output or Path(cfg.output.root) / sequence.replace(":", "_").replace("/", "_") / "train",
            data_root=None if data_root is None else str(data_root),
            descriptor=desc_name,
            descriptor_params=dict(cfg.descriptor.params),
            ds=ds or pr.ds,
            positions=positions or pr.positions,
            epochs=epochs or tr.epochs or TrainRequest.epochs,  # slam train always runs gradient epochs
            lr=lr or tr.lr,
            batch_size=batch_size or tr.batch_size,
            seed=tr.seed if seed is None else seed,
            device=device or tr.device,
            resume=resume,
            augment=n_aug,
            frames=frames,
            params=params,
        )
        out = train_reference(req)
        if int(os.environ.get("RANK", 0)) == 0:
            rows = [("epochs", out.epochs), ("loss", out.loss), ("train accuracy", out.train_accuracy),
                    ("seconds", out.seconds), ("ranks", out.world_size), ("model", str(out.model_path))]
            if out.ranks_agree is not None:
                rows.append(("ranks agree", out.ranks_agree))
            console(quiet).print(metrics_table(f"DeepSeqSLAM on {sequence} (ds={req.ds}, positions={req.positions})", rows))
