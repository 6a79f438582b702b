"""A session you can watch: the loop's products as a rerun recording (``slam run --rerun out.rrd``,
``--viewer``); needs the optional extra ``pip install -e ".[viewer]"`` (rerun-sdk).

Live: ``SessionRecorder.frame`` is called by the loop after each frame (``--viewer`` shows the
session as it runs; the loop hands over what it decided, the viewer decides nothing); every frame
is one step of the ``frame`` timeline (``time``: seconds since the first frame). Ground truth is
only displayed (the loader's pose, in the map frame through the map's T_gt_map), never fed back.
Entities, all in the map frame under ``world``:

  world/map/cloud                 Points3D, static (when the map has a point cloud)
  world/map/keyframes, .../path   Points3D / LineStrips3D, static
  world/estimate/path/<segment>   LineStrips3D growing with the online estimate (NaN while lost)
  world/estimate/camera           Transform3D per frame; Clear while lost (the frustum hides)
  world/estimate/camera/frustum   Pinhole from the rig's K (when the query rig has one)
  world/ground_truth/path/<seg>   LineStrips3D growing; .../position Points3D per frame (with GT)
  world/matches/accepted|rejected LineStrips3D query pose -> matched keyframe, Clear without one
  camera/image                    EncodedImage (JPEG) per frame: the image place recognition saw
  state/localized, state/claimed  Scalars per frame (1 tracking / claimed, 0 not)
  state/sigma_m, state/error_m    Scalars where finite; state/log, matches/log: TextLog
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.errors import ConfigError

log = logging.getLogger(__name__)

INSTALL_HINT = 'pip install -e ".[viewer]"'
# A growing line is re-logged every frame; in segments of this many frames the recording holds
# O(frames x SEGMENT) points instead of O(frames^2) (a 4000-frame run: ~5 MB, not ~100 MB).
SEGMENT = 100
MAX_IMAGE_WIDTH = 640  # the recorded image is for looking at: JPEG, at most this wide
JPEG_QUALITY = 80
FRUSTUM_SHARE = 0.03  # frustum depth as a share of the map's extent: visible at any scale
VIEWER_FLUSH_S = 60.0  # how long the end of the session waits for a spawned viewer to take the data
MAX_CLOUD_POINTS = 500_000  # more slows the viewer without showing more
ESTIMATE_RGB, GT_RGB, MAP_RGB = (40, 120, 255), (120, 120, 120), (255, 150, 30)
ACCEPTED_RGB, REJECTED_RGB = (40, 200, 60), (230, 40, 40)


@dataclass(frozen=True)
class ViewerOptions:
    """rrd: write the recording to this file; spawn: also stream it to a rerun viewer (needs a display)."""

    rrd: Path | None = None
    spawn: bool = False

    @property
    def enabled(self) -> bool:
        return self.rrd is not None or self.spawn


def has_display() -> bool:
    """Whether a viewer window can open here (Linux/BSD: an X11 or Wayland display)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_viewer(opts: ViewerOptions) -> ViewerOptions:
    """Checked before the session runs (a missing extra must not cost a whole run): rerun-sdk is
    installed; ``--viewer`` without a display is an error alone, a warning beside ``--rerun``."""
    import importlib.util

    if opts.spawn and not has_display():
        if opts.rrd is None:
            raise ConfigError("--viewer needs a display (no DISPLAY or WAYLAND_DISPLAY here): record with "
                              "--rerun out.rrd and open it with `rerun out.rrd` where there is one")
        log.warning("--viewer: no display here (no DISPLAY or WAYLAND_DISPLAY); recording to %s only", opts.rrd)
        opts = ViewerOptions(opts.rrd, False)
    if opts.enabled and importlib.util.find_spec("rerun") is None:
        raise ConfigError(f"--rerun / --viewer need rerun-sdk, an optional extra: {INSTALL_HINT}")
    return opts


def _finite_runs(P: np.ndarray) -> list[np.ndarray]:
    """(n, 3) positions with NaN rows -> the runs of >= 2 finite rows (lines break while lost)."""
    ok = np.isfinite(P).all(axis=1)
    runs, start = [], None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                runs.append(P[start:i])
            start = None
    return runs


