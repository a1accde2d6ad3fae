"""Point-mass glider: the flight mechanics under the simulated paper airplane.

Use this module when you need the trajectory of a glider whose aerodynamic coefficients are
already known (the fold-to-coefficient mapping lives in :mod:`cell.sim.airplane_folding`). It
knows nothing of folds, cells or runways beyond the stop conditions it is given.

Model (R. Stengel, *Flight Dynamics*, Princeton University Press, ch. 1 and 3, and its
supplement "Paper Airplane Simulation", PaperPlane.m). State: airspeed ``V``, flight-path
angle ``gamma``, height ``h``, range ``x``, and, for the lateral extension, cross-range ``y``
and heading ``psi``. With ``q = 0.5 rho V^2``::

    dV/dt     = -q S C_D / m - g sin(gamma)
    dgamma/dt = (q S C_L cos(phi) / m - g cos(gamma)) / V
    dpsi/dt   =  q S C_L sin(phi) / (m V cos(gamma))
    dh/dt     = V sin(gamma)
    dx/dt     = V cos(gamma) cos(psi) + w_x
    dy/dt     = V cos(gamma) sin(psi) + w_y
    C_D = C_D0 + K C_L^2,  K = 1 / (pi e AR),  C_L_alpha = pi AR / (1 + sqrt(1 + (AR/2)^2))

With bank ``phi = 0`` and no wind these are exactly the longitudinal equations of
``shared/reference/physics.md``. The lateral extension is the standard steady banked turn
(the horizontal component of lift turns the velocity; Stengel ch. 2) plus a uniform steady
wind ``(w_x, w_y)`` that carries the air mass, and so the glider, over the ground. ``C_L`` (and
optionally ``C_D``) are held constant over a flight: the short-period pitch motion of a paper
glider is fast (tenths of a second) against its phugoid (1.7 s for Stengel's dart), so the
airplane sits at its trim angle of attack while speed and path angle evolve.

Integration: classical fixed-step RK4. The scalar version works on Python floats (a flight
of a few seconds takes about a millisecond); :func:`simulate_glides` flies ``n`` gliders at
once with numpy arrays, stopping each one at its own event. Events (ground, curtain, wall,
time-out) are located by linear interpolation inside the step where they occur.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Air density at sea level, 15 degC (ISA), kg/m^3; Stengel's value.
RHO_AIR = 1.225
#: Gravitational acceleration used by Stengel's example, m/s^2.
G = 9.8
#: Speed floor (m/s) for the ``1/V`` terms, so that a glider that stalls at the top of a loop
#: does not divide by zero; far below any speed at which a paper glider still flies.
MIN_SPEED = 0.05


def lift_slope(aspect_ratio: float) -> float:
    """Lift-curve slope per radian of a low-aspect-ratio wing (Helmbold's formula, as Stengel uses)."""
    return math.pi * aspect_ratio / (1.0 + math.sqrt(1.0 + (aspect_ratio / 2.0) ** 2))


def induced_drag_factor(aspect_ratio: float, oswald_e: float) -> float:
    """Induced-drag factor ``K = 1 / (pi e AR)`` of the parabolic polar ``C_D = C_D0 + K C_L^2``."""
    return 1.0 / (math.pi * oswald_e * aspect_ratio)


@dataclass(frozen=True)
class GliderParams:
    """Mass, geometry and polar of a glider; defaults are Stengel's paper dart."""

    mass_kg: float = 0.003
    wing_area_m2: float = 0.017
    aspect_ratio: float = 0.86
    oswald_e: float = 0.9
    cd0: float = 0.02
    rho: float = RHO_AIR
    g: float = G

    @property
    def lift_slope(self) -> float:
        """``C_L_alpha`` per radian."""
        return lift_slope(self.aspect_ratio)

    @property
    def k_induced(self) -> float:
        """Induced-drag factor ``K``."""
        return induced_drag_factor(self.aspect_ratio, self.oswald_e)

    @property
    def cl_best(self) -> float:
        """Lift coefficient of the best lift-to-drag ratio, ``sqrt(C_D0 / K)``."""
        return math.sqrt(self.cd0 / self.k_induced)

    @property
    def ld_max(self) -> float:
        """Best lift-to-drag ratio of the parabolic polar, ``1 / (2 sqrt(C_D0 K))``."""
        return 0.5 / math.sqrt(self.cd0 * self.k_induced)

    def drag_coefficient(self, cl: float) -> float:
        """Parabolic-polar drag coefficient at lift coefficient ``cl``."""
        return self.cd0 + self.k_induced * cl * cl

    def alpha_for(self, cl: float) -> float:
        """Angle of attack (rad) that gives ``cl`` on the linear lift curve."""
        return cl / self.lift_slope


def equilibrium_glide(params: GliderParams, cl: float, cd: float | None = None) -> tuple[float, float]:
    """Speed (m/s) and flight-path angle (rad) of the steady straight glide at ``cl``.

    From ``L = W cos(gamma)`` and ``D = -W sin(gamma)``: ``gamma = -atan(C_D / C_L)`` and
    ``V = sqrt(2 m g cos(gamma) / (rho S C_L))``.
    """
    if cl <= 0.0:
        raise ValueError(f"a steady glide needs a positive lift coefficient, got {cl}")
    drag = params.drag_coefficient(cl) if cd is None else cd
    gamma = -math.atan2(drag, cl)
    speed = math.sqrt(
        2.0 * params.mass_kg * params.g * math.cos(gamma) / (params.rho * params.wing_area_m2 * cl)
    )
    return speed, gamma


@dataclass(frozen=True)
class GlideState:
    """Glider state in the runway frame: x along the runway, y to the right, h up; angles in rad."""

    speed: float
    gamma: float
    height: float
    x: float = 0.0
    y: float = 0.0
    heading: float = 0.0


#: Why a flight ended.
GROUND, CURTAIN, WALL, TIMEOUT = "ground", "curtain", "wall", "timeout"


@dataclass(frozen=True)
class GlideResult:
    """End of a simulated flight: the state at the event, why it ended, and its time."""

    final: GlideState
    reason: str
    time: float
    path: np.ndarray | None = None  # (steps, 7): t, V, gamma, h, x, y, psi, when recorded


@dataclass(frozen=True)
class StopLimits:
    """Where a flight ends besides the ground (h = 0): curtains, end wall, time limit."""

    curtain_y: float = math.inf
    wall_x: float = math.inf
    t_max: float = 30.0


def _rates(
    v: float,
    gam: float,
    psi: float,
    a_l: float,
    a_d: float,
    cphi: float,
    sphi: float,
    g: float,
    wx: float,
    wy: float,
) -> tuple[float, float, float, float, float, float]:
    """Right-hand side; ``a_l = rho S C_L / (2 m)``, ``a_d = rho S C_D / (2 m)``."""
    vv = v if v > MIN_SPEED else MIN_SPEED
    cg, sg = math.cos(gam), math.sin(gam)
    lift_acc = a_l * vv * vv
    dv = -a_d * v * v - g * sg
    dgam = (lift_acc * cphi - g * cg) / vv
    horiz = v * cg
    dpsi = lift_acc * sphi / (vv * (cg if abs(cg) > 1e-3 else math.copysign(1e-3, cg)))
    return dv, dgam, dpsi, v * sg, horiz * math.cos(psi) + wx, horiz * math.sin(psi) + wy


def simulate_glide(
    params: GliderParams,
    initial: GlideState,
    cl: float,
    cd: float | None = None,
    bank: float = 0.0,
    wind: tuple[float, float] = (0.0, 0.0),
    limits: StopLimits = StopLimits(),
    dt: float = 0.01,
    record: bool = False,
) -> GlideResult:
    """Fly one glider with constant ``cl`` (and ``cd``, default from the polar) until an event.

    ``bank`` is a constant bank angle in rad (positive: right wing down, turns right, towards
    +y); ``wind`` is a uniform steady wind ``(w_x, w_y)`` in m/s. The flight ends on the ground
    (``h <= 0``), at a curtain (``|y| >= limits.curtain_y``), at the wall (``x >= limits.wall_x``)
    or at ``limits.t_max``; the returned state is interpolated to the event.
    """
    drag = params.drag_coefficient(cl) if cd is None else cd
    half_rho_s_m = 0.5 * params.rho * params.wing_area_m2 / params.mass_kg
    a_l, a_d = half_rho_s_m * cl, half_rho_s_m * drag
    cphi, sphi = math.cos(bank), math.sin(bank)
    g = params.g
    wx, wy = wind
    v, gam, h, x, y, psi = (
        initial.speed,
        initial.gamma,
        initial.height,
        initial.x,
        initial.y,
        initial.heading,
    )
    t = 0.0
    rows: list[tuple[float, ...]] = [(t, v, gam, h, x, y, psi)] if record else []
    ycur, xwall, tmax = limits.curtain_y, limits.wall_x, limits.t_max
    if h <= 0.0:
        return GlideResult(initial, GROUND, 0.0, np.array(rows) if record else None)
    while True:
        k1 = _rates(v, gam, psi, a_l, a_d, cphi, sphi, g, wx, wy)
        h2 = 0.5 * dt
        k2 = _rates(v + h2 * k1[0], gam + h2 * k1[1], psi + h2 * k1[2], a_l, a_d, cphi, sphi, g, wx, wy)
        k3 = _rates(v + h2 * k2[0], gam + h2 * k2[1], psi + h2 * k2[2], a_l, a_d, cphi, sphi, g, wx, wy)
        k4 = _rates(v + dt * k3[0], gam + dt * k3[1], psi + dt * k3[2], a_l, a_d, cphi, sphi, g, wx, wy)
        s6 = dt / 6.0
        nv = v + s6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        ngam = gam + s6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        npsi = psi + s6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        nh = h + s6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        nx = x + s6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4])
        ny = y + s6 * (k1[5] + 2 * k2[5] + 2 * k3[5] + k4[5])
        nt = t + dt
        # Earliest event inside this step, as a fraction of the step (linear interpolation).
        frac, reason = 2.0, ""
        if nh <= 0.0:
            frac, reason = h / (h - nh), GROUND
        if abs(ny) >= ycur:
            f = (ycur - abs(y)) / (abs(ny) - abs(y)) if abs(ny) != abs(y) else 0.0
            if f < frac:
                frac, reason = f, CURTAIN
        if nx >= xwall:
            f = (xwall - x) / (nx - x) if nx != x else 0.0
            if f < frac:
                frac, reason = f, WALL
        if nt >= tmax and frac > 1.0:
            frac, reason = (tmax - t) / dt, TIMEOUT
        if reason:
            frac = min(max(frac, 0.0), 1.0)
            end = GlideState(
                v + frac * (nv - v),
                gam + frac * (ngam - gam),
                h + frac * (nh - h),
                x + frac * (nx - x),
                y + frac * (ny - y),
                psi + frac * (npsi - psi),
            )
            if reason == GROUND:
                end = GlideState(end.speed, end.gamma, 0.0, end.x, end.y, end.heading)
            tend = t + frac * dt
            if record:
                rows.append((tend, end.speed, end.gamma, end.height, end.x, end.y, end.heading))
            return GlideResult(end, reason, tend, np.array(rows) if record else None)
        v, gam, psi, h, x, y, t = nv, ngam, npsi, nh, nx, ny, nt
        if record:
            rows.append((t, v, gam, h, x, y, psi))


