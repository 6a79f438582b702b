"""The README's Python API example: it runs as a script, and the README shows exactly that file."""

from __future__ import annotations

import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "api_example.py"


def readme_example() -> str:
    """The first python block after the README's '## Python API' heading."""
    text = (REPO / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)
    assert len(section) == 2, "README has no '## Python API' section"
    m = re.search(r"^```python\n(.*?)^```$", section[1], re.S | re.M)
    assert m, "no python code block in the README's Python API section"
    return m.group(1)


def test_readme_shows_the_example_verbatim():
    assert readme_example() == EXAMPLE.read_text(), "README and examples/api_example.py differ: copy the file in"


@pytest.mark.timeout(300)
def test_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(EXAMPLE), str(tmp_path)])
    ns = runpy.run_path(str(EXAMPLE), run_name="__main__")
    out = capsys.readouterr().out
    assert "by hand:" in out and "session:" in out, out
    hand, metrics = ns["hand"], ns["metrics"]
    frames = ns["FRAMES"]
    # the wings by hand: a pose per frame of both traversals, the confident half of the matches
    assert hand["map_poses"] == frames and hand["rain_poses"] == frames
    assert hand["matches"] >= frames // 2
    for key in ("rain_error_odometry_m", "rain_error_fused_m"):
        assert np.isfinite(hand[key]) and hand[key] < 5.0, hand  # ~1.5 m on ~80 m of route
    # the session: its metrics and files
    assert metrics["frames"] == ns["SESSION"]["frames"]
    for key in ("ate_rmse_m", "ate_rmse_odometry_only_m", "reloc_recall", "pr_auc", "relocalizations", "fps"):
        assert key in metrics, key
    assert (tmp_path / "run" / "metrics.json").exists() and (tmp_path / "run" / "trajectory.tum").exists()
