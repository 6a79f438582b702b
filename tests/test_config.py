import pytest

from slam.config import SlamConfig, apply_overrides, load_config, save_config
from slam.errors import ConfigError


def test_defaults_never_feed_ground_truth():
    assert not SlamConfig().place_recognition.positions.startswith("gt")


def test_yaml_overrides_and_round_trip(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("place_recognition:\n  ds: 4\n  method: seqslam\nodometry:\n  params: {max_features: 500}\n")
    cfg = load_config(p)
    assert cfg.place_recognition.ds == 4 and cfg.place_recognition.method == "seqslam"
    assert cfg.odometry.params == {"max_features": 500}
    save_config(cfg, tmp_path / "eff.yaml")
    again = load_config(tmp_path / "eff.yaml")
    assert again == cfg


@pytest.mark.parametrize(
    "override, match",
    [
        ({"placerec": {}}, "unknown key 'placerec'"),
        ({"place_recognition": {"ds": "ten"}}, "expected a number"),
        ({"place_recognition": {"ds": 2.5}}, "expected an integer"),
        ({"output": {"plots": 1}}, "true or false"),
    ],
)
def test_bad_values_are_named(override, match):
    with pytest.raises(ConfigError, match=match):
        apply_overrides(SlamConfig(), override)


def test_bad_yaml_names_the_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="broken.yaml"):
        load_config(p)


def test_session_keys_are_grouped_and_a_flat_key_names_its_new_place(tmp_path):
    from slam.pipeline.settings import MOVED_KEYS, load_session_config

    p = tmp_path / "old.yaml"
    p.write_text("session: {gate_m: 3.0}\n")
    with pytest.raises(ConfigError, match=r"old\.yaml.*'gate_m' is now session\.tracking\.gate_m"):
        load_session_config(p)
    p.write_text("session: {tracking: {gate_m: 3.0}, loss: {after_rejections: null}, verification: {every: 2}}\n")
    s = load_session_config(p).session
    assert (s.tracking.gate_m, s.loss.after_rejections, s.verification.every) == (3.0, None, 2)
    # every former flat key has exactly one new home, and it exists
    for old, new in MOVED_KEYS.items():
        group, name = new.split(".")
        assert hasattr(getattr(s, group), name), (old, new)
