r"""PyClaw baseline (``pyclaw-mc``): Clawpack's wave-propagation method, MC limiter, f-waves.

An optional benchmark, not a dependency of fem: ``pip install clawpack`` (or
``.venv/bin/pip install '.[pyclaw]'``; it builds with gfortran in about 2 minutes).

The system in conservative form, q = (h̃, R) (see ``numpy_fv``),

    q_t + f(q)_x = 0,    f(q) = (E h̃, −Q(R) − E h̃),    E = v_uh,

has the flux Jacobian [[E, 0], [−E, −v(R)]] with the eigenpairs

    λ¹ = −v̄ < 0, r¹ = (0, 1);        λ² = E > 0, r² = (1, −E/(E + v̄)).

Our Riemann solver splits the flux difference Δf = f(q_r) − f(q_l) into f-waves,
Δf = β¹r¹ + β²r², with β² = Δf_h and β¹ = Δf_R + β²E/(E + v̄), and the Roe speed
v̄ = (Q(R_r) − Q(R_l))/(R_r − R_l) (= v at the mean R for the linear law).  Since
the two speeds never change sign, A⁻Δq = β¹r¹ and A⁺Δq = β²r² are exact and no
entropy fix is needed.  Boundaries as in ``numpy_fv``: h̃ = 0 enters at x = 0 and
R = 0 at x = L; the other field leaves (extrapolated ghosts).

Two kernels, with the same solver: ``fortran`` (the default, what a PyClaw user runs:
Clawpack's compiled step with our ``rp1_granular.f90``, built once by f2py into
``~/.cache/fem/pyclaw-rp1/``, about 1 s) and ``python`` (PyClaw's numpy step with
:func:`riemann_solver`).  The Fortran solver covers the power laws
v = c(R + d)^α, which include the linear (α = 1) and the constant (α = 0) velocity.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fem.model import ConstantVelocity, LinearVelocity, OpenCell

from fem.baselines.numpy_fv import BaselineResult

NUM_EQN, NUM_WAVES = 2, 2


def cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fem" / "pyclaw-rp1"


def import_pyclaw():
    """clawpack.pyclaw, imported so that it neither writes pyclaw.log into the working folder
    nor keeps its handlers on the root logger (its import runs logging.config.fileConfig)."""
    if "clawpack.pyclaw" in sys.modules:
        return sys.modules["clawpack.pyclaw"]
    import logging

    root = logging.getLogger()
    handlers, level, cwd = root.handlers[:], root.level, os.getcwd()
    cache_dir().mkdir(parents=True, exist_ok=True)
    os.chdir(cache_dir())
    try:
        from clawpack import pyclaw
    finally:
        os.chdir(cwd)
        for h in root.handlers[:]:
            if h not in handlers:
                root.removeHandler(h)
                h.close()
        root.setLevel(level)
        for name in ("pyclaw", "pyclaw.controller", "pyclaw.fileio", "pyclaw.solver", "pyclaw.solution",
                     "f2py", "data", "plot"):
            lg = logging.getLogger(name)
            lg.handlers[:] = []
            lg.setLevel(logging.WARNING)
    return pyclaw


def available() -> bool:
    try:
        import_pyclaw()
    except ImportError:
        return False
    return True


def riemann_solver(cell: OpenCell):
    """The vectorised f-wave Riemann solver for PyClaw's Python kernel."""
    flux, speed, E = cell.model.flux, cell.model.speed, cell.v_uh

    def rp(q_l, q_r, aux_l, aux_r, problem_data):
        hl, Rl, hr, Rr = q_l[0], q_l[1], q_r[0], q_r[1]
        Ql, Qr = flux(Rl), flux(Rr)
        dR = Rr - Rl
        small = np.abs(dR) < 1e-12 * (1.0 + np.abs(Rl))
        vbar = np.where(small, speed(0.5 * (Rl + Rr)), (Qr - Ql) / np.where(small, 1.0, dR))
        dfh = E * (hr - hl)
        dfR = -(Qr - Ql) - dfh
        beta2 = dfh
        r2R = -E / (E + vbar)
        beta1 = dfR - beta2 * r2R
        n = q_l.shape[1]
        wave = np.zeros((NUM_EQN, NUM_WAVES, n))
        wave[1, 0] = beta1
        wave[0, 1] = beta2
        wave[1, 1] = beta2 * r2R
        s = np.empty((NUM_WAVES, n))
        s[0] = -vbar
        s[1] = E
        amdq = wave[:, 0, :].copy()
        apdq = wave[:, 1, :].copy()
        return wave, s, amdq, apdq

    return rp


FORTRAN_SOURCE = Path(__file__).with_name("rp1_granular.f90")


