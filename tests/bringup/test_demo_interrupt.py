"""Ctrl-C in a terminal during `harvest demo` (SIGINT to the whole foreground process group) ends it as SIGTERM
does: "stopped during trial N", the partial summary, every process stopped; it printed a false "no reply from
.../sim/ground_truth" error and no summary, the stack's processes having taken the terminal's SIGINT too."""

from __future__ import annotations

import os
import signal
import subprocess
import threading

import pytest

from harvest_bringup.experiment import ExperimentError, HarvestExperiment
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, wait_until


def test_a_trial_that_fails_because_of_the_stop_is_the_interrupt() -> None:
    stop = threading.Event()
    exp = object.__new__(HarvestExperiment)

    def run_trial(k, *_):
        if k == 1:
            threading.Timer(0.1, stop.set).start()  # the signal lands just after the failure it caused
            raise ExperimentError("no reply from harvest/panda0/sim/ground_truth within 30.0 s")
        from tests.bringup.test_stats import _rec

        return _rec(k, 100 + k, "zero", True)

    exp.run_trial = run_trial  # type: ignore[method-assign]
    out = exp.run(["zero"], 3, 100, 1.0, 1.0, (), None, stop=stop)
    assert [r.trial for r in out] == [0]


def test_a_trial_that_fails_with_no_stop_is_an_error() -> None:
    exp = object.__new__(HarvestExperiment)

    def run_trial(*_):
        raise ExperimentError("no reply")

    exp.run_trial = run_trial  # type: ignore[method-assign]
    with pytest.raises(ExperimentError):
        exp.run(["zero"], 1, 100, 1.0, 1.0, (), None, stop=threading.Event())


@pytest.mark.integration
def test_ctrl_c_in_a_terminal_gives_the_interrupted_message_and_the_partial_summary(tmp_path):
    log_file = tmp_path / "demo.log"
    cmd = [HARVEST, "demo", "--perception", "oracle", "--levels", "zero", "--trials-per-level", "2",
           "--router", f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path), "--run-dir", str(tmp_path / "run")]  # fmt: skip
    env = subprocess_env() | {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    with log_file.open("w") as f:
        # its own session, as a shell's job: the terminal's Ctrl-C is SIGINT to that whole process group
        demo = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_until(lambda: "trial 0 (zero occlusion, seed" in log_file.read_text(), 300, "trial 0 to start", 0.2, demo)
        os.killpg(demo.pid, signal.SIGINT)
        rc = demo.wait(timeout=120)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
    out = log_file.read_text()
    assert "no reply from" not in out and "E harvest" not in out, out[-3000:]
    assert "stopped during trial 0: not recorded" in out, out[-3000:]
    assert "| occlusion | N_total |" in out and "results in" in out, out[-3000:]  # the partial summary
    assert "interrupted: 0 of 2 trials recorded" in out
    assert rc == 0, out[-3000:]
    # every process of the stack was stopped (not left running in its own process group)
    assert "ignored SIGTERM" not in out
