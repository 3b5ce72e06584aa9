"""The real Create 2 driver talking to the byte-level emulator over a real pseudo-terminal.

Bytes travel through the kernel's pty; the driver's dead-man and reconnect logic run on a fake clock that
the test advances. Waits are polling loops with timeouts, never fixed sleeps.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial  # type: ignore[import-untyped]  # pyserial ships no type stubs

from drivers.base import DifferentialBase, LinkState, OdometrySample
from drivers.create2.driver import Create2Driver
from drivers.create2.oi import MM_PER_COUNT, Opcode
from drivers.errors import NotConnectedError, PortLostError, PortOpenError
from geometry.units import NS
from sim_backend.create2_emulator import Create2Emulator, OIMode
from tandem.cli.main import main

pytestmark = pytest.mark.timeout(30)

WAIT_S = 3.0  # generous: the machine may be busy; a passing test waits a few ms


class FakeClock:
    """A monotonic clock [ns] that moves only when the test says so."""

    def __init__(self) -> None:
        self.now_ns = 0

    def __call__(self) -> int:
        return self.now_ns

    def set_s(self, t_s: float) -> int:
        self.now_ns = round(t_s * NS)
        return self.now_ns


class FakeWheels:
    """The world's side of the emulator: records commanded speeds, serves a travel the test sets."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.commands: list[tuple[float, float]] = []
        self.travel_m = (0.0, 0.0)

    def on_wheels(self, left_m_s: float, right_m_s: float) -> None:
        with self._cond:
            self.commands.append((left_m_s, right_m_s))
            self._cond.notify_all()

    def wheel_travel(self) -> tuple[float, float]:
        return self.travel_m

    def wait_for_commands(self, n: int) -> list[tuple[float, float]]:
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.commands) >= n, timeout=WAIT_S), self.commands
            return list(self.commands)


def poll_until(driver: Create2Driver, done: Callable[[], bool], what: str) -> list[OdometrySample]:
    """Poll the driver until `done()` holds; fail after WAIT_S."""
    samples: list[OdometrySample] = []
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        samples += driver.poll()
        if done():
            return samples
        time.sleep(0.002)
    pytest.fail(f"timed out waiting for {what} (frames {driver.frames}, state {driver.state})")


def frames_reach(driver: Create2Driver, n: int) -> Callable[[], bool]:
    """A condition for `poll_until`: the driver has received `n` frames in all."""
    return lambda: driver.frames >= n


@pytest.fixture
def wheels() -> FakeWheels:
    return FakeWheels()


@pytest.fixture
def emulator(wheels: FakeWheels) -> Iterator[Create2Emulator]:
    with Create2Emulator(wheels.on_wheels, wheels.wheel_travel) as emu:
        yield emu


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def driver(emulator: Create2Emulator, clock: FakeClock) -> Iterator[Create2Driver]:
    with Create2Driver(emulator.port, clock_ns=clock) as drv:
        drv.wake()
        assert emulator.wait_for(Opcode.DRIVE_DIRECT), "the wake sequence did not arrive"
        yield drv


def test_the_battery_comes_from_packets_21_25_26(emulator: Create2Emulator, driver: Create2Driver) -> None:
    emulator.battery_mah = 1234
    assert emulator.wait_for_frames(emulator.frames_sent + 3)
    deadline = time.monotonic() + 2.0
    while (driver.battery is None or driver.battery.charge_mah != 1234) and time.monotonic() < deadline:
        driver.poll()
        time.sleep(0.01)
    battery = driver.battery
    assert battery is not None
    assert (battery.charge_mah, battery.capacity_mah, battery.charging) == (1234, 2696, "not charging")
    assert battery.fraction == pytest.approx(1234 / 2696)


def test_a_switched_off_base_answers_nothing(emulator: Create2Emulator, clock: FakeClock) -> None:
    emulator.switch_off()
    with Create2Driver(emulator.port, clock_ns=clock) as drv:
        drv.wake()
        time.sleep(0.2)
        assert drv.poll() == []
        assert (drv.frames, drv.battery) == (0, None)
    assert emulator.frames_sent == 0


def test_the_driver_implements_the_base_interface(driver: Create2Driver) -> None:
    assert isinstance(driver, DifferentialBase)
    assert driver.connected


