"""The baselines on the full Nordland set against the issue's measurements (slow: ~3-5 min).

What holds (see benchmarks/nordland_baselines.py for the table): single-frame and SeqSLAM at
ds >= 4 reproduce the issue's numbers or beat them; this SeqSLAM is stronger at ds 10/20 and
Delta is stronger at ds 2/10 than the original codes, while SeqSLAM at ds = 2 fails here (AUC ~0:
a few reference frames that contrast enhancement makes look like everything, "hubs", take the
top-1 of most queries when a sequence has only 2 frames). The assertions pin that down.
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
    ref, query = bench["nordland_descriptors"](data)
    assert len(ref) == len(query) == 3576
    auc = {(m, ds): bench["evaluate"](m, ds, ref, query)["auc"] for m, ds, _ in bench["CONFIGS"]}
    issue = bench["ISSUE_AUC"]
    assert abs(auc[("single", 1)] - issue[("single", 1)]) < 0.02
    for ds in (4, 10, 20):  # within a few points, or better
        assert auc[("seqslam", ds)] > issue[("seqslam", ds)] - 0.05
    assert auc[("seqslam", 4)] < auc[("seqslam", 10)] < auc[("seqslam", 20)]
    for ds in (2, 10):
        assert auc[("delta", ds)] > issue[("delta", ds)] - 0.03
    assert auc[("delta", 2)] > auc[("delta", 10)]  # the same trend as the original code
    assert auc[("seqslam", 2)] < 0.05  # the known shortfall (hubs), documented above
