"""What the file-based loaders share: lazy image reading, the bad-frame policy, timestamp checks,
text/csv parsing with line-numbered errors, and a Dataset base class built on a list of frames.

Bad-frame policy (``on_bad_frame``):
- ``"raise"`` (default): a missing or unreadable frame file raises a DatasetError naming the file.
- ``"skip"``: a frame whose file is missing when the dataset is opened is left out of the index;
  a frame that fails to decode is left out while iterating. Every skipped frame is logged as a
  warning and recorded in ``dataset.skipped`` (index, file, reason); nothing is dropped silently.
  Indexing a frame that fails to decode (``ds[i]``) still raises, since there is no frame to return.
"""

from slam.datasets.common.files import (
    IMAGE_SUFFIXES,
    BadFrameError,
    CsvTable,
    check_increasing,
    depth_to_metres,
    list_images,
    parse_floats,
    read_csv,
    read_image,
    require_dir,
    require_file,
    text_lines,
)
from slam.datasets.common.frames import (
    BadFramePolicy,
    FileDataset,
    FrameRecord,
    SkippedFrame,
    bad_frame_policy,
)
from slam.datasets.common.geo import latlon_to_enu, poses_at

__all__ = [
    "IMAGE_SUFFIXES", "BadFrameError", "BadFramePolicy", "CsvTable", "FileDataset", "FrameRecord", "SkippedFrame",
    "bad_frame_policy", "check_increasing", "depth_to_metres", "latlon_to_enu", "list_images", "parse_floats",
    "poses_at", "read_csv", "read_image", "require_dir", "require_file", "text_lines",
]
