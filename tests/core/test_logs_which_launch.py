"""`harvest logs` without -m shows the launch that is running (it showed the previous `make demo`'s logs, the
packaged demo manifest's log_dir, whatever ran), says which one it shows, and how to choose another."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from harvest_core.logs import choose_launch, known_launches, mark_stopped, register_launch
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, wait_until


def test_the_newest_running_launch_wins_over_a_newer_stopped_one(tmp_path, monkeypatch):
    monkeypatch.setenv("HARVEST_STATE_DIR", str(tmp_path / "state"))
    assert choose_launch() is None
    dirs = {n: tmp_path / n for n in ("old", "live", "demo")}
    for d in dirs.values():
        d.mkdir()
    old = register_launch("old", dirs["old"])
    mark_stopped(old)
    register_launch("live", dirs["live"])  # this test process: alive
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    register_launch("demo", dirs["demo"], pid=int(dead.stdout))  # killed outright: never marked stopped
    launches = known_launches()
    assert [e.name for e in launches] == ["demo", "live", "old"]
    assert [e.running for e in launches] == [False, True, False]
    assert choose_launch().name == "live"
    mark_stopped(launches[1].path)
    assert choose_launch().name == "demo"  # none running: the newest


@pytest.mark.slow  # a launch in subprocesses (about 2 s)
def test_cli_shows_the_running_launch_and_says_so(tmp_path):
    state = tmp_path / "state"
    env = subprocess_env() | {"HARVEST_STATE_DIR": str(state)}
    # the previous demo's logs: a launch that ran and stopped
    prev = tmp_path / "prev-logs"
    prev.mkdir()
    (prev / "sim.log").write_text("from the previous demo\n")
    code = f"from harvest_core.logs import register_launch, mark_stopped; mark_stopped(register_launch('demo', {str(prev)!r}))"
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60)
    manifest = tmp_path / "stack.toml"
    live = tmp_path / "live-logs"
    manifest.write_text(
        textwrap.dedent(f"""
        [launch]
        name = "stack"
        router_listen = ["tcp/127.0.0.1:{free_port()}"]
        log_dir = "{live}"
        [[process]]
        name = "talker"
        cmd = ["python", "-c", "import time; print('from the running stack', flush=True); time.sleep(600)"]
        service = "-"
        connect = false
    """)
    )
    launch = subprocess.Popen([HARVEST, "launch", str(manifest)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        wait_until(lambda: (live / "talker.log").is_file() and "running stack" in (live / "talker.log").read_text(),
                   what="the talker's log", proc=launch)  # fmt: skip
        r = subprocess.run([HARVEST, "logs"], env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.splitlines() == ["talker | from the running stack"]
        assert "launch 'stack' (running since" in r.stderr and f"pid {launch.pid}" in r.stderr
        assert str(live) in r.stderr and "--list" in r.stderr and "-m MANIFEST" in r.stderr
        listed = subprocess.run([HARVEST, "logs", "--list"], env=env, capture_output=True, text=True, timeout=60)
        assert "launch 'stack' (running" in listed.stdout and "launch 'demo' (started" in listed.stdout
    finally:
        launch.terminate()
        launch.wait(timeout=60)
    # stopped: the newest launch is still the one shown, now said to be stopped
    r = subprocess.run([HARVEST, "logs"], env=env, capture_output=True, text=True, timeout=60)
    assert "from the running stack" in r.stdout and "stopped" in r.stderr, r.stderr
