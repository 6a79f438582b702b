"""Frames read ahead in a thread arrive in order, unchanged; a read error surfaces at its frame;
an early stop ends the reader."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from slam.pipeline.prefetch import Prefetch


class Frames:
    def __init__(self, n: int, bad: int | None = None, delay: float = 0.0) -> None:
        self.n, self.bad, self.delay = n, bad, delay
        self.read_by: set[str] = set()

    def __getitem__(self, k: int):
        self.read_by.add(threading.current_thread().name)
        if k == self.bad:
            raise ValueError(f"frame {k} is damaged")
        time.sleep(self.delay)
        return np.full(3, k)


@pytest.mark.parametrize("depth", [0, 1, 4])
def test_frames_in_order_and_equal_to_plain_reads(depth):
    ds = Frames(25)
    with Prefetch(ds, 25, depth) as ahead:
        got = [int(f[0]) for f in ahead]
    assert got == list(range(25))
    assert ("slam-prefetch" in ds.read_by) == (depth > 0)


def test_read_error_is_raised_at_its_frame():
    seen = []
    with pytest.raises(ValueError, match="frame 7 is damaged"):
        with Prefetch(Frames(20, bad=7), 20, 3) as ahead:
            for f in ahead:
                seen.append(int(f[0]))
    assert seen == list(range(7))


def test_early_stop_ends_the_reader():
    ahead = Prefetch(Frames(1000, delay=0.001), 1000, 2)
    with ahead:
        for f in ahead:
            if f[0] == 3:
                break
    assert ahead._thread is not None and not ahead._thread.is_alive()
    assert ahead.clock.calls["dataset read / render"] < 20  # it stopped reading ahead (bounded queue), not at the end of the traversal


def test_a_start_index():
    with Prefetch(Frames(10), 10, 2, start=6) as ahead:
        assert [int(f[0]) for f in ahead] == [6, 7, 8, 9]
