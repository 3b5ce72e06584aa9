"""`tandem check` on live cells: the simulated cell broken (a body the tracker never sees, a latency
beyond E_t, a base switched off, skewed daemon clocks), and the hardware backend (two Create 2 emulators on ptys,
the mock tracker, the cell's certificates), where a base low on charge and certificates near expiry fail, and
`tandem run --backend hardware` stops on the ✗ unless `--skip-check`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sim_backend.cell_errors import CellErrors, cell_generator
from sim_backend.create2_emulator import BATTERY_CAPACITY_MAH, Create2Emulator
from tandem.bus.certificates import make_cell_keys
from tandem.config.scenario_file import load_scenario
from tests.integration.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
MOCK = "lshape(9.3,1.6,0,1,0,0,0);robot1(8.3,1.9,0,1,0,0,0);robot2(8.3,0.8,0,1,0,0,0)"
CHECKS = 16  # 5 of the tracker, 5 per robot, the credentials

pytestmark = pytest.mark.slow


def tandem(*args: str, timeout: float = 180.0) -> tuple[int, dict[str, Any], str]:
    proc = subprocess.run(
        [sys.executable, "-m", "tandem.cli", *args, "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "{}"
    return proc.returncode, json.loads(last), proc.stdout + proc.stderr


def by_name(out: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {c["name"]: c for c in out["checks"]}


def test_a_hidden_body_and_a_latency_beyond_e_t_fail_their_checks_only() -> None:
    code, out, text = tandem("check", "assembly", "--window", "1", "--hide", "r2", "--set", "tracker.latency_s=0.3")
    assert code == 1, text
    assert out["failed"] == ["tracker bodies", "tracker latency"]
    checks = by_name(out)
    assert checks["tracker bodies"]["seen"]["r2"] == 0
    assert checks["tracker bodies"]["seen"]["r1"] == checks["tracker bodies"]["frames"]
    # The source's 300 ms, measured on the sim clock, plus the bus's half round trip.
    assert checks["tracker latency"]["latency_s"] == pytest.approx(0.3, abs=0.01)
    assert checks["tracker latency"]["lag_m"] > checks["tracker latency"]["E_t_m"]
    assert "✗ tracker latency" in text
    # Everything else of the cell passes, with its numbers.
    assert len(checks) == CHECKS
    assert checks["tracker rate"]["rate_hz"] == pytest.approx(100.0, rel=0.01)
    assert checks["battery r1"]["battery"] == pytest.approx(0.9, abs=0.001)
    assert all(checks[f"e-stop {r}"]["after_s"] < 0.3 for r in ("r1", "r2"))
    assert all(abs(checks[f"clock {r}"]["offset_s"]) < 0.005 for r in ("r1", "r2"))
    assert "✓ credentials" in text


def test_a_switched_off_base_and_a_skewed_clock_fail_their_checks_only() -> None:
    seed = 28
    overrides = ["sim_cell.clock_offset_max_s=0.5"]
    truth = CellErrors.draw(load_scenario("assembly", overrides), cell_generator(seed))
    r1_offset, r2_offset = (b.clock_offset_s for b in truth.bases)
    assert abs(r1_offset) < 0.01, "the seed no longer leaves r1's clock right"
    assert abs(r2_offset) > 0.2, "the seed no longer skews r2's clock"
    code, out, text = tandem(
        "check", "assembly", "--window", "1", "--seed", str(seed), "--switch-off", "r1", "--set", overrides[0]
    )
    assert code == 1, text
    assert out["failed"] == ["base r1", "battery r1", "e-stop r1", "clock r2"]
    checks = by_name(out)
    assert checks["base r1"]["sensor_frames"] == 0
    assert checks["base r2"]["sensor_frames"] > 50
    # Each daemon host's clock as the cell drew it, measured within a few milliseconds.
    assert checks["clock r1"]["offset_s"] == pytest.approx(r1_offset, abs=0.005)
    assert checks["clock r2"]["offset_s"] == pytest.approx(r2_offset, abs=0.005)
    assert checks["e-stop r2"]["after_s"] < 0.3


def hardware_cell(tmp_path: Path, b1: Create2Emulator, b2: Create2Emulator) -> Path:
    cell = tmp_path / "cell.toml"
    cell.write_text(
        f'extends = "{TINY}"\nname = "hw_check"\n\n[hardware]\ncell = "hwcheck"\n'
        f'ports = {{ r1 = "{b1.port}", r2 = "{b2.port}" }}\nlisten = ["tls/127.0.0.1:0"]\n\n'
        '[hardware.tracker]\nsystem = "mock"\nhost = "localhost"\n'
        'bodies = { part = "lshape", r1 = "robot1", r2 = "robot2" }\n'
        f'options = {{ rigid_bodies = "{MOCK}" }}\n'
    )
    return cell


def test_the_hardware_check_judges_batteries_and_certificates_and_gates_the_run(tmp_path: Path) -> None:
    keys = tmp_path / "keys"
    make_cell_keys(keys, days=10)
    with Create2Emulator() as b1, Create2Emulator() as b2:
        b2.battery_mah = round(0.1 * BATTERY_CAPACITY_MAH)
        cell = hardware_cell(tmp_path, b1, b2)
        code, out, text = tandem("check", str(cell), "--backend", "hardware", "--keys", str(keys))
        assert code == 1, text
        assert out["failed"] == ["battery r2", "credentials"]
        checks = by_name(out)
        assert checks["battery r2"]["battery"] == pytest.approx(0.1, abs=0.001)
        assert 9.0 < checks["credentials"]["days_left"] <= 10.0
        assert checks["tracker poses"]["poses"]["part"][:2] == pytest.approx([9.3, 1.6])
        assert all(checks[f"e-stop {r}"]["tested"] for r in ("r1", "r2"))

        # `tandem run --backend hardware` runs the same check first and stops on it, before anything moves.
        drives_before = b1.drives + b2.drives
        log = tmp_path / "run.mcap"
        code, out, text = tandem("run", str(cell), "--backend", "hardware", "--keys", str(keys), "--log", str(log))
        assert code == 1, text
        assert out["outcome"] == "preflight failed"
        assert out["preflight"]["failed"] == ["battery r2", "credentials"]
        assert "not running: the preflight failed (battery r2, credentials)" in text
        assert not log.exists()
        # The check's daemons only ever sent zero speeds.
        assert all(data == bytes(4) for op, data in b1.received + b2.received if op == 145)
        assert b1.drives + b2.drives > drives_before


def test_skip_check_runs_the_hardware_cell_without_its_preflight_and_says_so(tmp_path: Path) -> None:
    keys = tmp_path / "keys"
    make_cell_keys(keys, days=10)  # the check would fail on these
    with Create2Emulator() as b1, Create2Emulator() as b2:
        cell = hardware_cell(tmp_path, b1, b2)
        cmd = [sys.executable, "-m", "tandem.cli", "run", str(cell), "--backend", "hardware", "--keys", str(keys)]
        proc = subprocess.Popen(
            [*cmd, "--skip-check", "--no-log"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            moving = lambda: any(s != (0, 0) for s in (b1.wheel_speeds_mm_s, b2.wheel_speeds_mm_s))  # noqa: E731
            assert wait_for(moving, timeout=90.0), "the run never drove a base"
        finally:
            proc.terminate()
            _out, err = proc.communicate(timeout=30)
        assert "--skip-check: the hardware cell runs without its preflight" in err
        assert "preflight (tandem check)" not in err
