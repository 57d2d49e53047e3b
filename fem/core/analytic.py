r"""The seed paper's closed-form avalanche in the open cell, and an independent check.

Notation (seed sections II-III, IV.A, Appendix; the errata are ``shared/ERRATA.md``):
v = v_uh, η = θ_max − θ_n, cell 0 ≤ x ≤ L, linear velocity law v(R) = Γ(R + d),
flux Q(R) = Γ(R²/2 + dR).

Static phase (errata §1 -- the printed Eq. (h) is wrong)
---------------------------------------------------------
∂h̃/∂t = −v ∂h̃/∂x, h̃(x,0) = ηx, h̃(0,t) = 0 give the uphill wave

    h̃(x,t) = η (x − v t) H(x − v t),      x_uh(t) = v t,      t₂ = L/v.

Rolling phase
-------------
Substituting h̃ into the R equation:

    ∂R/∂t − Γ(R + d) ∂R/∂x = η v H(x − v t),   R(x,0) = 0,  R(L,t) = 0.

Characteristics: dx/dt = −Γ(R + d), dR/dt = η v H(x − v t).

Events
------
    t₁     = −a + √(a² + 2L/(Γηv)),          a = d/(ηv) + 1/(Γη)
    R_max  = −b + √(b² + 2Lηv/Γ),            b = d + v/Γ          (= ηv t₁)
    t_exit = t₁ (1 + v/(Γ(R_max + d)))
    t_end  = t₂ + L/(Γd)

Downhill front (the boundary effect of x = L):

    Stage I : x_dh(t) = L + Γd²/(2ηv) − ½Γηv (t + d/(ηv))²
    Stage II: x_dh(t) = v t₁ − Γ(R_max + d)(t − t₁)

Stage I (0 ≤ t ≤ t₁)
--------------------
    top     (x > x_dh):          R₁ᵗ(x)   = −d + √(d² + 2(L − x)ηv/Γ)
    central (x_uh ≤ x ≤ x_dh):   R₁ᶜ(t)   = ηv t
    bottom  (x < x_uh):          R₁ᵇ(x,t) = −½(d + v/Γ − ηvt)
                                   + (v/2Γ) √((Γd/v + 1 − Γηt)² + 4(Γη/v)(x + Γdt))

Stage II (t₁ < t ≤ t₂)
----------------------
    top (x > x_uh): R₁ᵗ;  bottom (x < x_dh): R₁ᵇ;  central (x_dh ≤ x ≤ x_uh): the root of

        R³ + a₂R² + a₁(t)R + a₀(x,t) = 0,
        a₂ = v/Γ + 3d,
        a₁ = 2(v/Γ)(d + Γd²/v − η(L − vt)),
        a₀ = −2η(v/Γ)[(v/Γ)(L − x) + d(L − vt)]      (errata §2: the paper prints 2d)

    given by Cardano, R = −a₂/3 + S − 𝒬/S, S = ∛(P + √D), D = 𝒬³ + P²,
    𝒬 = (3a₁ − a₂²)/9, P = (9a₂a₁ − 27a₀ − 2a₂³)/54, with the principal
    branches of √ and ∛ (seed note 4); the real part is kept.

Stage III (t₂ < t ≤ t_end)
--------------------------
The t₂ profile is convected without source (seed Eqs. R3, xi):

    R(x,t) = R(ξ,t₂),   ξ = x − Γ[R(ξ,t₂) + d](t − t₂),   0 ≤ ξ ≤ L,

and R = 0 beyond x_last(t) = L − Γd(t − t₂).  If t_exit ≥ t₂ (seed note 5) the
t₂ profile still has its bottom region: it is R₁ᵇ for ξ < x_dh(t₂), the cubic
root above it; the convection rule is the same.  After t_end, R = 0.

Independent reference
---------------------
:class:`Characteristics` integrates the characteristics for any velocity law
(``cell.model.flux``/``speed`` with Q(0) = 0, v > 0), exactly along each curve,
and inverts the origin → position map by bisection; it uses none of the
formulas above.
"""
from __future__ import annotations

import numpy as np

from fem.model import ConstantVelocity

_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------
# Vectorised bisection (shared by the closed forms and the characteristics)
# --------------------------------------------------------------------------
def _bisect(f, lo, hi, scale):
    """Root of an increasing f on [lo, hi] (elementwise), to ~machine precision.

    ``scale`` sets the absolute floor of the tolerance (so roots at 0 end).
    """
    lo, hi = np.broadcast_arrays(np.asarray(lo, float), np.asarray(hi, float))
    lo, hi = lo.copy(), hi.copy()
    for _ in range(400):
        tol = 2 * _EPS * np.maximum(np.maximum(abs(lo), abs(hi)), scale)
        if np.all(hi - lo <= tol):
            break
        mid = 0.5 * (lo + hi)
        up = f(mid) > 0
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------
# Events and fronts
# --------------------------------------------------------------------------
def _params(cell):
    return cell.d, cell.gamma, cell.v_uh, cell.eta, cell.L


