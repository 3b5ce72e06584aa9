"""The MuJoCo model (MJCF text) of one push: the part on three support spheres, two driven robot disks, a floor.

Written as text with no MuJoCo import, so it can be read, saved and tested without the `mujoco` extra. The
choices (docs/crosscheck.md, "The model"):

- The part is one rigid body on planar joints (slide x, slide y, hinge z), and by default (`supports =
  "applied"`) its support friction is applied to those joints at every step: Coulomb at each support's Eq. 2
  load against that support's velocity, the quasi-static model's own law. MuJoCo then adds what the
  quasi-static model leaves out, the part's inertia, and nothing else. The alternative, `supports =
  "spheres"`, gives the part a free joint on three sphere contacts with the floor (normal loads from statics,
  friction from MuJoCo's contact solver); measured, its sliding contacts chatter (their normal loads swing by
  their own size, the soft contact model's coupling of slip and normal motion) and the part drifts sideways
  by up to 2 cm a metre, so it is kept as a check, not the default (docs/crosscheck.md).
- Its inertia is the polygon's: mass m and I_zz = m ρ_g² about the COM (a uniform lamina,
  `geometry.part.PartGeometry`); the tilt inertias only need to be valid, since the part stays flat.
- Its outline is a prism cut into convex pieces (MuJoCo collides meshes as their convex hulls, and most parts
  are not convex), centred on the floor plane: with sphere supports the robots then push in the plane of the
  floor friction and tip nothing.
- Collision masks keep the pairs to the two the model has: robots on the part's sides (μ_c) and, with sphere
  supports, spheres on the floor (μ_s). MuJoCo takes the larger friction of a pair, so both geoms of a pair
  carry the same coefficient.
- The robots are heavy disks on slide joints whose position and velocity are set at every step
  (`crosscheck.engine`): kinematic, as the quasi-static model's position-controlled robots, yet with a
  velocity the contact solver sees, so the friction at the robot contacts acts on the relative slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import Polygon

from geometry.linalg import F64
from geometry.part import PartGeometry

# Collision bits: a pair collides when one geom's contype meets the other's conaffinity.
_FLOOR_TYPE, _SUPPORT_AFFINITY = 1, 1  # the floor touches the support spheres only
_ROBOT_TYPE, _OUTLINE_AFFINITY = 2, 2  # the robots touch the part's outline only


SupportModel = Literal["applied", "spheres"]


@dataclass(frozen=True)
class ModelSettings:
    """The numerical and modelling choices of the MuJoCo model (docs/crosscheck.md gives the reasons).

    Attributes:
        supports: `applied`: the part has planar joints (x, y, θ) and the support friction is applied to them
            at every step from the three supports' velocities (Coulomb at the Eq. 2 loads, regularised below
            `support_slip_m_s`); `spheres`: the part is free and rests on three sphere contacts with the floor.
        support_slip_m_s: the regularisation speed of the applied support friction [m/s] (explicit in the
            step, so it must exceed μ_s g · timestep · (circumradius / ρ_g)² to stay stable).
        timestep_s: MuJoCo step [s].
        solref_timeconst_s: contact stiffness as MuJoCo's time constant [s] (≥ 2 timesteps, MuJoCo's advice).
        solref_dampratio: contact damping ratio (1: critically damped, no bounce).
        impratio: friction-to-normal impedance ratio of the elliptic cones (> 1 makes friction stiffer, less
            creep below the Coulomb limit).
        noslip_iterations: iterations of MuJoCo's no-slip solver after the main one (0: none).
        support_radius_m: radius of the three support spheres [m].
        outline_half_height_m: half the height of the part's prism (and of the robots' cylinders) [m].
        robot_mass_kg: the robots' mass [kg]: heavy, so a step's contact impulse barely moves them before
            their motion is set again.
        settle_s: time the part rests on its supports before the robots start [s].
        coast_max_s: longest time the part may coast after the robots stop before its pose is read [s].
        rest_speed_m_s: the part is at rest when every point of it moves slower than this [m/s].
    """

    supports: SupportModel = "applied"
    support_slip_m_s: float = 0.001
    timestep_s: float = 0.0005
    solref_timeconst_s: float = 0.002
    solref_dampratio: float = 1.0
    impratio: float = 10.0
    noslip_iterations: int = 0
    support_radius_m: float = 0.005
    outline_half_height_m: float = 0.02
    robot_mass_kg: float = 1000.0
    settle_s: float = 0.2
    coast_max_s: float = 10.0
    rest_speed_m_s: float = 1e-4


@dataclass(frozen=True)
class PushSetup:
    """What varies between the pushes of one primitive: the part's start pose and the contact parameters.

    Attributes:
        part_pose: (x [m], y [m], θ [rad]) of the part's body frame at the start, in the planned frame.
        supports_body: `(3, 2)` support points [m; body frame].
        mu_s: part–floor friction coefficient.
        mu_c: robot–part friction coefficient.
        robot_starts: `(2, 2)` robot centres at the start [m; planned frame].
    """

    part_pose: F64
    supports_body: F64
    mu_s: float
    mu_c: float
    robot_starts: F64


def convex_pieces(vertices: F64) -> list[F64]:
    """A simple polygon cut into convex pieces: its constrained triangulation, neighbours merged while convex.

    Each piece is an `(k, 2)` array of its vertices (either orientation) [m]. A convex polygon comes back whole.
    """
    outline = Polygon(vertices)
    pieces = list(shapely.get_parts(shapely.constrained_delaunay_triangles(outline)))
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                shared = pieces[i].intersection(pieces[j])
                if shared.length <= 0.0:
                    continue
                union = pieces[i].union(pieces[j])
                # Convex when the union fills its hull (to rounding).
                if union.geom_type == "Polygon" and union.convex_hull.area - union.area <= 1e-9 * union.area:
                    pieces[i] = union.simplify(0.0)
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return [np.asarray(p.exterior.coords, dtype=np.float64)[:-1] for p in pieces]


def _numbers(values: F64 | list[float]) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def _prism(piece: F64, z0: float, z1: float) -> str:
    n = len(piece)
    corners = np.concatenate((np.column_stack((piece, np.full(n, z0))), np.column_stack((piece, np.full(n, z1)))))
    return _numbers(corners)


def push_model(
    part: PartGeometry, robot_radius_m: float, g_m_s2: float, setup: PushSetup, settings: ModelSettings
) -> str:
    """The MJCF text of one push of `part` by two robots of radius `robot_radius_m`, under gravity `g_m_s2`.

    The world frame is the primitive's planned start frame with z up; the floor's top is z = 0.
    """
    s = settings
    r = s.support_radius_m
    h = s.outline_half_height_m
    inertia_zz = part.mass_kg * part.radius_of_gyration_m**2
    x, y, theta = (float(v) for v in setup.part_pose)
    quat = [math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0)]
    solref = f'solref="{s.solref_timeconst_s:.9g} {s.solref_dampratio:.9g}"'
    floor_friction = f'friction="{setup.mu_s:.9g} 0 0"'
    contact_friction = f'friction="{setup.mu_c:.9g} 0 0"'
    pieces = convex_pieces(part.vertices)
    # The body frame sits at the sphere centres (z = r): the outline is centred on the floor plane below.
    meshes = "\n".join(
        f'    <mesh name="outline{k}" vertex="{_prism(p, -r - h, -r + h)}"/>' for k, p in enumerate(pieces)
    )
    outline = "\n".join(
        f'      <geom name="outline{k}" type="mesh" mesh="outline{k}" contype="0" '
        f'conaffinity="{_OUTLINE_AFFINITY}" condim="3" {contact_friction} {solref} group="1"/>'
        for k in range(len(pieces))
    )
    supports = "\n".join(
        f'      <geom name="support{k}" type="sphere" size="{r:.9g}" pos="{_numbers(p)} 0" contype="0" '
        f'conaffinity="{_SUPPORT_AFFINITY}" condim="3" {floor_friction} {solref} group="2"/>'
        for k, p in enumerate(setup.supports_body)
    )
    joints = (
        '      <freejoint name="part"/>'
        if s.supports == "spheres"
        else '      <joint name="part_x" type="slide" axis="1 0 0"/>\n'
        '      <joint name="part_y" type="slide" axis="0 1 0"/>\n'
        '      <joint name="part_theta" type="hinge" axis="0 0 1"/>'
    )
    robots = "\n".join(
        f'    <body name="robot{j}" pos="{_numbers(c)} 0">\n'
        f'      <joint name="robot{j}_x" type="slide" axis="1 0 0"/>\n'
        f'      <joint name="robot{j}_y" type="slide" axis="0 1 0"/>\n'
        f'      <geom name="robot{j}" type="cylinder" size="{robot_radius_m:.9g} {h:.9g}" '
        f'mass="{s.robot_mass_kg:.9g}" contype="{_ROBOT_TYPE}" conaffinity="0" condim="3" {contact_friction} '
        f"{solref}/>\n"
        f"    </body>"
        for j, c in enumerate(setup.robot_starts)
    )
    return f"""<mujoco model="tandem push">
  <compiler angle="radian"/>
  <option timestep="{s.timestep_s:.9g}" gravity="0 0 {-g_m_s2:.9g}" cone="elliptic" impratio="{s.impratio:.9g}"
          noslip_iterations="{s.noslip_iterations}" integrator="implicitfast"/>
  <asset>
{meshes}
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" contype="{_FLOOR_TYPE}" conaffinity="0" condim="3"
          {floor_friction} {solref}/>
    <body name="part" pos="{x:.9g} {y:.9g} {r:.9g}" quat="{_numbers(quat)}">
{joints}
      <inertial pos="0 0 0" mass="{part.mass_kg:.9g}" diaginertia="{inertia_zz:.9g} {inertia_zz:.9g} {inertia_zz:.9g}"/>
{outline}
{supports if s.supports == "spheres" else ""}
    </body>
{robots}
  </worldbody>
</mujoco>
"""
