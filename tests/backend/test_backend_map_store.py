"""Map store round trip and its failure modes; point-cloud fusion."""

from __future__ import annotations

import json

import numpy as np
import pytest
from backend_synth import make_pose

from backend.errors import MapFormatError
from backend.map_store import FORMAT_VERSION, KeyframeFeatures, MapData, MapStore, PlaceModelRef, load_map, save_map
from backend.point_cloud import PointCloudData, build_point_cloud, integrate_tsdf


def _map(n: int = 5, with_cloud: bool = True) -> MapData:
    rng = np.random.default_rng(0)
    feats = [
        KeyframeFeatures(rng.random((7, 2), dtype=np.float32), rng.integers(0, 255, (7, 32), dtype=np.uint8), rng.random((7, 3), dtype=np.float32))
        for _ in range(n)
    ]
    return MapData(
        ids=np.arange(n) * 3,
        timestamps=np.arange(n) * 0.1,
        poses=np.array([make_pose([0, 0, 0.1 * k], [k, 0, 0]) for k in range(n)]),
        descriptors=rng.random((n, 16), dtype=np.float32),
        thumbnails=rng.integers(0, 255, (n, 8, 12), dtype=np.uint8),
        image_paths=[f"img/{k:06d}.png" for k in range(n)],
        features=feats,
        place_model=PlaceModelRef("models/deepseqslam.pt", {"ds": 10, "backbone": "mobilenet"}),
        metadata={"sequence": "synthetic-day", "condition": "day"},
        cloud=PointCloudData(rng.random((50, 3)), rng.random((50, 3))) if with_cloud else None,
    )


def test_round_trip(tmp_path):
    m = _map()
    path = save_map(tmp_path / "maps" / "day", m)
    back = MapStore(path).load()
    for name in ("ids", "timestamps", "poses", "descriptors", "thumbnails"):
        assert np.array_equal(getattr(back, name), getattr(m, name)), name
    assert back.descriptors.dtype == np.float32 and back.thumbnails.dtype == np.uint8
    assert back.image_paths == m.image_paths
    assert back.place_model == m.place_model
    assert back.metadata == m.metadata
    for a, b in zip(m.features, back.features):
        assert np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.descriptors, b.descriptors)
        assert np.array_equal(a.points3d, b.points3d)
    assert np.allclose(back.cloud.points, m.cloud.points) and np.allclose(back.cloud.colors, m.cloud.colors, atol=1 / 255)
    bare = load_map(path, cloud=False)  # a reader of poses and descriptors only
    assert bare.cloud is None and np.array_equal(bare.poses, m.poses)


def test_overwrite_is_atomic_and_leaves_no_temp(tmp_path):
    store = MapStore(tmp_path / "m")
    store.save(_map(5))
    store.save(_map(3, with_cloud=False))
    back = store.load()
    assert len(back) == 3 and back.cloud is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_other_format_version_is_a_clear_error(tmp_path):
    path = save_map(tmp_path / "m", _map())
    meta = json.loads((path / "map.json").read_text())
    meta["format_version"] = FORMAT_VERSION + 1
    (path / "map.json").write_text(json.dumps(meta))
    with pytest.raises(MapFormatError, match="format version"):
        load_map(path)


@pytest.mark.parametrize("victim", ["map.npz", "features.npz", "cloud.ply"])
def test_truncated_file_is_a_clear_error(tmp_path, victim):
    path = save_map(tmp_path / "m", _map())
    f = path / victim
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(MapFormatError, match="truncated"):
        load_map(path)


def test_corrupt_bytes_and_json_and_missing_folder(tmp_path):
    path = save_map(tmp_path / "m", _map())
    raw = bytearray((path / "map.npz").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (path / "map.npz").write_bytes(bytes(raw))
    with pytest.raises(MapFormatError, match="sha256"):
        load_map(path)
    (path / "map.json").write_text('{"format_version": 1, "keyfr')
    with pytest.raises(MapFormatError, match="JSON"):
        load_map(path)
    with pytest.raises(MapFormatError, match="no map.json"):
        load_map(tmp_path / "nowhere")


def test_mapdata_validates_shapes():
    with pytest.raises(ValueError, match="poses"):
        MapData(ids=np.arange(3), timestamps=np.zeros(3), poses=np.zeros((2, 4, 4)), descriptors=np.zeros((3, 4)))


def test_build_point_cloud_transforms_and_downsamples():
    rng = np.random.default_rng(1)
    local = rng.uniform(-1, 1, (2000, 3))
    T0, T1 = np.eye(4), make_pose([0, 0, np.pi / 2], [10, 0, 0])
    # the same world points seen from two keyframes
    local1 = (local - T1[:3, 3]) @ T1[:3, :3]
    cloud = build_point_cloud([local, local1, np.full((3, 3), np.nan)], np.array([T0, T1, T0]), voxel=0.25)
    assert 0 < len(cloud) <= 9**3  # at most one point per 0.25 m voxel of a 2 m cube
    assert np.all(np.abs(cloud.points) <= 1.0 + 1e-9)  # both clouds landed on the same world points
    with pytest.raises(ValueError, match="poses"):
        build_point_cloud([local], np.array([T0, T1]), voxel=0.1)


def test_tsdf_fusion_of_a_tilted_wall_recovers_the_plane():
    # the plane z = 2 + 0.3 x seen from two cameras 0.2 m apart (a wall exactly on voxel faces is a
    # degenerate case for the zero-crossing extraction, hence the tilt)
    K = np.array([[250.0, 0, 160], [0, 250.0, 120], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(320), np.arange(240))
    poses, depths = [], []
    for cx in (0.0, 0.2):
        xn = (u - 160) / 250.0
        depths.append(((2.0 + 0.3 * cx) / (1 - 0.3 * xn)).astype(np.float32))  # ray x = cx + xn z
        poses.append(make_pose([0, 0, 0], [cx, 0, 0]))
    cloud = integrate_tsdf(depths, K, np.array(poses), voxel=0.02)
    assert len(cloud) > 1000
    P = cloud.points
    assert np.abs(P[:, 2] - (2.0 + 0.3 * P[:, 0])).max() < 0.03


def test_tsdf_fusion_of_a_real_7scenes_frame():
    import cv2
    from tests_paths import shared_or_skip

    root = shared_or_skip("7scenes-redkitchen")
    D = cv2.imread(str(root / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    D[D == 65535] = 0  # 7-Scenes marks invalid depth with 65535
    T = np.loadtxt(root / "frame-000000.pose.txt")
    K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    cloud = integrate_tsdf([D], K, T[None], voxel=0.04, depth_scale=1000.0)
    assert len(cloud) > 1000
    # every surface point lies within a voxel or two of a measured depth along its pixel ray
    cam = (cloud.points - T[:3, 3]) @ T[:3, :3]
    uv = (cam[:, :2] / cam[:, 2:]) * 585.0 + [320, 240]
    u, v = np.clip(np.round(uv).astype(int), 0, [639, 479]).T
    z = D[v, u] / 1000.0
    ok = z > 0
    assert np.median(np.abs(cam[ok, 2] - z[ok])) < 0.04
