"""Map stages declare what they read; a changed field reruns exactly the stages that depend on it."""

from __future__ import annotations

from dataclasses import fields, is_dataclass, replace

import pytest

from slam.pipeline.mapping import MAP_STAGES
from slam.pipeline.settings import load_session_config
from slam.pipeline.stages import StageSpec, dependents, read_field, stage_fingerprints

INPUTS = ("synthetic-day", {"width": 256, "height": 192}, 560)


def _changed(value):
    """A different value of the same kind."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if isinstance(value, str):
        return value + "-x"
    if isinstance(value, dict):
        return {**value, "some_new_key": 1}
    if value is None:
        return 0.5
    raise TypeError(f"no change rule for {value!r}")


def _with(cfg, path: str, value):
    """``cfg`` (nested dataclasses) with the field at dotted ``path`` replaced."""
    head, _, rest = path.partition(".")
    if not rest:
        return replace(cfg, **{head: value})
    return replace(cfg, **{head: _with(getattr(cfg, head), rest, value)})


def _leaf_fields(cfg) -> list[str]:
    """Every leaf field path that some stage reads (a declared section expands to its fields)."""
    out = []
    for spec in MAP_STAGES:
        for path in spec.reads:
            obj = cfg
            for part in path.split("."):
                obj = getattr(obj, part)
            if is_dataclass(obj):
                out += [f"{path}.{f.name}" for f in fields(obj)]
            else:
                out.append(path)
    return sorted(set(out))


@pytest.fixture(scope="module")
def cfg():
    return load_session_config(None, {}, None, "x")


def test_every_declared_field_reruns_exactly_its_dependents(cfg):
    base = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    leaves = _leaf_fields(cfg)
    # the fields issue 14 found missing from hand-listed fingerprints are declared now
    for f in ("session.verification.sigma_m", "session.verification.sigma_deg", "slam.place_recognition.ds"):
        assert f in leaves
    for path in leaves:
        changed = _with(cfg, path, _changed(read_field(cfg, path)))
        fp = stage_fingerprints(MAP_STAGES, changed, INPUTS)
        rerun = {name for name in base if fp[name] != base[name]}
        assert rerun == dependents(MAP_STAGES, path), path
        assert rerun, path


def test_known_dependencies(cfg):
    assert dependents(MAP_STAGES, "session.verification.sigma_m") == {"graph", "training", "save"}
    assert dependents(MAP_STAGES, "slam.place_recognition.ds") == {"loops", "graph", "training", "save"}
    assert dependents(MAP_STAGES, "slam.odometry.params") == {n.name for n in MAP_STAGES}
    # what the map's pose graph reads (a comment once swallowed these declarations: a changed GPS
    # sigma reused the old graph)
    for f in ("slam.backend.kernel", "session.loss.fallback_rot_sigma_rad",
              "session.loss.fallback_trans_sigma_m", "session.loss.fallback_gap_rot_rad"):
        assert dependents(MAP_STAGES, f) == {"graph", "training", "save"}, f
    # the GPS sigma also sets the window a scale-free chain is put in metres over, which the scale
    # stage measures (a review found the stale scale.json reused)
    assert dependents(MAP_STAGES, "slam.backend.gps_sigma_m") == {"scale", "graph", "training", "save"}
    base = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    assert stage_fingerprints(MAP_STAGES, _with(cfg, "slam.backend.gps_sigma_m", 9.0), INPUTS)["graph"] != base["graph"]
    # a session-only setting (a gate of the localization loop) touches no map stage
    assert dependents(MAP_STAGES, "session.tracking.claim_sigma_m") == set()
    base = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    assert stage_fingerprints(MAP_STAGES, _with(cfg, "session.tracking.claim_sigma_m", 3.0), INPUTS) == base


def test_inputs_and_versions_chain_through(cfg):
    base = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    other = stage_fingerprints(MAP_STAGES, cfg, ("synthetic-day", {"width": 512, "height": 384}, 560))
    assert all(other[n] != base[n] for n in base)
    bumped = tuple(replace(s, version=s.version + 1) if s.name == "loops" else s for s in MAP_STAGES)
    fp = stage_fingerprints(bumped, cfg, INPUTS)
    assert {n for n in base if fp[n] != base[n]} == {"loops", "graph", "training", "save"}


def test_a_stage_after_an_undeclared_one_is_an_error(cfg):
    with pytest.raises(ValueError, match="not declared before"):
        stage_fingerprints((StageSpec("b", 1, (), ("a",)), StageSpec("a", 1)), cfg, INPUTS)


def test_a_changed_library_default_refits_the_network(cfg, monkeypatch):
    """The recognizer's defaults live in the library, not in the config (``METHOD_PARAMS``): a
    release that changes them must refit a saved map's network, not reuse the old one silently."""
    from slam.pipeline import recognition

    base = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    monkeypatch.setitem(recognition.METHOD_PARAMS, "deepseqslam", {"hidden": 512})
    fp = stage_fingerprints(MAP_STAGES, cfg, INPUTS)
    assert {n for n in base if fp[n] != base[n]} == {"training", "save"}
    monkeypatch.setitem(recognition.DEFAULT_AUGMENT, "patchnorm", 3)
    assert stage_fingerprints(MAP_STAGES, cfg, INPUTS)["training"] not in (base["training"], fp["training"])
