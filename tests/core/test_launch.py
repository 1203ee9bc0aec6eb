from __future__ import annotations

import sys

import pytest

from harvest_core.errors import ConfigError
from harvest_core.launch import Launcher, LaunchError, manifest_from_dict
from tests.conftest import REPO
from tests.helpers import free_port, wait_until


def _manifest(extra: dict | None = None, procs: list | None = None):
    tree = {
        "launch": {
            "name": "t",
            "robot_id": "spine",
            "router_listen": [f"tcp/127.0.0.1:{free_port()}"],
            "ready_timeout_s": 20,
            "stop_grace_s": 3,
        },
        "process": procs
        if procs is not None
        else [
            {
                "name": "echo",
                "service": "spine-echo",
                "cmd": ["python", "-m", "tests.integration.spine_echo"],
                "env": {"PYTHONPATH": str(REPO)},
                "connect": False,
            }
        ],
    }
    tree["launch"].update(extra or {})
    return tree


def test_bad_manifest_names_the_field():
    with pytest.raises(ConfigError, match="process.x.restart"):
        manifest_from_dict(_manifest(procs=[{"name": "x", "cmd": ["true"], "restart": "sometimes"}]))
    with pytest.raises(ConfigError, match="process.x.cmd"):
        manifest_from_dict(_manifest(procs=[{"name": "x", "cmd": []}]))
    with pytest.raises(ConfigError, match="launch.colour"):
        manifest_from_dict(_manifest(extra={"colour": "red"}))


def test_launcher_starts_waits_for_liveliness_and_stops(tmp_path):
    tree = _manifest({"log_dir": str(tmp_path)})
    # spine_echo takes its endpoint as argv[1]
    tree["process"][0]["cmd"].append(tree["launch"]["router_listen"][0])
    m = manifest_from_dict(tree)
    with Launcher(m) as launcher:
        assert launcher.is_alive("spine", "spine-echo")
        proc = launcher.procs["echo"]
    assert proc.poll() is not None, "the launcher must stop its processes"
    assert (tmp_path / "echo.log").read_text()


def test_a_process_that_dies_before_ready_fails_the_launch(tmp_path):
    m = manifest_from_dict(
        _manifest(
            {"log_dir": str(tmp_path)},
            procs=[{"name": "bad", "cmd": [sys.executable, "-c", "raise SystemExit(3)"], "connect": False}],
        )
    )
    with pytest.raises(LaunchError, match="status 3"):
        Launcher(m).__enter__()


def _quick(name: str, code: int, **kw) -> dict:
    return {
        "name": name,
        "cmd": [sys.executable, "-c", f"raise SystemExit({code})"],
        "connect": False,
        "service": "-",
        **kw,
    }


def test_exit_0_finishes_a_process_without_tearing_the_stack_down(tmp_path):
    """`harvest launch` stopped everything when one process exited 0 (a one-shot job)."""

    m = manifest_from_dict(
        _manifest(
            {"log_dir": str(tmp_path)}, procs=[_quick("job", 0), _quick("daemon", 0, restart="always", max_restarts=-1)]
        )
    )
    m.launch.restart_backoff_s = 0.0
    with Launcher(m) as launcher:

        def restarted_three_times() -> bool:
            launcher.check()
            return launcher.restarts.get("daemon", 0) >= 3

        wait_until(restarted_three_times, 20.0, "three restarts of the daemon", poll=0.05)
        assert launcher.finished == {"job"}
        assert launcher.restarts["daemon"] >= 3  # restart = "always" restarts on exit 0 too, unbounded here


def test_a_failing_process_without_restarts_fails_the_launch_after_it_started(tmp_path):

    m = manifest_from_dict(
        _manifest({"log_dir": str(tmp_path)}, procs=[_quick("bad", 2, restart="on-failure", max_restarts=1)])
    )
    m.launch.restart_backoff_s = 0.0
    with Launcher(m) as launcher:

        def checked() -> bool:
            launcher.check()  # raises once the process has exited more often than it may restart
            return False

        with pytest.raises(LaunchError, match="bad exited with status 2"):
            wait_until(checked, 20.0, "the launch to fail", poll=0.05)
        assert launcher.restarts["bad"] == 1


def test_host_subsets_and_an_external_router(tmp_path, router_endpoint):
    """One manifest per robot: each host starts its own processes against another machine's router."""
    procs = [_quick("a", 0, host="arm-pc"), _quick("p", 0, host="edge"), _quick("both", 0)]
    m = manifest_from_dict(
        _manifest({"log_dir": str(tmp_path), "router_connect": [router_endpoint]}, procs=procs), host="edge"
    )
    assert [p.name for p in m.processes] == ["p", "both"]
    with pytest.raises(ConfigError, match="--host"):
        manifest_from_dict(_manifest(procs=procs), host="nowhere")
    with Launcher(m) as launcher:
        assert launcher.router is None and launcher.endpoint == router_endpoint  # hosts no router of its own


def test_child_output_is_rotated(tmp_path):
    noisy = {"name": "noisy", "cmd": [sys.executable, "-c", "import sys\nfor i in range(3000): print('x' * 60, i)"],
             "connect": False, "service": "-"}  # fmt: skip
    m = manifest_from_dict(
        _manifest({"log_dir": str(tmp_path), "log_max_bytes": 20000, "log_backups": 2}, procs=[noisy])
    )
    with Launcher(m) as launcher:
        launcher.procs["noisy"].wait(20)
        wait_until(lambda: " 2999" in (tmp_path / "noisy.log").read_text(), 10.0, "the last line logged")
    logs = sorted(p.name for p in tmp_path.glob("noisy.log*"))
    assert logs == ["noisy.log", "noisy.log.1", "noisy.log.2"]
    assert all(p.stat().st_size <= 20000 + 100 for p in tmp_path.glob("noisy.log*"))
    assert "2999" in (tmp_path / "noisy.log").read_text()


