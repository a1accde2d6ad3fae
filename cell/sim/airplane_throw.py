"""The simulated airplane cell's throw: from a design to a landing on the runway, with the cell's noise.

Use :func:`fly_design` to get the flight of one design (the airplane5 parameter names), or
:func:`cell.sim.airplane_folding.fold_plane` then :func:`throw_plane` when the folds are already
made (the simulated cell reads them back from its creases). :func:`built_folds` gives the folds
the cell actually makes for commanded ones (its bias and scatter). Many designs at once, for
benchmarks: :func:`cell.sim.airplane_batch.fly_designs`. The folded plane:
:mod:`cell.sim.airplane_folding`; flight mechanics: :mod:`cell.sim.glider`.

The throw
---------
- Launch transient: the plane leaves the hand at the cell's launch angle of attack and keeps it
  for ``PITCH_SETTLE_TIME_CONSTANTS`` pitch time constants ``sqrt(I / (q S c C_L_alpha |SM|))``
  (the short-period time scale; at most ``PITCH_TIME_MAX_S``), then flies at its trim (or
  stalls). A nearly neutral plane keeps its launch attitude longer either way.

The cell (:class:`AirplaneCellConditions`)
-------------------------------------------
The throwing arm swings in the vertical plane of the runway axis, accelerating from its
wind-up; ``release_deg`` is the swing angle at which the gripper opens. Releasing later gives
more speed and a flatter path: launch path angle ``launch_level_deg - launch_turn * release``,
speed ``v_max sqrt((release + windup) / (90 + windup))``, height on the arm's arc (about 2 m).
The cell has a small systematic asymmetry, as the paper observed ("calibration precision and
environmental influence (such as small airflow on the paper runway)"): the folding arm lays
the right fold ``right_fold_bias_mm`` further in than commanded, and a steady cross draught
blows across the runway. Per-build and per-throw noise scales are listed in the dataclass.

Runway: 9 m x 1.5 m, curtains at ``y = +-0.75 m``. A plane whose drift reaches a curtain drops
there (its distance: its ``x`` at that moment). A plane that reaches the end wall at 9 m stops
there and falls: its distance is 9 m (capped). A plane that flies backwards counts 0.

Calibration (``python tests/benchmarks/airplane_calibration.py``): random designs land at a
median 1.4 m, the best of 100 random at a median 3.3 m, the best design flies 7.4 m without
noise and slightly asymmetric, the best symmetric one 6.7 m; the release angle is the
parameter that goes most with distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cell.sim.airplane_aero import polar
from cell.sim.airplane_folding import SHEET_WIDTH_MM, FoldedPlane, fold_plane
from cell.sim.glider import (
    CURTAIN,
    RHO_AIR,
    TIMEOUT,
    WALL,
    GlideState,
    StopLimits,
    lift_slope,
    simulate_glide,
)

# -- the runway ----------------------------------------------------------------------------------

RUNWAY_LENGTH_M = 9.0
RUNWAY_HALF_WIDTH_M = 0.75
GLIDER_DT_S = 0.01  #: RK4 step of the flights (converged to < 1 mm; see tests/test_glider.py)


@dataclass(frozen=True)
class AirplaneCellConditions:
    """Every coefficient of the simulated airplane cell: throw kinematics, asymmetry, noise.

    Throw (the xArm 7's swing; joints up to 180 deg/s on a lever of about 0.5 m, plus the
    wrist): path angle at release ``launch_level_deg - launch_turn * release_deg`` (deg), speed
    ``v_max sqrt((release + windup) / (90 + windup))`` (constant angular acceleration from the
    wind-up), height on the arc of radius ``arm_radius_m`` about a pivot ``pivot_height_m`` high
    (``height = pivot + radius cos(path angle)``: the hand is at the top of its arc when the
    path is level). The hand holds the plane at ``launch_alpha_deg`` to its path.
    """

    launch_level_deg: float = 50.0  #: path angle (deg, up) of a release at 0 deg
    launch_turn: float = 0.65  #: path angle lost per degree of later release
    launch_speed_max_mps: float = 2.8  #: hand speed at the end of the swing (release 90 deg)
    launch_windup_deg: float = 15.0  #: swing already covered before release angle 0
    launch_alpha_deg: float = 3.0  #: the plane's angle of attack as it leaves the hand
    pivot_height_m: float = 1.65  #: height of the swing's pivot above the runway floor
    arm_radius_m: float = 0.35  #: pivot to holder; top of the arc at 2.0 m
    # systematic asymmetry of the cell
    left_fold_bias_mm: float = 0.0  #: actual minus commanded left fold position
    right_fold_bias_mm: float = 3.0  #: actual minus commanded right fold position
    cross_draught_mps: float = 0.10  #: steady air current across the runway, towards +y (right)
    # per-build noise (the folding arm's repeatability on paper)
    fold_mm_sd: float = 0.3
    fold_deg_sd: float = 0.3
    # per-throw noise
    launch_speed_rel_sd: float = 0.03  #: relative scatter of the release speed
    launch_angle_sd_deg: float = 1.0  #: scatter of the release path angle
    heading_sd_deg: float = 0.7  #: scatter of the throw direction (yaw at release)
    bank_sd_deg: float = 0.5  #: scatter of the plane's steady bank (the sheet flexes differently)
    draught_sd_mps: float = 0.02  #: throw-to-throw variation of the cross draught
    headwind_sd_mps: float = 0.03  #: air current along the runway, zero mean
    # runway
    runway_length_m: float = RUNWAY_LENGTH_M
    runway_half_width_m: float = RUNWAY_HALF_WIDTH_M

    def launch(self, release_deg: float) -> tuple[float, float, float]:
        """Noiseless launch speed (m/s), path angle (rad) and height (m) for a release angle."""
        gamma = math.radians(self.launch_level_deg - self.launch_turn * release_deg)
        frac = max(release_deg + self.launch_windup_deg, 0.0) / (90.0 + self.launch_windup_deg)
        speed = self.launch_speed_max_mps * math.sqrt(frac)
        height = self.pivot_height_m + self.arm_radius_m * math.cos(gamma)
        return speed, gamma, height


#: The pitch attitude settles (or, unstable, departs) after this many pitch time constants.
PITCH_SETTLE_TIME_CONSTANTS = 2.0
#: Longest time a plane keeps its launch attitude (a nearly neutral plane drifts off it anyway).
PITCH_TIME_MAX_S = 0.6
FLIGHT_TIME_MAX_S = 30.0


@dataclass(frozen=True)
class Flight:
    """Outcome of one throw, as the runway cameras would see it."""

    distance_m: float  #: along the runway from the launch point, where it came to rest (0..9)
    lateral_m: float  #: across the runway, positive to the right
    hit_curtain: bool  #: its drift reached a curtain and it dropped there
    hit_wall: bool  #: it reached the end wall (distance capped at the runway length)
    flight_time_s: float
    launch_speed_mps: float
    launch_angle_deg: float
    regime: str  #: the folded plane's trim regime (see :class:`FoldedPlane`)


@dataclass(frozen=True)
class ThrowPlan:
    """Inputs of one simulated throw: launch state, air, and the two pitch phases."""

    speed: float
    gamma: float
    height: float
    heading: float
    bank: float
    wind_x: float
    wind_y: float
    launch_time: float  # how long the plane keeps its launch attitude
    launch_cl: float
    launch_cd: float


def pitch_time_constant(plane: FoldedPlane, speed: float) -> float:
    """Pitch time constant (s), ``sqrt(I / (q S c C_L_alpha |SM|))``: how fast the attitude settles."""
    q = 0.5 * RHO_AIR * speed * speed
    stiffness = q * plane.wing_area_m2 * plane.mean_chord_m * lift_slope(plane.effective_aspect_ratio)
    return math.sqrt(plane.pitch_inertia_kg_m2 / (stiffness * max(abs(plane.static_margin), 1e-9)))


def plan_throw(
    plane: FoldedPlane, release_deg: float, rng: np.random.Generator | None, c: AirplaneCellConditions
) -> ThrowPlan:
    """Launch and air for one throw; draws the throw noise in a fixed order."""
    speed, gamma, height = c.launch(release_deg)
    heading, bank, wx, wy = 0.0, plane.trim_bank_rad, 0.0, c.cross_draught_mps
    if rng is not None:
        e = rng.standard_normal(6)
        speed *= max(1.0 + c.launch_speed_rel_sd * e[0], 0.1)
        gamma += math.radians(c.launch_angle_sd_deg) * e[1]
        heading = math.radians(c.heading_sd_deg) * e[2]
        bank += math.radians(c.bank_sd_deg) * e[3]
        wy += c.draught_sd_mps * e[4]
        wx = c.headwind_sd_mps * e[5]
    t1 = min(PITCH_SETTLE_TIME_CONSTANTS * pitch_time_constant(plane, max(speed, 0.1)), PITCH_TIME_MAX_S)
    cl1, cd1 = polar(math.radians(c.launch_alpha_deg), plane.effective_aspect_ratio, plane.cd0)
    return ThrowPlan(speed, gamma, height, heading, bank, wx, wy, t1, cl1, cd1)


def throw_plane(
    plane: FoldedPlane,
    release_deg: float,
    rng: np.random.Generator | None,
    conditions: AirplaneCellConditions = AirplaneCellConditions(),
) -> Flight:
    """Throw a folded plane with the swing released at ``release_deg``; ``rng=None`` is noiseless.

    Two phases: the plane keeps its launch attitude for :func:`pitch_time_constant` times
    ``PITCH_SETTLE_TIME_CONSTANTS``, then flies at its trim (or, unstable, stalls and drops).
    """
    c = conditions
    plan = plan_throw(plane, release_deg, rng, c)
    glider = plane.glider
    wind = (plan.wind_x, plan.wind_y)
    first = simulate_glide(
        glider,
        GlideState(plan.speed, plan.gamma, plan.height, heading=plan.heading),
        plan.launch_cl,
        plan.launch_cd,
        bank=plan.bank,
        wind=wind,
        limits=StopLimits(c.runway_half_width_m, c.runway_length_m, plan.launch_time),
        dt=GLIDER_DT_S,
    )
    result, elapsed = first, first.time
    if first.reason == TIMEOUT:
        result = simulate_glide(
            glider,
            first.final,
            plane.trim_cl,
            plane.trim_cd,
            bank=plan.bank,
            wind=wind,
            limits=StopLimits(c.runway_half_width_m, c.runway_length_m, FLIGHT_TIME_MAX_S - first.time),
            dt=GLIDER_DT_S,
        )
        elapsed += result.time
    end = result.final
    wall = result.reason == WALL
    return Flight(
        distance_m=c.runway_length_m if wall else min(max(end.x, 0.0), c.runway_length_m),
        lateral_m=float(np.clip(end.y, -c.runway_half_width_m, c.runway_half_width_m)),
        hit_curtain=result.reason == CURTAIN,
        hit_wall=wall,
        flight_time_s=elapsed,
        launch_speed_mps=plan.speed,
        launch_angle_deg=math.degrees(plan.gamma),
        regime=plane.regime,
    )


AIRPLANE5_NAMES = ("left_fold_mm", "left_fold_deg", "right_fold_mm", "right_fold_deg", "release_deg")


def built_folds(
    values: Mapping[str, float], rng: np.random.Generator | None, conditions: AirplaneCellConditions
) -> tuple[float, float, float, float]:
    """The folds the cell actually makes for commanded ``values``: calibration bias plus scatter.

    The result is kept makeable: angles in [0, 89] deg, positions on the nose edge, and if the
    scatter would make the creases cross at the nose both positions give way equally.
    """
    c = conditions
    al = float(values["left_fold_mm"]) + c.left_fold_bias_mm
    ar = float(values["right_fold_mm"]) + c.right_fold_bias_mm
    tl, tr = float(values["left_fold_deg"]), float(values["right_fold_deg"])
    if rng is not None:
        e = rng.standard_normal(4)
        al += c.fold_mm_sd * e[0]
        tl += c.fold_deg_sd * e[1]
        ar += c.fold_mm_sd * e[2]
        tr += c.fold_deg_sd * e[3]
    al = min(max(al, 0.0), SHEET_WIDTH_MM - 1.0)
    ar = min(max(ar, 0.0), SHEET_WIDTH_MM - 1.0)
    over = al + ar - SHEET_WIDTH_MM
    if over > 0.0:
        al, ar = al - over / 2.0, ar - over / 2.0
    return al, min(max(tl, 0.0), 89.0), ar, min(max(tr, 0.0), 89.0)


def fly_design(
    values: Mapping[str, float],
    rng: np.random.Generator | None,
    conditions: AirplaneCellConditions = AirplaneCellConditions(),
) -> Flight:
    """Fold and throw one design given by the airplane5 names; ``rng=None`` is noiseless.

    Noise is drawn in a fixed order (folds, then throw), so a seeded generator reproduces a run.
    """
    missing = [n for n in AIRPLANE5_NAMES if n not in values]
    if missing:
        raise ValueError(f"fly_design: missing {missing}; expected {list(AIRPLANE5_NAMES)}")
    plane = fold_plane(*built_folds(values, rng, conditions))
    return throw_plane(plane, float(values["release_deg"]), rng, conditions)
