"""A map build interrupted by SIGINT in the middle of its frame pass resumes from the saved chunks
and gives the map an uninterrupted build gives: the same descriptors, the same odometry up to the
resume point, and within the odometry's own noise after it (the resumed tracker restarts)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from slam.pipeline.framepass import CHUNK

FRAMES = 2 * CHUNK + 50  # three chunks of the frame pass


def _cfg(path: Path, root: Path) -> Path:
    path.write_text(f"output: {{root: {root}}}\nsession: {{dataset_options: {{frames: {FRAMES}, width: 128, height: 96}}}}\n")
    return path


def _map(cfg: Path) -> subprocess.Popen:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    # SIGINT back to its default in the child: a shell ignores it in background jobs, and the
    # children of such a job inherit that
    return subprocess.Popen([sys.executable, "-m", "slam.cli", "map", "--sequence", "synthetic-day", "--config", str(cfg),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _map_dir(root: Path) -> Path:
    (d,) = list((root / "maps" / "synthetic-day").iterdir())
    return d


@pytest.mark.timeout(900)
def test_interrupted_map_build_resumes_and_equals_an_uninterrupted_one(tmp_path):
    whole = _map(_cfg(tmp_path / "a.yaml", tmp_path / "a"))
    cfg_b = _cfg(tmp_path / "b.yaml", tmp_path / "b")
    p = _map(cfg_b)
    # SIGINT once the first chunk of the frame pass is on disk (the pass is then mid-way)
    deadline = time.time() + 600
    while time.time() < deadline and p.poll() is None:
        if list((tmp_path / "b").glob("maps/*/*/frames/*/chunk_*.npz")):
            break
        time.sleep(0.2)
    assert p.poll() is None, "the build finished before it could be interrupted"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err and len(err.strip().splitlines()) == 1, err
    d = _map_dir(tmp_path / "b")
    assert not (d / "stages" / "frames.json").exists()  # the pass did not finish...
    kept = sorted(d.glob("frames/*/chunk_*.npz"))
    assert 1 <= len(kept) < 3  # ... and its finished chunks are kept
    r = _map(cfg_b)
    out, err = r.communicate(timeout=900)
    assert r.returncode == 0, err
    _, err = whole.communicate(timeout=900)
    assert whole.returncode == 0, err
    a, b = _map_dir(tmp_path / "a"), _map_dir(tmp_path / "b")
    # descriptors and thumbnails of every frame are the same; so is the odometry, except around
    # the resume point (the resumed tracker starts a keyframe on the frame before it)
    for name in ("descriptors.npy", "thumbnails.npy"):
        np.testing.assert_array_equal(np.load(a / name), np.load(b / name), err_msg=name)
    za, zb = np.load(a / "odometry.npz"), np.load(b / "odometry.npz")
    dt = np.linalg.norm(za["rel"][:, :3, 3] - zb["rel"][:, :3, 3], axis=1)
    resumed_at = len(kept) * CHUNK
    assert (dt[:resumed_at] < 1e-12).all()  # the chunks kept from the interrupted run
    assert np.array_equal(za["ok"], zb["ok"])
    assert dt.max() < 0.5  # metres per step, where the restarted keyframe differs (measured 0.33 at 128x96)
    assert (dt > 1e-6).sum() <= CHUNK  # ... until the trackers agree again (measured: 44 steps)
    pa, pb = np.load(a / "graph_poses.npy"), np.load(b / "graph_poses.npy")
    assert np.linalg.norm(pa[:, :3, 3] - pb[:, :3, 3], axis=1).max() < 1.5
    assert (b / "session_map.json").exists() and not (b / "frames").exists()
