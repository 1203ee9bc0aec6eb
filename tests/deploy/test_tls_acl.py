"""deploy/zenoh/router-tls-acl.json5: mutual TLS works, and the ACL lets only the operator (and the harvester)
command the arm."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading

import pytest

from harvest_core.session import ZenohSettings, open_session
from tests.conftest import REPO
from tests.helpers import free_port

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make certificates"),
]  # a TLS router per test (about 1.5 s each)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(
        [
            "bash",
            str(REPO / "deploy/certs/make-certs.sh"),
            str(out),
            "localhost",
            "arm",
            "operator",
            "supervisor",
            "viewer",
            "sim",
            "harvester",
        ],
        check=True,
        capture_output=True,
    )
    return out


def _tls_overrides(certs, cn: str | None, serve_as: str = "router") -> list[str]:
    ov = [f"transport/link/tls/root_ca_certificate={json.dumps(str(certs / 'ca.pem'))}"]
    if cn is None:  # the router, with the certificate ``serve_as`` (a rogue one: a client's)
        ov += [
            f"transport/link/tls/listen_certificate={json.dumps(str(certs / f'{serve_as}.pem'))}",
            f"transport/link/tls/listen_private_key={json.dumps(str(certs / f'{serve_as}-key.pem'))}",
        ]
    else:
        ov += [
            f"transport/link/tls/connect_certificate={json.dumps(str(certs / f'{cn}.pem'))}",
            f"transport/link/tls/connect_private_key={json.dumps(str(certs / f'{cn}-key.pem'))}",
            "transport/link/tls/enable_mtls=true",
        ]
    return ov


def _acl_router(certs, serve_as: str = "router"):
    """A router on a free port running deploy/zenoh/router-tls-acl.json5 with the test certificates."""
    endpoint = f"tls/localhost:{free_port()}"
    router = open_session(
        ZenohSettings(
            mode="router",
            connect=[],
            listen=[endpoint],
            config_file=str(REPO / "deploy/zenoh/router-tls-acl.json5"),
            overrides=_tls_overrides(certs, None, serve_as),
        )
    )
    return endpoint, router


def test_only_operator_may_command_the_arm(certs):
    endpoint, router = _acl_router(certs)
    sessions = {
        cn: open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, cn)))
        for cn in ("arm", "operator", "viewer")
    }
    try:
        got: list[bytes] = []
        event = threading.Event()
        key = "harvest/panda0/arm/command"
        sub = sessions["arm"].declare_subscriber(key, lambda s: (got.append(s.payload.to_bytes()), event.set()))
        # The operator's put arrives (retry: the subscription propagates asynchronously) ...
        for _ in range(50):
            sessions["viewer"].put(key, b"from viewer")
            sessions["operator"].put(key, b"from operator")
            if event.wait(0.1):
                break
        assert b"from operator" in got
        # ... the viewer's never does (denied puts are dropped silently by the router).
        got.clear()
        event.clear()
        for _ in range(10):
            sessions["viewer"].put(key, b"from viewer")
        sessions["operator"].put(key, b"marker")
        assert event.wait(5.0)
        assert b"from viewer" not in got
        sub.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        router.close()


def _delivered(sessions, receiver: str, key: str, denied: str, allowed: str) -> list[bytes]:
    """What ``receiver`` gets on ``key`` when ``denied`` and ``allowed`` both put there (allowed last, as a
    marker that everything before it was routed)."""
    got: list[bytes] = []
    event = threading.Event()
    sub = sessions[receiver].declare_subscriber(key, lambda s: (got.append(s.payload.to_bytes()), event.set()))
    try:
        for _ in range(50):  # the subscription propagates asynchronously
            sessions[allowed].put(key, b"probe")
            if event.wait(0.1):
                break
        got.clear()
        event.clear()
        for _ in range(10):
            sessions[denied].put(key, f"from {denied}".encode())
        sessions[allowed].put(key, f"from {allowed}".encode())
        assert event.wait(5.0)
        return list(got)
    finally:
        sub.undeclare()


def test_reset_of_an_estop_needs_its_own_permission(certs):
    """The operator may command the arm, ESTOP included, but RESET (harvest/<robot>/arm/reset; the arm refuses
    RESET on arm/command) only the supervisor."""
    endpoint, router = _acl_router(certs)
    sessions = {
        cn: open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, cn)))
        for cn in ("arm", "operator", "supervisor", "viewer")
    }
    try:
        reset = _delivered(sessions, "arm", "harvest/panda0/arm/reset", denied="operator", allowed="supervisor")
        assert b"from supervisor" in reset and b"from operator" not in reset
        command = _delivered(sessions, "arm", "harvest/panda0/arm/command", denied="viewer", allowed="operator")
        assert b"from operator" in command and b"from viewer" not in command
        command = _delivered(sessions, "arm", "harvest/panda0/arm/command", denied="viewer", allowed="supervisor")
        assert b"from supervisor" in command
        estop = _delivered(sessions, "arm", "harvest/panda0/arm/estop", denied="viewer", allowed="operator")
        assert b"from operator" in estop and b"from viewer" not in estop
        beats = _delivered(sessions, "supervisor", "harvest/panda0/heartbeat/arm", denied="operator", allowed="arm")
        assert b"from arm" in beats and b"from operator" not in beats  # nobody else can keep the watchdog quiet
    finally:
        for s in sessions.values():
            s.close()
        router.close()


def test_a_client_without_a_certificate_is_refused(certs):
    from harvest_core.session import SessionError

    endpoint, router = _acl_router(certs)
    try:
        # Zenoh says only "Unable to connect", as for a router that is down: the error names the certificates
        with pytest.raises(SessionError, match="accepts connections but refuses the zenoh session: check the TLS"):
            open_session(
                ZenohSettings(
                    connect=[endpoint],
                    overrides=[f"transport/link/tls/root_ca_certificate={json.dumps(str(certs / 'ca.pem'))}"],
                )
            )
    finally:
        router.close()


def test_a_router_that_is_down_is_told_apart_from_one_that_refuses(certs, caplog):
    """Boot order (router not up yet) and TLS misconfiguration are logged differently while a service waits."""
    import logging

    from harvest_core.session import SessionError
    from tests.helpers import wait_until

    with pytest.raises(SessionError, match="Is a router running there"):
        open_session(ZenohSettings(connect=[f"tls/localhost:{free_port()}"]))
    endpoint, router = _acl_router(certs)
    stop, errors = threading.Event(), []

    def service_start() -> None:  # a service without its certificate waits for ever (router_wait_s = -1)
        try:
            open_session(ZenohSettings(connect=[endpoint]), stop, -1).close()
        except SessionError as exc:
            errors.append(exc)

    waiter = threading.Thread(target=service_start, daemon=True)
    try:
        with caplog.at_level(logging.WARNING, logger="harvest_core.session"):
            waiter.start()
            wait_until(lambda: len(caplog.records) >= 2, timeout=10, what="two refused attempts")
            stop.set()
            waiter.join(10)
        lines = [r.getMessage() for r in caplog.records]
        assert all("refuses the zenoh session: check the TLS certificates" in line for line in lines), lines
        assert len(errors) == 1  # it gave up only when stopped
    finally:
        router.close()


def _text(cert) -> str:
    return subprocess.run(
        ["openssl", "x509", "-in", str(cert), "-noout", "-text"], check=True, capture_output=True, text=True
    ).stdout


def test_client_certificates_are_for_clients_only_and_the_ca_key_lives_apart(certs):
    router = _text(certs / "router.pem")
    assert "TLS Web Server Authentication" in router and "DNS:localhost" in router
    for cn in ("arm", "viewer"):
        t = _text(certs / f"{cn}.pem")
        assert "TLS Web Client Authentication" in t and "Server Authentication" not in t, cn
        assert "Subject Alternative Name" not in t, cn  # no router host names on a client's certificate
    assert not (certs / "ca-key.pem").exists() and (certs / "ca-private" / "ca-key.pem").is_file()
    assert (certs / "ca-private").stat().st_mode & 0o077 == 0
    assert (certs / "viewer-key.pem").stat().st_mode & 0o077 == 0


def test_running_again_keeps_the_ca_and_adds_a_client(tmp_path):
    out = tmp_path / "c"
    make = ["bash", str(REPO / "deploy/certs/make-certs.sh"), str(out), "localhost"]
    subprocess.run([*make, "arm"], check=True, capture_output=True)
    ca, arm = (out / "ca.pem").read_bytes(), (out / "arm.pem").read_bytes()
    r = subprocess.run([*make, "arm", "tablet"], check=True, capture_output=True, text=True)
    assert "keeping the CA" in r.stdout and "issued" in r.stdout and "tablet.pem" in r.stdout
    assert (out / "ca.pem").read_bytes() == ca and (out / "arm.pem").read_bytes() == arm
    verify = subprocess.run(
        ["openssl", "verify", "-CAfile", str(out / "ca.pem"), str(out / "tablet.pem"), str(out / "arm.pem")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stdout + verify.stderr
    (out / "ca-private" / "ca-key.pem").unlink()  # half a CA: refused, never silently replaced
    r = subprocess.run([*make, "x"], capture_output=True, text=True)
    assert r.returncode == 2 and "refusing to make a new CA" in r.stderr


def test_a_client_certificate_cannot_serve_as_the_router(certs):
    """A rogue router presenting a viewer's certificate (signed by the same CA) is refused by the services."""
    from harvest_core.session import SessionError

    endpoint, rogue = _acl_router(certs, serve_as="viewer")
    try:
        with pytest.raises(SessionError):
            open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, "arm"))).close()
    finally:
        rogue.close()
    # the same client, against the router with its real certificate, connects
    endpoint, router = _acl_router(certs)
    try:
        open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, "arm"))).close()
    finally:
        router.close()


