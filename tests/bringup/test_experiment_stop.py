"""Ctrl-C / SIGTERM stops `harvest demo` / `experiment` between or during trials: the trial in progress is not
recorded, the ones before it are, and the same command resumes there (the demo ignored both signals until
its 216 trials had run)."""

from __future__ import annotations

import threading

from harvest_bringup.experiment import HarvestExperiment
from tests.bringup.test_stats import _rec


def _experiment(stop_after: int, stop: threading.Event) -> tuple[HarvestExperiment, list[int]]:
    exp = object.__new__(HarvestExperiment)  # run() needs only run_trial: no Zenoh session here
    ran: list[int] = []

    def run_trial(k, seed, level, *_):
        ran.append(k)
        if len(ran) == stop_after:
            stop.set()  # the signal arrives while this trial runs
        return _rec(k, seed, level, True)

    exp.run_trial = run_trial  # type: ignore[method-assign]
    return exp, ran


def test_a_stop_during_a_trial_drops_it_and_ends_the_run() -> None:
    stop = threading.Event()
    exp, ran = _experiment(3, stop)
    recorded = []
    out = exp.run(["zero", "low"], 4, 100, 1.0, 1.0, (), recorded.append, stop=stop)
    assert ran == [0, 1, 2] and [r.trial for r in out] == [0, 1] and [r.trial for r in recorded] == [0, 1]


def test_the_same_command_resumes_after_the_stop() -> None:
    stop = threading.Event()
    exp, _ = _experiment(3, stop)
    first = exp.run(["zero", "low"], 4, 100, 1.0, 1.0, (), None, stop=stop)
    again, ran = _experiment(99, threading.Event())
    out = again.run(["zero", "low"], 4, 100, 1.0, 1.0, first, None, stop=threading.Event())
    assert ran == [2, 3, 4, 5, 6, 7] and [r.trial for r in out] == list(range(8))
    assert [r.level for r in out] == ["zero"] * 4 + ["low"] * 4
