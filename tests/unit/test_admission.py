"""The recorder's admission (issue 25): each identity's messages kept within its rate, size and the log's bounds."""

from __future__ import annotations

from logs.admission import Admission, RecorderLimits
from messages.keys import CellKeys

KEYS = CellKeys("adm")


def test_the_writer_of_a_key_is_the_identity_the_router_admits_there() -> None:
    assert KEYS.writer_of(KEYS.robot("r2", "status")) == "r2"
    assert KEYS.writer_of(KEYS.robot("r2", "schedule")) == "coordinator"
    assert KEYS.writer_of(KEYS.events_from("operator")) == "operator"
    assert KEYS.writer_of(KEYS.estop_from("r1")) == "r1"
    assert KEYS.writer_of(KEYS.tracker_frame) == "tracker"
    assert KEYS.writer_of(KEYS.sim_contacts) == "sim"
    assert KEYS.writer_of(KEYS.scenario) == "coordinator"
    assert KEYS.writer_of("tandem/other/robot/r1/status") == "?"


def test_a_flooding_identity_is_cut_to_its_rate_and_the_others_are_not() -> None:
    limits = RecorderLimits(messages_per_s=100.0, messages_burst=50.0, bytes_per_s=1e9, bytes_burst=1e9)
    adm = Admission(limits)
    key = KEYS.events_from("operator")
    # 1 000 events in 1 s of the operator: the burst (50) and 1 s of rate (100) are kept.
    kept = sum(adm.admit(key, "operator", "Event", 200, k / 1000, 0) for k in range(1000))
    assert 145 <= kept <= 151
    assert adm.report() == {"rate": {"operator": 1000 - kept}}
    # r1 at 50 a second meanwhile loses nothing: each identity has its own bucket.
    assert all(adm.admit(KEYS.robot("r1", "status"), "r1", "BaseStatus", 400, k / 50, 0) for k in range(50))


def test_size_channel_and_log_bounds_and_the_backlog() -> None:
    adm = Admission(RecorderLimits(channel_bytes=10_000, total_bytes=15_000, backlog=100))
    frames, cmds = KEYS.tracker_frame, KEYS.robot("r1", "cmd")
    assert not adm.admit(frames, "tracker", "TrackerFrame", 17 * 1024, 0.0, 0)  # over a frame's 16 KiB
    assert sum(adm.admit(frames, "tracker", "TrackerFrame", 1000, 0.0, 0) for _ in range(20)) == 10
    assert sum(adm.admit(cmds, "r1", "WheelCommand", 1000, 0.0, 0) for _ in range(20)) == 5
    assert not adm.admit(cmds, "r1", "WheelCommand", 10, 0.0, 100)
    assert adm.report() == {
        "backlog": {"r1": 1},
        "channel_full": {"tracker": 10},
        "log_full": {"r1": 15},
        "size": {"tracker": 1},
    }
    assert adm.kept_bytes == 15_000
