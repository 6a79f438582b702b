"""Nordland loader: real data (skipped when ../shared/data is absent) and a generated folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam.datasets.nordland import NordlandDataset, build_track, latlon_to_enu, read_gps_log
from slam.datasets.registry import open_sequence
from slam.errors import DatasetNotFoundError, FileFormatError

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
NORDLAND = DATA / "nordland"


def _need_data() -> None:
    if not (NORDLAND / "summer").is_dir() or not (NORDLAND / "winter").is_dir() or not (NORDLAND / "gps").is_dir():
        pytest.skip(f"Nordland data not found under {NORDLAND}")


def test_real_seasons_are_frame_aligned_with_one_continuous_track():
    _need_data()
    summer = open_sequence("nordland-summer", DATA)
    winter = open_sequence("nordland-winter", DATA)
    assert len(summer) == len(winter) == 3576
    assert summer.names == winter.names and summer.names[0] == "images-00010.png"
    assert summer.frame_aligned and winter.frame_aligned
    np.testing.assert_array_equal(summer.gt.positions, winter.gt.positions)  # one track for the route
    steps = np.linalg.norm(np.diff(summer.gt.positions[:, :2], axis=0), axis=1)
    # 10 s of video between frames: at most ~130 km/h, never a glitch jump.
    assert steps.max() < 400.0
    assert 650e3 < steps.sum() < 800e3  # the route is ~728 km
    f = summer[100]
    assert f.images["rgb"].shape == (32, 64, 3) and f.timestamp == 1010.0
    np.testing.assert_allclose(f.gps.position, summer.gt.positions[100])
    assert 63.0 < f.gps.latlon[0] < 68.0
    # Heading-aligned poses: x axis along the direction of travel.
    d = summer.gt.positions[101, :2] - summer.gt.positions[99, :2]
    x_axis = summer.gt.poses[100][:2, 0]
    assert np.dot(x_axis, d / np.linalg.norm(d)) > 0.95


def test_track_timing_matches_image_motion():
    """The 170 s video offset: where the images stand still the GPS says the train stands still."""
    _need_data()
    import cv2

    summer = NordlandDataset(NORDLAND / "summer")
    imgs = np.stack([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in summer.files[:700]]).astype(np.float32)
    change = np.r_[99.0, np.abs(np.diff(imgs, axis=0)).mean(axis=(1, 2))]
    step = np.r_[999.0, np.linalg.norm(np.diff(summer.gt.positions[:700, :2], axis=0), axis=1)]
    still = change < 3.0
    assert still.sum() > 50
    assert np.median(step[still]) < 20.0 and np.median(step[~still]) > 100.0


def test_generated_folder_without_gps(tmp_path):
    import cv2

    season = tmp_path / "nordland" / "spring"
    season.mkdir(parents=True)
    for k in (30, 10, 20):
        cv2.imwrite(str(season / f"images-{k:05d}.png"), np.full((32, 64, 3), k, np.uint8))
    (season / "notes.txt").write_text("ignored")
    ds = open_sequence(f"nordland:{season}")
    assert len(ds) == 3 and ds.names == ["images-00010.png", "images-00020.png", "images-00030.png"]
    assert ds.gt is None and ds[0].gps is None and ds.gps_track() == []
    np.testing.assert_array_equal(ds.timestamps, [10.0, 20.0, 30.0])
    assert ds[2].images["rgb"][0, 0, 0] == 30
    with pytest.raises(IndexError):
        ds[3]
    with pytest.raises(DatasetNotFoundError):
        open_sequence("nordland-fall", tmp_path)


def test_gps_log_parsing_drops_glitches_and_bad_rows(tmp_path):
    rows = ["tid,lat,lon,speed,course,alt"]
    for i in range(200):
        s = 5380000 + (i // 60) * 10000 + (i % 60) * 100  # hhmmsscc, one row a second
        lat = 6343674 + i * 20
        if i == 77:
            lat = 1000  # a glitch thousands of km off
        rows.append(f"{s},{lat},1040070,3000,0,1050")
    rows.insert(50, "322.28,-0.36,1.41,0,,")  # an incomplete row, as in the summer log
    csv = tmp_path / "summer.csv"
    csv.write_text("\n".join(rows) + "\n")
    t, r = read_gps_log(csv)
    assert len(t) == 200 and np.all(np.diff(t) > 0)
    track = build_track(csv, np.arange(0.0, 200.0, 10.0), offset_s=0.0)
    steps = np.linalg.norm(np.diff(track.enu[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(steps, 10 * 20e-5 * np.pi / 180 * 6.36e6, rtol=0.02)  # 200e-5 deg lat per 10 s
    bad = tmp_path / "bad.csv"
    bad.write_text("time,lat\n1,2\n")
    with pytest.raises(FileFormatError):
        read_gps_log(bad)
    short = tmp_path / "short.csv"  # a row of 5 fields: numpy's own ValueError before, naming no file
    short.write_text("tid,lat,lon,speed,course,alt\n5380000,6343674,1040070,3000,0,1050\n5380100,1,2,3,4\n")
    with pytest.raises(FileFormatError, match="short.csv.*6 comma-separated columns"):
        read_gps_log(short)


def test_enu_of_a_known_offset():
    # 0.01 degree north at 65 N is ~1113 m; east 0.01 deg is ~470 m.
    e = latlon_to_enu(np.array([65.01, 65.0]), np.array([10.0, 10.01]), np.zeros(2), (65.0, 10.0, 0.0))
    np.testing.assert_allclose(e[0, :2], [0.0, 1113.0], atol=3.0)
    np.testing.assert_allclose(e[1, :2], [471.0, 0.0], atol=3.0)
