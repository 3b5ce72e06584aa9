"""Two facts of the team's motion that light callers need without the sequencer (and its shapely import).

The robot daemon needs the Eq. 8 push-speed cap for every tick; the lockstep trials, the task model and the
sequencer park and route the robots on the transition circle.
"""

from __future__ import annotations

import math

from geometry.part import PartGeometry
from messages.scenario import Scenario


def push_speed_cap(scenario: Scenario) -> float:
    """Largest push speed that keeps Eq. 8 for the scenario's smallest μ_s (the form of `phi.eq8_form`) [m/s]."""
    phi = scenario.phi
    c = phi.eq8_factor * (2.0 if phi.eq8_form == "energy" else 1.0)
    return math.sqrt(c * scenario.errors.E_t_m * scenario.mechanics.g_m_s2 * scenario.friction.mu_s_range[0])


def transition_radius_m(scenario: Scenario, part: PartGeometry) -> float:
    """Radius of the transition circle about the part's COM [m]: where robots park and travel between pushes.

    The part's circumradius plus a robot's radius plus the clearance margin, so a robot anywhere on it clears the
    part however the part is turned (docs/physics.md §5.3).
    """
    return part.circumradius_m + scenario.robot.radius_m + scenario.control.clearance_margin_m
