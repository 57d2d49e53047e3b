r"""UFL forms for the h̃ and R transport equations: small pure functions.

The semi-discrete system is written as a residual F(u, u̇; w) = 0 with
u = (h̃, R) on a mixed space and w = (w_h, w_R) its test functions.

**DG, upwind.** The static phase moves uphill (+x) at the exchange speed E(R);
its operator is the advective upwind form

    A_h(h̃; w) = Σ_K ∫_K E ∂ₓh̃ w dx + Σ_facets (E n)⁻ (h̃_down − h̃_up) w_down,

where (E n)⁻ = max(−E n, 0) selects the downwind side of each facet and the
inflow value at x = 0 is h̃ = 0 (weak).  For constant E it equals the
conservative upwind form.  The rolling phase is conservative,
∂R/∂t − ∂Q(R)/∂x = 0, with the Godunov flux: v(R) = Q'(R) > 0, so every
characteristic moves downhill and the upwind state is the one on the right,

    A_R(R; w) = ∫ Q(R) ∂ₓw dx − Σ_facets Q(R_up) n⁺ (w⁺ − w⁻) − ∫_{x=0,L} Q(R_b) n w ds,

with R_b = R_in at the inflow x = L (weak; 0 unless the scene sets cell.R_in) and the interior trace at x = 0.
Where the exchange vanishes with R (interpolated), the upwind trace is max(R_up, 0): fronts
run into R = 0 there, and a stage undershoot must not carry negative mass across a facet.
The exchange term of the R equation is *minus the h̃ operator tested with w_R*:
the rolling phase gains exactly what the static phase loses, so
∫(h̃ + R) dx changes only by the outflow −Q(R(0)) (discrete mass balance).

**SUPG, continuous Galerkin.** Both equations are written in advective form,
r_h = ∂ₜh̃ + E ∂ₓh̃ and r_R = ∂ₜR − v(R) ∂ₓR − E ∂ₓh̃, tested with
w + τ a ∂ₓw, where a is the advection velocity (E for h̃, −v(R) for R) and
τ = [(2/Δt)² + (2|a|/h_p)²]^{-1/2}, h_p = h/p (Shakib–Tezduyar).  τ is a UFL
function of R, so the Newton Jacobian (ufl.derivative) differentiates it too.
Inflow values h̃(0) = 0 and R(L) = R_in are strong Dirichlet conditions.
"""
from __future__ import annotations

import ufl
from ufl.domain import extract_unique_domain


def _side(e, s):
    """Restriction of a UFL expression to a facet side; numbers pass through."""
    return e if isinstance(e, (int, float)) else e(s)


def downwind_weight(speed, n):
    """max(−speed·n, 0): non-zero on the side of a facet that the flow enters."""
    sn = speed * n[0]
    return 0.5 * (abs(sn) - sn)


def measures(n):
    """dx, dS, ds bound to the mesh of a facet normal (so that terms that vanish for P0 keep a domain)."""
    domain = extract_unique_domain(n)
    return (ufl.Measure("dx", domain=domain), ufl.Measure("dS", domain=domain),
            ufl.Measure("ds", domain=domain))


def dg_advection_upwind(u, w, speed, inflow_value, n):
    """A(u; w) for ∂ₜu + speed ∂ₓu = 0 (advective upwind DG), inflow value weak."""
    dx, dS, ds = measures(n)
    vol = speed * u.dx(0) * w * dx
    wp = downwind_weight(_side(speed, "+"), n("+"))
    wm = downwind_weight(_side(speed, "-"), n("-"))
    interior = (wp * (u("+") - u("-")) * w("+") + wm * (u("-") - u("+")) * w("-")) * dS
    boundary = downwind_weight(speed, n) * (u - inflow_value) * w * ds
    return vol + interior + boundary


def dg_downhill_conservative(R, w, flux, inflow_value, n, positive_trace=False):
    """A(R; w) for ∂ₜR − ∂ₓQ(R) = 0 with the Godunov (upwind, right-state) flux; with
    `positive_trace`, the upwind trace is max(R_up, 0), so that no negative layer crosses a facet."""
    R_up = ufl.conditional(ufl.lt(n("+")[0], 0.0), R("+"), R("-"))
    if positive_trace:
        R_up = ufl.max_value(R_up, 0.0)
    R_b = ufl.conditional(ufl.lt(n[0], 0.0), R, inflow_value)
    dx, dS, ds = measures(n)
    vol = flux(R) * w.dx(0) * dx
    interior = flux(R_up) * n("+")[0] * (w("+") - w("-")) * dS
    boundary = flux(R_b) * n[0] * w * ds
    return vol - interior - boundary


def dg_residual(model, u, u_dot, w, mesh, R_in=0.0):
    """Mass part and spatial part of the DG system M u̇ + A(u) = 0."""
    h, R = ufl.split(u)
    wh, wR = ufl.split(w)
    n = ufl.FacetNormal(mesh)
    # where the exchange vanishes with R, fronts run into R = 0 (a trigger's leading shock): an
    # undershoot in a stage must not carry negative mass into the empty cells ahead, and the
    # exchange is taken at R⁺ = max(R, 0), where its law is defined (v_uh R/(R + ξ') has a
    # pole at R = −ξ', which a Newton iterate near R = 0 can reach)
    positive = float(model.exchange_rate(0.0)) == 0.0
    E = model.exchange_rate(ufl.max_value(R, 0.0) if positive else R)
    a = (dg_advection_upwind(h, wh - wR, E, 0.0, n)
         + dg_downhill_conservative(R, wR, model.flux, R_in, n, positive_trace=positive))
    if u_dot is None:
        return a
    hd, Rd = ufl.split(u_dot)
    return (hd * wh + Rd * wR) * ufl.dx + a


def mass_form(trial, w):
    return ufl.inner(trial, w) * ufl.dx


def supg_tau(speed, dt, h_cell, degree):
    """Transient SUPG parameter τ = [(2/Δt)² + (2|a|/h_p)²]^{-1/2}."""
    hp = h_cell / degree
    return 1.0 / ufl.sqrt((2.0 / dt) ** 2 + (2.0 * speed / hp) ** 2)


def supg_residual(model, u, u_dot, w, mesh, dt, degree):
    """F(u, u̇; w) for continuous Galerkin with SUPG on both equations."""
    h, R = ufl.split(u)
    hd, Rd = ufl.split(u_dot)
    wh, wR = ufl.split(w)
    hK = ufl.CellDiameter(mesh)
    E = model.exchange_rate(ufl.max_value(R, 0.0) if float(model.exchange_rate(0.0)) == 0.0 else R)
    v = model.speed(R)
    r_h = hd + E * h.dx(0)
    r_R = Rd - v * R.dx(0) - E * h.dx(0)
    tau_h = supg_tau(abs(E), dt, hK, degree)
    tau_R = supg_tau(abs(v), dt, hK, degree)
    galerkin = (r_h * wh + r_R * wR) * ufl.dx
    stab = (tau_h * E * wh.dx(0) * r_h + tau_R * (-v) * wR.dx(0) * r_R) * ufl.dx
    return galerkin + stab


def jacobian(F, u, u_dot, shift):
    """dF/du + shift · dF/du̇ (the TS IJacobian), from ufl.derivative."""
    du = ufl.TrialFunction(u.function_space)
    return ufl.derivative(F, u, du) + shift * ufl.derivative(F, u_dot, du)
