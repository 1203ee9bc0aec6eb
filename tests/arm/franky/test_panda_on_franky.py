"""The panda backend (panda-python's libfranka 0.9.2) against franky-sim: what the real libfranka 0.9 says to a
server of libfranka's protocol version 10, and the Franka Hand, whose protocol (gripper server version 3) did not
change between them."""

from __future__ import annotations

import pytest

from harvest_arm.errors import BackendError


def _panda_py():
    return pytest.importorskip("panda_py.libfranka", reason="panda-python (requirements/dev.txt)")


@pytest.mark.integration
def test_franky_sim_serves_no_libfranka_0_9_robot(franky) -> None:
    """franky-sim answers libfranka's Connect with protocol 10's reply (8 bytes, version 10); libfranka 0.9
    expects its own and stops at once with its reason. The backend fails at start with that reason and the fix."""
    from harvest_arm.backends.panda import PandaBackend

    _panda_py()
    backend = PandaBackend(franky.host, use_hand=False, realtime=False)
    with pytest.raises(BackendError) as info:
        backend.connect()
    text = str(info.value)
    assert f"cannot connect to the Franka at {franky.host}: RuntimeError: libfranka: incorrect object size" in text
    assert "protocol version 10" in text and "backend = 'franka'" in text  # the fix names the way out
    assert franky.proc.poll() is None  # the server lives on


@pytest.mark.integration
def test_the_franka_hand_of_libfranka_0_9_runs_on_franky_sim(franky) -> None:
    """The Hand's protocol is the same in libfranka 0.9 and 0.21: panda-python's Gripper moves and grasps
    franky-sim's Hand, with the calls and arguments the backend's hand process sends."""
    plf = _panda_py()
    hand = plf.Gripper(franky.host)
    assert hand.server_version() == 3
    state = hand.read_once()
    assert state.max_width == pytest.approx(0.08, abs=1e-3)
    assert hand.move(0.05, 0.1)
    assert hand.read_once().width == pytest.approx(0.05, abs=0.003)
    assert hand.grasp(0.0, 0.1, 20.0, 0.005, 0.08)  # on nothing: any width down to 0 (franky-sim has no fruit)
    assert hand.read_once().is_grasped


@pytest.mark.integration
def test_the_panda_backends_hand_process_on_franky_sim(franky) -> None:
    """The backend's Hand runs in a child process importing panda_py.libfranka (HandProcess)."""
    from harvest_arm.backends.franka import HandProcess

    _panda_py()
    hand = HandProcess(franky.host, "panda_py.libfranka")
    try:
        width, _, max_width, _ = hand.call(timeout_s=60.0)
        assert max_width == pytest.approx(0.08, abs=1e-3) and 0.0 <= width <= 0.08
        width, _, _, ok = hand.call("move", 0.06, 0.1, timeout_s=60.0)
        assert ok and width == pytest.approx(0.06, abs=0.003)
    finally:
        hand.close()


def test_nothing_at_the_address_fails_at_start_with_libfranka_0_9s_reason() -> None:
    """The real libfranka 0.9.2 against an address where nothing listens: its own text, and the fix."""
    from harvest_arm.backends.panda import PandaBackend

    from .conftest import _free_loopback

    _panda_py()
    host = _free_loopback()
    with pytest.raises(BackendError) as info:
        PandaBackend(host, use_hand=False, realtime=False).connect()
    text = str(info.value)
    assert f"at {host}: RuntimeError: libfranka: Connection to FCI refused" in text
    assert "fix: activate FCI in Desk" in text
