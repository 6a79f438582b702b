"""Oxford RobotCar: the loader ``robotcar`` and the traversals of the DeepSeqSLAM paper.

Registered names (under the data root): robotcar-day 2015-05-19-14-06-38, robotcar-night
2014-12-10-18-10-50, robotcar-snow 2015-02-03-08-45-10, robotcar-rain 2015-10-29-12-18-17; the
non-day ones localize against robotcar-day by default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.datasets.robotcar.sdk import URL

LAYOUT = ("<traversal>/stereo/{left,centre,right}/<timestamp_us>.png (raw Bayer GBRG 1280x960), "
          "stereo.timestamps, [gps/gps.csv, gps/ins.csv], [vo/vo.csv]; SDK models/ and extrinsics/ in "
          "<traversal>/../robotcar-sdk or $SLAM_DATA/robotcar-sdk")

TRAVERSALS = {
    "day": "2015-05-19-14-06-38",
    "night": "2014-12-10-18-10-50",
    "snow": "2015-02-03-08-45-10",
    "rain": "2015-10-29-12-18-17",
}


def open_robotcar(path: Path | str, name: str | None = None, condition: str = "", on_bad_frame: str = "raise",
                  cameras: Sequence[str] = ("left", "right"), sdk_root: Path | str | None = None,
                  undistort: bool | None = None, utm_origin: tuple[float, float] | None = None):
    """Open a RobotCar traversal folder. undistort: None = use the SDK's LUTs when present, True =
    require them, False = never. sdk_root: folder with models/ and extrinsics/."""
    from slam.datasets.robotcar.dataset import UTM_ORIGIN, RobotCarDataset

    root = Path(path)
    return RobotCarDataset(root, name or root.name, condition, on_bad_frame, tuple(cameras), sdk_root, undistort,
                           UTM_ORIGIN if utm_origin is None else utm_origin)


register_loader(LoaderInfo("robotcar", open_robotcar, "Oxford RobotCar traversal (Bayer stereo, INS, GPS, VO)",
                           LAYOUT, URL))
for _cond, _folder in TRAVERSALS.items():
    register_sequence(SequenceInfo(
        f"robotcar-{_cond}", "robotcar", f"robotcar/{_folder}", _cond,
        None if _cond == "day" else "robotcar-day", {"name": f"robotcar-{_cond}", "condition": _cond}))
