"""`slam vpr` on anyone's image folders: no truth (matches only), and truth given as a file in the
three common layouts, which must score exactly as the same truth given as poses."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from slam.cli import main

N_REF, N_Q, SHIFT = 12, 8, 2  # query q was taken at reference place q + SHIFT
TOL = 1  # frames: the pose run's tolerance, the files' soft band


def _folders(root: Path, poses: bool) -> tuple[Path, Path]:
    """Reference / query folders of random 24x32 images; even queries are noisy views of their
    reference place, odd ones unrelated noise, query 1 a clean view of a place far from where it
    was taken (a confident wrong match: AUC < R@1)."""
    import cv2

    rng = np.random.default_rng(7)
    places = rng.integers(0, 255, (N_REF, 24, 32)).astype(np.int16)
    ref, qry = root / "ref", root / "qry"
    for folder, n in ((ref, N_REF), (qry, N_Q)):
        folder.mkdir(parents=True)
        rows = []
        for i in range(n):
            if folder is ref:
                img, x = places[i], float(i)
            else:
                view = places[i + SHIFT] if i % 2 == 0 else rng.integers(0, 255, (24, 32))
                img, x = view + rng.integers(-25, 25, (24, 32)), i + SHIFT + 0.2
                if i == 1:
                    img = places[N_REF - 1]
            cv2.imwrite(str(folder / f"{i:03d}.png"), np.clip(img, 0, 255).astype(np.uint8))
            rows.append(f"1 0 0 {x} 0 1 0 0 0 0 1 0")  # KITTI: positions 1 m apart along x
        if poses:
            (folder / "poses.txt").write_text("\n".join(rows) + "\n")
    return ref, qry


def _vpr(ref: Path, qry: Path, out: Path, *extra: str) -> int:
    return main(["vpr", "-r", f"folder:{ref}", "-q", f"folder:{qry}", "-m", "single", "--no-cache",
                 "--no-plots", "-o", str(out), "--quiet", *extra])


def _truth_pairs() -> dict[int, list[int]]:
    """The pose truth as index pairs: query q <-> references within TOL of q + SHIFT."""
    return {q: [r for r in range(N_REF) if abs(r - (q + SHIFT)) <= TOL] for q in range(N_Q)}


def test_plain_folders_without_truth_write_matches_and_say_so(tmp_path):
    ref, qry = _folders(tmp_path, poses=False)
    assert _vpr(ref, qry, tmp_path / "out", "--top-k", "3") == 0
    out = tmp_path / "out"
    m = json.loads((out / "metrics.json").read_text())
    assert m["ground_truth"] == "none" and m["frames"] == N_Q and m["top_k"] == 3
    for key in ("auc", "recall_at_1", "average_precision", "precision_at_100_recall", "correct"):
        assert key not in m  # no invented accuracy
    rows = list(csv.DictReader((out / "matches.csv").open()))
    assert list(rows[0]) == ["query", "rank", "reference", "score", "confidence", "correct"]
    groups: dict[int, list[dict]] = {}
    for r in rows:
        groups.setdefault(int(r["query"]), []).append(r)
    assert sorted(groups) == list(range(N_Q))
    for q, g in groups.items():
        assert [int(r["rank"]) for r in g] == [1, 2, 3] and all(r["correct"] == "" for r in g)
        scores = [float(r["score"]) for r in g]
        assert scores == sorted(scores, reverse=True) and len({r["reference"] for r in g}) == 3
    for q in range(0, N_Q, 2):  # the views of a place find it
        assert int(groups[q][0]["reference"]) == q + SHIFT

    # With plots: the score matrix with the matches drawn unjudged, and no PR curve.
    assert main(["vpr", "-r", f"folder:{ref}", "-q", f"folder:{qry}", "-m", "single", "--no-cache", "-o",
                 str(tmp_path / "plots"), "--quiet"]) == 0
    assert (tmp_path / "plots" / "score_matrix.png").stat().st_size > 1000
    assert not (tmp_path / "plots" / "pr_curve.png").exists()


def _write_truth_files(root: Path) -> dict[str, Path]:
    pairs = _truth_pairs()
    npy = np.empty((N_Q, 2), dtype=object)  # VPR-Bench's ground_truth_new.npy
    for q, refs in pairs.items():
        npy[q, 0], npy[q, 1] = q, list(refs)
    np.save(root / "ground_truth_new.npy", npy, allow_pickle=True)
    hard = np.zeros((N_REF, N_Q), bool)  # the tutorial's layout: references x queries
    soft = np.zeros((N_REF, N_Q), bool)
    for q, refs in pairs.items():
        hard[q + SHIFT, q] = True
        soft[refs, q] = True
    np.savez(root / "GT.npz", GThard=hard, GTsoft=soft)
    lines = ["query,reference"] + [f"{q},{r}" for q, refs in pairs.items() for r in refs]
    (root / "gt.csv").write_text("\n".join(lines) + "\n")
    return {"npy": root / "ground_truth_new.npy", "npz": root / "GT.npz", "csv": root / "gt.csv"}


def test_truth_files_score_as_the_same_truth_given_as_poses(tmp_path):
    posed = _folders(tmp_path / "posed", poses=True)
    plain = _folders(tmp_path / "plain", poses=False)
    assert _vpr(*posed, tmp_path / "poses", "--tolerance", str(TOL)) == 0
    want = json.loads((tmp_path / "poses" / "metrics.json").read_text())
    assert want["ground_truth"] == "nearest reference ground-truth position"
    assert 0.2 < want["recall_at_1"] < 1.0 and 0.0 < want["auc"] < want["recall_at_1"]
    for form, path in _write_truth_files(tmp_path).items():
        out = tmp_path / form
        assert _vpr(*plain, out, "--ground-truth", str(path)) == 0, form
        got = json.loads((out / "metrics.json").read_text())
        for key in ("recall_at_1", "recall_at_5", "recall_at_10", "auc", "average_precision", "correct"):
            assert got[key] == want[key], (form, key)
        assert got["ground_truth"].startswith(f"{path} (") and got["queries_without_truth"] == 0
        assert got["tolerance_frames"] is None
        rows = [r for r in csv.DictReader((out / "matches.csv").open()) if r["rank"] == "1"]
        assert sum(int(r["correct"]) for r in rows) == want["correct"]
    assert "references x queries" in json.loads((tmp_path / "npz" / "metrics.json").read_text())["ground_truth"]


def test_truth_file_of_the_wrong_size_is_one_line_naming_the_file(tmp_path, capsys):
    ref, qry = _folders(tmp_path, poses=False)
    bad = tmp_path / "GT.npz"
    np.savez(bad, GThard=np.eye(5, dtype=bool))
    capsys.readouterr()
    assert _vpr(ref, qry, tmp_path / "out", "--ground-truth", str(bad)) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and "(12, 8)" in err and "(5, 5)" in err
    bad_csv = tmp_path / "gt.csv"
    bad_csv.write_text("0,3\n9,3\n")  # query 9 of 8
    assert _vpr(ref, qry, tmp_path / "out", "--ground-truth", str(bad_csv)) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{bad_csv}:2" in err and "0..7" in err


def test_truth_file_and_a_frame_tolerance_conflict(tmp_path, capsys):
    ref, qry = _folders(tmp_path, poses=False)
    path = _write_truth_files(tmp_path)["csv"]
    assert _vpr(ref, qry, tmp_path / "out", "--ground-truth", str(path), "--tolerance", "3") == 1
    assert "--ground-truth" in capsys.readouterr().err


def test_top_k_must_be_positive(tmp_path, capsys):
    ref, qry = _folders(tmp_path, poses=False)
    assert _vpr(ref, qry, tmp_path / "out", "--top-k", "0") == 1
    assert "--top-k" in capsys.readouterr().err
