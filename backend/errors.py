"""Backend exceptions. The backend cannot import ``slam.errors``; the slam layer wraps these."""

from __future__ import annotations


class BackendError(Exception):
    """Base class of the backend's own errors."""


class MapFormatError(BackendError):
    """A stored map is missing, truncated, corrupt, or of another format version."""

    def __init__(self, path, problem: str):
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class G2oFormatError(BackendError):
    """A g2o file could not be read as an SE(3) pose graph."""

    def __init__(self, path, problem: str):
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")
