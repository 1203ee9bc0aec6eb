"""Shared fixtures: a Zenoh router on a free loopback port, and helpers to run `harvest` subprocesses."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

# Mesa's llvmpipe (MuJoCo's EGL renderer) and triton (imported by torch._dynamo via torchvision/Ultralytics)
# each carry their own LLVM: importing triton after an EGL context exists segfaults the process (reproduced
# outside pytest). One pytest process runs both the sim and the training tests, so load triton first.
try:
    import triton  # noqa: F401
except ImportError:
    pass

REPO = Path(__file__).resolve().parents[1]
HARVEST = str(Path(sys.executable).with_name("harvest"))

from tests.helpers import free_port  # noqa: E402


@pytest.fixture
def router_endpoint():
    """A Zenoh router in this test process; clients connect to the returned endpoint."""
    from harvest_core.session import ZenohSettings, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    yield endpoint
    session.close()


@pytest.fixture
def client_session(router_endpoint):
    from harvest_core.session import ZenohSettings, open_session

    session = open_session(ZenohSettings(connect=[router_endpoint]))
    yield session
    session.close()


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def spawn(*args: str, **kw) -> subprocess.Popen:
    kw = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, **kw}
    env = {**subprocess_env(), **kw.pop("env", {})}  # extra variables on top of the test environment
    return subprocess.Popen(list(args), env=env, text=True, **kw)


# Every test under these folders starts real processes over Zenoh: `integration`, marked or not, so that a new file
# there never lands in the fast tier (`make check` runs -m "not slow and not integration").
_INTEGRATION_DIRS = ("hostile", "integration")


def pytest_collection_modifyitems(config, items) -> None:
    tests = REPO / "tests"
    for item in items:
        parts = item.path.relative_to(tests).parts if item.path.is_relative_to(tests) else ()
        if parts and parts[0] in _INTEGRATION_DIRS and item.get_closest_marker("integration") is None:
            item.add_marker(pytest.mark.integration)
