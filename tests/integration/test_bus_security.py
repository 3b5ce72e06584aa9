"""Nobody joins a cell's bus uninvited, and nobody authenticated publishes what is not theirs (real Zenoh sessions).

The router admits the run's identities only (per-run passwords) and filters each one's publications by key:
a client without credentials or with a wrong password is refused; daemon r2 cannot send r1 a schedule nor
e-stop in the coordinator's name. During a real run (tests/integration/test_runtime.py, end to end) an operator
that re-sends a stretched schedule to r1 never reaches it, and the task succeeds.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from messages.control import Event, Schedule
from messages.keys import CellKeys
from messages.runtime import EStop
from messages.tracker import BodyPose, TrackerFrame
from tandem.bus.certificates import tls_files
from tandem.bus.security import IDENTITIES, BusSecurity, Credentials, RunCredentials, cell_access_control
from tandem.bus.session import Bus, BusConfig, BusOpenError, client, router
from tandem.cli.main import main
from tests.integration.waiting import wait_for

KEYS = CellKeys("sec")


@pytest.fixture
def cell() -> Iterator[tuple[Bus, RunCredentials]]:
    credentials = RunCredentials.create()
    try:
        with router(security=credentials.router_security(KEYS)) as hub:
            yield hub, credentials
    finally:
        credentials.remove()


def _as(hub: Bus, credentials: RunCredentials, identity: str) -> Bus:
    return client(hub.locators(), BusSecurity(credentials=credentials.credentials(identity)))


def _schedule(robot: str, distance: float = 1.5) -> Schedule:
    return Schedule(robot=robot, primitive="x+", distance_m=distance, t0_ns=0, segments=())


def test_a_client_without_credentials_or_with_a_wrong_password_is_refused(cell: tuple[Bus, RunCredentials]) -> None:
    hub, credentials = cell
    with pytest.raises(BusOpenError, match="cannot open the Zenoh session"):
        client(hub.locators())
    with pytest.raises(BusOpenError):
        client(hub.locators(), BusSecurity(credentials=Credentials("r1", "not-the-password")))
    with pytest.raises(BusOpenError):
        client(hub.locators(), BusSecurity(credentials=Credentials("intruder", credentials.passwords["r1"])))
    with _as(hub, credentials, "r1"):  # the right password is let in
        pass


def test_an_identity_publishes_only_its_own_keys(cell: tuple[Bus, RunCredentials]) -> None:
    hub, credentials = cell
    got: dict[str, list[Any]] = {"schedule": [], "estop": [], "frame": [], "status": [], "event": []}
    lock = threading.Lock()

    def note(kind: str, key: str, message: Any) -> None:
        with lock:
            got[kind].append((key, message))

    with _as(hub, credentials, "r1") as r1, _as(hub, credentials, "r2") as r2, _as(hub, credentials, "sim") as sim:
        r1.subscribe(KEYS.robot("r1", "schedule"), Schedule, lambda k, m: note("schedule", k, m))
        r1.subscribe(KEYS.estop, EStop, lambda k, m: note("estop", k, m))
        r1.subscribe(KEYS.tracker_frame, TrackerFrame, lambda k, m: note("frame", k, m))
        r1.subscribe(KEYS.events, Event, lambda k, m: note("event", k, m))
        hub.subscribe(f"{KEYS.root}/robot/*/status", Schedule, lambda k, m: note("status", k, m))
        time.sleep(0.5)  # the subscriptions reach the router
        frame = TrackerFrame(t_ns=1, seq=1, bodies=(BodyPose("part", 0.0, 0.0, 0.0),))
        # Forged: r2 drives r1, e-stops as the coordinator, publishes frames and r1's status.
        r2.publish(KEYS.robot("r1", "schedule"), _schedule("r1", 1.5))
        r2.publish(KEYS.estop_from("coordinator"), EStop(0, "coordinator", "forged"))
        r2.publish(KEYS.tracker_frame, frame)
        r2.publish(KEYS.robot("r1", "status"), _schedule("r1", 9.0))
        r2.publish(KEYS.events_from("coordinator"), Event(0, "coordinator", "abort", "forged"))
        # Allowed: the coordinator (the router's own session) schedules r1, r2 e-stops as itself, sim tracks.
        hub.publish(KEYS.robot("r1", "schedule"), _schedule("r1", 0.25))
        r2.publish(KEYS.estop_from("r2"), EStop(0, "coordinator", "r2 says stop"))
        sim.publish(KEYS.tracker_frame, frame)
        r2.publish(KEYS.events_from("r2"), Event(0, "daemon.r2", "state", "its own"))
        assert wait_for(lambda: all(len(got[k]) >= 1 for k in ("schedule", "estop", "frame", "event")))
        time.sleep(0.5)  # anything forged that slipped through would have arrived by now
    assert [m.distance_m for _, m in got["schedule"]] == [0.25]
    assert [(CellKeys.estop_identity(k), m.reason) for k, m in got["estop"]] == [("r2", "r2 says stop")]
    assert len(got["frame"]) == 1
    assert got["status"] == []
    assert [(k.rsplit("/", 1)[-1], m.detail) for k, m in got["event"]] == [("r2", "its own")]


def test_the_admin_space_is_closed(cell: tuple[Bus, RunCredentials]) -> None:
    hub, credentials = cell
    hub_id = str(hub.session.zid())
    with _as(hub, credentials, "operator") as op:
        replies = list(op.session.get("@/**", timeout=1.0))
        asked = list(op.session.get(f"@/{hub_id}/**", timeout=1.0))
    # A session answers for itself (its own transports); nothing comes back from the router.
    assert [
        str(r.ok.key_expr)
        for r in [*replies, *asked]
        if r.ok is not None and str(r.ok.key_expr).startswith(f"@/{hub_id}/")
    ] == []


def _expired_copy(keys: Path, into: Path, identity: str) -> Path:
    """`keys` with `identity`'s certificate re-issued by the same authority, expired yesterday."""
    import datetime
    import shutil

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    shutil.copytree(keys, into)
    ca_key = serialization.load_pem_private_key((keys / "ca.key").read_bytes(), None)
    old = x509.load_pem_x509_certificate((keys / f"{identity}.pem").read_bytes())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder(extensions=list(old.extensions))
        .subject_name(old.subject)
        .issuer_name(old.issuer)
        .public_key(old.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(days=30))
        .not_valid_after(now - datetime.timedelta(days=1))
        .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
    )
    (into / f"{identity}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return into


def test_a_hardware_cell_over_mutual_tls_admits_its_certificates_only(tmp_path: Path) -> None:
    """`tandem keys` certificates: a process of the cell connects as its identity; one from another authority,
    with an expired certificate, or without a certificate, is refused, and the refusal says why (issue 25); no
    daemon's certificate can send a schedule (r1's, or even its own),
    while its own reports go through."""
    keys, stranger = tmp_path / "keys", tmp_path / "stranger"
    assert main(["keys", str(keys)]) == 0
    assert main(["keys", str(stranger), "--identity", "r2"]) == 0
    assert main(["keys", str(keys)]) == 2  # never overwritten
    assert oct(keys.stat().st_mode & 0o777) == "0o700"
    assert oct((keys / "r1.key").stat().st_mode & 0o777) == "0o600"
    acl = cell_access_control(KEYS, {i: {"cert_common_names": [i]} for i in IDENTITIES})
    hub_security = BusSecurity(tls=tls_files(keys, "coordinator"), access_control=acl)
    got: list[tuple[str, float]] = []
    with Bus(BusConfig(mode="router", listen=("tls/127.0.0.1:0",), security=hub_security)) as hub:
        hub.subscribe(f"{KEYS.root}/robot/*/*", Schedule, lambda k, m: got.append((k, m.distance_m)))
        where = tuple(hub.locators())
        with pytest.raises(BusOpenError, match=r"another authority than .*stranger/ca\.pem"):
            Bus(BusConfig(mode="client", connect=where, security=BusSecurity(tls=tls_files(stranger, "r2"))))
        expired = _expired_copy(keys, tmp_path / "expired", "r2")
        with pytest.raises(BusOpenError, match=r"this process's certificate .*r2\.pem expired on"):
            Bus(BusConfig(mode="client", connect=where, security=BusSecurity(tls=tls_files(expired, "r2"))))
        with pytest.raises(BusOpenError):
            Bus(BusConfig(mode="client", connect=where))
        with Bus(BusConfig(mode="client", connect=where, security=BusSecurity(tls=tls_files(keys, "r2")))) as r2:
            time.sleep(0.3)
            r2.publish(KEYS.robot("r1", "schedule"), _schedule("r1", 1.5))
            r2.publish(KEYS.robot("r2", "schedule"), _schedule("r2", 1.5))
        with Bus(BusConfig(mode="client", connect=where, security=BusSecurity(tls=tls_files(keys, "r1")))) as r1:
            time.sleep(0.3)
            r1.publish(KEYS.robot("r1", "schedule"), _schedule("r1", 0.5))
            r1.publish(KEYS.robot("r1", "status"), _schedule("r1", 0.25))  # a report of its own: allowed
            assert wait_for(lambda: len(got) >= 1)
            time.sleep(0.3)
    assert got == [(KEYS.robot("r1", "status"), 0.25)]
