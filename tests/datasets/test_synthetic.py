"""The synthetic town: geometry against analytic truth, stereo, determinism, the route and the
traversals, GPS and LiDAR, and the Dataset contract."""

from __future__ import annotations

import numpy as np
import pytest

from slam.datasets import open_sequence, sequences
from slam.datasets.synthetic import SyntheticDataset
from slam.datasets.synthetic import textures as tx
from slam.datasets.synthetic.render import KIND_GROUND, CameraRays, render_view
from slam.datasets.synthetic.traversal import CAM_HEIGHT
from slam.datasets.synthetic.world import KIND_FACADE, Circles, Segments, World, build_world
from slam.errors import DatasetError
from slam.geometry import inverse, transform_points

N = 40  # frames of the short traversals used here


@pytest.fixture(scope="module")
def day() -> SyntheticDataset:
    return open_sequence("synthetic-day", frames=N)


@pytest.fixture(scope="module")
def night() -> SyntheticDataset:
    return open_sequence("synthetic-night", frames=N)


def test_registration_and_options():
    seqs = sequences()
    for c in ("day", "night", "snow", "rain"):
        s = seqs[f"synthetic-{c}"]
        assert s.loader == "synthetic" and s.relpath is None and s.condition == c
        assert s.reference == (None if c == "day" else "synthetic-day")
    ds = open_sequence("synthetic:snow", frames=5, width=160, height=120, lidar=False)
    assert ds.condition == "snow" and len(ds) == 5
    f = ds[0]
    assert f.images["left"].shape == (120, 160) and f.images["left"].dtype == np.uint8 and f.points is None
    with pytest.raises(DatasetError, match="unknown condition"):
        open_sequence("synthetic:fog")
    with pytest.raises(DatasetError, match="unknown options"):
        open_sequence("synthetic-day", fps=3)


def test_frame_contract(day):
    assert len(day.timestamps) == len(day) == N and np.all(np.diff(day.timestamps) > 0)
    f = day[3]
    L, R, D = f.images["left"], f.images["right"], f.images["depth"]
    assert L.shape == R.shape == D.shape == (384, 512) and L.dtype == np.uint8 and D.dtype == np.float32
    assert np.array_equal(f.gt_pose, day.gt.poses[3]) and f.timestamp == day.timestamps[3]
    rig = day.rig
    assert rig.rectified and rig.baseline == pytest.approx(0.5)
    assert np.allclose(rig.T_left_right[:3, 3], [0.5, 0, 0]) and np.allclose(rig.T_left_right[:3, :3], np.eye(3))
    assert L.std() > 30 and (D == 0).any() and (D > 0).mean() > 0.5  # textured, some sky


def test_read_renders_only_the_sensors_asked_for(night):
    """Dataset.read: a reference frame read for verification (one image and its depth) is the
    full frame's, without the right view or the scan."""
    full, part = night[5], night.read(5, ("left", "depth"))
    assert set(part.images) == {"left", "depth"} and part.points is None
    np.testing.assert_array_equal(part.images["left"], full.images["left"])
    np.testing.assert_array_equal(part.images["depth"], full.images["depth"])
    assert set(night.read(5, ("right",)).images) == {"right"}
    np.testing.assert_array_equal(night.read(5).images["right"], full.images["right"])


