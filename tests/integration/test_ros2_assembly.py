"""The assembly in a ROS 2 lab, without ROS: `--backend hardware` over simulated ROS 2 robots and a ROS 2 mocap.

The ROS 2 graph is its own Zenoh router on loopback (what `rmw_zenohd` is on a robot). `tandem sim-cell --ros2`
puts the world on it: two simulated `diff_drive_controller`s (`/r1`, `/r2`: `cmd_vel` in, `odom` out, attachments
and liveliness tokens) and a simulated `vrpn_mocap` (`/vrpn_mocap/<body>/pose`, stamped with its captures' time),
the robots' wheels moving the part through the same mechanics as the sim backend. The hardware run starts both
daemons with `protocol = "ros2"` on `ros2:` ports and the tracker bridge with `--system ros2`, on its own cell
bus (another router): nothing of Tandem's bus reaches the world but through ROS 2 topics.
"""

from __future__ import annotations

import json
import math
import re
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from messages.scenario import Scenario
from tandem.bus.session import Bus, BusConfig
from tandem.config.scenario_file import load_scenario
from tandem.run.hardware import run_hardware
from tandem.task.model import TaskModel

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
SPEED = 8.0
"""The world's clock against the wall: the task's 2 minutes of cell time in about 15 s (the world waits
for every command, so the speed changes the wall time only)."""


def _first_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not ready:
        proc.kill()
        pytest.fail(f"tandem sim-cell --ros2 printed nothing in {timeout_s:g} s: {proc.communicate()[1][-2000:]}")
    return proc.stdout.readline()


def test_the_assembly_runs_end_to_end_over_simulated_ros2_robots_and_mocap(
    tmp_path: Path, tiny_task: tuple[Scenario, TaskModel]
) -> None:
    with Bus(BusConfig(mode="router", listen=("tcp/127.0.0.1:0",))) as graph_bus:
        graph = next(loc for loc in graph_bus.locators() if "127.0.0.1" in loc)
        sim = subprocess.Popen(
            [sys.executable, "-m", "tandem.cli", "sim-cell", str(TINY), "--ros2", graph, "--speed", str(SPEED)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            model = tiny_task[1]  # [hardware] changes no plan
            cell_info = json.loads(_first_line(sim, 90.0))
            ports, bodies = cell_info["ports"], cell_info["bodies"]
            assert ports["r1"].startswith(f"ros2:/r1?connect={graph}&dialect=rmw_zenoh")
            cell = tmp_path / "ros2_lab.toml"
            cell.write_text(
                f'extends = "{TINY}"\nname = "ros2_lab"\n\n[hardware]\ncell = "ros2lab"\nprotocol = "ros2"\n'
                f'ports = {{ r1 = "{ports["r1"]}", r2 = "{ports["r2"]}" }}\nlisten = ["tcp/127.0.0.1:0"]\n\n'
                f'[hardware.tracker]\nsystem = "ros2"\nhost = "{graph}"\n'
                "bodies = { " + ", ".join(f'{k} = "{v}"' for k, v in bodies.items()) + " }\n"
                'options = { source = "pose", clock = "stamp" }\n'
            )
            scenario = load_scenario(cell)
            summary = run_hardware(scenario, cell, [], model, 0, daemon_log_level="warning")
        finally:
            sim.send_signal(signal.SIGTERM)
            out, err = sim.communicate(timeout=30)
    assert sim.returncode == 0, err[-2000:]
    truth = json.loads(out.strip().splitlines()[-1])
    task = scenario.task
    assert task is not None
    gx, gy, gth = task.goal
    # The run's own verdict is the sensed one (hardware has no truth); the world's truth agrees with it.
    assert summary.outcome == "goal", (summary.outcome, err[-3000:])
    assert summary.success
    assert summary.primitives >= 2
    assert summary.final_error_m < task.goal_tolerance_m
    x, y, th = truth["part"]
    assert math.hypot(x - gx, y - gy) < task.goal_tolerance_m + scenario.errors.E_t_m
    assert abs(math.remainder(th - gth, math.tau)) < task.goal_tolerance_rad + scenario.errors.E_theta_rad
    assert not truth["obstacle_contact"]
    assert summary.daemons == {"r1": 0, "r2": 0}
    assert summary.deadman_stops == {"r1": 0, "r2": 0}
    # Lockstep held: the world started no period without both robots' commands while the run lasted. It waits
    # for them once more after the daemons exit at the run's end (its last second of cell time, before SIGTERM).
    end_s = truth["t_ns"] / 1e9
    waits = [float(t) for t in re.findall(r"no command after [0-9.]+ s of wall at t = ([0-9.]+) s", err)]
    assert len(waits) == truth["command_waits"], err[-3000:]
    assert all(t > end_s - 2.0 for t in waits), (waits, end_s)
    assert all(loop["ticks"] > 0 for loop in summary.control_loop.values())
    assert summary.rejected == {"coordinator": 0, "r1": 0, "r2": 0}
    # Every command reached its controller as rmw_zenoh delivers it (attachment, fresh stamp), one a control tick.
    for rid, counts in truth["controllers"].items():
        assert counts["no_attachment"] == 0, rid
        assert counts["stale"] == 0, rid
        assert counts["commands"] >= summary.control_loop[rid]["ticks"], (rid, counts)
