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


def test_a_session_without_preset_fits_the_recipe_of_slam_vpr():
    """No preset, no config: slam run builds DeepSeqSLAM as slam vpr does (the recognizer's own
    epochs, i.e. imprinted; the descriptor's defaults, e.g. no whitening of a CNN embedding; the
    same augmented copies), not a second recipe of its own."""
    from loop_closure.deepseqslam import DeepSeqSLAM
    from slam.pipeline.placemodel import deepseqslam_kwargs, position_frame
    from slam.pipeline.recognition import default_augment, default_params
    from slam.pipeline.settings import load_session_config

    cfg = load_session_config(None)
    kw = deepseqslam_kwargs(cfg)
    assert kw["epochs"] is None and cfg.session.mapping.augment_copies is None
    rec = DeepSeqSLAM(ds=cfg.slam.place_recognition.ds, **kw)
    # slam vpr given the session's position input (a session has odometry: positions odometry)
    vpr = DeepSeqSLAM(ds=cfg.slam.place_recognition.ds, position_frame=position_frame(cfg.slam.place_recognition.positions),
                      **default_params("deepseqslam", cfg.slam.descriptor.name))
    assert rec.settings.epochs == vpr.settings.epochs == 0 and rec.settings.imprint
    assert rec.settings.hidden == vpr.settings.hidden == 2048 and rec.settings.whiten == vpr.settings.whiten  # the recipe's state
    assert default_augment(cfg.slam.descriptor.name) == 8  # patchnorm, as slam vpr's default
    onnx = load_session_config(None, {"descriptor": {"name": "onnx:model.onnx"}})
    assert deepseqslam_kwargs(onnx)["whiten_power"] == 0.0  # a CNN embedding is compared as it is
