"""`tandem check`'s verdicts on observations made up to break one thing at a time (the integration tests break a
live simulated cell; these reach the cases a simulated cell cannot show, and the edges of each limit)."""

from __future__ import annotations

import dataclasses
import datetime
import math
from pathlib import Path

import pytest

from messages.runtime import BaseState, BaseStatus
from messages.scenario import Scenario
from tandem.bus.certificates import CertificateValidity, certificate_validity, make_cell_keys
from tandem.config.scenario_file import load_scenario
from tandem.run.preflight_checks import (
    CheckLimits,
    ClockSample,
    EStopSeen,
    Observations,
    SeenFrame,
    evaluate,
    push_speed_m_s,
)

NS = 1_000_000_000
LIMITS = CheckLimits(tracking_timeout_s=0.25)
NOW = datetime.datetime(2026, 12, 22, 12, 0, tzinfo=datetime.UTC)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario("assembly")


def status(
    robot: str, frames: int, battery: float = 0.9, state: BaseState = BaseState.IDLE, reason: str = ""
) -> BaseStatus:
    return BaseStatus(
        robot,
        0,
        state,
        reason,
        "",
        0.0,
        0.0,
        frames,
        0,
        0,
        0,
        0,
        0.0,
        0.0,
        0.0,
        0,
        "create2",
        0,
        battery,
        "not charging",
    )


def healthy(scenario: Scenario, n: int = 200, rate_hz: float = 100.0, latency_ns: int = 0) -> Observations:
    """Two seconds of a cell where everything is right: the bodies where the sim cell parks them."""
    poses = {"part": (2.0, 3.5, 0.0), "r1": (1.0, 3.6, 0.0), "r2": (3.0, 3.4, math.pi)}
    period = round(NS / rate_hz)
    frames = [SeenFrame(k * period, k * period, k, latency_ns, dict(poses)) for k in range(n)]
    clocks = {r: [ClockSample(1_000, 1_200_000 + 1_000, 600_000)] for r in scenario.robot_ids}
    return Observations(
        window_s=2.0,
        frames=frames,
        statuses={r: [status(r, 10), status(r, 150)] for r in scenario.robot_ids},
        digests=dict.fromkeys(scenario.robot_ids, ""),
        clocks=clocks,
        estops={r: EStopSeen(True, 0.01, "e-stop from operator: tandem check") for r in scenario.robot_ids},
        credentials="certificates",
        certificates=[
            CertificateValidity(
                Path("ca.pem"), "tandem cell CA", NOW - datetime.timedelta(days=1), NOW + datetime.timedelta(days=300)
            )
        ],
        now=NOW,
    )


def failed(scenario: Scenario, seen: Observations) -> dict[str, str]:
    return {r.name: r.value for r in evaluate(scenario, seen, LIMITS) if not r.ok}


def test_a_healthy_cell_passes_every_check(scenario: Scenario) -> None:
    results = evaluate(scenario, healthy(scenario), LIMITS)
    assert [r.name for r in results if not r.ok] == []
    assert len(results) == 5 + 5 * 2 + 1
    rate = next(r for r in results if r.name == "tracker rate")
    assert rate.figures["rate_hz"] == pytest.approx(100.0)
    clock = next(r for r in results if r.name == "clock r1")
    # host 0.6 ms against the middle of 0.001 ms … 1.201 ms: ≈ 0, within half the 1.2 ms round trip.
    assert clock.figures["offset_s"] == pytest.approx(-1e-6, abs=1e-6)
    assert clock.figures["uncertainty_s"] == pytest.approx(0.0006)


def test_a_slow_tracker_fails_the_rate(scenario: Scenario) -> None:
    assert set(failed(scenario, healthy(scenario, rate_hz=85.0))) == {"tracker rate"}
    assert failed(scenario, healthy(scenario, rate_hz=91.0)) == {}


