"""The folded paper airplane: a letter sheet, two corner folds, and the glider they make.

:func:`fold_plane` folds the sheet and returns a :class:`FoldedPlane`: its planform (exact
polygon clipping), mass properties (the folded flaps reflected across their creases), trim and
left-right asymmetry. The geometry lives here because every property of the plane follows from
where the creases run; the lift and drag coefficients it trims on are
:mod:`cell.sim.airplane_aero`'s, and throwing it is :mod:`cell.sim.airplane_throw`'s.

The plane
---------
A letter sheet (216 x 279 mm, 75 g/m^2, 4.52 g) lies with a short edge forward: that edge is
the nose (leading) edge, the long edges are the wing tips. ``s`` is the distance aft of the
nose edge, ``y`` the lateral offset from the centre line, positive towards the right wing (the
pilot's right, looking along the flight direction). Each fold is a straight crease that starts
on the nose edge and runs aft and outwards to its own long edge (or to the trailing edge);
the corner outside the crease is folded over onto the top of the sheet:

- ``left_fold_mm`` is the distance, along the nose edge, from the left long edge to where the
  left crease starts (the size of the fold: 0 folds nothing);
- ``left_fold_deg`` is the crease's angle to the long edges: 0 runs parallel to them (a strip
  ``left_fold_mm`` wide is folded over along the whole length), larger angles swing the crease
  outwards, towards the left edge, so that it cuts a shorter triangle off the corner;
- ``right_fold_mm`` and ``right_fold_deg`` are the mirror image, measured from the right edge.

A taped holder (the grasping point for the throw, which flies with the plane) sits on the
centre line near the nose. After folding, the plane is a flat, low-aspect-ratio glider.

What the folds do (each entry: the model, then its source or reason)
--------------------------------------------------------------------
- Planform: the sheet minus the folded-over corners (exact polygon clipping). Wing area ``S``,
  span ``b``, ``AR = b^2 / S``, the mean aerodynamic chord and its leading edge from the chord
  distribution (exact quadrature). Standard definitions (Stengel, *Flight Dynamics*, ch. 2).
- Mass, CG and pitch inertia: the sheet with each folded corner reflected across its crease
  (exact), plus the holder, plus the apparent inertia of the air a pitching plate carries. The
  mass is unchanged by folding: 4.52 g of paper + 2.5 g of holder.
- Pitch trim and instability: from the static margin of the folded planform against its CG,
  through :func:`cell.sim.airplane_aero.trim_coefficients` (the model is described there).
- Floppy wing (the loss "a short fold leaves a floppy wing"): a crease braces its half of the
  sheet like a spar; a half whose crease is shorter than ``CREASE_BRACE_MM`` bends and twists
  under load and loses up to ``FLOPPY_AR_LOSS`` of its effective aspect ratio (linearly in the
  missing crease length) and of its lift. A model assumption, not a measurement.
- Left-right asymmetry (the loss "a turn carries it into a curtain"): each half has its own
  static margin (its planform against its own CG), and the soft sheet twists each half a
  fraction ``TWIST_FLEX`` of the way from the plane's trim towards its own, so the halves lift
  differently; with the bracing and the chord (strip theory) that sets the lift centre. Its
  offset from the CG, as a fraction of the half-span, banks the plane by ``ROLL_GAIN`` times
  the offset (a quasi-steady balance of the rolling moment against the roll stiffness of the
  bent sheet; a lumped coefficient, chosen so that folds 2-3 mm apart curve a good plane into a
  curtain, as the paper reports for its baselines), saturating at ``MAX_BANK_RAD``. The
  antisymmetric part of the lift distribution costs induced drag (lifting-line theory), so a
  lopsided plane pays even when its roll happens to balance. A bank turns the plane
  (:mod:`cell.sim.glider`); it drops when its drift reaches a curtain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cell.sheet.airplane_folds import SHEET_LENGTH_MM, SHEET_WIDTH_MM, crease_length, crease_on_nose_edge
from cell.sim.airplane_aero import CD0_SHEET, NEUTRAL_POINT_MAC, OSWALD_E, polar, trim_coefficients
from cell.sim.glider import RHO_AIR, GliderParams

# -- the sheet ---------------------------------------------------------------------------------

# The sheet (cell.sheet.airplane_folds): SHEET_WIDTH_MM, the short edge, is the nose edge and the
# span of the unfolded sheet; SHEET_LENGTH_MM, the long edge, its chord.
PAPER_GSM = 75.0  #: paper areal density, g/m^2 (the paper's "75 g/mm^2" is a typo)
SHEET_MASS_KG = PAPER_GSM * SHEET_WIDTH_MM * SHEET_LENGTH_MM * 1e-6 * 1e-3  # 4.52 g
_HALF = SHEET_WIDTH_MM / 2.0

# -- the holder (taped grasping point, flies with the plane) -------------------------------------

#: Mass of the 3D-printed holder with its tape, kg. The paper gives no figure; a small PLA
#: clip of about 2 cm^3 weighs this much. It is the nose weight that lets a two-fold sheet trim.
HOLDER_MASS_KG = 2.5e-3
#: Holder position on the centre line, mm aft of the nose edge (where one holds a dart to throw
#: it; ``cell.sheet.airplane_folds.HOLDER_SPOT_MM`` is the same spot in the sheet frame) ...
HOLDER_FROM_NOSE_MM = 60.0
#: ... but at least this far behind the folded leading edge where the folds cut the nose back.
HOLDER_BEHIND_LEADING_EDGE_MM = 15.0
#: Drag area C_D * A of the holder, m^2 (bluff block of about 1.5 cm^2 frontal area, C_D ~ 1).
HOLDER_DRAG_AREA_M2 = 1.5e-4
# -- structure and asymmetry ---------------------------------------------------------------------

#: Crease length that braces a wing half fully; shorter creases leave the half floppy.
CREASE_BRACE_MM = 140.0
#: Fraction of a wing half's effective aspect ratio (and lift share) lost with no crease at all.
FLOPPY_AR_LOSS = 0.5
#: Mirrored lateral stations per half for the antisymmetric part of the lift distribution.
ANTISYM_STATIONS = 54
#: How far each half of the soft sheet twists from the plane's trim towards its own trim.
TWIST_FLEX = 0.1
#: Steady bank per unit lift-centre offset (offset as a fraction of the half-span), rad.
ROLL_GAIN = 8.0
#: Steady bank saturates smoothly (tanh) at this value, rad: a steeper bank loses so much lift
#: that the plane sideslips down instead of turning tighter.
MAX_BANK_RAD = math.radians(20.0)

Point = tuple[float, float]


def _crease(side: str, fold_mm: float, fold_deg: float) -> tuple[Point, Point]:
    """Start point on the nose edge and unit normal pointing into the kept (inner) side, (s, y).

    The crease is the sheet's (:func:`cell.sheet.airplane_folds.crease_on_nose_edge`); the kept
    side is the centre line's, so the normal is the crease's direction turned towards it.
    """
    offset, (aft, rightwards) = crease_on_nose_edge(side, fold_mm, fold_deg)
    inwards = -1.0 if side == "right" else 1.0
    return (0.0, offset), (-inwards * rightwards, inwards * aft)


def _clip(poly: list[Point], p: Point, n: Point) -> list[Point]:
    """Part of a convex polygon on the side ``(q - p) . n >= 0`` (Sutherland-Hodgman, one plane)."""
    out: list[Point] = []
    m = len(poly)
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        da = (a[0] - p[0]) * n[0] + (a[1] - p[1]) * n[1]
        db = (b[0] - p[0]) * n[0] + (b[1] - p[1]) * n[1]
        if da >= 0.0:
            out.append(a)
        if (da >= 0.0) != (db >= 0.0):
            f = da / (da - db)
            out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
    return out


def _area_centroid(poly: list[Point]) -> tuple[float, float, float]:
    """Area and centroid (s, y) of a simple polygon (shoelace formula)."""
    if len(poly) < 3:
        return 0.0, 0.0, 0.0
    a = cs = cy = 0.0
    m = len(poly)
    for i in range(m):
        s0, y0 = poly[i]
        s1, y1 = poly[(i + 1) % m]
        cross = s0 * y1 - s1 * y0
        a += cross
        cs += (s0 + s1) * cross
        cy += (y0 + y1) * cross
    a *= 0.5
    if abs(a) < 1e-9:
        return 0.0, 0.0, 0.0
    return abs(a), cs / (6.0 * a), cy / (6.0 * a)


def _second_moment_s(poly: list[Point]) -> float:
    """``integral of s^2 dA`` over a simple polygon (mm^4), for the pitch moment of inertia."""
    if len(poly) < 3:
        return 0.0
    total = signed = 0.0
    m = len(poly)
    for i in range(m):
        s0, y0 = poly[i]
        s1, y1 = poly[(i + 1) % m]
        cross = s0 * y1 - s1 * y0
        signed += cross
        total += cross * (s0 * s0 + s0 * s1 + s1 * s1)
    return abs(total) / 12.0 if signed != 0.0 else 0.0


def _reflect(q: Point, p: Point, n: Point) -> Point:
    d = (q[0] - p[0]) * n[0] + (q[1] - p[1]) * n[1]
    return q[0] - 2.0 * d * n[0], q[1] - 2.0 * d * n[1]


def _slices(poly: list[Point], ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leading- and trailing-edge ``s`` of a convex polygon at lateral stations ``ys``."""
    pts = np.asarray(poly)
    a, b = pts, np.roll(pts, -1, axis=0)
    dy = b[:, 1] - a[:, 1]
    keep = np.abs(dy) > 1e-12
    a, b, dy = a[keep], b[keep], dy[keep]
    f = (ys[None, :] - a[:, 1:2]) / dy[:, None]
    s = a[:, 0:1] + f * (b[:, 0:1] - a[:, 0:1])
    inside = (f >= -1e-9) & (f <= 1.0 + 1e-9)
    lo = np.where(inside, s, np.inf).min(axis=0)
    hi = np.where(inside, s, -np.inf).max(axis=0)
    ok = np.isfinite(lo) & np.isfinite(hi)
    return np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)