def fortran_riemann_solver():
    """Clawpack-compatible compiled module with rp1 (built by f2py on first use, then cached)."""
    src = FORTRAN_SOURCE.read_bytes()
    cache = cache_dir() / hashlib.sha256(src).hexdigest()[:16]
    if not any(cache.glob("granular_rp1*.so")):
        cache.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, SETUPTOOLS_USE_DISTUTILS="stdlib")
        proc = subprocess.run([sys.executable, "-m", "numpy.f2py", "-c", str(FORTRAN_SOURCE), "-m", "granular_rp1",
                               "--opt=-O2"], cwd=cache, env=env, capture_output=True, text=True)
        if proc.returncode != 0 or not any(cache.glob("granular_rp1*.so")):
            raise RuntimeError(f"f2py could not build {FORTRAN_SOURCE.name} (needs gfortran):\n{proc.stderr[-2000:]}")
    if "granular_rp1" not in sys.modules:      # loaded from its cache folder (not through the import path)
        spec = importlib.util.spec_from_file_location("granular_rp1", next(cache.glob("granular_rp1*.so")))
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules["granular_rp1"] = module
    return sys.modules["granular_rp1"]


def power_law_parameters(cell: OpenCell) -> dict:
    """(E, c, d, α) of v = c(R + d)^α for the Fortran solver's cparam block."""
    vel = cell.model.velocity
    if isinstance(vel, LinearVelocity):
        return dict(e_uh=cell.v_uh, c_v=vel.gamma, d_v=vel.d, alpha=1.0)
    if isinstance(vel, ConstantVelocity):
        return dict(e_uh=cell.v_uh, c_v=vel.v0, d_v=1.0, alpha=0.0)
    return dict(e_uh=cell.v_uh, c_v=vel.gamma * vel.d ** (1.0 - vel.alpha), d_v=vel.d, alpha=vel.alpha)


def _bc_lower(state, dim, t, qbc, auxbc, num_ghost):
    qbc[0, :num_ghost] = 0.0                          # h̃ = 0 enters at x = 0
    qbc[1, :num_ghost] = qbc[1, num_ghost]            # R leaves


def _bc_upper(state, dim, t, qbc, auxbc, num_ghost):
    qbc[0, -num_ghost:] = qbc[0, -num_ghost - 1]      # h̃ leaves
    qbc[1, -num_ghost:] = 0.0                         # R = 0 enters at x = L


def solve(cell: OpenCell, cells: int, times, method: str = "pyclaw-mc", cfl: float = 0.9,
          kernel: str = "fortran") -> BaselineResult:
    """Run PyClaw's classic solver (MC limiter, f-waves, 2nd-order corrections) to the output times."""
    if not cell.model.saturated:
        raise ValueError("the PyClaw baseline solves the saturated exchange only")
    pyclaw = import_pyclaw()
    t_setup = time.perf_counter()
    if kernel == "fortran":
        solver = pyclaw.ClawSolver1D(fortran_riemann_solver())
        solver.kernel_language = "Fortran"
    elif kernel == "python":
        solver = pyclaw.ClawSolver1D(riemann_solver(cell))
        solver.kernel_language = "Python"
    else:
        raise ValueError(f"kernel must be 'fortran' or 'python', got {kernel!r}")
    solver.num_eqn, solver.num_waves = NUM_EQN, NUM_WAVES
    solver.fwave = True
    solver.limiters = pyclaw.limiters.tvd.MC
    solver.order = 2
    solver.cfl_desired, solver.cfl_max = cfl, 1.0
    solver.bc_lower[0] = solver.bc_upper[0] = pyclaw.BC.custom
    solver.user_bc_lower, solver.user_bc_upper = _bc_lower, _bc_upper
    solver.max_steps = 10**9
    x = pyclaw.Dimension(0.0, cell.L, cells, name="x")
    domain = pyclaw.Domain(x)
    state = pyclaw.State(domain, NUM_EQN)
    if kernel == "fortran":
        state.problem_data.update(power_law_parameters(cell))
    xc = state.grid.x.centers
    state.q[0, :] = cell.eta * xc                     # exact cell averages of ηx
    state.q[1, :] = 0.0
    solution = pyclaw.Solution(state, domain)
    solver.dt_initial = cfl * cell.L / cells / max(float(cell.model.speed(0.0)), cell.v_uh)
    solver.setup(solution)
    out = BaselineResult(edges=np.linspace(0.0, cell.L, cells + 1), times=list(times),
                         setup_s=time.perf_counter() - t_setup)
    steps, start = 0, time.perf_counter()
    for t in times:
        status = solver.evolve_to_time(solution, t)
        steps += int(status["numsteps"])
        q = solution.state.q
        out.R.append(q[1].copy())
        out.h_tilde.append(q[0].copy())
        out.wall_at.append(time.perf_counter() - start)
        out.steps_at.append(steps)
    return out