def _log_growing(rec, base: str, P: np.ndarray, k: int, rgb: tuple[int, int, int]) -> None:
    """The line through P[:k + 1], as segment entities ``base/<s>`` (see SEGMENT)."""
    import rerun as rr

    s = k // SEGMENT
    runs = _finite_runs(P[max(s * SEGMENT - 1, 0): k + 1])  # -1: joins the previous segment
    if runs:
        rec.log(f"{base}/{s}", rr.LineStrips3D(runs, colors=rgb, radii=rr.Radius.ui_points(1.5)))


def _view_coordinates(axes: tuple[int, int]):
    """Which way is up: the axis off the ground plane. Camera-frame maps (vertical y) point y down."""
    import rerun as rr

    up = ({0, 1, 2} - set(axes)).pop()
    return {1: rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, 2: rr.ViewCoordinates.RIGHT_HAND_Z_UP}.get(
        up, rr.ViewCoordinates.RIGHT_HAND_X_UP)


def _blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial3DView(origin="world", name="map"),
        rrb.Vertical(rrb.Spatial2DView(origin="camera", name="image"),
                     rrb.TimeSeriesView(origin="state", name="state"),
                     rrb.TextLogView(name="log")),
        column_shares=[3, 2]))


def _log_map(rec, smap) -> float:
    """The static map; returns its extent (m) for sizing the frustum."""
    import rerun as rr

    from backend.map_store import load_map
    from slam.pipeline.mapfile import STORE

    rec.log("world", _view_coordinates(smap.axes), static=True)
    kf = smap.poses[:, :3, 3]
    rec.log("world/map/keyframes", rr.Points3D(kf, colors=MAP_RGB, radii=rr.Radius.ui_points(2.5)), static=True)
    rec.log("world/map/path", rr.LineStrips3D(_finite_runs(kf), colors=MAP_RGB, radii=rr.Radius.ui_points(0.75)),
            static=True)
    cloud = load_map(Path(smap.dir) / STORE, verify_checksums=False).cloud
    if cloud is not None and len(cloud):
        idx = np.arange(len(cloud))
        if len(idx) > MAX_CLOUD_POINTS:
            idx = np.random.default_rng(0).choice(idx, MAX_CLOUD_POINTS, replace=False)
        colors = None if cloud.colors is None else np.clip(cloud.colors[idx] * 255, 0, 255).astype(np.uint8)
        rec.log("world/map/cloud", rr.Points3D(cloud.points[idx], colors=colors, radii=rr.Radius.ui_points(1.0)),
                static=True)
    ok = np.isfinite(kf).all(axis=1)
    return float(np.linalg.norm(np.ptp(kf[ok], axis=0))) if ok.sum() > 1 else 1.0


def _image(frame):
    """The frame's place image, at most MAX_IMAGE_WIDTH wide, JPEG-compressed."""
    import cv2
    import rerun as rr

    from slam.pipeline.adapters import place_image

    img = place_image(frame)
    if img.shape[1] > MAX_IMAGE_WIDTH:
        h = max(1, round(img.shape[0] * MAX_IMAGE_WIDTH / img.shape[1]))
        img = cv2.resize(img, (MAX_IMAGE_WIDTH, h), interpolation=cv2.INTER_AREA)
    return rr.Image(img).compress(jpeg_quality=JPEG_QUALITY)


def _open_stream(opts: ViewerOptions, name: str):
    import rerun as rr

    rec = rr.RecordingStream("slam", recording_id=name)
    if opts.spawn:
        rec.spawn(connect=False)
        sinks = [rr.GrpcSink()] + ([rr.FileSink(str(opts.rrd))] if opts.rrd is not None else [])
        rec.set_sinks(*sinks, default_blueprint=_blueprint())
    else:
        rec.save(str(opts.rrd), default_blueprint=_blueprint())
    return rec


