"""`slam run --rerun out.rrd` on a short synthetic session, read back with rerun-sdk's own reader:
the map, the estimate, ground truth, frustum, image, place constraints and state are there, the
per-frame ones once per frame. Headless: nothing is spawned. Skipped without the `viewer` extra."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import pytest

from slam.cli import main

FRAMES = 60  # at 128 x 96 the session relocalizes after ~40 frames: both states and both kinds of match


def read_rrd(path: Path) -> tuple[set[str], dict[str, dict[str, set[int]]]]:
    """Static entities, and entity -> component column -> the frames with a value in it."""
    from rerun.chunk import RrdReader

    static: set[str] = set()
    frames: dict[str, dict[str, set[int]]] = defaultdict(lambda: defaultdict(set))
    for chunk in RrdReader(path).stream():
        if chunk.is_empty:
            continue
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        rb = chunk.to_record_batch()
        ks = rb.column("frame").to_pylist()
        for name in rb.schema.names:
            if ":" in name:  # Archetype:component columns (not RowId / timelines)
                col = rb.column(name)
                frames[chunk.entity_path][name].update(k for k, ok in zip(ks, col.is_valid().to_pylist()) if ok)
    return static, frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    # rerun-sdk (~540 MB installed, +170 MB pyarrow) is the optional extra `viewer`; the README's
    # test command (and CI) installs it, a plain `pip install -e ".[test]"` skips this test
    pytest.importorskip("rerun")
    root = tmp_path_factory.mktemp("viewer")
    cfg = root / "cfg.yaml"
    cfg.write_text(f"output: {{root: {root / 'results'}}}\n"
                   f"session: {{dataset_options: {{frames: {FRAMES}, width: 128, height: 96}}}}\n")
    rrd = root / "out.rrd"
    rc = main(["run", "--config", str(cfg), "--output", str(root / "run"), "--rerun", str(rrd), "--quiet"])
    assert rc == 0
    with open(root / "run" / "frames.csv") as f:
        states = [r["state"] for r in csv.DictReader(f)]
    with open(root / "run" / "place_matches.csv") as f:
        matches = list(csv.DictReader(f))
    return read_rrd(rrd), states, matches


@pytest.mark.timeout(300)
def test_recording_holds_every_entity_per_frame(recorded):
    (static, frames), states, matches = recorded
    every = set(range(FRAMES))
    assert len(states) == FRAMES
    for e in ("/world", "/world/map/keyframes", "/world/map/path", "/world/map/cloud"):
        assert e in static, (e, sorted(static))
    # one entry per frame: the camera (its pose, or a Clear while lost), image, state, matches, GT
    for e in ("/world/estimate/camera", "/camera/image", "/state/localized", "/state/claimed", "/state/log",
              "/world/matches/accepted", "/world/matches/rejected", "/world/ground_truth/position"):
        assert e in frames, (e, sorted(frames))
        assert set().union(*frames[e].values()) == every, e
    tracking = {k for k, s in enumerate(states) if s == "tracking"}
    assert tracking and len(tracking) < FRAMES  # the session was lost, then localized
    assert frames["/world/estimate/camera"]["Transform3D:translation"] == tracking
    assert frames["/world/estimate/camera"]["Clear:is_recursive"] == every - tracking
    assert frames["/world/estimate/camera/frustum"]["Pinhole:image_from_camera"] == tracking
    assert any(e.startswith("/world/estimate/path/") for e in frames)
    assert any(e.startswith("/world/ground_truth/path/") for e in frames)
    # place constraints: a segment on the frames with an accepted / rejected match
    for kind, flag in (("accepted", "1"), ("rejected", "0")):
        want = {int(m["query_idx"]) for m in matches if m["accepted"] == flag}
        assert want, kind
        assert frames[f"/world/matches/{kind}"]["LineStrips3D:strips"] == want, kind
    assert frames["/matches/log"]["TextLog:text"] == {int(m["query_idx"]) for m in matches}


def test_viewer_without_display_is_one_line_error(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    rc = main(["run", "--viewer", "--quiet"])  # refused before any session runs
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "display" in err and "--rerun" in err, err