def test_each_subject_may_act_only_in_its_role_and_robot(certs):
    """The ACL's narrowing: a viewer cannot query the simulator (reset a scene) but may ask a service's health;
    the operator cannot declare the arm's liveliness token; the arm cannot publish under another robot's id."""
    import time

    endpoint, router = _acl_router(certs)
    sessions = {
        cn: open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, cn)))
        for cn in ("arm", "operator", "sim", "viewer")
    }
    try:
        asked: list[str] = []

        def answer(query) -> None:
            asked.append(str(query.key_expr))
            query.reply(query.key_expr, b"ok")

        qs = [
            sessions["sim"].declare_queryable("harvest/panda0/sim/reset", answer),
            sessions["arm"].declare_queryable("harvest/panda0/arm/health", answer),
        ]
        from tests.helpers import wait_until

        def replies(who: str, key: str) -> int:
            return sum(r.ok is not None for r in sessions[who].get(key, timeout=1.0))

        wait_until(lambda: replies("operator", "harvest/panda0/sim/reset") == 1, timeout=10, what="reset queryable")
        assert replies("viewer", "harvest/panda0/sim/reset") == 0  # denied: the viewer cannot reset the sim
        assert replies("viewer", "harvest/panda0/arm/health") == 1  # status queries are for everyone
        # liveliness: only the arm may say the arm is alive
        seen: list[str] = []
        sessions["viewer"].liveliness().declare_subscriber(
            "harvest/panda0/alive/**", lambda s: seen.append(f"{s.kind}:{s.key_expr}")
        )
        probe = sessions["arm"].liveliness().declare_token("harvest/panda0/alive/arm")
        wait_until(lambda: len(seen) >= 1, timeout=5, what="the viewer's liveliness subscription (the arm's token)")
        probe.undeclare()
        wait_until(lambda: len(seen) >= 2, timeout=5, what="the arm's token gone at the viewer")
        seen.clear()
        forged = sessions["operator"].liveliness().declare_token("harvest/panda0/alive/arm")
        time.sleep(1.0)  # a bounded look for a token that must not come
        assert not seen, f"the operator's token for the arm reached the viewer: {seen}"
        real = sessions["arm"].liveliness().declare_token("harvest/panda0/alive/arm")
        wait_until(lambda: seen, timeout=5, what="the arm's own token")
        forged.undeclare()
        real.undeclare()
        # robot id: the arm's results for panda0 arrive, the same put under panda1 does not
        got: list[str] = []
        sub = sessions["viewer"].declare_subscriber("harvest/*/arm/result", lambda s: got.append(str(s.key_expr)))
        wait_until(lambda: sessions["arm"].put("harvest/panda0/arm/result", b"probe") or got, timeout=10, what="probe")
        got.clear()
        for _ in range(10):
            sessions["arm"].put("harvest/panda1/arm/result", b"forged robot id")
        sessions["arm"].put("harvest/panda0/arm/result", b"marker")
        wait_until(lambda: got, timeout=5, what="the marker")
        assert set(got) == {"harvest/panda0/arm/result"}, got  # (a late probe may arrive too)
        sub.undeclare()
        for q in qs:
            q.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        router.close()


