"""Simulated pull test of a kirigami gripper: from four cuts to the two load cells' traces.

Use :func:`pull_test` for one trial as the real fixture records it (two traces of 240 samples,
80 Hz for 3 s, in newtons), :func:`pull_tests` for many trials at once (the same noise draws,
trial after trial), and :func:`peak_forces` for the noiseless force of many designs (benchmarks
and searches). The force measurement itself (median filter, moving average, peak, how the two
cells combine) is :mod:`cell.signals.grip_force`, shared with the real load-cell driver. Geometry of
the sheet and the cuts: :mod:`cell.sheet.gripper_cuts` (``x`` the pulling diagonal, ``y`` the
cross diagonal, ``D`` = 53.88 mm the half-diagonal).

One module on purpose, just over 600 lines of which this docstring is a fifth: the model below
is one chain of reasoning, items 1-6, whose functions cite its items by number. The mechanics
(:func:`elastica`, :func:`chain_members`), the grip (:func:`side_forces`) and the trials
(:func:`pull_tests`) are steps of that one model, and :class:`GripperCellConditions` holds the
coefficients all of them read; split, the model's description would sit apart from the code
that follows it.

The fixture
-----------
The cut sheet lies on the fixture: an object of size ``S`` (1.5, 5 or 8 cm in the paper) split in
two halves, each on a load cell; their outer faces, the object's sides, stand at ``y = +-S/2`` on
the cross diagonal, tops flush with the sheet (the paper: "both sides of the gripper press
against the load cells" as it is pulled; the sides are the ones that come in across the pull). The "left" cell is the ``-y`` side, the "right"
cell the ``+y`` side. The object is ``S`` long along the pulling axis too. Two arms grasp the
sheet's corners on the pulling diagonal and pull them apart at ``PULL_SPEED_MM_S`` = 10 mm/s until
they are ``PULL_DISTANCE_MM`` = 30 mm further apart (3 s; the paper: "pull towards the opposite
direction with 10mm/s speed for 30mm"). 30 mm is the growth of the grips' separation, 15 mm per
arm: 60 mm is impossible for a 3 inch sheet, whose corners can separate by at most
``2 (76.2 - 53.88)`` = 44.6 mm before the edges go taut. The cells sample at 80 Hz for those 3 s.

The model (each entry: what, then the source or "model assumption")
--------------------------------------------------------------------
1. **Lateral contraction.** Paper barely stretches (elongation at break 2-4 %, Niskanen,
   *Mechanics of Paper Products*, 2012, ch. 2), so the diamond's edges act as inextensible bands
   and the sheet narrows across the pull like a pin-jointed rhombus: with the corners
   ``D + u/2`` from the centre, each side corner comes in by
   ``Delta(u) = D - sqrt(a^2 - (D + u/2)^2)`` (``a`` = 76.2 mm the edge): 21.3 mm at
   ``u`` = 30 mm. Exact geometry of the model assumption "edges inextensible, interior free".
2. **The lateral chain.** That contraction squeezes the paper between the pulling axis and each
   side corner. Along the central cuts the sheet is a chain of strips bounded by free edges
   (cuts or the sheet's edge), in series (:func:`chain_members`, widths over both halves of the
   sheet): the *bridge* between the central cuts (length ``g``, width ``2 d``; a strip only when
   the side cuts flank it, ``Ls/2 >= g/2``; shared by both sides), the *inner strips* between the
   central and the side cuts where they overlap (``2 d``), then either the *edge strips* between
   the central cut and the sheet's edge beyond the side cuts' ends (``2 (D - y)`` at their
   middle) or the *window top* between the two side cuts beyond the central cuts' ends (``2 d``),
   and the *corner*, the uncut triangle beyond the last cut end (height ``h``, mean width
   ``h``). The outer flaps beyond the side cuts carry the pull from the grips to the side cuts'
   ends and are held straight by it, so they are not in the chain (model assumption).
3. **Euler buckling.** Each member is a plate strip of width ``w`` and free length ``L`` with
   bending stiffness ``EI = E w t^3 / 12`` (Timoshenko & Gere, *Theory of Elastic Stability*,
   1961, ch. 2). Its ends are cut ends, where the strip's free edges stop and the bending
   concentrates (the fold points): pinned ends, ``P_cr = c pi^2 EI / L^2`` with ``END_FACTOR``
   c = 1 (model assumption; clamped ends, c = 4, are the other limit). ``E`` = 4 GPa (machine
   direction; Niskanen: 2-8 GPa), ``t`` = 0.14 mm (120 g/m^2 sublimation paper at about
   860 kg/m^3). Members in series carry the same force, so the weakest buckles and takes the
   whole contraction while the others stay straight. Which one buckles first when two are close
   is decided by imperfections: the force is averaged over the members with weights
   ``P_cr^(-1 / imperfection_spread)``, normalised (model assumption: a 10 % spread of the
   members' effective buckling loads from sheet curl and cut burrs).
4. **Post-buckling (exact elastica).** A pinned strip of length ``L`` whose ends come ``delta``
   closer follows Euler's elastica with modulus ``k = sin(alpha/2)``, ``alpha`` the end
   rotation: ``delta / L = 2 (1 - E(k) / K(k))``, out-of-plane apex ``A = k L / K(k)``, load
   ``P = P_cr (2 K(k) / pi)^2`` (Timoshenko & Gere, sec. 2.7; ``K``, ``E`` the complete elliptic
   integrals, computed by the arithmetic-geometric mean). For small ``delta``, ``k^2 = delta/L``,
   so ``A = (2/pi) sqrt(L delta)`` (the first mode ``w = A sin(pi s/L)`` shortens its chord by
   ``int w'^2 / 2 ds = pi^2 A^2 / (4 L)``; a clamped strip's mode ``A sin^2(pi s/L)`` gives the
   same) and ``P = P_cr (1 + delta / (2L))``: the load stays near ``P_cr`` while the bulge grows.
   A strip takes at most ``JAM_RATIO`` = 0.9 of its length (at 1 its legs touch); what the pull
   asks beyond that goes into wrinkling the sheet at the same load (model assumption). The
   chain's load is capped by the next weakest member's ``P_cr`` (it would buckle too).
5. **Creasing.** The bending moment at the bulge's apex is ``P A``; paper creases there when it
   reaches the fully plastic moment ``M_p = sigma_f w t^2 / 4``, and from then on the strip
   carries only ``M_p / A``, falling as the bulge deepens (rigid-plastic hinge; Horne, *Plastic
   Theory of Structures*, 1979, ch. 1). ``FLOW_STRESS_PA`` sigma_f = 50 MPa: paper's flow stress
   at the 1-2 % bending strains of a tight bulge, between its machine-direction compressive
   (about 20 MPa) and tensile (50-80 MPa) strengths (Niskanen, ch. 5 and 9; the value is the
   calibration's, within that range).
6. **Grip.** All members buckle up, away from the fixture (the object under the sheet's centre
   stops the downward mode, and the sheet bows up between grips and object; model assumption).
   The object (half-size ``c = S/2``) feels the chain's load ``P`` in three ways, each a model
   assumption that makes the brief's conditions concrete (zero if the bulge does not reach the
   object, limited by the post-buckling load, falling off as the fold moves away from the
   contact); a side's force is the largest of them:

   (a) *Outer hook.* The buckling member's outer end is a fold; the sheet beyond it, the
       *finger* (length ``l = D - y_out``), turns down about it by the end rotation ``alpha``.
       As the sheet contracts the fold comes in; when it reaches the object's edge the object
       holds it there and the finger, hooked over the edge, presses the side with ``P``. The
       grip builds up over ``contact_compliance_mm`` (2 mm) of the fold's would-be travel past
       the edge; a fold over the object's top cannot turn down (``edge_softness_mm``, 2 mm, of
       give); the finger must be turned by 40-80 deg (``hook_angle_*``) and reach
       ``pad_depth_mm`` (4 mm, +3) down the side (``l sin(alpha)``); and only the part of the
       fold in front of the object presses on it (a fraction ``min(1, S / w)``).
   (b) *Tip press.* A finger turned past 90 deg swings its tip in; if the tip reaches the side
       below the pad depth, the horizontal part of its thrust, ``|cos(alpha)| P``, presses.
   (c) *Inner hook.* A member lying beyond the object's edge turns the overhang between the
       edge and its inner fold down over the edge by ``alpha``; the overhang presses the side
       with ``P`` (at most its own ``P_cr``) if it is short enough to act as a stiff lip
       (under ``lip_max_mm`` = 16 mm, fading out over 8 mm before that), turned and deep
       enough, and again in the fraction ``min(1, S / w)`` in front of the object.

   If the corner itself is the weakest member it crumples and nothing grips.

So the best cuts depend on the object: the fold must come in to just outside its edge, and the
finger beyond it, short and stiff for a large object, long and soft for a small one, bounds what
the chain can push (the paper: "changing the distance between load cells changes where
gripping force is measured, and thus, the optimal bending point"). A grip that forms late in
the pull shows in only the last samples, and the measurement's 10-sample mean reads it lower.

The fixture's output (:class:`GripperCellConditions`)
------------------------------------------------------
Per trial, the build scatters: every cut end moves by ``cut_sd_mm`` (a drag knife's
repeatability), the sheet's ``E`` and ``t`` by ``modulus_rel_sd`` and ``thickness_rel_sd``
(sheet-to-sheet variation), and the sheet sits ``placement_sd_mm`` off-centre across the object
(one side's edge comes closer, the other's further). Each trace then gets, in newtons: a tare
residual offset (``offset_sd_n``), a slow linear drift (``drift_sd_n_per_s``, creep and
temperature of an HX711 bridge), white noise (``noise_sd_n``, about 1 g rms on a 1 kg cell), and
spikes (each sample with probability ``spike_rate``, +-0.2-1 N: serial glitches and knocks),
which the median filter removes. ``rng=None`` gives the noiseless physics of the nominal
design.

Calibration (``python tests/benchmarks/gripper_calibration.py``, about 45 s; the paper's figures in
brackets): random designs at 5 cm mostly grip nothing (median 0.008 N measured, 83 % under
0.05 N); the best of 100 random designs, median over 40 seeds, 0.70 N [random 0.68 N]. Best
designs by a noiseless search, and each measured on all three objects (mean +- sd of 40 noisy
trials):

===============  ===============  ===============  ===============
design for       1.5 cm           5 cm             8 cm
===============  ===============  ===============  ===============
1.5 cm           0.51 +- 0.06     0.02             0.01
5 cm             0.24 +- 0.03     0.79 +- 0.11     0.01
                 [0.302 +- 0.012] [0.93]           [0.055 +- 0.027]
8 cm             0.01             0.32 +- 0.04     1.07 +- 0.10
===============  ===============  ===============  ===============

[adapted designs: 0.442 +- 0.080 N at 1.5 cm, 1.131 +- 0.235 N at 8 cm]. The 5 cm optimum is
about 15 % under the paper's 0.93 N, and the 1.5 cm optimum above its 0.44 N (the paper's 50
adaptation trials need not have reached the optimum); ``tests/test_gripper_physics.py`` pins
these figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cell.signals.grip_force import filtered_peaks, grip_force
from optimizer.spaces.gripper import GRIPPER4_NAMES, HALF_DIAGONAL_MM, SHEET_SIDE_MM

# -- the sheet and the fixture -------------------------------------------------------------------

D_MM = HALF_DIAGONAL_MM  #: centre to corner (53.88 mm)
EDGE_MM = SHEET_SIDE_MM  #: the diamond's edge (76.2 mm)
PULL_SPEED_MM_S = 10.0  #: growth rate of the grips' separation (paper: 10 mm/s)
PULL_DISTANCE_MM = 30.0  #: total growth of the separation (paper: 30 mm)
SAMPLE_RATE_HZ = 80.0  #: HX711 at its fast rate (paper: 80 Hz)
N_SAMPLES = 240  #: 3 s at 80 Hz (paper)

# -- the paper (120 g/m^2 sublimation paper) ---------------------------------------------------------

YOUNGS_MODULUS_PA = 4.0e9  #: machine direction; Niskanen: 2-8 GPa
THICKNESS_M = 0.14e-3  #: 120 g/m^2 at about 860 kg/m^3; physics.md: 0.12-0.16 mm
FLOW_STRESS_PA = 50.0e6  #: creasing flow stress (see the module docstring, item 5)
END_FACTOR = 1.0  #: pinned ends at the cut ends (Euler's c; clamped would be 4)
JAM_RATIO = 0.9  #: largest shortening a strip takes, as a fraction of its length

MEMBER_NAMES = ("bridge", "inner strips", "edge strips", "window top", "corner")
#: Members shorter than this (mm) are not strips (the cuts barely overlap): left out of the chain.
MIN_MEMBER_MM = 0.5


# ==============================================================================================
# mechanics
# ==============================================================================================


def euler_load_n(
    width_mm: float,
    length_mm: float,
    end_factor: float = END_FACTOR,
    youngs_modulus_pa: float = YOUNGS_MODULUS_PA,
    thickness_m: float = THICKNESS_M,
) -> float:
    """Euler buckling load ``c pi^2 E w t^3 / (12 L^2)`` (N) of a paper strip ``width_mm`` wide, ``length_mm`` long."""
    ei = youngs_modulus_pa * (width_mm * 1e-3) * thickness_m**3 / 12.0
    return end_factor * math.pi**2 * ei / (length_mm * 1e-3) ** 2


def _elliptic_ke(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complete elliptic integrals ``K(k)``, ``E(k)`` (modulus ``k``) by the arithmetic-geometric mean."""
    k = np.asarray(k, dtype=float)
    a = np.ones_like(k)
    b = np.sqrt(1.0 - k * k)
    s = 0.5 * k * k
    power = 0.5
    for _ in range(16):
        a, b, c = 0.5 * (a + b), np.sqrt(a * b), 0.5 * (a - b)
        power *= 2.0
        s = s + power * c * c
    kk = math.pi / (2.0 * a)
    return kk, kk * (1.0 - s)


