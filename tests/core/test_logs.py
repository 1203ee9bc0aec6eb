"""harvest logs: the last lines of each launched process across rotation, and following them as they grow."""

from __future__ import annotations

import logging.handlers
import subprocess
import sys
import threading

from harvest_core.logs import Follower, follow, process_logs, tail


def _write(handler, text: str) -> None:
    handler.emit(logging.LogRecord("child", logging.INFO, "", 0, text, None, None))


def _handler(path, max_bytes=200, backups=3):
    # the launcher's sink: a RotatingFileHandler writing the child's lines verbatim
    h = logging.handlers.RotatingFileHandler(path, maxBytes=max_bytes, backupCount=backups)
    h.setFormatter(logging.Formatter("%(message)s"))
    h.terminator = ""
    return h


def test_tail_reads_across_rotated_backups_in_order(tmp_path):
    h = _handler(tmp_path / "sim.log")
    for i in range(40):
        _write(h, f"sim line {i:02d}\n")
    h.close()
    (tmp_path / "arm.log").write_text("arm ready\n")
    (tmp_path / "notes.txt").write_text("not a log\n")
    logs = process_logs(tmp_path)
    assert list(logs) == ["arm", "sim"]
    assert [p.name for p in logs["sim"]] == ["sim.log.2", "sim.log.1", "sim.log"]  # oldest first
    assert tail(logs["sim"], 25) == [f"sim line {i:02d}" for i in range(15, 40)]
    assert tail(logs["arm"], 5) == ["arm ready"] and tail(logs["arm"], 0) == []


def test_follower_keeps_every_line_through_a_rotation(tmp_path):
    path = tmp_path / "perception.log"
    h = _handler(path, max_bytes=120)
    _write(h, "before the follower\n")
    f = Follower(path)
    got: list[str] = []
    for i in range(30):  # rotates several times; the follower polls after every few lines
        _write(h, f"frame {i}\n")
        if i % 3 == 2:
            got += f.poll()
    _write(h, "partial")  # a line not yet ended is held back ...
    got += f.poll()
    _write(h, " line\n")  # ... and given whole
    got += f.poll()
    h.close()
    assert got == [f"frame {i}" for i in range(30)] + ["partial line"]


def test_follow_yields_until_stopped(tmp_path):
    path = tmp_path / "arm.log"
    path.write_text("old\n")
    stop = threading.Event()
    followers = {"arm": Follower(path)}
    with path.open("a") as w:
        w.write("new 1\nnew 2\n")
    out = []
    for item in follow(followers, stop, interval_s=0.01):
        out.append(item)
        if len(out) == 2:
            stop.set()
    assert out == [("arm", "new 1"), ("arm", "new 2")]


def test_cli_prints_prefixed_lines_and_names_a_missing_process(tmp_path):
    (tmp_path / "sim.log").write_text("a\nb\nc\n")
    (tmp_path / "localiser.log").write_text("ready\n")
    run = [sys.executable, "-m", "harvest_core.cli", "logs", "--log-dir", str(tmp_path)]
    r = subprocess.run([*run, "-n", "2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["localiser | ready", "sim       | b", "sim       | c"]
    r = subprocess.run([*run, "arm"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no log of arm" in r.stderr and "localiser, sim" in r.stderr