def test_a_certificate_from_another_ca_is_refused(certs, tmp_path):
    """A client whose certificate another CA signed (same common name as a real service) is refused."""
    from harvest_core.session import SessionError

    other = tmp_path / "other"
    subprocess.run(["bash", str(REPO / "deploy/certs/make-certs.sh"), str(other), "localhost", "operator"],
                   check=True, capture_output=True)  # fmt: skip
    endpoint, router = _acl_router(certs)
    try:
        forged = [
            f"transport/link/tls/root_ca_certificate={json.dumps(str(certs / 'ca.pem'))}",
            f"transport/link/tls/connect_certificate={json.dumps(str(other / 'operator.pem'))}",
            f"transport/link/tls/connect_private_key={json.dumps(str(other / 'operator-key.pem'))}",
            "transport/link/tls/enable_mtls=true",
        ]
        with pytest.raises(SessionError, match="refuses the zenoh session"):
            open_session(ZenohSettings(connect=[endpoint], overrides=forged))
    finally:
        router.close()


def test_the_harvester_commands_the_arm_and_answers_its_control_only(certs):
    """The harvester's role: it may command the arm (not e-stop or RESET it), declare and answer
    harvest/<robot>/harvester/control and publish its progress; the operator and the supervisor may query its
    control, the viewer may read its progress only; no other service may answer control or forge progress, and
    the harvester cannot reach the simulator (it never touches a sim key)."""
    from tests.helpers import wait_until

    endpoint, router = _acl_router(certs)
    sessions = {
        cn: open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, cn)))
        for cn in ("arm", "harvester", "operator", "supervisor", "sim", "viewer")
    }
    try:
        command = _delivered(sessions, "arm", "harvest/panda0/arm/command", denied="viewer", allowed="harvester")
        assert b"from harvester" in command and b"from viewer" not in command
        reset = _delivered(sessions, "arm", "harvest/panda0/arm/reset", denied="harvester", allowed="supervisor")
        assert b"from harvester" not in reset  # clearing an e-stop stays the supervisor's
        estop = _delivered(sessions, "arm", "harvest/panda0/arm/estop", denied="harvester", allowed="operator")
        assert b"from harvester" not in estop
        progress = "harvest/panda0/harvester/progress"
        seen = _delivered(sessions, "viewer", progress, denied="sim", allowed="harvester")
        assert b"from harvester" in seen and b"from sim" not in seen
        seen = _delivered(sessions, "operator", progress, denied="viewer", allowed="harvester")
        assert b"from viewer" not in seen  # the viewer reads progress, never writes it

        control = "harvest/panda0/harvester/control"

        def answer_as(who: str):
            return lambda query: query.reply(query.key_expr, who.encode())

        qs = [sessions[who].declare_queryable(control, answer_as(who)) for who in ("harvester", "sim")]
        qs.append(sessions["sim"].declare_queryable("harvest/panda0/sim/reset", answer_as("sim")))
        qs.append(sessions["arm"].declare_queryable("harvest/panda0/arm/result/final", answer_as("arm")))

        def answers(who: str, key: str = control) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in sessions[who].get(key, timeout=1.0) if r.ok is not None]

        wait_until(lambda: answers("operator") == [b"harvester"], timeout=10, what="the harvester's control")
        assert answers("supervisor") == [b"harvester"]
        assert answers("operator") == [b"harvester"]  # the simulator's forged control queryable is never asked
        assert answers("viewer") == []  # the viewer cannot start, pause or stop a harvest
        assert answers("arm") == []
        assert answers("harvester", "harvest/panda0/sim/reset") == []
        assert answers("harvester", "harvest/panda0/arm/result/final") == [b"arm"]  # a pick's outcome, asked again
        for q in qs:
            q.undeclare()
    finally:
        for s in sessions.values():
            s.close()
        router.close()