@dataclass(frozen=True)
class BatchGlideResult:
    """End states of ``n`` flights flown together (arrays of shape ``(n,)``)."""

    speed: np.ndarray
    gamma: np.ndarray
    height: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    time: np.ndarray
    reason: np.ndarray  # of str: GROUND, CURTAIN, WALL or TIMEOUT


def simulate_glides(
    mass_kg: np.ndarray,
    wing_area_m2: np.ndarray,
    cl: np.ndarray,
    cd: np.ndarray,
    speed: np.ndarray,
    gamma: np.ndarray,
    height: np.ndarray,
    bank: np.ndarray | float = 0.0,
    heading: np.ndarray | float = 0.0,
    wind_x: np.ndarray | float = 0.0,
    wind_y: np.ndarray | float = 0.0,
    x0: np.ndarray | float = 0.0,
    y0: np.ndarray | float = 0.0,
    t_stop: np.ndarray | float = math.inf,
    limits: StopLimits = StopLimits(),
    dt: float = 0.01,
    rho: float = RHO_AIR,
    g: float = G,
) -> BatchGlideResult:
    """Fly ``n`` gliders at once (same equations and events as :func:`simulate_glide`).

    Every argument except ``limits``, ``dt``, ``rho`` and ``g`` broadcasts to shape ``(n,)``;
    ``x0``, ``y0`` are the start positions and ``t_stop`` a per-glider time limit (reason
    TIMEOUT, like ``limits.t_max``). Finished gliders are frozen at their event while the
    others fly on, so the cost is that of the longest flight, shared by all.
    """
    arrs = np.broadcast_arrays(
        *(
            np.asarray(a, dtype=float)
            for a in (
                mass_kg,
                wing_area_m2,
                cl,
                cd,
                speed,
                gamma,
                height,
                bank,
                heading,
                wind_x,
                wind_y,
                x0,
                y0,
                t_stop,
            )
        )
    )
    m, s, cl_a, cd_a, v, gam, h, bank_a, psi, wx, wy, x, y, tstop = (
        np.array(a, dtype=float).reshape(-1) for a in arrs
    )
    tstop = np.minimum(tstop, limits.t_max)
    n = v.size
    a_l = 0.5 * rho * s * cl_a / m
    a_d = 0.5 * rho * s * cd_a / m
    cphi, sphi = np.cos(bank_a), np.sin(bank_a)
    t = np.zeros(n)
    reason = np.full(n, "", dtype=object)
    active = h > 0.0
    reason[~active] = GROUND
    h = np.where(active, h, 0.0)

    def rates(vv: np.ndarray, gg: np.ndarray, pp: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        vs = np.maximum(vv, MIN_SPEED)
        cg, sg = np.cos(gg), np.sin(gg)
        lift_acc = a_l[idx] * vs * vs
        cgs = np.where(np.abs(cg) > 1e-3, cg, np.copysign(1e-3, cg))
        horiz = vv * cg
        return (
            -a_d[idx] * vv * vv - g * sg,
            (lift_acc * cphi[idx] - g * cg) / vs,
            lift_acc * sphi[idx] / (vs * cgs),
            vv * sg,
            horiz * np.cos(pp) + wx[idx],
            horiz * np.sin(pp) + wy[idx],
        )

    ycur, xwall = limits.curtain_y, limits.wall_x
    while np.any(active):
        i = np.flatnonzero(active)
        v0, g0, p0, h0, x0, y0 = v[i], gam[i], psi[i], h[i], x[i], y[i]
        k1 = rates(v0, g0, p0, i)
        hd = 0.5 * dt
        k2 = rates(v0 + hd * k1[0], g0 + hd * k1[1], p0 + hd * k1[2], i)
        k3 = rates(v0 + hd * k2[0], g0 + hd * k2[1], p0 + hd * k2[2], i)
        k4 = rates(v0 + dt * k3[0], g0 + dt * k3[1], p0 + dt * k3[2], i)
        inc = [dt / 6.0 * (a + 2 * b + 2 * c + d) for a, b, c, d in zip(k1, k2, k3, k4, strict=True)]
        nv, ng, npsi, nh, nx, ny = (
            v0 + inc[0],
            g0 + inc[1],
            p0 + inc[2],
            h0 + inc[3],
            x0 + inc[4],
            y0 + inc[5],
        )
        nt = t[i] + dt
        frac = np.full(i.size, 2.0)
        why = np.full(i.size, "", dtype=object)
        hit = nh <= 0.0
        frac = np.where(hit, h0 / np.where(hit, h0 - nh, 1.0), frac)
        why[hit] = GROUND
        ay0, ay1 = np.abs(y0), np.abs(ny)
        hit = ay1 >= ycur
        f = np.where(hit & (ay1 != ay0), (ycur - ay0) / np.where(ay1 != ay0, ay1 - ay0, 1.0), 0.0)
        better = hit & (f < frac)
        frac = np.where(better, f, frac)
        why[better] = CURTAIN
        hit = nx >= xwall
        f = np.where(hit & (nx != x0), (xwall - x0) / np.where(nx != x0, nx - x0, 1.0), 0.0)
        better = hit & (f < frac)
        frac = np.where(better, f, frac)
        why[better] = WALL
        late = (nt >= tstop[i]) & (frac > 1.0)
        frac = np.where(late, np.clip((tstop[i] - t[i]) / dt, 0.0, 1.0), frac)
        why[late] = TIMEOUT
        done = why != ""
        fr = np.clip(np.where(done, frac, 1.0), 0.0, 1.0)
        v[i] = v0 + fr * (nv - v0)
        gam[i] = g0 + fr * (ng - g0)
        psi[i] = p0 + fr * (npsi - p0)
        h[i] = np.where(done & (why == GROUND), 0.0, h0 + fr * (nh - h0))
        x[i] = x0 + fr * (nx - x0)
        y[i] = y0 + fr * (ny - y0)
        t[i] = t[i] + fr * dt
        reason[i[done]] = why[done]
        active[i[done]] = False
    return BatchGlideResult(v, gam, h, x, y, psi, t, reason)
