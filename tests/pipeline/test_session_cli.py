"""CLI behaviour of `slam map` / `slam run` that needs no heavy run."""

import pytest

from slam.cli import main
from slam.errors import ConfigError
from slam.pipeline import reference_for
from slam.pipeline.settings import load_session_config


def test_missing_robotcar_names_folder_and_source(tmp_path, capsys):
    rc = main(["run", "--sequence", "robotcar-night", "--data-root", str(tmp_path), "--output", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.count("\n") == 1, err  # one line
    assert str(tmp_path) in err and "robotcar" in err.lower()
    assert "http" in err  # where RobotCar is published


def test_loader_path_needs_map():
    with pytest.raises(ConfigError, match="--map"):
        reference_for("nordland:/data/nordland/winter", None)
    assert reference_for("synthetic-snow", None) == "synthetic-day"
    assert reference_for("nordland:/x/winter", "nordland:/x/summer") == "nordland:/x/summer"


def test_config_sections_and_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("place_recognition: {ds: 4}\nsession: {tracking: {gate_m: 7.5}}\n")
    cfg = load_session_config(p, {"odometry": {"source": "gps"}}, {"training": {"epochs": 3}}, "x")
    assert cfg.slam.place_recognition.ds == 4 and cfg.session.tracking.gate_m == 7.5
    assert cfg.slam.odometry.source == "gps" and cfg.slam.training.epochs == 3 and cfg.session.preset == "x"
    assert "gate_m: 7.5" in cfg.to_yaml()
    p.write_text("session: {no_such_key: 1}\n")
    with pytest.raises(ConfigError, match="no_such_key"):
        load_session_config(p)


def test_map_retrains_when_the_position_input_changes(tmp_path):
    """A map trained with positions `none` must not be reused by a run asking for `odometry`
    (the model would silently ignore the positions)."""
    from slam.pipeline.mapping import MapBuilder

    fps = {}
    for mode in ("none", "odometry"):
        cfg = load_session_config(None, {"place_recognition": {"positions": mode}}, None, "x")
        fps[mode] = MapBuilder("synthetic-day", cfg, tmp_path / "map", None).fp["training"]
    assert fps["none"] != fps["odometry"]