def test_a_process_runs_at_its_manifest_nice(tmp_path):
    """The robot side gets the CPU first on a busy machine: `nice` per process (relative to the launcher)."""
    import os

    sleeper = {"name": "robot", "cmd": [sys.executable, "-c", "import time; time.sleep(30)"], "connect": False,
               "service": "-", "nice": 3}  # fmt: skip
    with pytest.raises(ConfigError, match="process.bad.nice"):
        manifest_from_dict(_manifest(procs=[{"name": "bad", "cmd": ["true"], "nice": 40}]))
    m = manifest_from_dict(_manifest({"log_dir": str(tmp_path)}, procs=[sleeper]))
    with Launcher(m) as launcher:
        pid = launcher.procs["robot"].pid
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 3)


def test_the_router_can_be_its_own_process(tmp_path):
    """`router_process = true`: the launcher starts `harvest router` as a child (at `router_nice`) and the
    services reach each other through it; stopping the launch stops the router too."""
    import os

    tree = _manifest({"log_dir": str(tmp_path), "router_process": True, "router_nice": 2})
    tree["process"][0]["cmd"].append(tree["launch"]["router_listen"][0])
    m = manifest_from_dict(tree)
    with Launcher(m) as launcher:
        assert launcher.router is None and "router" in launcher.procs
        assert launcher.is_alive("spine", "spine-echo")
        router = launcher.procs["router"]
        assert os.getpriority(os.PRIO_PROCESS, router.pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 2)
    assert router.poll() is not None, "the launcher must stop its router process"


def test_a_process_runs_under_its_realtime_priority(tmp_path, caplog):
    """`realtime_priority` starts the robot side under SCHED_RR (chrt), ahead of every normal process; where the
    launcher may not (no CAP_SYS_NICE) it starts normally and says so."""
    import os

    from harvest_core.launch import realtime_allowed

    with pytest.raises(ConfigError, match="process.bad.realtime_priority"):
        manifest_from_dict(_manifest(procs=[{"name": "bad", "cmd": ["true"], "realtime_priority": 100}]))
    sleeper = {"name": "robot", "cmd": [sys.executable, "-c", "import time; time.sleep(30)"], "connect": False,
               "service": "-", "realtime_priority": 7}  # fmt: skip
    m = manifest_from_dict(_manifest({"log_dir": str(tmp_path)}, procs=[sleeper]))
    allowed = realtime_allowed(7, "probe")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER, "the permission probe must restore the launcher's policy"
    with Launcher(m) as launcher:
        pid = launcher.procs["robot"].pid
        if allowed:  # chrt sets the policy, then runs the command: wait for it (a race seen at load 6)
            from tests.helpers import wait_until

            wait_until(lambda: os.sched_getscheduler(pid) == os.SCHED_RR, timeout=10, what="SCHED_RR on the child")
            assert os.sched_getparam(pid).sched_priority == 7
        else:
            assert os.sched_getscheduler(pid) == os.SCHED_OTHER and "realtime_priority 7" in caplog.text


def test_connected_processes_get_the_launch_robot_unless_they_name_one(tmp_path):
    """`harvest launch MANIFEST --robot panda1` runs the same stack in another robot's key space."""
    argv = [sys.executable, "-c", "import sys; print('ARGV', sys.argv[1:])"]
    procs = [
        {"name": "plain", "cmd": argv, "service": "-", "restart": "never"},
        {"name": "own", "cmd": [*argv, "--robot", "mine"], "service": "-", "restart": "never"},
    ]
    m = manifest_from_dict(_manifest({"log_dir": str(tmp_path), "robot_id": "panda1"}, procs=procs))
    with Launcher(m) as launcher:
        for p in launcher.procs.values():
            p.wait(20)
    plain = (tmp_path / "plain.log").read_text()
    own = (tmp_path / "own.log").read_text()
    assert f"'--connect', '{launcher.endpoint}', '--robot', 'panda1']" in plain
    assert "'--robot', 'mine', '--connect'" in own and "panda1" not in own


@pytest.mark.parametrize("router_process", [False, True])
def test_a_second_launch_on_a_taken_endpoint_is_refused_and_starts_nothing(tmp_path, router_process):
    """A launch whose router endpoint another router holds used to join that router (its router process
    failed to bind, unnoticed), and its processes commanded the other launch's robot: now it is refused at start,
    naming the endpoint, before any process starts."""
    first = _manifest({"log_dir": str(tmp_path / "first")})
    first["process"][0]["cmd"].append(first["launch"]["router_listen"][0])
    second = _manifest({"log_dir": str(tmp_path / "second"), "router_process": router_process})
    second["launch"]["router_listen"] = first["launch"]["router_listen"]
    second["process"][0]["cmd"].append(first["launch"]["router_listen"][0])
    with Launcher(manifest_from_dict(first)):
        intruder = Launcher(manifest_from_dict(second))
        with pytest.raises(LaunchError, match="is in use"):
            intruder.start()
        assert not intruder.procs or all(p.poll() is not None for p in intruder.procs.values())
