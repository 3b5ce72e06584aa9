"""`--backend hardware` plumbing: daemons on named serial ports, the tracker bridge, the coordinator.

The "hardware" is two Create 2 emulators on real ptys and the motioncapture library's mock tracker, whose bodies
never move: the robots are woken and driven by their schedules, then an e-stop must stop both bases.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

from messages.runtime import EStop
from messages.scenario import Scenario
from sim_backend.create2_emulator import Create2Emulator, OIMode
from tandem.bus.certificates import make_cell_keys
from tandem.config.scenario_file import load_scenario
from tandem.run.hardware import run_hardware
from tandem.run.host import RunningCell
from tandem.task.model import TaskModel
from tests.integration.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
# Part at the tiny task's start; robots parked west of it (x, y, z, qw, qx, qy, qz).
MOCK = "lshape(9.3,1.6,0,1,0,0,0);robot1(8.3,1.9,0,1,0,0,0);robot2(8.3,0.8,0,1,0,0,0)"


def test_hardware_backend_drives_named_ports_and_an_estop_stops_both(
    tmp_path: Path, tiny_task: tuple[Scenario, TaskModel]
) -> None:
    """Over mutual TLS: the router, both daemons and the tracker bridge each prove their identity with the
    certificate `tandem keys` made for it."""
    keys = tmp_path / "keys"
    # This machine's identities only: the coordinator, the daemons of its ports, its tracker bridge; never the
    # private keys of `sim` or `operator`, which run elsewhere (issue 25, least privilege).
    make_cell_keys(keys, ("coordinator", "r1", "r2", "tracker"))
    with Create2Emulator() as b1, Create2Emulator() as b2:
        cell = tmp_path / "cell.toml"
        cell.write_text(
            f'extends = "{TINY}"\nname = "hw_test"\n\n[hardware]\ncell = "hwtest"\n'
            f'ports = {{ r1 = "{b1.port}", r2 = "{b2.port}" }}\nlisten = ["tls/127.0.0.1:0"]\n\n'
            '[hardware.tracker]\nsystem = "mock"\nhost = "localhost"\n'
            'bodies = { part = "lshape", r1 = "robot1", r2 = "robot2" }\n'
            f'options = {{ rigid_bodies = "{MOCK}" }}\n'
        )
        scenario = load_scenario(cell)
        assert scenario.hardware is not None
        assert dict(scenario.hardware.ports) == {"r1": b1.port, "r2": b2.port}
        model = tiny_task[1]  # [hardware] changes no plan
        pressed: dict[str, float] = {}

        def on_ready(cell: RunningCell) -> None:
            def press() -> None:
                moving = lambda: any(s != (0, 0) for s in (b1.wheel_speeds_mm_s, b2.wheel_speeds_mm_s))  # noqa: E731
                if wait_for(moving, timeout=60.0):
                    pressed["t"] = time.monotonic()
                    cell.bus.publish(cell.keys.estop_from("operator"), EStop(0, "operator", "button"))
                    stopped = lambda: b1.wheel_speeds_mm_s == (0, 0) and b2.wheel_speeds_mm_s == (0, 0)  # noqa: E731
                    if wait_for(stopped, timeout=2.0):
                        pressed["stopped"] = time.monotonic()

            threading.Thread(target=press, daemon=True).start()

        summary = run_hardware(scenario, cell, [], model, 0, on_ready, keys_dir=keys)
        assert b1.mode in (OIMode.SAFE, OIMode.OFF)  # woken to Safe; Stop (173) on the daemon's exit
        assert b1.count(128) >= 1
        assert b2.count(128) >= 1
        assert "t" in pressed, "no base was ever driven"
        assert "stopped" in pressed
        assert pressed["stopped"] - pressed["t"] < 0.3
        assert summary.outcome == "aborted: e-stop from operator: button"
        assert summary.daemons == {"r1": 0, "r2": 0}
        # Both daemons reported their loop timing before the e-stop ended the run.
        assert set(summary.control_loop) == {"r1", "r2"}
        assert all(loop["ticks"] > 0 for loop in summary.control_loop.values())


def test_a_hardware_cell_never_listens_on_the_network_without_authentication(tmp_path: Path) -> None:
    """Refused before any planning or process starts: an open bus on 0.0.0.0, tcp/ endpoints with --keys,
    missing certificates; `--insecure` is the explicit way to an open bus."""
    cell = tmp_path / "cell.toml"
    cell.write_text(
        f'extends = "{TINY}"\nname = "hw_open"\n\n[hardware]\ncell = "hwopen"\n'
        'ports = { r1 = "/dev/null", r2 = "/dev/null" }\nlisten = ["tcp/0.0.0.0:7447"]\n'
    )
    started = time.monotonic()
    code, _, err = _tandem("run", str(cell), "--backend", "hardware", "--no-log")
    assert code == 2
    assert "refusing to listen on tcp/0.0.0.0:7447 without authentication" in err
    code, _, err = _tandem("run", str(cell), "--backend", "hardware", "--no-log", "--keys", str(tmp_path / "none"))
    assert code == 2
    assert "with --keys every endpoint must be tls/HOST:PORT" in err
    cell.write_text(cell.read_text().replace("tcp/0.0.0.0:7447", "tls/0.0.0.0:7447"))
    code, _, err = _tandem("run", str(cell), "--backend", "hardware", "--no-log", "--keys", str(tmp_path / "none"))
    assert code == 2
    assert "no such certificate file" in err
    assert time.monotonic() - started < 30.0  # three refusals, none after planning the task (~2 s each)


def _tandem(*args: str) -> tuple[int, str, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "tandem.cli", *args], check=False, capture_output=True, text=True, timeout=60
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_the_early_certificate_check_is_for_the_scenarios_own_robots(tmp_path: Path) -> None:
    """Regression (issue 21 review): `tandem run` checked the default robots' certificates before planning."""
    keys = tmp_path / "keys"
    make_cell_keys(keys)  # the default robots' certificates (r1, r2), none for `left` and `right`
    cell = tmp_path / "cell.toml"
    cell.write_text(
        f'extends = "{TINY}"\nname = "hw_named"\n\n[robot]\nids = ["left", "right"]\n\n[hardware]\n'
        'cell = "hwnamed"\nports = { left = "/dev/null", right = "/dev/null" }\nlisten = ["tls/127.0.0.1:0"]\n'
    )
    # A goal no plan reaches: had the check passed (r1 and r2 have certificates), planning would refuse it.
    args = ["--backend", "hardware", "--no-log", "--keys", str(keys), "--set", "task.goal.x_m=-50"]
    code, _, err = _tandem("run", str(cell), *args)
    assert code == 2
    assert f"{keys / 'left.pem'}: no such certificate file" in err
    assert "infeasible" not in err