def events(cell) -> dict:
    """Characteristic times and the crest height: t1, t_exit, t2, t_end, R_max.

    Closed forms for the linear and the constant velocity; the characteristics
    (`Characteristics.events`) for any other velocity law.  Saturated exchange only.
    """
    if not cell.model.saturated:
        raise ValueError("the events are those of the saturated exchange; use cell.saturated_equivalent()")
    if isinstance(cell.model.velocity, ConstantVelocity):
        return constant_velocity_events(cell)
    if not cell.linear:
        return Characteristics(cell).events()
    d, G, v, eta, L = _params(cell)
    a = d / (eta * v) + 1 / (G * eta)
    t1 = -a + np.sqrt(a * a + 2 * L / (G * eta * v))
    b = d + v / G
    R_max = -b + np.sqrt(b * b + 2 * L * eta * v / G)
    t_exit = t1 * (1 + v / (G * (R_max + d)))
    t2 = L / v
    return dict(t1=t1, t_exit=t_exit, t2=t2, t_end=t2 + L / (G * d), R_max=R_max)


def constant_velocity_events(cell) -> dict:
    """Constant velocity v₀ (Boutreux et al.): every characteristic moves at v₀.

    The one from (L, 0) amplifies until it meets the uphill front, at
    t₁ = L/(v₀ + v_uh), carrying R_max = ηLv_uh/(v₀ + v_uh); it leaves at
    t_exit = L/v₀.  The last grains leave the top at t₂ = L/v_uh and arrive at
    t_end = t₂ + L/v₀.
    """
    v0, v, eta, L = cell.model.velocity.v0, cell.v_uh, cell.eta, cell.L
    t1 = L / (v0 + v)
    return dict(t1=t1, t_exit=L / v0, t2=L / v, t_end=L / v + L / v0, R_max=eta * v * L / (v0 + v))


def constant_velocity_outflow(cell, t):
    """The triangle Q(0, t) = v₀R(0, t) of the constant-velocity model.

    Curves from (x₀, 0) arrive at t = x₀/v₀ with R = ηv_uh x₀/(v₀ + v_uh): a linear
    rise to v₀R_max at t_exit = L/v₀.  Curves from (L, t₀) arrive at t₀ + L/v₀ with
    R = ηv_uh(L − v_uh t₀)/(v₀ + v_uh): a linear fall to 0 at t_end.
    """
    e = constant_velocity_events(cell)
    v0 = cell.model.velocity.v0
    t = np.asarray(t, float)
    rise = t / e["t_exit"]
    fall = (e["t_end"] - t) / (e["t_end"] - e["t_exit"])
    shape = np.clip(np.where(t <= e["t_exit"], rise, fall), 0.0, 1.0)
    return v0 * e["R_max"] * shape


def reference(cell):
    """(R(x, t), h̃(x, t)) of the exact solution for R(x, 0) = 0, or None.

    Saturated exchange only: the closed forms for the linear velocity, the
    characteristics for any other law.  The interpolated model has no closed form.
    """
    if not cell.model.saturated:
        return None
    if cell.linear:
        return (lambda x, t: R_closed(cell, x, t)), (lambda x, t: h_tilde(cell, x, t))
    ch = Characteristics(cell)
    return ch.R, (lambda x, t: h_tilde(cell, x, t))


def reference_for(scene, cell):
    """The exact (R, h̃) the run is checked against, or None (a seed layer or an inflow)."""
    if not scene.cell.uniform_zero_seed:
        return None
    return reference(cell)


def outflow(cell, t):
    """Exact Q(0, t) for the saturated exchange and any velocity law."""
    if cell.linear:
        return outflow_closed(cell, t)
    if isinstance(cell.model.velocity, ConstantVelocity):
        return constant_velocity_outflow(cell, t)
    return Characteristics(cell).outflow(t)


def x_uh(cell, t):
    """Uphill front x_uh(t) = v_uh t."""
    return cell.v_uh * np.asarray(t, float)


def x_dh(cell, t):
    """Downhill front: accelerated (Eq. Defxdh) for t ≤ t1, constant speed after.

    The Stage II branch is the crest path; it is negative after t_exit.
    """
    d, G, v, eta, L = _params(cell)
    e = events(cell)
    t = np.asarray(t, float)
    stage1 = L + G * d * d / (2 * eta * v) - 0.5 * G * eta * v * (t + d / (eta * v)) ** 2
    stage2 = v * e["t1"] - G * (e["R_max"] + d) * (t - e["t1"])
    return np.where(t <= e["t1"], stage1, stage2)


