"""The baselines on the full Nordland set against the issue's measurements (slow: ~3 min).

With pySeqSLAM's own preprocessing (``openseqslam_patchnorm``) the default SeqSLAM, Delta and
single-frame reproduce the numbers the issue measured with the original codes to about a
thousandth (see benchmarks/nordland_baselines.py); on this project's float ``patchnorm``
descriptor the same SeqSLAM does better at ds >= 4, and the online (causal) search with ds = 2
(two frames, one of its two trajectories stands still) collapses onto a few "hub" frames.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from conftest import shared_path  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_baselines_reproduce_the_issue_numbers():
    data = shared_path("nordland", "summer").parents[1]
    bench = runpy.run_path(str(REPO / "benchmarks" / "nordland_baselines.py"))
    issue = bench["ISSUE_AUC"]
    orig = bench["nordland_descriptors"](data, kind="openseqslam")
    assert len(orig[0]) == len(orig[1]) == 3576
    for method, ds in issue:
        auc = bench["evaluate"](method, ds, *orig, descriptor="openseqslam")["auc"]
        assert abs(auc - issue[(method, ds)]) < 0.01, (method, ds, auc)
    ours = bench["nordland_descriptors"](data, kind="patchnorm")
    auc = {v: bench["evaluate"]("seqslam", 10, *ours, variant=v)["auc"] for v in ("default", "online")}
    assert auc["default"] > issue[("seqslam", 10)] + 0.1 and auc["online"] > issue[("seqslam", 10)] + 0.05
    assert bench["evaluate"]("seqslam", 2, *ours, variant="online")["auc"] < 0.02  # the hubs