def test_wake_sends_start_then_safe_then_asks_for_the_encoder_and_battery_stream(
    emulator: Create2Emulator, driver: Create2Driver
) -> None:
    assert emulator.received == [
        (128, b""),  # Start: Off → Passive
        (131, b""),  # Safe
        (148, bytes([5, 43, 44, 21, 25, 26])),  # Stream: encoders, charging state, battery charge and capacity
        (145, bytes([0, 0, 0, 0])),  # Drive Direct 0, 0: whatever ran before stops
    ]
    assert emulator.mode is OIMode.SAFE
    poll_until(driver, lambda: driver.frames >= 3, "three stream frames")
    assert driver.checksum_errors == 0


def test_full_mode_is_a_constructor_option(emulator: Create2Emulator) -> None:
    with Create2Driver(emulator.port, mode="full") as drv:
        drv.wake()
        assert emulator.wait_for(Opcode.DRIVE_DIRECT)
        assert [op for op, _ in emulator.received][:2] == [128, 132]
        assert emulator.mode is OIMode.FULL


def test_drive_reaches_the_world_with_left_and_right_in_their_places(
    emulator: Create2Emulator, driver: Create2Driver, wheels: FakeWheels
) -> None:
    assert driver.drive(0.2, -0.3) == (0.2, -0.3)
    assert wheels.wait_for_commands(1) == [(0.2, -0.3)]
    assert emulator.wheel_speeds_mm_s == (200, -300)
    assert emulator.received[-1] == (145, bytes([0xFE, 0xD4, 0x00, 0xC8]))  # right −300 first, then left +200


def test_drive_rounds_to_mm_s_clamps_to_500_and_returns_what_it_sent(driver: Create2Driver, wheels: FakeWheels) -> None:
    assert driver.drive(0.75, -0.1234) == (0.5, -0.123)
    assert wheels.wait_for_commands(1) == [(0.5, -0.123)]


def test_drive_sends_what_quantize_says_without_a_port(driver: Create2Driver, wheels: FakeWheels) -> None:
    for left, right in ((0.1234, -0.7), (0.0996, 0.31449), (-0.5004, 0.0)):
        assert driver.drive(left, right) == Create2Driver.quantize(left, right)
    assert wheels.wait_for_commands(3) == [(0.123, -0.5), (0.1, 0.314), (-0.5, 0.0)]


def test_drive_rejects_speeds_that_are_not_finite(driver: Create2Driver) -> None:
    with pytest.raises(ValueError, match="finite"):
        driver.drive(float("nan"), 0.0)


def test_odometry_matches_the_emulator_travel_within_one_count_across_rollovers(
    emulator: Create2Emulator, driver: Create2Driver, wheels: FakeWheels
) -> None:
    poll_until(driver, lambda: driver.frames >= 1, "the first frame (the odometry origin)")
    assert (driver.left_mm, driver.right_mm) == (0.0, 0.0)
    # 5 m steps forward on the left, 4 m back on the right: 16-bit counts roll over after 29.1 m.
    for k in range(1, 8):
        wheels.travel_m = (5.0 * k, -4.0 * k)
        target = emulator.frames_sent + 2  # the second frame from now was built after the change
        assert emulator.wait_for_frames(target, WAIT_S)
        poll_until(driver, frames_reach(driver, target), f"frame {target}")
        assert driver.left_mm == pytest.approx(5000.0 * k, abs=MM_PER_COUNT)
        assert driver.right_mm == pytest.approx(-4000.0 * k, abs=MM_PER_COUNT)
    assert driver.checksum_errors == 0


def test_garbage_and_a_bad_checksum_mid_stream_are_survived_and_counted(
    emulator: Create2Emulator, driver: Create2Driver
) -> None:
    # The wheels stand still at zero travel, so every frame is 19 6 43 0 0 44 0 0 144: no stray 19 inside.
    poll_until(driver, lambda: driver.frames >= 2, "two frames")
    assert driver.garbage_bytes == 0
    emulator.inject(bytes([0x00, 0xFF, 0x55, 0xAA]))
    emulator.corrupt_next_checksum()
    sent = emulator.frames_sent + 4
    assert emulator.wait_for_frames(sent, WAIT_S)
    poll_until(driver, lambda: driver.frames >= sent - 1, "the frames after the faults")
    assert driver.checksum_errors == 1
    assert driver.garbage_bytes == 4 + 16  # the injected bytes, then the bad frame's 16 bytes after its header
    assert driver.connected
    assert (driver.left_mm, driver.right_mm) == (0.0, 0.0)