def x_last(cell, t):
    """Stage III rear of the avalanche, x_last(t) = L − Γd(t − t2)."""
    return cell.L - cell.gamma * cell.d * (np.asarray(t, float) - events(cell)["t2"])


def stage(cell, t) -> str:
    """'I' (t ≤ t1), 'II' (t ≤ t2), 'III' (t ≤ t_end) or 'after'."""
    e = events(cell)
    for name, tb in (("I", e["t1"]), ("II", e["t2"]), ("III", e["t_end"])):
        if t <= tb:
            return name
    return "after"


# --------------------------------------------------------------------------
# Static phase
# --------------------------------------------------------------------------
def h_tilde(cell, x, t):
    """Reduced static profile h̃ = η(x − v_uh t)H(x − v_uh t) (errata §1)."""
    u = np.asarray(x, float) - cell.v_uh * np.asarray(t, float)
    return cell.eta * np.where(u > 0, u, 0.0)


# --------------------------------------------------------------------------
# Region formulas (valid only in their regions; see the module docstring)
# --------------------------------------------------------------------------
def R1_top(cell, x):
    """Top region (Stages I and II): R = −d + √(d² + 2(L − x)ηv/Γ)."""
    d, G, v, eta, L = _params(cell)
    return -d + np.sqrt(d * d + 2 * (L - np.asarray(x, float)) * eta * v / G)


def R1_central(cell, t):
    """Stage I central plateau: R = ηv t."""
    return cell.eta * cell.v_uh * np.asarray(t, float)


def R1_bottom(cell, x, t):
    """Bottom region (Stages I and II), Eq. R1bottom."""
    d, G, v, eta, L = _params(cell)
    x, t = np.asarray(x, float), np.asarray(t, float)
    root = np.sqrt((G * d / v + 1 - G * eta * t) ** 2 + 4 * (G * eta / v) * (x + G * d * t))
    return -0.5 * (d + v / G - eta * v * t) + v / (2 * G) * root


def R2_central(cell, x, t, printed_a0=False):
    """Stage II central region: Cardano root of the cubic (corrected a₀).

    ``printed_a0=True`` uses the paper's misprinted 2d(L − vt) term, for
    demonstrating the erratum only.
    """
    d, G, v, eta, L = _params(cell)
    x, t = np.asarray(x, float), np.asarray(t, float)
    c = 2.0 if printed_a0 else 1.0
    a2 = v / G + 3 * d
    a1 = 2 * (v / G) * (d + G * d * d / v - eta * (L - v * t))
    a0 = -2 * eta * (v / G) * ((v / G) * (L - x) + c * d * (L - v * t))
    Qc = (3 * a1 - a2 * a2) / 9
    P = (9 * a2 * a1 - 27 * a0 - 2 * a2 ** 3) / 54
    D = Qc ** 3 + P * P
    S = (P + np.sqrt(D + 0j)) ** (1 / 3)      # principal branches (note 4)
    with np.errstate(all="ignore"):
        R = -a2 / 3 + S - Qc / S
    return R.real


# --------------------------------------------------------------------------
# The closed-form R(x, t)
# --------------------------------------------------------------------------
def _R_before_t2(cell, x, t):
    """Stages I and II, elementwise on broadcast x, t (t ≤ t2)."""
    e = events(cell)
    xu, xd = x_uh(cell, t), x_dh(cell, t)
    with np.errstate(all="ignore"):
        top, bot = R1_top(cell, x), R1_bottom(cell, x, t)
        cen1, cen2 = R1_central(cell, t) * np.ones_like(x), R2_central(cell, x, t)
    s1 = np.select([x > xd, x >= xu], [top, cen1], bot)
    s2 = np.select([x > xu, x >= xd], [top, cen2], bot)
    return np.where(t <= e["t1"], s1, s2)


def R_closed(cell, x, t):
    """Closed-form rolling thickness R(x, t), broadcast over x and t.

    Stages I-II from the region formulas, Stage III by the implicit
    convection rule (bisection in ξ), 0 after t_end and beyond x_last.
    """
    e = events(cell)
    x, t = np.broadcast_arrays(np.asarray(x, float), np.asarray(t, float))
    early = _R_before_t2(cell, x, np.minimum(t, e["t2"]))
    tau = np.maximum(t - e["t2"], 0.0)
    G, d, t2 = cell.gamma, cell.d, e["t2"]
    alive = (x <= x_last(cell, t)) & (t <= e["t_end"])
    xs = np.where(alive, x, 0.0)

    def f(xi):                                   # increasing in ξ
        return xi - G * (_R_before_t2(cell, xi, t2) + d) * tau - xs

    late = np.zeros_like(x)
    if np.any(alive & (t > t2)):
        xi = _bisect(f, np.zeros_like(x), np.full_like(x, cell.L), cell.L)
        late = _R_before_t2(cell, xi, t2)
    return np.where(t <= t2, early, np.where(alive, late, 0.0))


