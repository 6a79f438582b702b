"""DeepSeqSLAM checkpoints are keyed by the network's definition, so resumes never mix networks."""

from pathlib import Path

import numpy as np

from slam.pipeline.placemodel import checkpoint_dir


def test_checkpoint_key_resumes_same_config_and_separates_changed_ones(tmp_path: Path):
    d = np.zeros((100, 64), np.float32)
    kw = {"epochs": 3, "hidden": 512}
    a = checkpoint_dir(tmp_path, 10, kw, d)
    assert a == checkpoint_dir(tmp_path, 10, dict(kw), d)  # an interrupted identical run resumes
    assert a.parent == tmp_path / "checkpoints"
    others = {
        checkpoint_dir(tmp_path, 2, kw, d),
        checkpoint_dir(tmp_path, 10, {**kw, "hidden": 128}, d),
        checkpoint_dir(tmp_path, 10, kw, np.zeros((120, 64), np.float32)),
    }
    assert a not in others and len(others) == 3
