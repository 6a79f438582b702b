"""EuRoC ASL-layout writer for the loader tests (published MH_01 calibration)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from slam.geometry import from_euler_zyx


# ---------------------------------------------------------------- EuRoC (MH_01 published calibration)

EUROC_T_BS0 = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                        [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                        [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
                        [0.0, 0.0, 0.0, 1.0]])
EUROC_T_BS1 = np.array([[0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556],
                        [0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024],
                        [-0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038],
                        [0.0, 0.0, 0.0, 1.0]])
EUROC_CAMS = {
    "cam0": ([458.654, 457.296, 367.215, 248.375], [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05], EUROC_T_BS0),
    "cam1": ([457.587, 456.134, 379.999, 255.238], [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05], EUROC_T_BS1),
}
EUROC_T0_NS = 1403636579763555584
# points seen by the rig, in the raw cam0 frame (metres); drawn as blobs into the raw images
EUROC_POINTS_CAM0 = np.array([[0.3, -0.2, 2.0], [-0.6, 0.4, 4.0], [0.0, 0.0, 8.0]])


def _sensor_yaml(name: str) -> str:
    intr, dist, T = EUROC_CAMS[name]
    rows = ",\n         ".join(", ".join(repr(float(v)) for v in r) for r in T)
    return (f"# General sensor definitions.\nsensor_type: camera\ncomment: VI-Sensor {name} (MT9M034)\n\n"
            f"# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [{rows}]\n\n"
            f"# Camera specific definitions.\nrate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\n"
            f"intrinsics: {intr} #fu, fv, cu, cv\ndistortion_model: radial-tangential\n"
            f"distortion_coefficients: {dist}\n\n")


def euroc_body_pose(t: float) -> np.ndarray:
    """T_world_body at t seconds after the first image: constant-rate turn, linear motion."""
    return from_euler_zyx(0.05 * t, -0.02 * t, 0.3 * t, [1.0 + 0.5 * t, 2.0 - 0.2 * t, 1.0 + 0.1 * t])


def _blobs(points_uv: np.ndarray, sigma: float = 1.2) -> np.ndarray:
    yy, xx = np.mgrid[0:480, 0:752]
    img = np.zeros((480, 752))
    for u, v in points_uv:
        img += 250.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2))
    return np.clip(img, 0, 255).astype(np.uint8)


def write_euroc(root: Path, n: int = 3, gt: bool = True, blobs: bool = True, t0_ns: int = EUROC_T0_NS) -> Path:
    """<root>/mav0 with cam0/cam1 (data.csv, sensor.yaml, data/<ns>.png) and 200 Hz ground truth.
    Images show EUROC_POINTS_CAM0 (the same points in every frame) projected with the distortion."""
    mav0 = root / "mav0"
    stamps = [t0_ns + k * 50_000_000 for k in range(n)]
    p0 = EUROC_POINTS_CAM0
    p1 = (np.linalg.inv(EUROC_T_BS1) @ EUROC_T_BS0 @ np.c_[p0, np.ones(len(p0))].T).T[:, :3]
    for name, pts in (("cam0", p0), ("cam1", p1)):
        d = mav0 / name / "data"
        d.mkdir(parents=True)
        intr, dist, _ = EUROC_CAMS[name]
        K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1]])
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(dist))
        img = _blobs(uv.reshape(-1, 2)) if blobs else np.full((480, 752), 128, np.uint8)
        for ts in stamps:
            cv2.imwrite(str(d / f"{ts}.png"), img)
        (mav0 / name / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(f"{ts},{ts}.png\n" for ts in stamps))
        (mav0 / name / "sensor.yaml").write_text(_sensor_yaml(name))
    if gt:
        g = mav0 / "state_groundtruth_estimate0"
        g.mkdir()
        head = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
                "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                "b_a_RS_S_z [m s^-2]\n")
        from slam.geometry import to_quat

        rows = []
        # 200 Hz, offset by 1.3 ms from the images so that every image pose is interpolated
        for k in range(int(n * 10) + 4):
            t_ns = t0_ns - 10_000_000 + 1_300_000 + k * 5_000_000
            T = euroc_body_pose((t_ns - t0_ns) * 1e-9)
            x, y, z, w = to_quat(T)
            vals = list(T[:3, 3]) + [w, x, y, z] + [0.0] * 9
            rows.append(f"{t_ns}," + ",".join(f"{v:.9f}" for v in vals) + "\n")
        (g / "data.csv").write_text(head + "".join(rows))
    return root
