"""Place-recognition truth files: VPR-Bench .npy rows, the VPR tutorial's .npz matrices, csv pairs."""

from __future__ import annotations

import numpy as np
import pytest

from slam.errors import FileFormatError
from slam.evaluation.ground_truth import read_place_truth


def _rows(pairs: list[tuple[int, object]]) -> np.ndarray:
    a = np.empty((len(pairs), 2), dtype=object)
    for i, (q, refs) in enumerate(pairs):
        a[i, 0], a[i, 1] = q, refs
    return a


def test_vpr_bench_npy_rows_of_lists_arrays_and_single_indices(tmp_path):
    p = tmp_path / "ground_truth_new.npy"
    np.save(p, _rows([(0, [1, 2]), (1, np.array([3])), (2, 0), (3, [])]), allow_pickle=True)
    t = read_place_truth(p, 4, 5)
    want = np.zeros((4, 5), bool)
    want[0, [1, 2]] = want[1, 3] = want[2, 0] = True
    np.testing.assert_array_equal(t.hard, want)
    np.testing.assert_array_equal(t.soft, want)
    assert t.form == "VPR-Bench .npy" and t.label == f"{p} (VPR-Bench .npy)" and t.queries_without_truth() == 1
    np.testing.assert_array_equal(t.first_hard(), [1, 3, 0, -1])


def test_npy_errors_name_the_file_and_the_sizes(tmp_path):
    p = tmp_path / "gt.npy"
    np.save(p, _rows([(0, [1]), (1, [2])]), allow_pickle=True)
    with pytest.raises(FileFormatError, match=r"gt\.npy: expected 3 VPR-Bench rows .*one per query.*\(2, 2\)"):
        read_place_truth(p, 3, 5)
    with pytest.raises(FileFormatError, match=r"reference indices 0\.\.1 .*reference 2"):
        read_place_truth(p, 2, 2)
    np.save(p, _rows([(0, [1.5]), (1, [2])]), allow_pickle=True)
    with pytest.raises(FileFormatError, match="row 0"):
        read_place_truth(p, 2, 5)
    p.write_bytes(b"not an npy file")
    with pytest.raises(FileFormatError, match="readable .npy"):
        read_place_truth(p, 2, 5)


def test_tutorial_npz_layouts_keys_and_soft_superset(tmp_path):
    hard = np.zeros((5, 3), bool)  # references x queries, as the tutorial stores GThard / GTsoft
    hard[[1, 2, 4], [0, 1, 2]] = True
    soft = hard.copy()
    soft[0, 0] = True
    p = tmp_path / "GT.npz"
    np.savez(p, GThard=hard, GTsoft=soft)
    t = read_place_truth(p, 3, 5)
    np.testing.assert_array_equal(t.hard, hard.T)
    np.testing.assert_array_equal(t.soft, soft.T)
    assert t.form == "tutorial .npz GThard/GTsoft, references x queries"
    # queries x references is read too when the sizes tell; GT_hard spelling; no soft -> soft = hard.
    np.savez(p, GT_hard=hard.T.astype(np.uint8))
    t = read_place_truth(p, 3, 5)
    np.testing.assert_array_equal(t.hard, hard.T)
    np.testing.assert_array_equal(t.soft, hard.T)
    assert t.form == "tutorial .npz GT_hard, queries x references"
    # Soft always covers hard.
    np.savez(p, GThard=hard, GTsoft=np.zeros_like(hard))
    np.testing.assert_array_equal(read_place_truth(p, 3, 5).soft, hard.T)
    # Square: the tutorial's layout (column = query).
    sq = np.zeros((3, 3), bool)
    sq[2, 0] = True  # reference 2 is query 0's place
    np.savez(p, GThard=sq)
    np.testing.assert_array_equal(read_place_truth(p, 3, 3).first_hard(), [2, -1, -1])


def test_npz_errors(tmp_path):
    p = tmp_path / "GT.npz"
    np.savez(p, S=np.zeros((3, 3)))
    with pytest.raises(FileFormatError, match=r"GT\.npz: expected an \.npz with a GThard and / or GTsoft.*arrays S"):
        read_place_truth(p, 3, 3)
    np.savez(p, GThard=np.eye(4, dtype=bool))
    with pytest.raises(FileFormatError, match=r"GThard of shape \(5, 3\) .*\(3, 5\).*shape \(4, 4\)"):
        read_place_truth(p, 3, 5)
    p.write_bytes(b"PK broken")
    with pytest.raises(FileFormatError, match="readable .npz"):
        read_place_truth(p, 3, 5)


def test_csv_pairs_with_and_without_header(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("query,reference\n0,1\n0,2\n# a comment\n\n2, 4\n")
    t = read_place_truth(p, 3, 5)
    want = np.zeros((3, 5), bool)
    want[0, [1, 2]] = want[2, 4] = True
    np.testing.assert_array_equal(t.hard, want)
    assert t.form == "csv query,reference pairs" and t.queries_without_truth() == 1
    p.write_text("0,1\n0,2\n2,4\n")
    np.testing.assert_array_equal(read_place_truth(p, 3, 5).hard, want)
    p.write_text("query,reference\n0,1\nzero,2\n")
    with pytest.raises(FileFormatError, match=r"gt\.csv:3: expected rows 'query,reference'.*'zero,2'"):
        read_place_truth(p, 3, 5)
    p.write_text("query,reference\n")
    with pytest.raises(FileFormatError, match="no pairs"):
        read_place_truth(p, 3, 5)


def test_unknown_or_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match=r"gt\.txt: expected a ground-truth file: \.npy .*suffix \.txt"):
        (tmp_path / "gt.txt").write_text("0 1\n")
        read_place_truth(tmp_path / "gt.txt", 2, 2)
    with pytest.raises(FileFormatError, match="no such file"):
        read_place_truth(tmp_path / "absent.csv", 2, 2)


def test_correct_uses_soft_for_matches_and_hard_for_which_queries_count(tmp_path):
    p = tmp_path / "GT.npz"
    hard = np.zeros((3, 4), bool)  # queries x references (sizes tell the layout)
    hard[0, 1] = hard[1, 2] = True
    soft = hard.copy()
    soft[0, 0] = soft[2, 3] = True  # query 2 has soft truth only: nothing it must find
    np.savez(p, GThard=hard, GTsoft=soft)
    t = read_place_truth(p, 3, 4)
    idx = np.array([[0, 1], [3, 2], [3, 0]])
    np.testing.assert_array_equal(t.correct(idx), [[True, True], [False, True], [False, False]])
    np.testing.assert_array_equal(t.correct(idx[:, 0]), [True, False, False])
    c = t.crop(2, 2)
    assert c.shape == (2, 2) and c.queries_without_truth() == 1  # query 1's reference 2 is cut off
