"""The anchor fit recovers a known session-to-map motion from matched places."""

import numpy as np
import pytest

from slam.geometry import from_rotvec, inverse, make_pose
from slam.pipeline.relocalize import fit_anchor


def _path(n=8, step=4.0, turn=0.05):
    poses, T = [], np.eye(4)
    for _ in range(n):
        poses.append(T.copy())
        T = T @ from_rotvec([0, 0, turn], [step, 0, 0])
    return np.stack(poses)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_fit_recovers_anchor(yaw):
    local = _path()
    T_map_session = from_rotvec([0, 0, yaw], [120.0, -40.0, 2.0])
    ref = T_map_session @ local
    rng = np.random.default_rng(0)
    ref[:, :2, 3] += rng.normal(0, 0.3, (len(ref), 2))  # places are not exactly where the query is
    fit = fit_anchor(local, ref, (0, 1))
    D = inverse(T_map_session) @ fit.T_map_session
    assert np.linalg.norm(D[:3, 3]) < 1.0
    assert np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1))) < 3.0
    assert fit.rms_m < 1.0


def test_inconsistent_matches_have_large_residual():
    local = _path()
    ref = local.copy()
    ref[3, :3, 3] += [40.0, 25.0, 0.0]  # one match to a far place
    fit = fit_anchor(local, ref, (0, 1))
    assert fit.rms_m > 5.0


def test_camera_frame_conventions():
    """Body frames with y down (camera convention) in an x-z ground plane."""
    C = make_pose(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float), np.zeros(3))  # z-up -> y-down body
    local = C @ _path() @ inverse(C)
    T_map_session = C @ from_rotvec([0, 0, 0.7], [10.0, 5.0, 0.0]) @ inverse(C)
    ref = T_map_session @ local
    fit = fit_anchor(local, ref, (0, 2))
    assert np.allclose(fit.T_map_session, T_map_session, atol=1e-6)