def _elastica_table() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shortening ratio, apex ratio, load factor and end rotation of the pinned elastica, by ``k``."""
    # k where the legs touch (delta = L): 2 E(k) = K(k), found by bisection.
    lo, hi = 0.8, 0.99
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        kk, ee = _elliptic_ke(np.array(mid))
        lo, hi = (lo, mid) if 2.0 * ee < kk else (mid, hi)
    k = np.linspace(0.0, lo, 4001)
    kk, ee = _elliptic_ke(k)
    return 2.0 * (1.0 - ee / kk), k / kk, (2.0 * kk / math.pi) ** 2, 2.0 * np.arcsin(k)


_SHORTENING, _APEX, _LOAD, _ROTATION = _elastica_table()


@dataclass(frozen=True)
class ElasticaState:
    """A pinned strip shortened by ``delta = shortening_ratio * L`` (arrays broadcast alike)."""

    shortening_ratio: np.ndarray  #: delta / L, clipped to [0, 1]
    apex_ratio: np.ndarray  #: out-of-plane apex / L
    load_factor: np.ndarray  #: axial load / P_cr
    end_rotation_rad: np.ndarray  #: each end's rotation (alpha)


def elastica(shortening_ratio: np.ndarray | float) -> ElasticaState:
    """Post-buckled pinned strip for ``delta / L`` (exact elastica, see the module docstring, item 4)."""
    r = np.clip(np.asarray(shortening_ratio, dtype=float), 0.0, _SHORTENING[-1])
    return ElasticaState(
        shortening_ratio=r,
        apex_ratio=np.interp(r, _SHORTENING, _APEX),
        load_factor=np.interp(r, _SHORTENING, _LOAD),
        end_rotation_rad=np.interp(r, _SHORTENING, _ROTATION),
    )


def lateral_contraction_mm(separation_growth_mm: np.ndarray | float) -> np.ndarray:
    """How far each side corner comes in when the grips are ``u`` mm further apart (item 1)."""
    u = np.asarray(separation_growth_mm, dtype=float)
    half = np.minimum(D_MM + 0.5 * u, EDGE_MM)
    return D_MM - np.sqrt(EDGE_MM**2 - half**2)


@dataclass(frozen=True)
class ChainMembers:
    """The lateral chain of each design (arrays ``(n, 5)`` in :data:`MEMBER_NAMES` order, mm).

    ``length`` is 0 where a member is absent. ``inner`` and ``outer`` are the member's ends on
    the cross diagonal (distance from the pulling axis); the bridge's are ``-g/2`` and ``g/2``.
    """

    inner: np.ndarray
    outer: np.ndarray
    length: np.ndarray
    width: np.ndarray


def chain_members(designs: np.ndarray) -> ChainMembers:
    """The strips between the pulling axis and a side corner, for designs ``(n, 4)`` in gripper4 order (item 2)."""
    z = np.atleast_2d(np.asarray(designs, dtype=float))
    d, lc, ls, g = z[:, 0], z[:, 1], z[:, 2], z[:, 3]
    y0, yc, ys = 0.5 * g, 0.5 * g + lc, 0.5 * ls
    n = z.shape[0]
    inner, outer, length, width = (np.zeros((n, 5)) for _ in range(4))
    # bridge: between the central cuts, a strip only where the side cuts flank all of it
    inner[:, 0], outer[:, 0] = -y0, y0
    length[:, 0] = np.where(ys >= y0, g, 0.0)
    width[:, 0] = 2.0 * d
    # inner strips: between the central cuts and the side cuts, where they overlap
    top = np.maximum(np.minimum(yc, ys), y0)
    inner[:, 1], outer[:, 1], length[:, 1], width[:, 1] = y0, top, top - y0, 2.0 * d
    # edge strips: the central cut goes on past the side cuts' ends; bounded by the sheet's edge
    lo2 = np.maximum(ys, y0)
    hi2 = np.maximum(yc, lo2)
    inner[:, 2], outer[:, 2], length[:, 2] = lo2, hi2, hi2 - lo2
    width[:, 2] = 2.0 * (D_MM - 0.5 * (lo2 + hi2))
    # window top: the side cuts go on past the central cuts' ends
    hi3 = np.maximum(ys, yc)
    inner[:, 3], outer[:, 3], length[:, 3], width[:, 3] = yc, hi3, hi3 - yc, 2.0 * d
    # corner: the uncut triangle beyond the last cut end
    yt = np.maximum(yc, ys)
    inner[:, 4], outer[:, 4], length[:, 4], width[:, 4] = yt, D_MM, D_MM - yt, D_MM - yt
    length = np.where(length >= MIN_MEMBER_MM, length, 0.0)
    return ChainMembers(inner, outer, length, width)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """0 below 0, 1 above 1, the cubic ``3x^2 - 2x^3`` between: a smooth ramp for contact rules."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# ==============================================================================================
