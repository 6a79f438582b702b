"""The embedded default dataset: a procedurally rendered town driven four times (day, night,
snow, rain) with stereo, depth, LiDAR, GPS and exact ground truth. Registers the loader
``synthetic`` (``synthetic:night``) and the sequences ``synthetic-{day,night,snow,rain}``."""

from slam.datasets.registry import LoaderInfo, SequenceInfo, register_loader, register_sequence
from slam.datasets.synthetic.dataset import SyntheticDataset, make_rig, open_synthetic
from slam.datasets.synthetic.traversal import CONDITIONS

register_loader(LoaderInfo(
    "synthetic", open_synthetic,
    "procedurally rendered town: stereo, depth, LiDAR, GPS, ground truth (synthetic:day|night|snow|rain)",
    layout="generated, no files", url="", needs_path=False))
for _c in CONDITIONS:
    register_sequence(SequenceInfo(f"synthetic-{_c}", "synthetic", None, _c,
                                   None if _c == "day" else "synthetic-day", {"condition": _c, "name": f"synthetic-{_c}"}))

__all__ = ["SyntheticDataset", "make_rig", "open_synthetic", "CONDITIONS"]