@pytest.mark.integration
def test_the_harvester_service_runs_under_its_role(certs, tmp_path):
    """The real harvester (`harvest run harvester`) with its own certificate behind the ACL router: it comes up
    (liveliness, health), the operator's control queries get its replies, the viewer's get none, and its
    progress reaches the viewer. A permission the service needs and the ACL lacks would show here, not on the
    robot."""
    import time

    from harvest.v1 import harvester_pb2 as H
    from harvest_core.keys import HARVESTER_CONTROL, queryable_key, stream
    from harvest_core.pubsub import decode, encoding_for
    from tests.conftest import HARVEST, spawn
    from tests.helpers import is_alive, query_health, wait_until

    endpoint, router = _acl_router(certs)
    cfg = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(certs / "ca.pem"),
            "connect_certificate": str(certs / "harvester.pem"),
            "connect_private_key": str(certs / "harvester-key.pem"),
            "enable_mtls": True,
        }}},
    }  # fmt: skip
    (tmp_path / "harvester.json5").write_text(json.dumps(cfg))
    log = open(tmp_path / "harvester.log", "w+")
    proc = spawn(HARVEST, "run", "harvester", "--robot", "panda0", "--zenoh-config", str(tmp_path / "harvester.json5"),
                 stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    sessions = {
        cn: open_session(ZenohSettings(connect=[endpoint], overrides=_tls_overrides(certs, cn)))
        for cn in ("operator", "viewer")
    }
    progress: list = []
    pr = stream("harvester_progress")
    sub = sessions["viewer"].declare_subscriber(pr.key("panda0"), lambda s: progress.append(s.payload.to_bytes()))

    def logged() -> str:
        log.flush()
        log.seek(0)
        return log.read()[-3000:]

    def ask(who: str, action: int) -> list:
        req = H.HarvesterControlRequest(action=action, mode=H.HARVEST_MODE_TREE, requested_by=who)
        key = queryable_key("panda0", HARVESTER_CONTROL)
        replies = sessions[who].get(key, payload=req.SerializeToString(),
                                    encoding=encoding_for(H.HarvesterControlRequest), timeout=2.0)  # fmt: skip
        return [decode(r.ok.payload.to_bytes(), H.HarvesterControlReply) for r in replies if r.ok is not None]

    try:
        wait_until(lambda: proc.poll() is None and is_alive(sessions["viewer"], "panda0", "harvester"), timeout=90,
                   poll=0.5, what=f"the harvester alive under its certificate:\n{logged()}")  # fmt: skip
        assert query_health(sessions["viewer"], "panda0", "harvester", timeout=5.0) is not None
        [status] = wait_until(lambda: ask("operator", H.HARVESTER_ACTION_STATUS), timeout=10, what="a status reply")
        assert status.state == H.HARVESTER_STATE_IDLE
        [start] = ask("operator", H.HARVESTER_ACTION_START)  # no arm here: refused with the reason
        assert not start.accepted and start.refusal == H.CONTROL_REFUSAL_ARM_UNAVAILABLE, start
        assert ask("viewer", H.HARVESTER_ACTION_STATUS) == []  # the viewer cannot reach the control
        assert ask("viewer", H.HARVESTER_ACTION_STOP) == []
        n = len(progress)
        wait_until(lambda: len(progress) > n, timeout=10, what="progress at the viewer")  # every progress_period_s
        latest = decode(progress[-1], H.HarvesterProgress)
        assert latest.state == H.HARVESTER_STATE_IDLE
        time.sleep(0.1)  # a short look: the harvester stays up after the refusals
        assert proc.poll() is None, logged()
    finally:
        sub.undeclare()
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        for s in sessions.values():
            s.close()
        router.close()
