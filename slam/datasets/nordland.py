"""Nordland railway (NRK "Nordlandsbanen"): four frame-aligned seasons of one 728 km route.

Layout: ``<root>/nordland/<season>/images-00010.png ...`` (every 10th frame of the 1-fps videos, so
the number in the name is the video second) and ``<root>/nordland/gps/<season>.csv`` (one row a
second: ``tid,lat,lon,speed,course,alt``, lat/lon in 1e-5 degrees, tid = hhmmsscc clock time).

The GPS logs are not synchronised with the frames and no frame-to-row map is published. Because the
seasons are frame-aligned (same file name = same place), we build ONE per-frame track for the route
and give it to every season. The mapping (measured, see ``build_track``): the summer video runs in
real time with the summer log, video second ``f`` = log clock time ``t_first_row + f - 170 s``.
The 170 s offset maximises the correlation between image motion (mean absolute change between
consecutive frames) and "GPS speed > 0.5 m/s": 0.80 over the route, the same offset (165-175 s) in
each sixth of it, so there is no drift. Glitch rows (fixes far from their neighbours, zero or
missing fields) are dropped and the track is interpolated in time over GPS gaps (tunnels).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.datasets.base import Dataset, Frame, GpsFix
from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.errors import DatasetError, DatasetNotFoundError, FileFormatError
from slam.geometry import Trajectory

log = logging.getLogger(__name__)

SEASONS = ("summer", "winter", "fall", "spring")
LAYOUT = (
    "nordland/<season>/images-00010.png ... (one season folder per traversal, file number = video "
    "second) and nordland/gps/<season>.csv (tid,lat,lon,speed,course,alt)"
)
URL = "https://nrkbeta.no/2013/01/15/nordlandsbanen-minute-by-minute-season-by-season/"
_NAME = re.compile(r"images-(\d+)\.png$")

TRACK_SEASON = "summer"  # the log the summer video runs in real time with
VIDEO_OFFSET_S = 170.0  # video second f = summer log time (from its first row) + f - 170 s
GLITCH_M = 500.0  # a fix this far from the running median of its neighbours is a glitch
GPS_SIGMA_M = 5.0  # nominal 1-sigma of the consumer GPS fixes (horizontal)

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class NordlandTrack:
    """One per-frame track of the route.

    video_seconds: (N,) float64, the frame numbers (video seconds).
    enu: (N, 3) float64 metres, east-north-up about the first fix.
    latlon: (N, 2) float64 degrees.
    heading: (N,) float64 radians, yaw of the direction of travel (east = 0, counter-clockwise).
    origin: (lat, lon, alt) of the ENU origin.
    """

    video_seconds: np.ndarray
    enu: np.ndarray
    latlon: np.ndarray
    heading: np.ndarray
    origin: tuple[float, float, float]


def _ecef(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray) -> np.ndarray:
    la, lo = np.radians(lat), np.radians(lon)
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(la) ** 2)
    return np.stack(
        [(n + alt) * np.cos(la) * np.cos(lo), (n + alt) * np.cos(la) * np.sin(lo),
         (n * (1 - _WGS84_E2) + alt) * np.sin(la)], axis=-1)


def latlon_to_enu(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """WGS84 (degrees, metres) -> (N, 3) ENU metres about ``origin``; exact ECEF rotation, no flat-earth
    approximation (the route spans 4 degrees of latitude)."""
    d = _ecef(lat, lon, alt) - _ecef(np.array(origin[0]), np.array(origin[1]), np.array(origin[2]))
    la, lo = np.radians(origin[0]), np.radians(origin[1])
    r = np.array([[-np.sin(lo), np.cos(lo), 0.0],
                  [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                  [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
    return d @ r.T


def read_gps_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A Nordland GPS csv -> (t (K,) seconds of day, sorted, unique; rows (K, 5) lat, lon (deg), speed
    (m/s), course (deg), alt (m)). Rows with empty fields are dropped (summer has one)."""
    try:
        header = path.read_text().splitlines()[0].strip()
    except (OSError, IndexError) as exc:
        raise FileFormatError(path, "a Nordland GPS log tid,lat,lon,speed,course,alt", got=str(exc)) from exc
    if header != "tid,lat,lon,speed,course,alt":
        raise FileFormatError(path, "header tid,lat,lon,speed,course,alt", 1, header)
    try:
        a = np.genfromtxt(path, delimiter=",", skip_header=1, dtype=np.float64)
    except ValueError as exc:  # a row with another number of fields; numpy names the line
        raise FileFormatError(path, "6 comma-separated columns tid,lat,lon,speed,course,alt on every row",
                              got=str(exc).strip().splitlines()[-1]) from None
    if a.ndim != 2 or a.shape[1] != 6:
        raise FileFormatError(path, "6 comma-separated columns", got=f"shape {a.shape}")
    a = a[np.isfinite(a).all(axis=1)]
    tid = a[:, 0].astype(np.int64)
    t = (tid // 1000000) * 3600 + (tid // 10000 % 100) * 60 + (tid // 100 % 100) + (tid % 100) / 100.0
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    keep = np.r_[True, np.diff(t) > 0]
    t, a = t[keep], a[keep]
    # lat/lon are 1e-5 degrees, speed 0.01 knots (its integral matches the track length), course
    # 0.01 degrees, altitude 0.1 m.
    rows = np.stack([a[:, 1] * 1e-5, a[:, 2] * 1e-5, a[:, 3] * 0.01 * 0.514444, a[:, 4] * 0.01, a[:, 5] * 0.1], axis=1)
    return t, rows


def _drop_glitches(t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop fixes far (> GLITCH_M) from the running median of their neighbours, and zero fixes."""
    ok = (np.abs(rows[:, 0]) > 1.0) & (np.abs(rows[:, 1]) > 1.0)
    t, rows = t[ok], rows[ok]
    origin = (float(np.median(rows[:, 0])), float(np.median(rows[:, 1])), 0.0)
    xy = latlon_to_enu(rows[:, 0], rows[:, 1], np.zeros(len(rows)), origin)[:, :2]
    k = 15
    pad = np.pad(xy, ((k, k), (0, 0)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1, axis=0)  # (K, 2, 2k+1)
    med = np.median(win, axis=2)
    good = np.linalg.norm(xy - med, axis=1) < GLITCH_M
    if good.sum() < 0.9 * len(good):
        raise DatasetError(f"GPS log: {len(good) - good.sum()} of {len(good)} fixes look like glitches")
    return t[good], rows[good]


def build_track(gps_csv: Path, video_seconds: np.ndarray, offset_s: float = VIDEO_OFFSET_S) -> NordlandTrack:
    """The per-frame track: fix at log time ``t_first + f - offset_s`` for video second ``f``,
    linear in time between fixes (over GPS gaps too), clamped at the ends."""
    t, rows = _drop_glitches(*read_gps_log(gps_csv))
    tq = t[0] + np.asarray(video_seconds, dtype=np.float64) - offset_s
    lat = np.interp(tq, t, rows[:, 0])
    lon = np.interp(tq, t, rows[:, 1])
    alt = np.interp(tq, t, rows[:, 4])
    origin = (float(lat[0]), float(lon[0]), float(alt[0]))
    enu = latlon_to_enu(lat, lon, alt, origin)
    # Heading from the track itself (central differences); where the train stands still keep the
    # last heading so that stops do not spin the frame.
    d = np.gradient(enu[:, :2], axis=0)
    moving = np.linalg.norm(d, axis=1) > 1.0
    heading = np.arctan2(d[:, 1], d[:, 0])
    idx = np.maximum.accumulate(np.where(moving, np.arange(len(d)), 0))
    first = int(np.argmax(moving)) if moving.any() else 0
    heading = heading[np.where(moving[idx], idx, first)]
    return NordlandTrack(np.asarray(video_seconds, np.float64), enu, np.stack([lat, lon], 1), heading, origin)


class NordlandDataset(Dataset):
    """One season folder. ``gps_dir`` defaults to ``<folder>/../gps``; without it there is no track
    (gt and Frame.gps are None, said in the log)."""

    frame_aligned = True  # the same file name is the same place in every season

    def __init__(self, path: Path | str, gps_dir: Path | str | None = None, track_season: str = TRACK_SEASON,
                 offset_s: float = VIDEO_OFFSET_S) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetNotFoundError(self.path, LAYOUT, URL)
        named = [(int(m.group(1)), p) for p in self.path.iterdir() if (m := _NAME.search(p.name))]
        if not named:
            raise DatasetError(f"{self.path}: no images-NNNNN.png frames (expected layout: {LAYOUT})")
        named.sort()
        self.files = [p for _, p in named]
        self.video_seconds = np.array([n for n, _ in named], dtype=np.float64)
        self.name = f"nordland-{self.path.name}"
        self.condition = self.path.name
        gps = Path(gps_dir) if gps_dir is not None else self.path.parent / "gps"
        csv = gps / f"{track_season}.csv"
        self.track: NordlandTrack | None = None
        self.gt = None
        if csv.exists():
            self.track = build_track(csv, self.video_seconds, offset_s)
            self.gt = Trajectory(self.video_seconds.copy(), _poses(self.track), frame_ids=np.arange(len(self.files)))
        else:
            log.warning("%s: no GPS log %s; frames have no positions", self.path, csv)

    def __len__(self) -> int:
        return len(self.files)

    @property
    def timestamps(self) -> np.ndarray:
        return self.video_seconds.copy()

    @property
    def names(self) -> list[str]:
        """File names (the cross-season frame identity)."""
        return [p.name for p in self.files]

    @property
    def sensors(self) -> tuple[str, ...]:
        return ("rgb",)

    def _fix(self, i: int) -> GpsFix | None:
        if self.track is None:
            return None
        return GpsFix(float(self.video_seconds[i]), self.track.enu[i].copy(),
                      np.array([GPS_SIGMA_M, GPS_SIGMA_M, 2 * GPS_SIGMA_M]),
                      (float(self.track.latlon[i, 0]), float(self.track.latlon[i, 1])))

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"{self.name}: frame {index} of {len(self)}")
        i = index % len(self)
        import cv2

        img = cv2.imread(str(self.files[i]), cv2.IMREAD_COLOR)
        if img is None:
            raise FileFormatError(self.files[i], "a PNG image")
        return Frame(i, float(self.video_seconds[i]), {"rgb": cv2.cvtColor(img, cv2.COLOR_BGR2RGB)},
                     gps=self._fix(i), gt_pose=None if self.gt is None else self.gt.poses[i].copy())

    def gps_track(self) -> list[GpsFix]:
        return [f for i in range(len(self)) if (f := self._fix(i)) is not None]


def _poses(track: NordlandTrack) -> np.ndarray:
    """(N, 4, 4) T_enu_body with x along the direction of travel (heading-aligned yaw)."""
    n = len(track.enu)
    c, s = np.cos(track.heading), np.sin(track.heading)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, :3, 3] = track.enu
    return poses


def open_nordland(path: Path | str, **options) -> NordlandDataset:
    return NordlandDataset(path, **options)


register_loader(LoaderInfo("nordland", open_nordland, "Nordland railway, one season folder (64x32 frames)",
                           LAYOUT, URL))
for _season in SEASONS:
    register_sequence(SequenceInfo(f"nordland-{_season}", "nordland", f"nordland/{_season}", _season,
                                   reference=None if _season == "summer" else "nordland-summer"))
