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
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any, Callable

from slam.fileio import atomic_write_json


# How stages report progress: (stage, done, total[, state]); the localize stage adds the session's
# state. The CLI draws it (slam.commands.progress); library callers may pass None.
ProgressFn = Callable[..., None]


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

    def info(self, name: str) -> dict[str, Any]:
        """What the stage's marker recorded ({} when absent or unreadable)."""
        try:
            return json.loads(self._marker(name).read_text())
        except (OSError, ValueError):
            return {}

    def mark(self, name: str, fp: str, **info: Any) -> None:
        atomic_write_json(self._marker(name), {"fingerprint": fp, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **info})

    def invalidate(self, name: str) -> None:
        m = self._marker(name)
        if m.exists():
            m.unlink()


@dataclass(frozen=True)
class StageSpec:
    """What a stage reads: its fingerprint is computed from this declaration, never hand-listed.

    ``reads``: dotted paths into the EffectiveConfig (``"session.verification.enabled"``, ``"slam.backend"`` for
    a whole section), read after the map's scale is resolved (so derived gates count); ``after``:
    the stages whose products it consumes (their fingerprints chain in); ``version``: bump when
    the stage's code changes what it produces for the same inputs; ``derived``: cfg -> what the
    stage also depends on that no config field holds (the library's defaults for the configured
    method, which a release may change), hashed with the fields.
    """

    name: str
    version: int
    reads: tuple[str, ...] = ()
    after: tuple[str, ...] = ()
    derived: Callable[[Any], Any] | None = None


def read_field(cfg: Any, path: str) -> Any:
    """The value at a dotted ``path`` of ``cfg`` (dataclasses as dicts), for hashing."""
    obj = cfg
    for part in path.split("."):
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return asdict(obj) if is_dataclass(obj) else obj


def stage_fingerprints(specs: tuple[StageSpec, ...], cfg: Any, inputs: Any) -> dict[str, str]:
    """name -> fingerprint of every stage: its name, version, declared fields and ``inputs`` (what
    identifies the data, e.g. the reference and its loader options), chained through ``after``."""
    out: dict[str, str] = {}
    for s in specs:
        missing = [a for a in s.after if a not in out]
        if missing:
            raise ValueError(f"stage {s.name!r} comes after {missing}, which are not declared before it")
        fields = {f: read_field(cfg, f) for f in s.reads}
        if s.derived is not None:
            fields["derived"] = s.derived(cfg)
        out[s.name] = fingerprint(s.name, s.version, inputs, fields, [out[a] for a in s.after])
    return out


def dependents(specs: tuple[StageSpec, ...], field: str) -> set[str]:
    """The stages a change of config ``field`` reruns: those that read it, or a section above or
    below it, and every stage after them."""
    hit: set[str] = set()
    for s in specs:
        reads = any(field == r or field.startswith(r + ".") or r.startswith(field + ".") for r in s.reads)
        if reads or any(a in hit for a in s.after):
            hit.add(s.name)
    return hit
