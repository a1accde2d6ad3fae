"""Aerodynamics of the folded paper airplane: its lift and drag polar, and its pitch trim.

:func:`polar` gives ``C_L`` and ``C_D`` at an angle of attack; :func:`trim_coefficients` the
angle, coefficients and flight regime the plane settles at for a static margin. They are kept
apart from the sheet's geometry (:mod:`cell.sim.airplane_folding`) because they depend only on
the aspect ratio, ``C_D0`` and static margin that the geometry yields.

What the models are (each entry: the model, then its source or reason)
----------------------------------------------------------------------
- Pitch trim (the loss "trim away from the best L/D"): tailless wing, ``C_m = C_m0 - SM C_L``
  about the CG, static margin ``SM = (x_np - x_cg) / c_mac`` (Stengel ch. 3); trim
  ``C_L = C_m0 / SM``. For flat paper wings the centre of pressure moves aft with the angle of
  attack, and a glider glides steadily only for a centre of mass in a narrow band (Li,
  Goodwill, Wang & Ristroph, "Centre of mass location, flight modes, stability and dynamic
  modelling of gliders", J. Fluid Mech. 937, A6, 2022; physics.md cites it as 2023). Linearised
  about a glide near 10 deg, that aft travel is a fixed neutral point ``NEUTRAL_POINT_MAC`` of
  the mean chord plus a small positive zero-lift moment ``CM0`` (``x_cp = x_np - C_m0 c / C_L``
  runs aft towards ``x_np`` as ``C_L`` grows). A good glide (``C_L`` 0.15-0.35) then needs ``SM``
  of 0.03-0.07, a CG window of about 9 mm: a fold moves the CG and the neutral point, so it
  moves the trim; too much nose weight trims at a low ``C_L`` and dives.
- Pitch instability (the loss "negative static margin"): with ``SM <= 0`` there is no stable
  trim: after its launch attitude diverges the plane pitches up, stalls and drops, modelled
  as a descent at ``ALPHA_UNSTABLE_DEG`` with separated-flow coefficients. With ``SM`` small but
  positive the trim lies beyond the stall and the plane mushes there, so the distance falls
  smoothly to the stalled value as ``SM`` drops to 0.
- Lift and drag: attached flow ``C_L = C_L_alpha alpha``, ``C_D = C_D0 + K C_L^2`` with the
  physics.md formulas, blended above ``ALPHA_STALL_DEG`` into flat-plate separated flow
  ``C_N = CN_SEPARATED sin(alpha)``, ``C_L = C_N cos(alpha)``, ``C_D = C_D0 + C_N sin(alpha)``
  (Hoerner, *Fluid-Dynamic Drag*, ch. 3). ``C_D0`` and ``e`` are a flat sheet's, lower than
  Stengel's streamlined dart (see the constants).
"""

from __future__ import annotations

import math

from cell.sim.glider import induced_drag_factor, lift_slope

#: Zero-lift drag coefficient of the flat sheet: laminar skin friction of both faces at
#: Re ~ 5e4 (2 x 1.328 / sqrt(Re) = 0.012) plus the folded flaps' edges and a flexible trailing
#: edge; Stengel's streamlined dart has 0.02. The holder's drag is added on top. Chosen value.
CD0_SHEET = 0.03
#: Span efficiency of the bare, bending sheet (Stengel's dart: 0.9). Chosen value.
OSWALD_E = 0.8
#: Neutral point, fraction of the mean aerodynamic chord aft of its leading edge: the
#: quarter-chord of thin-aerofoil theory plus the aft travel of a flat paper wing's centre of
#: pressure, linearised about alpha ~ 10 deg (Li et al. 2022).
NEUTRAL_POINT_MAC = 0.34
#: Zero-lift pitching moment of the same linearisation (see the module docstring).
CM0 = 0.010
ALPHA_STALL_DEG = 15.0  #: centre of the attached-to-separated blend (low-AR flat plates, Re ~ 5e4)
STALL_BLEND_DEG = 2.5  #: width of that blend (logistic scale)
CN_SEPARATED = 1.2  #: separated-flow normal-force coefficient at 90 deg (Hoerner, ch. 3)
#: Angle of attack at which an unstable (SM <= 0) plane comes down: pitched up and stalled.
ALPHA_UNSTABLE_DEG = 70.0


def polar(alpha: float, aspect_ratio: float, cd0: float) -> tuple[float, float]:
    """``C_L`` and ``C_D`` at angle of attack ``alpha`` (rad): attached flow blended into separated flow."""
    slope = lift_slope(aspect_ratio)
    k = induced_drag_factor(aspect_ratio, OSWALD_E)
    cl_att = slope * alpha
    cd_att = cd0 + k * cl_att * cl_att
    cn = CN_SEPARATED * math.sin(alpha)
    cl_sep, cd_sep = cn * math.cos(alpha), cd0 + cn * math.sin(alpha)
    w = 1.0 / (1.0 + math.exp(-(math.degrees(alpha) - ALPHA_STALL_DEG) / STALL_BLEND_DEG))
    return (1.0 - w) * cl_att + w * cl_sep, (1.0 - w) * cd_att + w * cd_sep


def trim_coefficients(
    static_margin: float, aspect_ratio: float, cd0: float
) -> tuple[float, float, float, str]:
    """Trim angle of attack (rad), ``C_L``, ``C_D`` and flight regime for a static margin.

    ``C_L = CM0 / SM`` on the linear lift curve (through :func:`polar`, so a trim beyond the
    stall gets separated-flow coefficients); ``SM <= 0`` (no stable trim) comes down at
    ``ALPHA_UNSTABLE_DEG``.
    """
    a_max = math.radians(ALPHA_UNSTABLE_DEG)
    if static_margin <= 0.0:
        alpha, regime = a_max, "unstable"
    else:
        alpha = min(CM0 / static_margin / lift_slope(aspect_ratio), a_max)
        regime = "stall" if alpha > math.radians(ALPHA_STALL_DEG) else "glide"
    cl, cd = polar(alpha, aspect_ratio, cd0)
    if regime == "glide" and cl < 0.1:
        regime = "dive"
    return alpha, cl, cd, regime
