r"""UFL forms for the h̃ and R transport equations: small pure functions, written with grad, dot and
facet normals, so that one form serves the interval and the triangles.

The semi-discrete system is written as a residual F(u, u̇; w) = 0 with
u = (h̃, R) on a mixed space and w = (w_h, w_R) its test functions.  s is the steepest descent of
the heap: on the open cell, which rises in +x, s = −e_x (`downhill`); on a table, the regularised
−∇h/|∇h| of fem.table.scheme.

**DG, upwind.** The static phase moves uphill at the exchange speed, b = −E(R) s;
its operator is the advective upwind form

    A_h(h̃; w) = Σ_K ∫_K b·∇h̃ w dx + Σ_facets (b·n)⁻ (h̃_down − h̃_up) w_down,

where (b·n)⁻ = max(−b·n, 0) selects the downwind side of each facet and the
inflow value at x = 0 is h̃ = 0 (weak).  For constant E it equals the
conservative upwind form.  The rolling phase is conservative,
∂R/∂t + ∇·(Q(R) s) = 0 (`dg_transport`), with an upwind flux in which each side of a facet
sends out what its own direction carries out,

    A_R(R; w) = −∫ Q(R) s·∇w dx + Σ_facets [Q(R⁺)(s⁺·n⁺)⁺ + Q(R⁻)(s⁻·n⁺)⁻] (w⁺ − w⁻)
                + ∫_out Q(R) (s·n)⁺ w ds + ∫_∂ Q(R_in) (s·n)⁻ w ds,

(x⁺ = max(x, 0), x⁻ = min(x, 0)).  For a continuous s, as on the interval, this is the Godunov
flux Q(R_up) s·n⁺ (v(R) = Q'(R) > 0: every characteristic moves downhill); on a table it keeps
grains from crossing a ridge.  R_in is the inflow at x = L (weak; 0 unless the scene sets
cell.R_in); a table has none, and its walls are left out of the outflow.
Where the exchange vanishes with R (interpolated), the facet traces are max(R, 0): fronts
run into R = 0 there, and a stage undershoot must not carry negative mass across a facet.
The exchange term of the R equation is *minus the h̃ operator tested with w_R*:
the rolling phase gains exactly what the static phase loses, so
∫(h̃ + R) dx changes only by the outflow −Q(R(0)) (discrete mass balance).

**SUPG, continuous Galerkin.** Both equations are written in advective form,
r_h = ∂ₜh̃ + b_h·∇h̃ and r_R = ∂ₜR + b_R·∇R − b_h·∇h̃ with b_h = −E s and b_R = v(R) s, tested
with w + τ b·∇w, and τ = [(2/Δt)² + (2|b|/h_p)²]^{-1/2}, h_p = h/p (Shakib–Tezduyar).  τ is a UFL
function of R, so the Newton Jacobian (ufl.derivative) differentiates it too.
Inflow values h̃(0) = 0 and R(L) = R_in are strong Dirichlet conditions.
"""
from __future__ import annotations

import ufl
from ufl.domain import extract_unique_domain


def _side(e, s):
    """Restriction of a UFL expression to a facet side; numbers pass through."""
    return e if isinstance(e, (int, float)) else e(s)


def downwind_weight(velocity, n):
    """max(−b·n, 0): non-zero on the side of a facet that the flow b enters."""
    bn = ufl.dot(velocity, n)
    return 0.5 * (abs(bn) - bn)


def downhill(mesh):
    """The steepest descent s of the open cell's heap, which rises in +x: −e_x (a UFL literal)."""
    return ufl.as_vector((-1.0,) + (0.0,) * (mesh.geometry.dim - 1))


def measures(n):
    """dx, dS, ds bound to the mesh of a facet normal (so that terms that vanish for P0 keep a domain)."""
    domain = extract_unique_domain(n)
    return (ufl.Measure("dx", domain=domain), ufl.Measure("dS", domain=domain),
            ufl.Measure("ds", domain=domain))


def dg_advection_upwind(u, w, velocity, inflow_value, n):
    """A(u; w) for ∂ₜu + b·∇u = 0 (advective upwind DG), inflow value weak."""
    dx, dS, ds = measures(n)
    vol = ufl.dot(velocity, ufl.grad(u)) * w * dx
    wp = downwind_weight(_side(velocity, "+"), n("+"))
    wm = downwind_weight(_side(velocity, "-"), n("-"))
    interior = (wp * (u("+") - u("-")) * w("+") + wm * (u("-") - u("+")) * w("-")) * dS
    boundary = downwind_weight(velocity, n) * (u - inflow_value) * w * ds
    return vol + interior + boundary