# the cell
# ==============================================================================================


@dataclass(frozen=True)
class GripperCellConditions:
    """Every coefficient of the simulated pull test: paper, contact rules, fixture, build and sensor noise.

    Sources and reasons: the module docstring. The defaults are the calibrated cell.
    """

    # paper and mechanics
    youngs_modulus_pa: float = YOUNGS_MODULUS_PA
    thickness_m: float = THICKNESS_M
    flow_stress_pa: float = FLOW_STRESS_PA
    end_factor: float = END_FACTOR
    jam_ratio: float = JAM_RATIO
    # contact rules (model assumptions, item 6)
    edge_softness_mm: float = 2.0  #: a fold within this of the object's edge still partly turns down / hooks
    contact_compliance_mm: float = 2.0  #: fold travel (or tip overlap) over which a grip builds up
    pad_depth_mm: float = 4.0  #: the finger must reach this far down the object's side to hook it
    pad_depth_width_mm: float = 3.0  #: ... ramping up over this much more
    hook_angle_deg: float = 40.0  #: the finger hooks once turned past this ...
    hook_angle_width_deg: float = 40.0  #: ... fully this much further on
    lip_max_mm: float = (
        16.0  #: an overhang inside a member's inner fold hooks the edge only if shorter than this ...
    )
    lip_width_mm: float = 8.0  #: ... fading out over this much before it
    imperfection_spread: float = 0.1  #: relative spread of members' buckling loads from imperfections
    # fixture
    pull_speed_mm_s: float = PULL_SPEED_MM_S
    pull_distance_mm: float = PULL_DISTANCE_MM
    sample_rate_hz: float = SAMPLE_RATE_HZ
    n_samples: int = N_SAMPLES
    # per-build scatter
    cut_sd_mm: float = 0.15  #: each cut dimension (drag knife repeatability)
    modulus_rel_sd: float = 0.06  #: sheet-to-sheet stiffness
    thickness_rel_sd: float = 0.03
    placement_sd_mm: float = 0.5  #: sheet centre off the object's centre, across the pull
    # load cell signal (each trace)
    offset_sd_n: float = 0.003  #: tare residual
    drift_sd_n_per_s: float = 0.006  #: slow linear drift
    noise_sd_n: float = 0.008  #: white noise
    spike_rate: float = 0.005  #: probability per sample of a spike
    spike_min_n: float = 0.2  #: spike size range (either sign)
    spike_max_n: float = 1.0

    def sample_times_s(self) -> np.ndarray:
        """The sample times of a trace: ``k / rate`` for ``k = 0 .. n_samples - 1``."""
        return np.arange(self.n_samples) / self.sample_rate_hz

    def separation_growth_mm(self) -> np.ndarray:
        """How much further apart the grips are at each sample (``speed * t``, held at the end)."""
        return np.minimum(self.pull_speed_mm_s * self.sample_times_s(), self.pull_distance_mm)