def outflow_closed(cell, t):
    """Outflow Q(R(0, t)) through x = 0, vectorised over t."""
    return cell.model.flux(R_closed(cell, 0.0, t))


# --------------------------------------------------------------------------
# Independent reference: integration of the characteristics
# --------------------------------------------------------------------------
class Characteristics:
    """Exact characteristics of ∂R/∂t = ∂Q(R)/∂x + ηv_uh H(x − v_uh t).

    Along a curve dx/dt = −v(R), dR/dt = S H(x − v_uh t) with S = ηv_uh.
    Origins, parametrised by σ ∈ [0, L + t]: (x0, t0) = (σ, 0) for σ ≤ L,
    (L, σ − L) beyond; R = 0 there.

    Phase 1 (x > v_uh t): R = S s, x = x0 − Q(S s)/S (exact, since
    ∫₀ˢ v(Sσ)dσ = Q(Ss)/S).  It ends at the root s* of the decreasing
    g(s) = x0 − Q(Ss)/S − v_uh(t0 + s) (s* = 0 if g(0) ≤ 0).
    Phase 2: R = S s* frozen, x moves at the constant speed v(S s*).

    x(σ; t) increases with σ (no shocks, errata §5), so R(x, t) is found by
    bisection in σ.  Only ``cell.model.flux``/``speed`` are used.
    """

    def __init__(self, cell):
        self.cell = cell
        self.Q, self.v = cell.model.flux, cell.model.speed
        self.L, self.vuh = float(cell.L), float(cell.v_uh)
        self.S = cell.eta * cell.v_uh

    def _phase1_end(self, x0, t0):
        """s* where the curve from (x0, t0) meets the uphill front."""
        g0 = x0 - self.vuh * t0
        hi = np.maximum(g0, 0.0) / self.vuh           # Q ≥ 0 bounds the root
        S = self.S
        s = _bisect(lambda s: -(x0 - self.Q(S * s) / S - self.vuh * (t0 + s)),
                    np.zeros_like(hi), hi, self.L / self.vuh)
        return np.where(g0 > 0, s, 0.0)

    def _state(self, sigma, t):
        """Position and R at time t of the curve with origin σ."""
        x0, t0 = np.minimum(sigma, self.L), np.maximum(sigma - self.L, 0.0)
        tau = np.maximum(t - t0, 0.0)
        s_end = self._phase1_end(x0, t0)
        s = np.minimum(tau, s_end)
        R = self.S * s
        x = x0 - self.Q(R) / self.S - self.v(R) * (tau - s)
        return x, R

    def R(self, x, t):
        """R(x, t) for 0 ≤ x ≤ L, broadcast over x and t."""
        x, t = np.broadcast_arrays(np.asarray(x, float), np.asarray(t, float))
        sigma = _bisect(lambda sg: self._state(sg, t)[0] - x,
                        np.zeros_like(x), self.L + t, self.L + t)
        return self._state(sigma, t)[1]

    def outflow(self, t):
        """Outflow Q(R(0, t)), vectorised over t."""
        return self.Q(self.R(0.0, t))

    def events(self) -> dict:
        """t1, t_exit, t2, t_end and R_max from the curve that leaves (L, 0).

        That curve bounds the top region (it is x_dh): it amplifies the longest
        and carries the crest R_max, which it meets the uphill front with at t1
        and takes out of the cell at t_exit.  The last grains leave x = L at t2
        with R = 0 and speed v(0).
        """
        s1 = float(self._phase1_end(np.array(self.L), np.array(0.0)))
        R_max = self.S * s1
        x1 = self.vuh * s1
        t2 = self.L / self.vuh
        return dict(t1=s1, t_exit=s1 + x1 / float(self.v(R_max)), t2=t2,
                    t_end=t2 + self.L / float(self.v(0.0)), R_max=R_max)


def kinks(cell, t) -> list[float]:
    """Where the exact saturated solution at time t has kinks: the uphill front v_uh t, the
    characteristic from (L, 0) (x_dh, then the crest) and the last one from (L, t₂) (x_last)."""
    sat = cell if cell.model.saturated else cell.saturated_equivalent()
    ch = Characteristics(sat)
    t2 = sat.L / sat.v_uh
    sigmas = np.array([sat.L, sat.L + t2])
    x, _ = ch._state(sigmas, np.full(2, float(t)))
    out = [float(sat.v_uh * t)] + [float(v) for v, s in zip(x, sigmas) if s - sat.L <= t]
    return sorted(v for v in out if 0.0 < v < sat.L)
