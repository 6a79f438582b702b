"""Resumable stages: a marker per finished stage in the map folder, keyed by what the stage used.

``stages/<name>.json`` holds the stage's fingerprint (a hash of the config and inputs it depends
on). A stage whose marker matches is skipped and its saved products are loaded; one whose inputs
changed reruns. Products are written atomically before the marker, so an interrupted stage is
simply redone.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from slam.fileio import atomic_write_json


def fingerprint(*parts: Any) -> str:
    """A short stable hash of JSON-serialisable parts."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class StageStore:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.dir = self.root / "stages"

    def _marker(self, name: str) -> Path:
        return self.dir / f"{name}.json"

    def done(self, name: str, fp: str) -> bool:
        m = self._marker(name)
        if not m.exists():
            return False
        try:
            return json.loads(m.read_text()).get("fingerprint") == fp
        except (OSError, ValueError):
            return False

    def mark(self, name: str, fp: str, **info: Any) -> None:
        atomic_write_json(self._marker(name), {"fingerprint": fp, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **info})

    def invalidate(self, name: str) -> None:
        m = self._marker(name)
        if m.exists():
            m.unlink()