def creases_cross(
    left_fold_mm: float, left_fold_deg: float, right_fold_mm: float, right_fold_deg: float
) -> bool:
    """Whether the two creases meet inside the sheet (touching at the nose edge is allowed)."""
    gap0 = SHEET_WIDTH_MM - left_fold_mm - right_fold_mm  # lateral gap at the nose edge
    if gap0 < -1e-9:
        return True
    # gap(s) = gap0 + s (tan(tl) + tan(tr)) while both creases are still on the sheet.
    tl, tr = math.radians(left_fold_deg), math.radians(right_fold_deg)
    closing = math.tan(tl) + math.tan(tr)
    if closing >= 0.0:
        return False
    s_meet = gap0 / -closing
    ends = min(
        crease_length("left", left_fold_mm, left_fold_deg) * math.cos(tl),
        crease_length("right", right_fold_mm, right_fold_deg) * math.cos(tr),
    )
    return s_meet < ends - 1e-9


@dataclass(frozen=True)
class FoldedPlane:
    """A folded sheet as a glider: geometry, mass properties, trim and asymmetry (SI units).

    ``cg_s_m``, ``neutral_point_s_m`` and ``mac_leading_edge_s_m`` are measured aft of the
    (unfolded) nose edge; lateral positions are positive towards the right wing.
    """

    left_fold_mm: float  #: the folds as made (see the module docstring)
    left_fold_deg: float
    right_fold_mm: float
    right_fold_deg: float
    wing_area_m2: float  #: planform area after folding
    span_m: float
    aspect_ratio: float  #: span^2 / area
    effective_aspect_ratio: float  #: after the floppy-wing loss (used for lift slope and induced drag)
    mean_chord_m: float  #: mean aerodynamic chord
    mac_leading_edge_s_m: float
    sheet_mass_kg: float  #: the paper alone (4.52 g)
    mass_kg: float  #: paper and holder
    pitch_inertia_kg_m2: float  #: about the CG, with the plate's apparent (air) inertia
    cg_s_m: float
    cg_y_m: float
    neutral_point_s_m: float
    static_margin: float  #: (x_np - x_cg) / mean chord; <= 0 is pitch-unstable
    static_margin_left: float  #: each half's own, against its own CG
    static_margin_right: float
    cl_left: float  #: each half's lift coefficient after the sheet's twist
    cl_right: float
    cl_antisymmetric: float  #: lift measure of the antisymmetric part of the loading
    lift_centre_y_m: float
    crease_left_mm: float  #: crease lengths on the sheet
    crease_right_mm: float
    bracing_left: float  #: 1 = braced by its crease; less = floppy
    bracing_right: float
    roll_asymmetry: float  #: (lift centre - CG) / half-span; positive rolls left
    trim_bank_rad: float  #: steady bank it settles at; positive: right wing down, turns right
    cd0: float  #: sheet plus holder
    trim_alpha_rad: float
    trim_cl: float
    trim_cd: float  #: including the antisymmetric-loading drag
    regime: str  #: "glide", "dive" (trim C_L < 0.1), "stall" (trim beyond the stall), "unstable" (SM <= 0)
    planform_mm: tuple[Point, ...]  #: outline after folding, (s, y) in mm

    @property
    def lift_to_drag(self) -> float:
        """Lift-to-drag ratio at trim."""
        return self.trim_cl / self.trim_cd

    @property
    def glider(self) -> GliderParams:
        """Point-mass glider parameters of this plane (for :mod:`cell.sim.glider`)."""
        return GliderParams(
            mass_kg=self.mass_kg,
            wing_area_m2=self.wing_area_m2,
            aspect_ratio=self.effective_aspect_ratio,
            oswald_e=OSWALD_E,
            cd0=self.cd0,
        )


