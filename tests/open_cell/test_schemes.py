"""Unit checks of the forms and of the positivity device."""
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem.core import compat, forms
from fem.open_cell.discretisation import Discretisation
from fem.open_cell.cell_stepper import PositivityLimiter
from conftest import small_scene


def _assembled(form):
    compiled = compat.compile_form(form)
    b = compat.create_vector(compiled)
    compat.assemble_vector_into(b, compiled)
    return b.getArray().copy()


@pytest.mark.parametrize("degree", [0, 1, 2])
def test_advective_upwind_equals_conservative_upwind_for_constant_speed(degree):
    """For a constant speed the h̃ operator is the conservative upwind form ∫ −a u w' + flux terms."""
    mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, 13, 1.0)
    V = compat.scalar_space(mesh, "DG", degree)
    u, w = compat.function(V), ufl.TestFunction(V)
    u.interpolate(lambda x: np.sin(7 * x[0]) + x[0] ** 2)
    n, a = ufl.FacetNormal(mesh), 3.0
    dx, dS, ds = forms.measures(n)
    u_up = ufl.conditional(ufl.gt(n("+")[0], 0.0), u("+"), u("-"))
    conservative = (-a * u * w.dx(0) * dx + a * u_up * n("+")[0] * (w("+") - w("-")) * dS
                    + ufl.conditional(ufl.gt(n[0], 0.0), a * u, 0.0) * n[0] * w * ds)
    advective = forms.dg_advection_upwind(u, w, -a * forms.downhill(mesh), 0.0, n)   # uphill at a
    assert np.allclose(_assembled(advective), _assembled(conservative), rtol=0, atol=1e-12)


@pytest.mark.parametrize("degree", [0, 1])
def test_transport_with_a_continuous_direction_is_godunov_on_triangles(degree):
    """dg_transport, whose facet flux lets each side send out what its own direction carries out,
    is the Godunov form Q(R_up) s·n⁺ when s is continuous: here a constant direction at 20° on an
    unstructured rotated rectangle, with a wall that lets nothing through."""
    from fem.table import scene as table_scene
    from fem.table import run as table_run

    sc = table_scene.from_dict({"model": {"theta_n": 0.5},
                         "table": {"shape": "rectangle", "size": [4.0, 3.0], "cell_size": 0.6, "angle": 20.0,
                                   "walls": ["left"]}})
    mesh, tags, sides, _ = table_run.build_table(sc.table, MPI.COMM_WORLD)
    V = compat.space_on(mesh, "DG", degree)
    R, w = compat.function(V), ufl.TestFunction(V)
    R.interpolate(lambda x: 1.5 + np.sin(x[0]) * np.cos(2 * x[1]))
    a = np.radians(20.0)
    s = ufl.as_vector((np.cos(a), np.sin(a)))
    n = ufl.FacetNormal(mesh)
    Q = lambda r: 0.5 * r * r + r                                        # noqa: E731
    ds = compat.ds_measure(mesh, tags)
    R_up = ufl.conditional(ufl.gt(ufl.dot(s, n("+")), 0.0), R("+"), R("-"))
    godunov = (-Q(R) * ufl.dot(s, ufl.grad(w)) * ufl.dx + Q(R_up) * ufl.dot(s, n("+")) * (w("+") - w("-")) * ufl.dS
               + sum(Q(R) * ufl.max_value(ufl.dot(s, n), 0.0) * w * ds(t) for t in sides.open_tags))
    ours = forms.dg_transport(R, w, Q, s, n, [ds(t) for t in sides.open_tags])
    b = _assembled(godunov)
    assert np.abs(b).max() > 1.0
    assert np.allclose(_assembled(ours), b, rtol=0, atol=1e-12)


def test_exchange_is_exactly_what_the_static_phase_loses():
    """Σ over all test functions of the DG spatial operator = the outflow Q(R(0)) only."""
    sc = small_scene(cells=17, degree=2, cfl=0.3)
    mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, 17, sc.cell.L)
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    V, dofs = disc.sub[1]
    f = compat.function(V)
    f.interpolate(lambda x: 5.0 + np.cos(x[0] / 90.0))
    disc.u.x.array[dofs] = f.x.array
    Vh, dh = disc.sub[0]
    g = compat.function(Vh)
    g.interpolate(lambda x: 0.1 * x[0] + np.sin(x[0] / 50.0))
    disc.u.x.array[dh] = g.x.array
    w = ufl.TestFunction(disc.W)
    rhs = _assembled(-forms.dg_residual(disc.cell.model, disc.u, None, w, mesh))
    R0 = disc.u.x.array[disc.outflow_dof[0]]
    assert rhs.sum() == pytest.approx(-disc.cell.model.flux(R0), rel=1e-12)
    h_L = disc.u.x.array[dh[np.isclose(compat.dof_x(Vh), sc.cell.L)][0]]
    assert rhs[disc.h_dofs].sum() == pytest.approx(-disc.cell.v_uh * h_L, rel=1e-12)


@pytest.mark.parametrize("degree", [1, 2])
def test_limiter_keeps_cell_means_and_positivity(degree):
    sc = small_scene(cells=40, degree=degree, cfl=0.3)
    mesh = compat.uniform_interval_mesh(MPI.COMM_WORLD, 40, sc.cell.L)
    disc = Discretisation(sc.open_cell(), mesh, sc.scheme, {})
    rng = np.random.default_rng(1)
    a = np.zeros(disc.n_owned)
    a[disc.R_dofs] = rng.uniform(-0.5, 2.0, len(disc.R_dofs))
    lim = PositivityLimiter(disc)
    cells = lim.cell_R
    mass_before = np.sum(a[cells] * disc.weights[cells], axis=1)
    lim.apply(a)
    mass_after = np.sum(a[cells] * disc.weights[cells], axis=1)
    # cells with a non-negative mean keep it up to the common factor of the redistribution
    keep = mass_before >= 0
    factor = mass_after[keep] / mass_before[keep]
    assert np.allclose(factor, factor[0], rtol=1e-12) and np.all(mass_after[~keep] == 0)
    assert mass_after.sum() == pytest.approx(mass_before.sum(), rel=1e-13)
    assert np.all(a[disc.R_dofs] >= -1e-14)
    if degree == 2:  # the limited parabolas are non-negative between the nodes too
        v = a[cells]
        s = np.linspace(0, 1, 101)[None, :]
        p = v[:, :1] * (1 - s) * (1 - 2 * s) + v[:, 1:2] * 4 * s * (1 - s) + v[:, 2:] * s * (2 * s - 1)
        assert p.min() >= -1e-12
