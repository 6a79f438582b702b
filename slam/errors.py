"""The SlamError tree. The CLI turns any of these into one line on stderr and exit code 1."""

from __future__ import annotations

from pathlib import Path


class SlamError(Exception):
    """Base of every error the application reports to a user."""


class ConfigError(SlamError):
    """A configuration file or option is invalid."""


class DatasetError(SlamError):
    """A dataset is missing, incomplete or malformed."""


class DatasetNotFoundError(DatasetError):
    """A dataset folder does not exist; the message names the expected layout and source."""

    def __init__(self, path: Path | str, layout: str = "", url: str = "") -> None:
        msg = f"dataset not found: {path}"
        if layout:
            msg += f"; expected layout: {layout}"
        if url:
            msg += f"; the dataset is published at {url}"
        super().__init__(msg)
        self.path = Path(path)


class UnknownSequenceError(DatasetError):
    """A sequence name is neither registered nor of the form LOADER:PATH."""


class FileFormatError(SlamError):
    """A file does not parse. Names the file, the line (1-based) and what was expected."""

    def __init__(self, path: Path | str, expected: str, line: int | None = None, got: str | None = None) -> None:
        where = f"{path}" + (f":{line}" if line is not None else "")
        msg = f"{where}: expected {expected}"
        if got is not None:
            shown = got if len(got) <= 80 else got[:77] + "..."
            msg += f", got {shown!r}"
        super().__init__(msg)
        self.path = Path(path)
        self.line = line


class TrajectoryError(SlamError):
    """Trajectories cannot be compared (empty, no common timestamps, too short)."""


class EvaluationError(SlamError):
    """A metric cannot be computed from the given inputs."""


class MapError(SlamError):
    """A saved map is missing, truncated or of another format version."""


class SessionStoppedError(SlamError):
    """A localization session could not go on (e.g. its pose graph became ill-posed); the frames
    processed until then were evaluated and written, and the message says where."""