def upwind_flux(R, flux, s, n, positive_trace=False):
    """The flux of Q(R) s through a facet along n⁺, upwind with a direction that may jump across it:
    each side sends out what its own direction carries out, Q(R⁺) max(s⁺·n⁺, 0) + Q(R⁻) min(s⁻·n⁺, 0).
    So nothing crosses a ridge (both sides flow away from it), a valley collects from both sides, and
    for a continuous s it is the Godunov flux Q(R_up) s·n⁺.  With `positive_trace` the traces are
    max(R, 0), so that no negative layer crosses a facet."""
    Rp, Rm = R("+"), R("-")
    if positive_trace:
        Rp, Rm = ufl.max_value(Rp, 0.0), ufl.max_value(Rm, 0.0)
    return (flux(Rp) * ufl.max_value(ufl.dot(s("+"), n("+")), 0.0)
            + flux(Rm) * ufl.min_value(ufl.dot(s("-"), n("+")), 0.0))


def dg_transport(R, w, flux, s, n, outflow_measures, inflow_value=None, positive_trace=False):
    """A(R; w) for ∂ₜR + ∇·(Q(R) s) = 0 on any mesh (the interval with s = −e_x, triangles with the
    heap's direction): upwind facet fluxes, Q(R) max(s·n, 0) out of the boundary parts
    `outflow_measures` (ds, or ds(tag) of each open side; walls are left out), and, with an
    `inflow_value`, Q(R_in) min(s·n, 0) into the whole boundary."""
    dx, dS, ds = measures(n)
    sn = ufl.dot(s, n)
    a = -flux(R) * ufl.dot(s, ufl.grad(w)) * dx + upwind_flux(R, flux, s, n, positive_trace) * (w("+") - w("-")) * dS
    for measure in outflow_measures:
        a = a + flux(R) * ufl.max_value(sn, 0.0) * w * measure
    if inflow_value is not None:
        a = a + flux(inflow_value) * ufl.min_value(sn, 0.0) * w * ds
    return a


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
    s = downhill(mesh)
    _, _, ds = measures(n)
    a = (dg_advection_upwind(h, wh - wR, -E * s, 0.0, n)
         + dg_transport(R, wR, model.flux, s, n, [ds], inflow_value=R_in, positive_trace=positive))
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
    s = downhill(mesh)
    b_h, b_R = -E * s, v * s                      # h̃ moves uphill at E, R downhill at v(R)
    r_h = hd + ufl.dot(b_h, ufl.grad(h))
    r_R = Rd + ufl.dot(b_R, ufl.grad(R)) - ufl.dot(b_h, ufl.grad(h))
    tau_h = supg_tau(abs(E), dt, hK, degree)
    tau_R = supg_tau(abs(v), dt, hK, degree)
    galerkin = (r_h * wh + r_R * wR) * ufl.dx
    stab = (tau_h * ufl.dot(b_h, ufl.grad(wh)) * r_h + tau_R * ufl.dot(b_R, ufl.grad(wR)) * r_R) * ufl.dx
    return galerkin + stab


def jacobian(F, u, u_dot, shift):
    """dF/du + shift · dF/du̇ (the TS IJacobian), from ufl.derivative."""
    du = ufl.TrialFunction(u.function_space)
    return ufl.derivative(F, u, du) + shift * ufl.derivative(F, u_dot, du)


def estimated_degrees(form) -> dict:
    """{integral type: the quadrature degree FFCx takes for it} of a UFL form: UFL's estimate of the
    integrand's polynomial degree (the largest over its integrals of that type), as FFCx reads it."""
    from ufl.algorithms import compute_form_data

    data = compute_form_data(form, do_apply_function_pullbacks=True, do_apply_integral_scaling=True,
                             do_apply_geometry_lowering=True, do_apply_restrictions=True)
    out: dict = {}
    for block in data.integral_data:
        for integral in block.integrals:
            degree = integral.metadata()["estimated_polynomial_degree"]
            out[block.integral_type] = max(out.get(block.integral_type, 0), degree)
    return out