def side_forces(
    designs: np.ndarray,
    edge_mm: np.ndarray,
    object_size_mm: np.ndarray,
    separation_mm: np.ndarray,
    conditions: GripperCellConditions,
    youngs_modulus_pa: np.ndarray | None = None,
    thickness_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Force (N) pressing one side of the object, ``(n, T)``, and the buckling member's index ``(n,)``.

    ``designs`` ``(n, 4)`` as built, ``edge_mm`` ``(n,)`` the object's edge on that side (distance
    from the sheet's pulling axis), ``object_size_mm`` ``(n,)``, ``separation_mm`` ``(T,)`` the
    grips' separation growth at each sample; per-sheet ``E`` and ``t`` default to the conditions'.
    The model: the module docstring, items 1-6.
    """
    c = conditions
    z = np.atleast_2d(np.asarray(designs, dtype=float))
    n = z.shape[0]
    e_mod = (
        np.full(n, c.youngs_modulus_pa) if youngs_modulus_pa is None else np.asarray(youngs_modulus_pa, float)
    )
    thick = np.full(n, c.thickness_m) if thickness_m is None else np.asarray(thickness_m, float)
    edge = np.asarray(edge_mm, dtype=float).reshape(n, 1)
    size = np.asarray(object_size_mm, dtype=float).reshape(n, 1)

    m = chain_members(z)
    present = m.length > 0.0
    stiffness = (c.end_factor * math.pi**2 * e_mod * thick**3 / 12.0)[:, None]  # N m per m of width
    p_cr = np.where(present, stiffness * (m.width * 1e-3) / np.maximum(m.length * 1e-3, 1e-9) ** 2, np.inf)
    first = np.argmin(p_cr, axis=1)
    # Which member buckles first: imperfections decide between near-equal ones (item 3).
    log_p = np.log(np.where(present, p_cr, 1.0))
    weight = np.where(
        present, np.exp(-(log_p - log_p.min(axis=1, keepdims=True)) / c.imperfection_spread), 0.0
    )
    weight /= weight.sum(axis=1, keepdims=True)
    force = np.zeros((n, np.size(separation_mm)))
    for j in range(5):
        others = np.where(np.arange(5)[None, :] == j, np.inf, p_cr).min(axis=1)
        fj = _member_grip(
            c,
            j,
            p_cr[:, j],
            others,
            m.inner[:, j],
            m.outer[:, j],
            m.length[:, j],
            m.width[:, j],
            edge[:, 0],
            size[:, 0],
            thick,
            stiffness[:, 0],
            separation_mm,
        )
        force += np.where(present[:, j : j + 1], weight[:, j : j + 1] * fj, 0.0)
    return force, first


def _member_grip(
    c: GripperCellConditions,
    j: int,
    p_m: np.ndarray,
    p_next: np.ndarray,
    inner: np.ndarray,
    outer: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    edge: np.ndarray,
    size: np.ndarray,
    thick: np.ndarray,
    stiffness: np.ndarray,
    separation_mm: np.ndarray,
) -> np.ndarray:
    """Force ``(n, T)`` on one side of the object if chain member ``j`` buckles (items 4-6)."""
    if j == 4:  # the corner itself crumples: nothing is left to grip with
        return np.zeros((p_m.size, np.size(separation_mm)))
    p_m, p_next, inner, outer = p_m[:, None], p_next[:, None], inner[:, None], outer[:, None]
    length, width, edge, size = (
        np.maximum(length[:, None], 1e-9),
        width[:, None],
        edge[:, None],
        size[:, None],
    )
    share = 0.5 if j == 0 else 1.0  # the bridge takes both sides' contraction, half at each end
    contraction = lateral_contraction_mm(separation_mm)[None, :]  # (1, T)
    delta_free = np.minimum(contraction / share, c.jam_ratio * length)
    fold_free = outer - share * delta_free
    fold = np.where(outer > edge, np.maximum(fold_free, edge), fold_free)  # the object holds the fold
    state = elastica((outer - fold) / share / length)
    apex_m = state.apex_ratio * length * 1e-3
    plastic = c.flow_stress_pa * (width * 1e-3) * thick[:, None] ** 2 / 4.0 / np.maximum(apex_m, 1e-12)
    load = np.minimum(np.minimum(p_m * state.load_factor, plastic), p_next)

    eps, comp = c.edge_softness_mm, c.contact_compliance_mm
    in_front = np.minimum(1.0, size / np.maximum(width, 1e-9))
    finger = D_MM - outer
    # the object's top keeps a fold over it from turning down
    turn = state.end_rotation_rad * _smoothstep((fold - edge) / eps + 1.0)
    turned = _smoothstep((np.degrees(turn) - c.hook_angle_deg) / c.hook_angle_width_deg)
    # (a) the outer fold comes in to the object's edge and the finger beyond it hooks the side
    started = _smoothstep((outer - edge) / eps + 1.0)
    reached = _smoothstep((edge - fold_free) / comp)  # builds up as the edge holds the fold back
    hooked = _smoothstep((finger * np.sin(turn) - c.pad_depth_mm) / c.pad_depth_width_mm)
    outer_hook = load * in_front * started * reached * turned * hooked
    # (b) the finger's tip swings in against the side (finger turned past 90 degrees)
    tip_y = fold + finger * np.cos(turn)
    tip_z = finger * np.sin(turn)
    overlap = _smoothstep((edge - tip_y) / comp)
    deep = _smoothstep((tip_z - c.pad_depth_mm) / c.pad_depth_width_mm)
    tip_press = load * np.maximum(-np.cos(turn), 0.0) * overlap * deep
    # (c) a member beyond the edge turns the overhang inside its inner fold down over the edge
    overhang = inner - edge
    beyond = _smoothstep(overhang / eps)
    alpha = state.end_rotation_rad
    turned_in = _smoothstep((np.degrees(alpha) - c.hook_angle_deg) / c.hook_angle_width_deg)
    hooked_in = _smoothstep(
        (np.maximum(overhang, 0.0) * np.sin(alpha) - c.pad_depth_mm) / c.pad_depth_width_mm
    )
    overhang_width = 2.0 * (D_MM - 0.5 * (inner + edge))
    overhang_cr = stiffness[:, None] * (overhang_width * 1e-3) / np.maximum(overhang * 1e-3, 1e-6) ** 2
    short_lip = _smoothstep((c.lip_max_mm - overhang) / c.lip_width_mm)  # a long overhang droops instead
    inner_hook = np.minimum(load, overhang_cr) * in_front * beyond * turned_in * hooked_in * short_lip
    return np.maximum(np.maximum(outer_hook, tip_press) * (1.0 - beyond), inner_hook)


# ==============================================================================================
# trials
# ==============================================================================================


@dataclass(frozen=True)
class LoadCellTraces:
    """What the fixture records in one pull test: both cells' forces (N) at the sample times (s)."""

    time_s: np.ndarray  #: (240,) sample times, 0 to 2.9875 s
    left_n: np.ndarray  #: (240,) the -y side's cell
    right_n: np.ndarray  #: (240,) the +y side's cell


@dataclass(frozen=True)
class PullTestResult:
    """One simulated pull test: the recorded traces and the physics behind them."""

    traces: LoadCellTraces
    true_peak_left_n: float  #: the noiseless force's peak on the left side
    true_peak_right_n: float
    true_grip_force_n: float  #: peak of the noiseless two sides' mean (unfiltered)
    measured_grip_force_n: float  #: the recorded traces through :func:`cell.signals.grip_force.grip_force`
    buckling_member: str  #: which strip of the chain buckled (:data:`MEMBER_NAMES`)
    object_size_cm: float
    built_design: dict[str, float]  #: the cuts as made (with the build scatter)


@dataclass(frozen=True)
class PullTestBatch:
    """Many pull tests (arrays with one row per trial), for benchmarks."""

    time_s: np.ndarray  #: (240,)
    left_n: np.ndarray  #: (n, 240)
    right_n: np.ndarray  #: (n, 240)
    true_peak_left_n: np.ndarray  #: (n,)
    true_peak_right_n: np.ndarray
    true_grip_force_n: np.ndarray
    measured_grip_force_n: np.ndarray
    buckling_member: np.ndarray  #: (n,) indices into :data:`MEMBER_NAMES`
    built_designs: np.ndarray  #: (n, 4)


def _as_designs(designs: np.ndarray | Mapping[str, float]) -> np.ndarray:
    if isinstance(designs, Mapping):
        missing = [name for name in GRIPPER4_NAMES if name not in designs]
        if missing:
            raise ValueError(f"gripper design: missing {missing}; expected {list(GRIPPER4_NAMES)}")
        return np.array([[float(designs[name]) for name in GRIPPER4_NAMES]])
    z = np.atleast_2d(np.asarray(designs, dtype=float))
    if z.shape[1] != 4:
        raise ValueError(f"gripper designs have 4 columns {list(GRIPPER4_NAMES)}, got shape {z.shape}")
    return z


def _noise_trace(rng: np.random.Generator, t: np.ndarray, c: GripperCellConditions) -> np.ndarray:
    """One cell's signal error: tare offset, linear drift, white noise and spikes (fixed draw order)."""
    offset = c.offset_sd_n * rng.standard_normal()
    drift = c.drift_sd_n_per_s * rng.standard_normal()
    noise = c.noise_sd_n * rng.standard_normal(t.size)
    spikes = rng.random(t.size) < c.spike_rate
    size = rng.uniform(c.spike_min_n, c.spike_max_n, t.size) * rng.choice([-1.0, 1.0], t.size)
    return offset + drift * t + noise + np.where(spikes, size, 0.0)


def pull_tests(
    designs: np.ndarray | Mapping[str, float],
    object_size_cm: float,
    rng: np.random.Generator | None,
    conditions: GripperCellConditions = GripperCellConditions(),
) -> PullTestBatch:
    """Cut, place and pull ``n`` designs (rows in gripper4 order) on an object of ``object_size_cm``.

    ``rng=None`` is noiseless. Otherwise each trial draws, in this order, its build (four cut
    dimensions, ``E``, ``t``, placement) and then each cell's signal error (left, then right),
    so a seeded generator reproduces a run and :func:`pull_test` on each row gives the same.
    """
    c = conditions
    z = _as_designs(designs)
    n = z.shape[0]
    if not object_size_cm > 0.0:
        raise ValueError(f"object size must be positive, got {object_size_cm} cm")
    size = np.full(n, 10.0 * float(object_size_cm))
    t = c.sample_times_s()
    built = z.copy()
    e_mod = np.full(n, c.youngs_modulus_pa)
    thick = np.full(n, c.thickness_m)
    offset = np.zeros(n)
    errors = np.zeros((2, n, t.size))
    if rng is not None:
        for i in range(n):
            built[i] = z[i] + c.cut_sd_mm * rng.standard_normal(4)
            e_mod[i] *= math.exp(c.modulus_rel_sd * rng.standard_normal())
            thick[i] *= math.exp(c.thickness_rel_sd * rng.standard_normal())
            offset[i] = c.placement_sd_mm * rng.standard_normal()
            errors[0, i] = _noise_trace(rng, t, c)
            errors[1, i] = _noise_trace(rng, t, c)
        built = np.maximum(built, 0.5)  # a cut dimension cannot go negative
    u = c.separation_growth_mm()
    # The sheet sits ``offset`` towards +y: the left (-y) edge is further from its axis, the right nearer.
    left, k = side_forces(built, size / 2.0 + offset, size, u, c, e_mod, thick)
    right, _ = side_forces(built, size / 2.0 - offset, size, u, c, e_mod, thick)
    measured_left, measured_right = left + errors[0], right + errors[1]
    true_grip = (0.5 * (left + right)).max(axis=1)
    measured = np.array([grip_force(measured_left[i], measured_right[i]).force_n for i in range(n)])
    return PullTestBatch(
        time_s=t,
        left_n=measured_left,
        right_n=measured_right,
        true_peak_left_n=left.max(axis=1),
        true_peak_right_n=right.max(axis=1),
        true_grip_force_n=true_grip,
        measured_grip_force_n=measured,
        buckling_member=k,
        built_designs=built,
    )


def pull_test(
    design: Mapping[str, float],
    object_size_cm: float,
    rng: np.random.Generator | None,
    conditions: GripperCellConditions = GripperCellConditions(),
) -> PullTestResult:
    """One pull test of a design given by the gripper4 names; ``rng=None`` is noiseless."""
    batch = pull_tests(design, object_size_cm, rng, conditions)
    traces = LoadCellTraces(time_s=batch.time_s, left_n=batch.left_n[0], right_n=batch.right_n[0])
    return PullTestResult(
        traces=traces,
        true_peak_left_n=float(batch.true_peak_left_n[0]),
        true_peak_right_n=float(batch.true_peak_right_n[0]),
        true_grip_force_n=float(batch.true_grip_force_n[0]),
        measured_grip_force_n=float(batch.measured_grip_force_n[0]),
        buckling_member=MEMBER_NAMES[int(batch.buckling_member[0])],
        object_size_cm=float(object_size_cm),
        built_design={name: float(v) for name, v in zip(GRIPPER4_NAMES, batch.built_designs[0], strict=True)},
    )


def peak_forces(
    designs: np.ndarray,
    object_size_cm: float,
    conditions: GripperCellConditions = GripperCellConditions(),
    filtered: bool = True,
) -> np.ndarray:
    """Noiseless grip force (N) of each design, ``(n,)``, centred on the object (both sides alike).

    ``filtered=True`` reads it as the fixture does (:func:`cell.signals.grip_force.filtered_peaks`:
    median 5, mean 10, peak), so a grip that forms only in the last samples counts for less;
    ``filtered=False`` is the true peak. Fast (no noise, no per-trial objects): for searches and
    benchmarks.
    """
    z = _as_designs(designs)
    size = np.full(z.shape[0], 10.0 * float(object_size_cm))
    u = conditions.separation_growth_mm()
    side, _ = side_forces(z, size / 2.0, size, u, conditions)
    return filtered_peaks(side) if filtered else side.max(axis=1)
