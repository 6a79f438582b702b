"""`slam train` under torchrun with 2 CPU processes (gloo): completes, ranks agree, resumes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")


def _traversal(folder, n: int = 16) -> None:
    import cv2

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (32, 96), dtype=np.uint8)
    for i in range(n):  # a panning view: neighbouring frames overlap, as along a route
        cv2.imwrite(str(folder / f"images-{10 * (i + 1):05d}.png"), np.dstack([base[:, 2 * i:2 * i + 64]] * 3))


def _torchrun(tmp_path, out, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "SLAM_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1", "SLAM_DDP_BACKEND": "gloo"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "slam.train_entry", "--sequence", f"nordland:{tmp_path / 'trav'}", "--positions", "none",
           "--ds", "2", "--batch-size", "4", "--output", str(out), "--device", "cpu",
           "--param", "hidden=32", "--param", "whiten=null", "--lr", "0.01", "--quiet", *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)


@pytest.mark.slow
def test_ddp_two_cpu_processes_agree_and_resume(tmp_path):
    _traversal(tmp_path / "trav")
    out = tmp_path / "out"
    r = _torchrun(tmp_path, out, "--epochs", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads((out / "train.json").read_text())
    assert info["world_size"] == 2 and info["ranks_agree"] is True
    assert info["epochs"] == 2 and len(info["history"]) == 2 and info["places"] == 16
    assert (out / "model.pt").exists() and (out / "checkpoints" / "epoch_002.pt").exists()
    r = _torchrun(tmp_path, out, "--epochs", "3", "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    info2 = json.loads((out / "train.json").read_text())
    assert info2["epochs"] == 3 and info2["history"][:2] == info["history"] and info2["ranks_agree"] is True

    from loop_closure.deepseqslam import DeepSeqSLAM

    m = DeepSeqSLAM.load(out / "model.pt")
    assert m.places == 16 and m.ds == 2


def test_slam_train_single_process_writes_model_and_checkpoints(tmp_path, monkeypatch):
    from slam.cli import main

    _traversal(tmp_path / "trav", 12)
    monkeypatch.setenv("SLAM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "out"
    args = ["train", "--sequence", f"nordland:{tmp_path / 'trav'}", "--positions", "none", "--ds", "2", "--epochs", "2",
            "--batch-size", "4", "--output", str(out), "--param", "hidden=16", "--param", "whiten=null", "--quiet"]
    assert main(args) == 0
    info = json.loads((out / "train.json").read_text())
    assert info["world_size"] == 1 and info["ranks_agree"] is None and info["epochs"] == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["epoch_001.pt", "epoch_002.pt", "last.pt"]
    assert main(args[:-1] + ["--device", "cuda:7", "--quiet"]) == 1  # no such device here: one-line error
    assert main(["train", "--sequence", f"nordland:{tmp_path / 'trav'}", "--positions", "gps:x", "--quiet"]) == 1