def test_a_body_seen_in_too_few_frames_fails(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.frames = [
        dataclasses.replace(f, bodies={k: v for k, v in f.bodies.items() if k != "r2" or f.seq % 5})
        for f in seen.frames
    ]
    assert failed(scenario, seen) == {"tracker bodies": "r2 missing: part 200/200, r1 200/200, r2 160/200"}


def test_a_gap_or_a_frame_going_back_fails_freshness(scenario: Scenario) -> None:
    seen = healthy(scenario)
    late = seen.frames[100]
    seen.frames[100] = dataclasses.replace(late, arrival_ns=late.arrival_ns + round(0.3 * NS))
    assert set(failed(scenario, seen)) == {"tracker freshness"}
    seen = healthy(scenario)
    seen.frames.insert(50, seen.frames[10])  # a replayed frame
    assert "1 frame(s) out of order" in failed(scenario, seen)["tracker freshness"]


def test_a_body_off_the_workspace_on_an_obstacle_or_moving_fails_poses(scenario: Scenario) -> None:
    seen = healthy(scenario)
    for f in seen.frames:
        f.bodies["r1"] = (-1.0, 3.6, 0.0)  # type: ignore[index]
    assert "r1 at (-1.000, 3.600) m outside the workspace" in failed(scenario, seen)["tracker poses"]
    seen = healthy(scenario)
    for f in seen.frames:
        f.bodies["part"] = (2.0 + 0.001 * f.seq, 3.5, 0.0)  # type: ignore[index]  # pushed by hand: 0.2 m in 2 s
    assert "part moving" in failed(scenario, seen)["tracker poses"]


def test_latency_is_judged_against_e_t_at_the_push_speed(scenario: Scenario) -> None:
    v, e_t = push_speed_m_s(scenario), scenario.errors.E_t_m
    edge_ns = round(e_t / v * NS)  # 0.2 s at 0.1 m/s for 20 mm
    assert failed(scenario, healthy(scenario, latency_ns=edge_ns - round(0.01 * NS))) == {}
    bad = failed(scenario, healthy(scenario, latency_ns=edge_ns + round(0.01 * NS)))
    assert set(bad) == {"tracker latency"}
    assert bad["tracker latency"].startswith("latency 210.6 ms")  # + the bus's half round trip (0.6 ms)


def test_a_silent_base_a_low_battery_and_an_unknown_battery(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.statuses["r1"] = [status("r1", 0, -1.0), status("r1", 0, -1.0)]
    seen.statuses["r2"] = [status("r2", 10, 0.15), status("r2", 150, 0.15)]
    assert failed(scenario, seen) == {
        "base r1": "no sensor frame in 2 reports (switched off, or no base on the port?)",
        "battery r1": "unknown: no sensor frame from the base",
        "battery r2": "15 %, not charging",
        # The e-stop's stop was reported, but a base that sends nothing cannot confirm it (as on the live cell).
        "e-stop r1": "its base sends no sensor frames: the stop cannot be confirmed",
    }
    seen.statuses["r1"] = [status("r1", 10, -1.0), status("r1", 150, -1.0)]  # a protocol without a battery
    assert set(failed(scenario, seen)) == {"battery r2"}


def test_a_daemon_on_another_scenario_or_silent_fails_its_digest(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.digests = {"r1": "scenario digest mismatch: mine 1234abcd, the coordinator's 99ff0011"}
    assert set(failed(scenario, seen)) == {"scenario r1", "scenario r2"}


def test_a_skewed_or_silent_clock_fails(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.clocks["r1"] = [ClockSample(0, 2_000_000, 61_000_000), ClockSample(0, 400_000, 60_200_000)]
    seen.clocks["r2"] = []
    bad = failed(scenario, seen)
    assert bad["clock r1"] == "+60.0 ms ± 0.2 ms (2 probes)"  # the shorter round trip's estimate
    assert bad["clock r2"] == "no answer to the clock probes"


def test_an_estop_late_missing_unconfirmed_or_for_another_reason_fails(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.estops = {"r1": EStopSeen(True, 0.35, "e-stop from operator: x"), "r2": EStopSeen(True, None)}
    assert failed(scenario, seen) == {"e-stop r1": "reported after 350 ms", "e-stop r2": "no stopped status came"}
    seen.estops = {"r1": EStopSeen(True, 0.02, "stale tracking"), "r2": EStopSeen(True, 0.02, "e-stop")}
    seen.statuses["r2"] = [status("r2", 0), status("r2", 0)]  # the daemon reports, its base sends nothing
    bad = failed(scenario, seen)
    assert bad["e-stop r1"] == "stopped for another reason: stale tracking"
    assert bad["e-stop r2"] == "its base sends no sensor frames: the stop cannot be confirmed"
    seen = healthy(scenario)
    seen.estops = {r: EStopSeen(False) for r in scenario.robot_ids}  # daemons on board: not pressed, not failed
    assert failed(scenario, seen) == {}


def test_certificates_expired_near_expiry_or_not_yet_valid_fail(scenario: Scenario, tmp_path: Path) -> None:
    made = make_cell_keys(tmp_path / "keys", days=10)
    certificates = certificate_validity(made.directory)
    assert [c.path.name for c in certificates][:1] == ["ca.pem"]
    assert len(certificates) == 1 + len(made.identities)
    seen = healthy(scenario)
    seen.now = datetime.datetime.now(datetime.UTC)
    seen.certificates = certificates
    assert failed(scenario, seen)["credentials"].endswith("expire in 10 days (" + f"{made.not_after:%Y-%m-%d})")
    seen.now = seen.now + datetime.timedelta(days=11)
    assert "expired on" in failed(scenario, seen)["credentials"]
    seen.now = seen.now - datetime.timedelta(days=12)
    assert "not valid before" in failed(scenario, seen)["credentials"]
    seen.credentials = "passwords"
    assert failed(scenario, seen) == {}


def test_a_silent_tracker_fails_every_tracker_check(scenario: Scenario) -> None:
    seen = healthy(scenario)
    seen.frames = []
    bad = failed(scenario, seen)
    assert [k for k in bad if k.startswith("tracker")] == [
        "tracker rate",
        "tracker bodies",
        "tracker freshness",
        "tracker poses",
        "tracker latency",
    ]
    assert bad["tracker poses"] == "no poses to check"


def test_a_daemon_that_exits_before_answering_ends_the_wait_and_says_so() -> None:
    from messages.keys import CellKeys
    from tandem.run.preflight import CellWatcher

    watcher = CellWatcher(None, CellKeys("lab"), ("r1", "r2"))  # type: ignore[arg-type]  # no bus: nothing is sent
    codes = {"r1": 2, "r2": None}
    assert not watcher.answered(codes.get)
    assert watcher.digests == {"r1": "its daemon exited with status 2 before answering"}
    watcher._on_token("r2", "tandem/lab/robot/r2/alive", True)
    assert watcher.answered(codes.get)
    assert watcher.digests["r2"] == ""
