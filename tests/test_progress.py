"""Progress where stderr is no terminal (log files, CI): a start and an end line per stage and a
status line every interval. The helper on a fake clock, then a short `slam run` with stderr to a
file."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys

import pytest

from slam.commands import progress as P
from slam.errors import ConfigError

LINE = re.compile(r"^\[\s*([\d.]+) s\] (start|status|end)\s+(.*)$")


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _lines(text: str, strict: bool = True) -> list[tuple[float, str, str]]:
    """(seconds, kind, text) of the progress lines; strict: every line is one."""
    out = []
    for ln in text.splitlines():
        m = LINE.match(ln)
        assert m or not strict, ln
        if m:
            out.append((float(m.group(1)), m.group(2), m.group(3)))
    return out


def test_line_progress_on_a_fake_clock():
    clock, buf = FakeClock(), io.StringIO()
    with P.LineProgress(buf, interval=10.0, clock=clock, ticker=False) as prog:
        prog("frames", 1, 100)
        for k in range(2, 101):
            clock.t += 0.5  # 2 fps
            prog("frames", k, 100, state="lost" if k < 50 else "tracking")
        prog("frames", 100, 100)  # a repeated closing callback: no second end line
        prog("training", 0, 1)
        clock.t += 25.0
        prog.tick()  # the ticker's call: a stage that reports nothing still gets its status line
        clock.t += 1.0
        prog("training", 1, 1)
        prog("loops", 0, 4)
        clock.t += 2.0
        prog("loops", 3, 4)  # never reaches 4: ended when the command finishes
    rows = _lines(buf.getvalue())
    kinds = [(k, text.split(" ")[0].rstrip(":")) for _, k, text in rows]
    assert kinds[0] == ("start", "frames") and kinds.count(("end", "frames")) == 1
    status = [(t, text) for t, k, text in rows if k == "status" and text.startswith("frames")]
    # 99 frames over 49.5 s: a status line at each 10 s, with the rate and the latest state
    assert [t for t, _ in status] == [10.0, 20.0, 30.0, 40.0]
    assert "2.00 fps" in status[0][1] and "state lost" in status[0][1] and "state tracking" in status[-1][1]
    assert "21/100 (21%)" in status[0][1]
    end = next(text for _, k, text in rows if k == "end" and text.startswith("frames"))
    assert "(100/100) in 49.5 s" in end and "2.00 fps" in end
    assert ("status", "training") in kinds and ("end", "training") in kinds
    assert next(text for _, k, text in rows if k == "end" and text.startswith("training")).endswith("in 26.0 s")
    assert rows[-1][1:] == ("end", "loops (3/4) in 2.0 s, 1.50 fps")
    assert rows[-1][0] == pytest.approx(77.5)  # seconds since the reporter was made


def test_a_stage_reported_again_below_its_total_starts_again():
    clock, buf = FakeClock(), io.StringIO()
    with P.LineProgress(buf, interval=10.0, clock=clock, ticker=False) as prog:
        prog("pose graph", 0, 1)
        prog("pose graph", 1, 1)
        prog("pose graph", 0, 1)
        prog("pose graph", 1, 1)
    assert [k for _, k, _ in _lines(buf.getvalue())] == ["start", "end", "start", "end"]


def test_after_an_error_no_end_lines():
    buf = io.StringIO()
    with pytest.raises(RuntimeError):
        with P.LineProgress(buf, interval=10.0, clock=FakeClock(), ticker=False) as prog:
            prog("frames", 3, 10)
            raise RuntimeError("boom")
    assert [k for _, k, _ in _lines(buf.getvalue())] == ["start"]  # the CLI's error line comes last


def test_ticker_writes_status_while_no_callback_comes():
    buf = io.StringIO()
    with P.LineProgress(buf, interval=0.05) as prog:
        prog("training", 0, 1)
        import time

        time.sleep(0.4)
    assert any(k == "status" for _, k, _ in _lines(buf.getvalue()))


def test_reporter_by_stream_and_quiet(monkeypatch):
    assert isinstance(P.reporter(quiet=True), P.NullProgress)
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # not a terminal
    assert isinstance(P.reporter(), P.LineProgress)


def test_interval_from_the_environment(monkeypatch):
    monkeypatch.delenv(P.INTERVAL_ENV, raising=False)
    assert P.status_interval() == P.STATUS_INTERVAL_S
    monkeypatch.setattr(P, "STATUS_INTERVAL_S", 3.0)  # the module constant tests may lower
    assert P.status_interval() == 3.0
    monkeypatch.setenv(P.INTERVAL_ENV, "0.25")
    assert P.status_interval() == 0.25
    for bad in ("soon", "0", "-1"):
        monkeypatch.setenv(P.INTERVAL_ENV, bad)
        with pytest.raises(ConfigError, match=P.INTERVAL_ENV):
            P.status_interval()


FRAMES = 30  # at 128 x 96 every stage of a fresh map and the session still run (~25 s on 2 cores)
STAGES = ("map: odometry + descriptors", "map: loop closures", "map: pose graph", "map: training", "localize")


@pytest.mark.timeout(300)
def test_slam_run_logs_every_stage_and_status_lines(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"output: {{root: {tmp_path / 'results'}}}\n"
                   f"session: {{dataset_options: {{frames: {FRAMES}, width: 128, height: 96}}}}\n")
    # 0.05 s: the 30-frame localize stage took 0.4 s on a quiet day (a 0.5 s interval saw no status
    # line of it); at 0.05 s it still gets one at ~300 fps
    env = {**os.environ, "MPLBACKEND": "Agg", P.INTERVAL_ENV: "0.05"}
    err_file, out_file = tmp_path / "stderr.txt", tmp_path / "stdout.txt"
    with open(err_file, "w") as err, open(out_file, "w") as out:
        r = subprocess.run([sys.executable, "-m", "slam.cli", "run", "--config", str(cfg), "--output",
                            str(tmp_path / "run")], stdout=out, stderr=err, env=env, timeout=280)
    text = err_file.read_text()
    assert r.returncode == 0, text[-3000:]
    rows = _lines(text, strict=False)  # a logged warning may sit between them
    started = [s.rsplit(" (", 1)[0] for _, k, s in rows if k == "start"]
    ended = [s.rsplit(" (", 1)[0] for _, k, s in rows if k == "end"]
    assert sorted(started) == sorted(ended), text
    for stage in STAGES:
        assert stage in started, (stage, text)
    assert [s for _, k, s in rows if k == "status"], text
    assert any(k == "status" and s.startswith("localize:") and "fps" in s for _, k, s in rows), text
    times = [t for t, _, _ in rows]
    assert times == sorted(times)
    stdout = out_file.read_text()
    assert "reloc recall" in stdout and not any(LINE.match(ln) for ln in stdout.splitlines())  # table only