def fold_plane(
    left_fold_mm: float, left_fold_deg: float, right_fold_mm: float, right_fold_deg: float
) -> FoldedPlane:
    """Fold the sheet (see the module docstring for what the four values mean) into a glider.

    Raises ``ValueError`` for folds that cannot be made: a crease that does not start on the
    nose edge, an angle outside (-90, 90) degrees, or creases that cross on the sheet. (Folded
    corners that overlap are physically possible and are flown; the design space rules them out.)
    """
    vals = (left_fold_mm, left_fold_deg, right_fold_mm, right_fold_deg)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"fold values must be finite, got {vals}")
    for name, mm, deg in (("left", left_fold_mm, left_fold_deg), ("right", right_fold_mm, right_fold_deg)):
        if not 0.0 <= mm < SHEET_WIDTH_MM:
            raise ValueError(
                f"{name} fold starts {mm:g} mm from its edge: not on the {SHEET_WIDTH_MM:g} mm nose edge"
            )
        if not -90.0 < deg < 90.0:
            raise ValueError(f"{name} fold angle {deg:g} deg: a crease must run aft from the nose edge")
    if creases_cross(*vals):
        raise ValueError(
            f"the creases cross on the sheet (left {left_fold_mm:g} mm, right {right_fold_mm:g} mm)"
        )

    rect: list[Point] = [(0.0, -_HALF), (0.0, _HALF), (SHEET_LENGTH_MM, _HALF), (SHEET_LENGTH_MM, -_HALF)]
    p_l, n_l = _crease("left", left_fold_mm, left_fold_deg)
    p_r, n_r = _crease("right", right_fold_mm, right_fold_deg)
    plan = _clip(_clip(rect, p_l, n_l), p_r, n_r)
    area, _, _ = _area_centroid(plan)

    # Mass moments of the folded sheet (g mm), with each flap reflected across its crease, in
    # total and per half (left y < 0, right y > 0) for the halves' own trim.
    rho_mm = PAPER_GSM * 1e-6  # g/mm^2
    m_sheet_g = rho_mm * SHEET_WIDTH_MM * SHEET_LENGTH_MM
    pieces: list[tuple[float, list[Point]]] = [(1.0, rect)]
    for p, n in ((p_l, n_l), (p_r, n_r)):
        flap = _clip(rect, p, (-n[0], -n[1]))
        if len(flap) >= 3:
            pieces += [(-1.0, flap), (1.0, [_reflect(q, p, n) for q in flap])]
    mom_s = mom_y = mom_ss = 0.0
    half_mass, half_mom = [0.0, 0.0], [0.0, 0.0]
    for sign, poly in pieces:
        a, cs, cy = _area_centroid(poly)
        mom_s += sign * rho_mm * a * cs
        mom_y += sign * rho_mm * a * cy
        mom_ss += sign * rho_mm * _second_moment_s(poly)
        for k, normal in enumerate(((0.0, -1.0), (0.0, 1.0))):
            ah, csh, _ = _area_centroid(_clip(poly, (0.0, 0.0), normal))
            half_mass[k] += sign * rho_mm * ah
            half_mom[k] += sign * rho_mm * ah * csh

    # Chord distribution: exact two-point Gauss quadrature between breakpoints (integrands are
    # at most quadratic in y on each piece); y = 0 is a breakpoint for the per-half bracing.
    ys = sorted({round(q[1], 9) for q in plan} | {0.0})
    y_lo, y_hi = ys[0], ys[-1]
    ys = [y for y in ys if y_lo <= y <= y_hi]
    edges = np.array(ys)
    mid, half = 0.5 * (edges[1:] + edges[:-1]), 0.5 * (edges[1:] - edges[:-1])
    g = 1.0 / math.sqrt(3.0)
    yq = np.concatenate([mid - g * half, mid + g * half])
    wq = np.concatenate([half, half])
    s_le, s_te = _slices(plan, yq)
    chord = np.maximum(s_te - s_le, 0.0)
    s_int = float(np.sum(wq * chord))
    mac = float(np.sum(wq * chord * chord)) / s_int
    mac_le = float(np.sum(wq * chord * s_le)) / s_int
    span = y_hi - y_lo

    crease_l = crease_length("left", left_fold_mm, left_fold_deg)
    crease_r = crease_length("right", right_fold_mm, right_fold_deg)
    brace_l = 1.0 - FLOPPY_AR_LOSS * max(0.0, 1.0 - crease_l / CREASE_BRACE_MM)
    brace_r = 1.0 - FLOPPY_AR_LOSS * max(0.0, 1.0 - crease_r / CREASE_BRACE_MM)
    left = yq < 0.0
    wbrace = np.where(left, brace_l, brace_r)
    ar = span * span / area
    ar_eff = ar * float(np.sum(wq * chord * wbrace) / s_int)  # bracing-weighted: each half loses its share

    # Holder on the centre line, behind the folded leading edge.
    le_centre = float(_slices(plan, np.array([0.0]))[0][0]) if y_lo <= 0.0 <= y_hi else 0.0
    s_holder = min(max(HOLDER_FROM_NOSE_MM, le_centre + HOLDER_BEHIND_LEADING_EDGE_MM), SHEET_LENGTH_MM)
    holder_g = HOLDER_MASS_KG * 1e3
    mass_g = m_sheet_g + holder_g
    cg_s = (mom_s + holder_g * s_holder) / mass_g
    cg_y = mom_y / mass_g
    # Pitch inertia about the CG (kg m^2): paper and holder, plus the air the plate carries
    # along when it pitches (apparent inertia of a thin plate, pi rho c^4 b / 128; Newman,
    # *Marine Hydrodynamics*, ch. 4).
    inertia = (mom_ss + holder_g * s_holder**2 - mass_g * cg_s**2) * 1e-9
    inertia += math.pi * RHO_AIR * (mac * 1e-3) ** 4 * (span * 1e-3) / 128.0

    x_np = mac_le + NEUTRAL_POINT_MAC * mac
    sm = (x_np - cg_s) / mac
    area_m2 = area * 1e-6
    cd0 = CD0_SHEET + HOLDER_DRAG_AREA_M2 / area_m2
    alpha, cl, cd, regime = trim_coefficients(sm, ar_eff, cd0)

    # Each half's own static margin (its planform's neutral point against its own CG, the holder
    # shared) and the twist of the soft sheet towards each half's own trim.
    half_sm, half_cl = [], []
    for k, mask in enumerate((left, ~left)):
        sh = float(np.sum(wq[mask] * chord[mask]))
        if sh <= 0.0 or half_mass[k] <= 0.0:
            half_sm.append(sm)
            half_cl.append(cl)
            continue
        mac_h = float(np.sum(wq[mask] * chord[mask] ** 2)) / sh
        le_h = float(np.sum(wq[mask] * chord[mask] * s_le[mask])) / sh
        cg_h = (half_mom[k] + 0.5 * holder_g * s_holder) / (half_mass[k] + 0.5 * holder_g)
        sm_h = (le_h + NEUTRAL_POINT_MAC * mac_h - cg_h) / mac
        alpha_h = trim_coefficients(sm_h, ar_eff, cd0)[0]
        half_sm.append(sm_h)
        half_cl.append(polar(alpha + TWIST_FLEX * (alpha_h - alpha), ar_eff, cd0)[0])

    # Lift centre: chord x bracing x the half's lift coefficient (strip theory).
    lift_w = wq * chord * wbrace * np.where(left, half_cl[0], half_cl[1])
    lift_y = float(np.sum(lift_w * yq) / np.sum(lift_w)) if np.sum(lift_w) > 0.0 else 0.0
    # Antisymmetric part of that loading, on mirrored stations: its lift measure and the induced
    # drag of the first antisymmetric lifting-line mode, C_D = (9 pi / 32) C_La^2 / (e AR)
    # (Prandtl's lifting line with Glauert's series; e.g. Anderson, Fundamentals of
    # Aerodynamics, ch. 5): a lopsided plane pays drag even when its roll is balanced.
    ym = (np.arange(ANTISYM_STATIONS) + 0.5) * (_HALF / ANTISYM_STATIONS)
    lo_r, hi_r = _slices(plan, ym)
    lo_l, hi_l = _slices(plan, -ym)
    load_r = np.maximum(hi_r - lo_r, 0.0) * brace_r * half_cl[1]
    load_l = np.maximum(hi_l - lo_l, 0.0) * brace_l * half_cl[0]
    cl_anti = float(np.sum(np.abs(load_r - load_l))) * (_HALF / ANTISYM_STATIONS) / area
    cd += 9.0 * math.pi / 32.0 * cl_anti * cl_anti / (OSWALD_E * ar_eff)
    asym = (lift_y - cg_y) / (span / 2.0)
    # Lift right of the CG lifts the right wing: a left (negative) bank, a left turn.
    bank = -MAX_BANK_RAD * math.tanh(ROLL_GAIN * asym / MAX_BANK_RAD)
    values = dict(
        left_fold_mm=float(left_fold_mm),
        left_fold_deg=float(left_fold_deg),
        right_fold_mm=float(right_fold_mm),
        right_fold_deg=float(right_fold_deg),
        wing_area_m2=area_m2,
        span_m=span * 1e-3,
        aspect_ratio=ar,
        effective_aspect_ratio=ar_eff,
        mean_chord_m=mac * 1e-3,
        mac_leading_edge_s_m=mac_le * 1e-3,
        sheet_mass_kg=m_sheet_g * 1e-3,
        mass_kg=mass_g * 1e-3,
        pitch_inertia_kg_m2=inertia,
        cg_s_m=cg_s * 1e-3,
        cg_y_m=cg_y * 1e-3,
        neutral_point_s_m=x_np * 1e-3,
        static_margin=sm,
        static_margin_left=half_sm[0],
        static_margin_right=half_sm[1],
        cl_left=half_cl[0],
        cl_right=half_cl[1],
        cl_antisymmetric=cl_anti,
        lift_centre_y_m=lift_y * 1e-3,
        crease_left_mm=crease_l,
        crease_right_mm=crease_r,
        bracing_left=brace_l,
        bracing_right=brace_r,
        roll_asymmetry=asym,
        trim_bank_rad=bank,
        cd0=cd0,
        trim_alpha_rad=alpha,
        trim_cl=cl,
        trim_cd=cd,
        regime=regime,
        planform_mm=tuple((float(q[0]), float(q[1])) for q in plan),
    )
    return FoldedPlane(**{k: float(v) if isinstance(v, np.floating) else v for k, v in values.items()})