class SessionRecorder:
    """The rerun stream of one session: the map when opened, then one ``frame`` call per frame."""

    def __init__(self, opts: ViewerOptions, smap, rig, frames: int, name: str = "slam run") -> None:
        opts = check_viewer(opts)
        self.opts, self.smap, self.rig = opts, smap, rig
        if opts.rrd is not None:
            Path(opts.rrd).parent.mkdir(parents=True, exist_ok=True)
        self.rec = _open_stream(opts, name)
        self.extent = _log_map(self.rec, smap)
        self.T_body_cam = np.eye(4) if rig is None else np.asarray(rig.T_body_left, dtype=np.float64)
        self.T_map_gt = None if smap.T_gt_map is None else np.linalg.inv(smap.T_gt_map)
        self.est = np.full((frames, 3), np.nan)
        self.gt = np.full((frames, 3), np.nan)
        self.t0: float | None = None

    def frame(self, k: int, frame, out) -> None:
        """Frame k (``Frame``) and what the loop decided for it (``localization.FrameOutcome``)."""
        import rerun as rr

        from slam.pipeline.adapters import body_from_camera

        rec, ts = self.rec, float(frame.timestamp)
        self.t0 = ts if self.t0 is None else self.t0
        rec.set_time("frame", sequence=k)
        rec.set_time("time", duration=ts - self.t0)
        tracking = out.pose is not None and out.state.value == "tracking"
        # 1. the estimate and its camera
        if tracking:
            self.est[k] = out.pose[:3, 3]
        _log_growing(rec, "world/estimate/path", self.est, k, ESTIMATE_RGB)
        if tracking:
            T = out.pose @ self.T_body_cam
            rec.log("world/estimate/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            if self.rig is not None:
                cam = self.rig.left
                rec.log("world/estimate/camera/frustum", rr.Pinhole(
                    image_from_camera=cam.K, resolution=[cam.width, cam.height], camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=max(FRUSTUM_SHARE * self.extent, 1e-3), color=ESTIMATE_RGB))
        else:
            rec.log("world/estimate/camera", rr.Clear(recursive=True))
        # 2. ground truth (displayed only)
        if self.T_map_gt is not None and frame.gt_pose is not None:
            g = self.T_map_gt @ body_from_camera(np.asarray(frame.gt_pose, np.float64), self.rig)
            self.gt[k] = g[:3, 3]
            _log_growing(rec, "world/ground_truth/path", self.gt, k, GT_RGB)
            if np.isfinite(self.gt[k]).all():
                rec.log("world/ground_truth/position", rr.Points3D(self.gt[k], colors=GT_RGB, radii=rr.Radius.ui_points(4)))
        # 3. the place match of this frame, if any: query end at the estimate (else ground truth)
        r = out.record
        q = self.est[k] if tracking else self.gt[k]
        seg = None if r is None or not np.isfinite(q).all() else np.stack([q, self.smap.poses[r.ref_idx, :3, 3]])
        for kind, rgb in (("accepted", ACCEPTED_RGB), ("rejected", REJECTED_RGB)):
            mine = seg is not None and bool(r.accepted) == (kind == "accepted")
            rec.log(f"world/matches/{kind}", rr.LineStrips3D([seg], colors=rgb, radii=rr.Radius.ui_points(2),
                                                              labels=[r.reason or kind]) if mine else rr.Clear(recursive=False))
        if r is not None:
            rec.log("matches/log", rr.TextLog(
                f"frame {k}: reference {r.ref_idx} score {r.score:.3f} {'accepted' if r.accepted else 'rejected'}"
                f"{' (verified)' if r.verified else ''}: {r.reason}", level="INFO" if r.accepted else "WARN"))
        # 4. the image and the state
        state = out.state.value
        rec.log("camera/image", _image(frame))
        rec.log("state/localized", rr.Scalars(float(state == "tracking")))
        rec.log("state/claimed", rr.Scalars(float(out.claimed)))
        if np.isfinite(out.sigma_m):
            rec.log("state/sigma_m", rr.Scalars(float(out.sigma_m)))
        if tracking and np.isfinite(self.gt[k]).all():
            rec.log("state/error_m", rr.Scalars(float(np.linalg.norm(self.est[k] - self.gt[k]))))
        rec.log("state/log", rr.TextLog(f"frame {k}: {state} (session {out.session}){', claimed' if out.claimed else ''}",
                                        level="INFO" if state == "tracking" else "WARN"))

    def close(self) -> Path | None:
        """Flush and close; the .rrd written (None when only spawned)."""
        opts = self.opts
        try:
            self.rec.flush(timeout_sec=VIEWER_FLUSH_S if opts.spawn else 1e38)
        except RuntimeError as exc:  # the spawned viewer did not come up: the file sink is still complete
            log.warning("rerun viewer not reachable (%s)%s", exc, f"; the recording {opts.rrd} is complete" if opts.rrd else "")
        self.rec.disconnect()  # closes the file (writes its footer)
        if opts.rrd is not None:
            log.info("rerun recording: %s (open it with `rerun %s`)", opts.rrd, opts.rrd)
        return None if opts.rrd is None else Path(opts.rrd)