def _checker_world() -> World:
    """One wall at x = 10 m facing -x, textured with 64-texel checker squares."""
    S = tx.TILE
    yy, xx = np.mgrid[0:S, 0:S]
    tile = np.where(((yy // 64) + (xx // 64)) % 2 == 0, 40, 215).astype(np.uint8)
    import cv2

    levels = [np.stack([tile, np.zeros_like(tile)], -1)[None]]
    for _ in range(1, tx.LEVELS):
        levels.append(cv2.pyrDown(levels[-1][0], borderType=cv2.BORDER_WRAP)[None])
    atlas = tx.Atlas(*tx.wrap_strip(levels))
    seg = Segments(np.array([[10.0, -10.0]]), np.array([[10.0, 10.0]]), np.array([0.0]), np.array([12.0]),
                   np.array([0]), np.array([7.0]), np.array([tx.TEXEL]), np.array([KIND_FACADE]), np.array([False]))
    circ = Circles(np.zeros((0, 2)), *(np.zeros(0) for _ in range(6)))
    town = build_world(0)
    return World(0, seg, circ, np.zeros((0, 3)), atlas, town.ground, town.route, town.route_s)


def test_projected_corners_found_subpixel(day):
    """Known 3-D checker corners, projected with the rig's K, are where the renderer drew them."""
    import cv2

    world = _checker_world()
    K = day.rig.left.K
    yaw, origin = 0.03, np.array([0.3, -0.2, CAM_HEIGHT])
    vb = render_view(world, origin, yaw, CameraRays.from_K(K, 512, 384), 200.0)
    img = vb.albedo.astype(np.float32)
    # Corners: texel boundaries at u, v = 64 m - 0.5 (texel centres are integer coordinates).
    u0, sc = 7.0, tx.TEXEL
    s = (64 * np.arange(1, 8) - 0.5 - u0) * sc  # metres along the wall (from p0, i.e. +y)
    z = tx.TILE * sc - (64 * np.arange(1, 8) - 0.5) * sc
    S_, Z_ = np.meshgrid(s, z)
    pw = np.stack([np.full(S_.size, 10.0), -10.0 + S_.ravel(), Z_.ravel()], axis=1)
    from slam.datasets.synthetic.traversal import level_camera_pose

    T_wc = level_camera_pose(*origin, yaw)
    pc = transform_points(inverse(T_wc), pw)
    uv = day.rig.left.project(pc)
    inside = (uv[:, 0] > 12) & (uv[:, 0] < 500) & (uv[:, 1] > 12) & (uv[:, 1] < 372)
    uv = uv[inside]
    assert len(uv) >= 8
    start = (uv + [1.3, -1.1]).astype(np.float32).reshape(-1, 1, 2)
    found = cv2.cornerSubPix(img, start, (6, 6), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    err = np.linalg.norm(found.reshape(-1, 2) - uv, axis=1)
    assert np.median(err) < 0.1 and err.max() < 0.3, err
    # The depth buffer there is the corners' camera z.
    d = vb.depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert np.allclose(d, pc[inside, 2], rtol=0.02)


def test_town_points_project_onto_their_pixels(day):
    """World points of the real town (from the renderer's hit buffer) reproject to their pixel."""
    vb, _ = day.view(10)
    T = day.gt.poses[10]
    v, u = np.nonzero(vb.depth > 0)
    sel = np.random.default_rng(0).choice(len(u), 500, replace=False)
    pw = vb.xyz[v[sel], u[sel]].astype(np.float64)
    pc = transform_points(inverse(T), pw)
    uv = day.rig.left.project(pc)
    assert np.abs(uv - np.stack([u[sel], v[sel]], 1)).max() < 0.05
    assert np.allclose(pc[:, 2], vb.depth[v[sel], u[sel]], rtol=1e-4)


def test_depth_is_the_analytic_ground_plane_depth(day):
    vb, _ = day.view(5)
    fy, cy = day.rig.left.fy, day.rig.left.cy
    h = day.gt.poses[5][2, 3]
    v, u = np.nonzero(vb.kind == KIND_GROUND)
    assert len(v) > 20000
    expected = h * fy / (v - cy)
    assert np.allclose(vb.depth[v, u], expected, rtol=1e-5)


def test_stereo_disparity_is_fx_b_over_depth(day):
    import cv2

    f = day[8]
    D = f.images["depth"]
    fx, b = day.rig.left.fx, day.rig.baseline
    # Geometry: the right view sees the same depth at u - fx * b / depth.
    vr, _ = day.view(8, "right")
    v, u = np.nonzero((D > 2) & (D < 60))
    ur = u - fx * b / D[v, u]
    ok = ur > 1
    ui = np.floor(ur[ok]).astype(int)
    same = np.abs(vr.depth[v[ok], ui] - D[v[ok], u[ok]]) < 0.01 * D[v[ok], u[ok]]
    assert same.mean() > 0.9
    # Images: semi-global matching recovers that disparity on the rendered textures.
    sgbm = cv2.StereoSGBM_create(0, 64, 5, P1=8 * 25, P2=32 * 25, uniquenessRatio=10, mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(f.images["left"], f.images["right"]).astype(np.float32) / 16.0
    m = (disp > 1) & (D > 3) & (D < 40)
    m[:, :80] = False
    assert m.mean() > 0.25
    err = np.abs(disp[m] - fx * b / D[m])
    assert np.median(err) < 0.5 and (err < 1.0).mean() > 0.85  # SGBM: ~0.3 px sub-pixel locking


def test_same_seed_identical_other_seed_differs(night):
    import pickle

    fresh = build_world.__wrapped__(0)  # generated again, not the cached world
    assert np.array_equal(fresh.atlas.strip, night.world.atlas.strip)
    assert np.array_equal(fresh.ground.pyramid[0], night.world.ground.pyramid[0])
    assert np.array_equal(fresh.segments.p0, night.world.segments.p0) and np.array_equal(fresh.route, night.world.route)
    again = pickle.loads(pickle.dumps(SyntheticDataset("night", seed=0, frames=N)))
    assert np.array_equal(night[7].images["left"], again[7].images["left"])
    assert np.array_equal(night[7].images["right"], again[7].images["right"])
    assert np.array_equal(night.gt.poses, again.gt.poses)
    other = SyntheticDataset("night", seed=1, frames=N)
    assert not np.allclose(night.gt.positions, other.gt.positions)
    a, b = night[7].images["left"].astype(float), other[7].images["left"].astype(float)
    assert np.abs(a - b).mean() > 10


def test_route_revisits_itself():
    full = SyntheticDataset("day", lidar=False)
    assert 400 <= len(full) <= 650 and 1100 < full.gt.path_length() < 1500
    p = full.gt.positions[:, :2]
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    gap = np.abs(np.subtract.outer(full.timestamps, full.timestamps)) > 60.0
    revisit = (d < 3.0) & gap
    frames_revisited = revisit.any(axis=1)
    s = full.path.s
    assert frames_revisited.sum() > 120
    assert s[frames_revisited].max() - s[frames_revisited & (s > 700)].min() > 300  # a long stretch driven twice


def test_traversals_differ_in_path():
    day, night = SyntheticDataset("day", lidar=False), SyntheticDataset("night", lidar=False)
    pd, pn = day.gt.positions[:, :2], night.gt.positions[:, :2]
    assert np.linalg.norm(pd[0] - pn[0]) > 5.0  # different start point
    assert len(day) != len(night)  # different speed profile
    # Lateral offset to the other traversal's path (nearest point on its polyline, via dense resampling).
    from scipy.spatial import cKDTree

    dense = np.concatenate([np.linspace(pd[i], pd[i + 1], 20, endpoint=False) for i in range(len(pd) - 1)])
    dist, _ = cKDTree(dense).query(pn[10:-10])
    assert 0.15 < np.median(dist) < 1.2 and dist.max() < 2.0


def test_gps_rate_and_noise():
    ds = SyntheticDataset("rain", lidar=False)
    fixes = ds.gps_track()
    rate = len(fixes) / (ds.timestamps[-1] - ds.timestamps[0])
    assert 0.9 < rate < 1.1
    idx = np.searchsorted(ds.timestamps, [g.timestamp for g in fixes])
    err = np.array([g.position for g in fixes]) - ds.gt.positions[idx]
    horiz = np.linalg.norm(err[:, :2], axis=1) / np.sqrt(2)
    assert 1.0 < np.sqrt((horiz**2).mean()) < 3.5
    assert ds[1].gps is None and ds[0].gps is not None and fixes[0].latlon is not None


def test_lidar_points_lie_on_the_world(day):
    f = day[12]
    pts = f.points
    assert pts.shape[1] == 3 and len(pts) > 10000
    pw = transform_points(f.gt_pose, pts)
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 80.0 + 1e-6
    ground = np.abs(pw[:, 2]) < 1e-6
    assert 0.2 < ground.mean() < 0.95
    # Points in the camera's view agree with the depth image.
    front = pts[:, 2] > 1.0
    uv = day.rig.left.project(pts[front])
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < 511) & (uv[:, 1] >= 0) & (uv[:, 1] < 383)
    D = f.images["depth"][np.round(uv[ok, 1]).astype(int), np.round(uv[ok, 0]).astype(int)]
    z = pts[front][ok, 2]
    good = np.abs(D - z) < 0.05 * z
    assert good.mean() > 0.8


def _klt_pnp_errors(ds: SyntheticDataset, start: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """GFTT + KLT from frame i to i+1, PnP with frame i's depth: translation errors and inliers."""
    import cv2

    from slam.geometry import relative

    K = ds.rig.left.K
    frames = [ds[i] for i in range(start, start + n + 1)]
    errs, inl = [], []
    for a, b in zip(frames[:-1], frames[1:]):
        g0, g1, D = a.images["left"], b.images["left"], a.images["depth"]
        p0 = cv2.goodFeaturesToTrack(g0, 600, 0.01, 7)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, None, winSize=(21, 21), maxLevel=4)
        p0, p1, st = p0.reshape(-1, 2), p1.reshape(-1, 2), st.ravel() == 1
        d = D[np.round(p0[:, 1]).astype(int), np.round(p0[:, 0]).astype(int)]
        ok = st & (d > 0) & (d < 60)
        X = np.c_[(p0[ok, 0] - K[0, 2]) / K[0, 0] * d[ok], (p0[ok, 1] - K[1, 2]) / K[1, 1] * d[ok], d[ok]]
        _, rvec, tvec, inliers = cv2.solvePnPRansac(X, p1[ok], K, None, reprojectionError=2.0, iterationsCount=200)
        T_ba = np.eye(4)
        T_ba[:3, :3], T_ba[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        T_ab_gt = relative(a.gt_pose, b.gt_pose)
        errs.append(np.linalg.norm(inverse(T_ba)[:3, 3] - T_ab_gt[:3, 3]))
        inl.append(0 if inliers is None else len(inliers))
    return np.array(errs), np.array(inl)


def test_texture_supports_feature_tracking(day, night):
    """Corners survive frame to frame (day always, night mostly): KLT + PnP recovers the motion."""
    err, inl = _klt_pnp_errors(day, 0, 10)  # ~3 m steps: 3 px reprojection, crude one-shot PnP
    assert (err < 0.25).mean() >= 0.7 and np.median(inl) > 60, (err, inl)
    err, inl = _klt_pnp_errors(night, 0, 10)
    assert (err < 0.4).mean() >= 0.6 and np.median(inl) > 30, (err, inl)


def test_render_command_writes_a_contact_sheet(tmp_path):
    import cv2

    from slam.cli import main

    out = tmp_path / "sheet.png"
    assert main(["render", "--sequence", "synthetic-night", "--sheet", str(out), "--frames", "2", "-q"]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (4 * 288, 2 * 384)  # one row per condition, tiles 384 wide
    rows = img.reshape(4, 288, 2 * 384).astype(float).mean(axis=(1, 2))
    assert rows[0] < rows[1] - 30 and rows[2] > rows[1]  # night darker than day, snow brighter
    assert main(["render", "--sequence", "synthetic:fog", "--sheet", str(out)]) == 1


def test_lidar_scans_support_icp():
    """kiss-icp tracks the drive from the LiDAR alone (the dithered beams keep the flat road from
    pinning ICP to zero motion)."""
    pytest.importorskip("kiss_icp")
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    ds = SyntheticDataset("day", frames=30, width=64, height=48)
    cfg = KISSConfig()
    cfg.data.max_range, cfg.data.deskew, cfg.mapping.voxel_size = 100.0, False, 1.0
    icp = KissICP(cfg)
    est = []
    for i in range(len(ds)):
        pts = ds[i].points
        icp.register_frame(pts, np.zeros(len(pts)))
        est.append(icp.last_pose.copy())
    est = np.array(est)
    gt = inverse(ds.gt.poses[0]) @ ds.gt.poses
    err = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert err[-1] < 0.05 * ds.gt.path_length() and np.median(err) < 0.5, err