def test_the_dead_man_sends_zero_once_after_0_2_s_without_a_fresh_command(
    emulator: Create2Emulator,
    driver: Create2Driver,
    wheels: FakeWheels,
    clock: FakeClock,
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock.set_s(10.0)
    driver.drive(0.1, 0.1)
    for t_s in (10.1, 10.199):
        driver.service(clock.set_s(t_s))
    assert driver.deadman_stops == 0
    with caplog.at_level(logging.WARNING, logger="drivers.create2.driver"):
        driver.service(clock.set_s(10.2))
    assert driver.deadman_stops == 1
    assert any("dead-man" in r.getMessage() for r in caplog.records)
    assert wheels.wait_for_commands(2) == [(0.1, 0.1), (0.0, 0.0)]
    driver.service(clock.set_s(11.0))  # already stopped: nothing more to send
    assert driver.deadman_stops == 1
    driver.drive(0.05, -0.05)  # a fresh command re-arms it
    driver.service(clock.set_s(11.19))
    assert driver.deadman_stops == 1
    driver.service(clock.set_s(11.25))
    assert driver.deadman_stops == 2
    assert driver.counters.deadman_stops == 2
    driver.close()  # its Stop comes after everything above on the same byte stream
    assert emulator.wait_for(Opcode.STOP)
    # wake's zero, drive, dead-man zero, drive, dead-man zero, close's zero
    assert emulator.count(Opcode.DRIVE_DIRECT) == 6
    assert emulator.mode is OIMode.OFF


def test_a_zero_command_does_not_arm_the_dead_man(driver: Create2Driver, clock: FakeClock) -> None:
    driver.drive(0.0, 0.0)
    driver.service(clock.set_s(5.0))
    assert driver.deadman_stops == 0


def test_reads_on_the_port_of_a_closed_emulator_raise_serial_exception() -> None:
    emu = Create2Emulator()
    port = serial.Serial(emu.port, 115200, timeout=0)
    try:
        emu.close()
        with pytest.raises(serial.SerialException):
            port.read(64)
        with pytest.raises(serial.SerialException):
            port.write(bytes([128]))
    finally:
        port.close()


def test_a_lost_port_marks_the_driver_disconnected_without_raising(
    emulator: Create2Emulator, driver: Create2Driver, clock: FakeClock
) -> None:
    driver.drive(0.1, 0.1)
    emulator.close()
    poll_until(driver, lambda: driver.state is LinkState.DISCONNECTED, "the driver to notice the lost port")
    assert driver.disconnects == 1
    assert isinstance(driver.last_error, PortLostError)
    assert driver.last_error.port == emulator.port
    assert driver.poll() == []
    driver.service(clock.set_s(1.0))
    driver.stop()
    with pytest.raises(NotConnectedError, match="disconnected"):
        driver.drive(0.1, 0.1)
    driver.close()
    assert driver.state is LinkState.CLOSED


def test_reconnect_backs_off_from_0_1_s_doubling_to_2_s_then_wakes_a_new_port(
    emulator: Create2Emulator, driver: Create2Driver, clock: FakeClock, wheels: FakeWheels, tmp_path: Path
) -> None:
    poll_until(driver, lambda: driver.frames >= 1, "the first frame")
    emulator.close()
    poll_until(driver, lambda: driver.state is LinkState.DISCONNECTED, "the lost port")
    missing = str(tmp_path / "ttyUSB-gone")  # the adapter has not come back yet
    attempts_at_ms: list[int] = []
    for t_ms in range(0, 7_500, 10):
        before = driver.reconnect_attempts
        assert not driver.reconnect(clock.set_s(t_ms / 1000), port=missing)
        if driver.reconnect_attempts > before:
            attempts_at_ms.append(t_ms)
    # Waits 0.1, 0.2, 0.4, 0.8, 1.6, then capped at 2 s.
    assert attempts_at_ms == [0, 100, 300, 700, 1_500, 3_100, 5_100, 7_100]
    assert isinstance(driver.last_error, PortOpenError)
    assert driver.next_attempt_ns == 9_100_000_000
    with Create2Emulator(wheels.on_wheels, wheels.wheel_travel) as emu2:
        assert driver.reconnect(clock.set_s(7.5), port=emu2.port)  # a new port is tried at once
        assert driver.reconnects == 1
        assert emu2.wait_for(Opcode.DRIVE_DIRECT)
        assert [op for op, _ in emu2.received] == [128, 131, 148, 145]
        driver.drive(0.1, 0.2)
        assert emu2.wait_for(Opcode.DRIVE_DIRECT, count=2)
        assert emu2.wheel_speeds_mm_s == (100, 200)
        poll_until(driver, lambda: driver.frames >= 2, "frames from the new port")
        counters = driver.counters  # what the daemon's status reports, through the base interface
        assert (counters.disconnects, counters.reconnects, counters.reconnect_attempts) == (1, 1, 9)
        assert counters.frames == driver.frames >= 2
        assert counters.checksum_errors == 0
        driver.close()


def test_reconnect_refuses_a_driver_closed_on_purpose(driver: Create2Driver, clock: FakeClock) -> None:
    driver.close()
    with pytest.raises(NotConnectedError, match="wake"):
        driver.reconnect(clock())


def test_the_emulator_drives_only_in_safe_or_full_and_stop_turns_it_off(wheels: FakeWheels) -> None:
    with (
        Create2Emulator(wheels.on_wheels, wheels.wheel_travel) as emu,
        serial.Serial(emu.port, 115200, timeout=0) as raw,
    ):
        raw.write(bytes([145, 0, 100, 0, 100]))  # Off: ignored
        raw.write(bytes([128]))  # Start → Passive
        raw.write(bytes([145, 0, 100, 0, 100]))  # Passive: ignored
        assert emu.wait_for(145, count=2)
        mode_after_start = emu.mode
        assert emu.wheel_speeds_mm_s == (0, 0)
        raw.write(bytes([131, 145, 0x01, 0xF4, 0xFE, 0x0C]))  # Safe, then right +500, left −500
        assert emu.wait_for(145, count=3)
        assert emu.wheel_speeds_mm_s == (-500, 500)
        raw.write(bytes([173]))  # Stop → Off, wheels stopped
        assert emu.wait_for(173)
        mode_after_stop = emu.mode
        assert wheels.wait_for_commands(2) == [(-0.5, 0.5), (0.0, 0.0)]
    assert (mode_after_start, mode_after_stop) == (OIMode.PASSIVE, OIMode.OFF)


def test_the_emulator_pauses_and_resumes_its_stream() -> None:
    with Create2Emulator() as emu, serial.Serial(emu.port, 115200, timeout=0) as raw:
        raw.write(bytes([128, 148, 1, 43]))
        assert emu.wait_for_frames(2, WAIT_S)
        raw.write(bytes([150, 0]))
        assert emu.wait_for(150)
        paused_at = emu.frames_sent
        raw.write(bytes([150, 1]))
        assert emu.wait_for(150, count=2)
        assert emu.wait_for_frames(paused_at + 2, WAIT_S)
        raw.reset_input_buffer()
        deadline = time.monotonic() + WAIT_S
        data = b""
        while len(data) < 20 and time.monotonic() < deadline:
            data += raw.read(64)
            time.sleep(0.002)
        start = data.index(19)
        frame = data[start : start + 6]  # 19, N = 3, 43, hi, lo, checksum
        assert frame[:3] == bytes([19, 3, 43])
        assert sum(frame) % 256 == 0


def test_tandem_drive_reports_about_50_mm_after_half_a_second_at_100_mm_s(capsys: pytest.CaptureFixture[str]) -> None:
    with Create2Emulator() as emu:
        args = ["drive", "--port", emu.port, "--left", "100", "--right", "100", "--duration", "0.5", "--json"]
        assert main(args) == 0
        assert emu.wait_for(Opcode.STOP)
        assert emu.mode is OIMode.OFF
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["left_mm"] == pytest.approx(50.0, abs=15.0)
    assert out["right_mm"] == pytest.approx(50.0, abs=15.0)
    assert out["frames"] >= 20
    assert out["checksum_errors"] == 0


def test_tandem_drive_on_a_missing_port_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = str(tmp_path / "ttyACM9")
    args = ["drive", "--port", missing, "--left", "100", "--right", "100", "--duration", "0.5"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert missing in err
    assert "No such file or directory" in err


def test_tandem_drive_with_an_unknown_protocol_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "drive",
        "--port",
        "/dev/null",
        "--protocol",
        "roomba9000",
        "--left",
        "1",
        "--right",
        "1",
        "--duration",
        "1",
    ]
    assert main(args) == 2
    assert "choose from: create2" in capsys.readouterr().err
