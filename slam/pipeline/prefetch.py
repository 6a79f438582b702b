"""Frames read ahead of the loop: the next frames of a traversal are loaded (or rendered) in a
background thread while the loop works on the current one.

Threads, not processes: decoding (OpenCV) and rendering (NumPy) release the GIL for most of their
time, a frame is handed over without a copy, and a dataset object (an open file list, a rendered
world of ~55 MB) need not be pickled into another process. Only this thread reads the dataset it
is given. An error reading frame k is raised in the loop at frame k, as a plain read would.
"""

from __future__ import annotations

import queue
import threading
from typing import Iterator

from slam.pipeline.timing import StageClock

_END = object()


class Prefetch:
    """Iterate ``dataset[start .. frames-1]`` with up to ``depth`` frames read ahead (depth 0: plain
    reads). Use as a context manager so the reader stops when the loop ends early (an error, Ctrl-C)."""

    def __init__(self, dataset, frames: int, depth: int = 4, start: int = 0) -> None:
        self.dataset, self.frames, self.depth, self.start = dataset, int(frames), max(0, int(depth)), int(start)
        self._q: queue.Queue = queue.Queue(maxsize=max(1, self.depth))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.clock = StageClock()  # the reader thread's own time (overlapped with the loop); only it writes

    def _read(self) -> None:
        try:
            for k in range(self.start, self.frames):
                if self._stop.is_set():
                    return
                with self.clock("dataset read / render"):
                    item = self.dataset[k]
                if not self._put(item):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the loop, raised there
            self._put(exc)
            return
        self._put(_END)

    def _put(self, item) -> bool:
        """Into the queue once there is room; False when the loop stopped meanwhile."""
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator:
        if self.depth == 0:
            for k in range(self.start, self.frames):
                yield self.dataset[k]
            return
        self._thread = threading.Thread(target=self._read, name="slam-prefetch", daemon=True)
        self._thread.start()
        while True:
            item = self._q.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def timing(self) -> dict[str, dict[str, float]]:
        """The reader thread's time, as ``timing.StageClock.to_json`` (empty at depth 0)."""
        return self.clock.to_json()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> "Prefetch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
