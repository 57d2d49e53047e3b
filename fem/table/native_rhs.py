"""PETSc's TS calls the table's whole stage itself: a compiled C callback, no Python per stage.

A stage of the default scheme on one rank is two compiled calls (`heap_stage`, then the finite volume's
`limited_gradients` and `layer_rates`) reached through petsc4py's Python callback.  On the small
tables of the work-precision ladders that glue (about 85 µs a stage: the callback, the Functions
loaded, the numba dispatch of some sixty arguments) costs more than the kernels.  Here the same
kernels, in the same order on the same arrays, run inside a numba `cfunc` registered with
`TSSetRHSFunction` (fem.core.native_ts), so a run gives the Python path's fields bitwise
(tests/table/test_native_rhs.py).

The callback also keeps the stepper's cache: the step bound of the finite volume comes from the rates
of the accepted state (`TableStepper.rate_bound`), and the next step's first stage, at the same time
and state, reuses them instead of evaluating them again.

numba caches this callback by this file's stamp only: after a change to the kernels it calls (fem.table.scheme,
fem.table.finite_volume, fem.table.vertex_kernels, fem.table.fitted) an old cache of it would keep the old
kernels, so such a change touches this file too (as the reciprocals of the exchange did), or clears
`fem/table/__pycache__`.

Used on one rank, for the finite volume with any of the three Hamiltonians (corrected, hopf-lax, fitted), the
vertex direction and no source or one constant in time (`eligible`); every other case keeps the Python
callback, and `summary.json` says which (`table.rhs`).
"""
from __future__ import annotations

import functools

import numba
import numpy as np

from fem.core import native_ts
from fem.table.finite_volume import layer_rates, limited_gradients
from fem.table.scheme import SaturatedExchange, fitted_heap_stage, heap_stage

# the arrays of a stage, in the order of their slots: (name, kind, ndim); kind f = float64, i = int64, b = bool
ARRAYS = (("X", "f", 2), ("cells_h", "i", 2), ("cells_g", "i", 2), ("h", "f", 1), ("g", "f", 2),
          ("weight_g", "f", 2), ("node", "i", 1), ("areas", "f", 1), ("cells_R", "i", 2), ("R", "f", 1),
          ("H", "f", 1), ("layer", "f", 1), ("Rcell", "f", 1), ("weight", "f", 1), ("fixed", "b", 1),
          ("ero", "f", 1), ("dep", "f", 1), ("exch", "f", 1), ("inv_len", "f", 2), ("inv_orient", "f", 1),
          ("f", "f", 1), ("cells_0", "i", 1), ("src", "f", 1), ("rdof", "i", 1), ("xc", "f", 2), ("nbr", "i", 2),
          ("fmid", "f", 3), ("grad", "f", 2), ("law", "f", 1), ("fcell", "i", 2), ("fvert", "i", 2),
          ("fnormal", "f", 2), ("flength", "f", 1), ("fmid_f", "f", 2), ("ecell", "i", 1), ("evert", "i", 2),
          ("enormal", "f", 2), ("elength", "f", 1), ("emid", "f", 2), ("eside", "i", 1), ("inv_area", "f", 1),
          ("outflow", "f", 1), ("rate", "f", 1), ("cache_x", "f", 1), ("cache_f", "f", 1),
          # the fitted Hamiltonian's (fem.table.fitted; empty with the others)
          ("ptr", "i", 1), ("idx", "i", 1), ("C", "f", 2), ("fit", "f", 2), ("ell", "f", 1), ("on_edge", "b", 1),
          ("fg", "f", 2), ("trust", "f", 1), ("kappa", "f", 1), ("limited", "f", 1))
SLOT = {name: k for k, (name, _, _) in enumerate(ARRAYS)}
DTYPES = {"f": np.float64, "i": np.int64, "b": np.bool_}
# the floats and the integers of a stage
(F_THETA_N, F_V_UH, F_XI_PRIME, F_D_DEPOSIT, F_EPS2, F_DEP_RATE, F_CACHE_T, F_TOP_RATE, F_ALPHA, N_FLOATS) = range(10)
(I_CORRECTED, I_CONTINUOUS, I_SATURATED, I_UNIFORM, I_POSITIVE, I_NH, I_NR, I_NQ, I_OWNED, I_EVALUATIONS,
 I_CACHED, I_FITTED, N_INTS) = range(13)
# the context: the Vec accessors, two out-slots for U's and F's arrays, the floats, the integers, then
# four entries (address and three extents) per array
(C_GET_READ, C_RESTORE_READ, C_GET, C_RESTORE, C_U_ARRAY, C_F_ARRAY, C_FLOATS, C_INTS, C_ARRAYS) = range(9)
C_SIZE = C_ARRAYS + 4 * len(ARRAYS)
C_N_STATE = C_ARRAYS + 4 * SLOT["cache_x"] + 1          # the length of the cached state, U's


def _array_helper(kind: str, ndim: int):
    pointer = {"f": native_ts.f64, "i": native_ts.i64, "b": native_ts.b8}[kind]
    if ndim == 1:
        def view(ctx, k):
            s = C_ARRAYS + 4 * k
            return numba.carray(pointer(ctx[s]), (ctx[s + 1],))
    elif ndim == 2:
        def view(ctx, k):
            s = C_ARRAYS + 4 * k
            return numba.carray(pointer(ctx[s]), (ctx[s + 1], ctx[s + 2]))
    else:
        def view(ctx, k):
            s = C_ARRAYS + 4 * k
            return numba.carray(pointer(ctx[s]), (ctx[s + 1], ctx[s + 2], ctx[s + 3]))
    return numba.njit(inline="always")(view)


_f1, _f2, _f3 = (_array_helper("f", n) for n in (1, 2, 3))
_i1, _i2 = (_array_helper("i", n) for n in (1, 2))
_b1 = _array_helper("b", 1)


@numba.njit(cache=True)
def _stage(u, f, ctx, t):
    """The stage of TableScheme.rates (one rank, the finite volume, the vertex direction, a steady source) on
    u = (h, R, outflow) into f, or the cached rates of the same time and state."""
    floats = numba.carray(native_ts.f64(ctx[C_FLOATS]), (N_FLOATS,))
    ints = numba.carray(native_ts.i64(ctx[C_INTS]), (N_INTS,))
    nh, nR, nq = ints[I_NH], ints[I_NR], ints[I_NQ]
    if ints[I_CACHED]:
        ints[I_CACHED] = 0
        cx, cf = _f1(ctx, 43), _f1(ctx, 44)
        hit = t == floats[F_CACHE_T]
        if hit:
            for i in range(u.shape[0]):
                if u[i] != cx[i]:
                    hit = False
                    break
        if hit:
            f[:] = cf
            return
    h, R = _f1(ctx, 3), _f1(ctx, 9)
    h[:nh] = u[:nh]                                        # TableScheme.load (one rank: no ghosts)
    R[:nR] = u[nh:nh + nR]
    X, cells_h, cells_g, g, weight_g = _f2(ctx, 0), _i2(ctx, 1), _i2(ctx, 2), _f2(ctx, 4), _f2(ctx, 5)
    node, areas, cells_R = _i1(ctx, 6), _f1(ctx, 7), _i2(ctx, 8)
    exch = _f1(ctx, 17)
    if ints[I_FITTED]:                                     # TableScheme._fitted_exchange
        fitted_heap_stage(X, cells_h, cells_g, h, g, weight_g, node, areas, cells_R, R, _f1(ctx, 10), _f1(ctx, 11),
                          _f1(ctx, 12), _f1(ctx, 13), _b1(ctx, 14), floats[F_THETA_N], ints[I_SATURATED] != 0,
                          floats[F_V_UH], floats[F_XI_PRIME], floats[F_D_DEPOSIT], ints[I_UNIFORM] != 0,
                          _f1(ctx, 15), _f1(ctx, 16), f[:nh], exch, _f2(ctx, 18), _f1(ctx, 19), _i1(ctx, 45),
                          _i1(ctx, 46), _f2(ctx, 47), _f2(ctx, 48), _f1(ctx, 49), _b1(ctx, 50), _f2(ctx, 51),
                          _f1(ctx, 52), _f1(ctx, 53), _f1(ctx, 54), floats[F_ALPHA])
    else:
        heap_stage(X, cells_h, cells_g, h, g, weight_g, node, ints[I_CORRECTED] != 0, ints[I_CONTINUOUS] != 0,
                   areas, cells_R, R, _f1(ctx, 10), _f1(ctx, 11), _f1(ctx, 12), _f1(ctx, 13), _b1(ctx, 14),
                   floats[F_THETA_N], ints[I_SATURATED] != 0, floats[F_V_UH], floats[F_XI_PRIME],
                   floats[F_D_DEPOSIT], ints[I_UNIFORM] != 0, _f1(ctx, 15), _f1(ctx, 16), f[:nh], exch, _f2(ctx, 18),
                   _f1(ctx, 19))
    source, cells_0, src = _f1(ctx, 20), _i1(ctx, 21), _f1(ctx, 22)
    for c in range(src.shape[0]):                          # the exchange plus the source
        src[c] = exch[c] + source[cells_0[c]]
    rdof, xc, grad = _i1(ctx, 23), _f2(ctx, 24), _f2(ctx, 27)
    owned = ints[I_OWNED]
    limited_gradients(R, rdof, xc, _i2(ctx, 25), _f3(ctx, 26), owned, grad)
    outflow = _f1(ctx, 41)
    outflow[:] = 0.0
    floats[F_TOP_RATE] = layer_rates(
        R, rdof, xc, grad, g, grad, True, floats[F_EPS2], ints[I_POSITIVE] != 0, _f1(ctx, 28), _i2(ctx, 29),
        _i2(ctx, 30), _f2(ctx, 31), _f1(ctx, 32), _f2(ctx, 33), _i1(ctx, 34), _i2(ctx, 35), _f2(ctx, 36),
        _f1(ctx, 37), _f2(ctx, 38), _i1(ctx, 39), _f1(ctx, 40), owned, src, f[nh:nh + nR], outflow, _f1(ctx, 42),
        floats[F_DEP_RATE])
    for k in range(nq):
        f[nh + nR + k] = outflow[k]
    ints[I_EVALUATIONS] += 1


def _rhs(ts, t, U, F, ctx_address):
    ctx = numba.carray(native_ts.i64(ctx_address), (C_SIZE,))
    slot_u, slot_f = ctx_address + 8 * C_U_ARRAY, ctx_address + 8 * C_F_ARRAY
    err = native_ts.call2(ctx[C_GET_READ], U, slot_u)
    if err:
        return err
    err = native_ts.call2(ctx[C_GET], F, slot_f)
    if err:
        return err
    n = ctx[C_N_STATE]
    _stage(numba.carray(native_ts.f64(ctx[C_U_ARRAY]), (n,)), numba.carray(native_ts.f64(ctx[C_F_ARRAY]), (n,)),
           ctx, t)
    err = native_ts.call2(ctx[C_RESTORE], F, slot_f)
    if err:
        return err
    return native_ts.call2(ctx[C_RESTORE_READ], U, slot_u)


@functools.lru_cache(maxsize=None)
def _callback():
    return numba.cfunc(native_ts.SIGNATURE, cache=True)(_rhs)


def eligible(surf) -> bool:
    """Whether the native stage computes this scheme's rates: one rank, the finite volume (compiled,
    not DOLFINx's reference assembly), the vertex direction, no source or one constant in time (evaluated
    once)."""
    return (surf.comm.size == 1 and surf.fv is not None and surf.rhs_R is None and surf.continuous_direction
            and (surf.source is None or getattr(surf, "source_steady", False)))


class NativeTableRHS:
    """Registers the table's stage as the C right-hand side of a one-rank TS over (h, R, outflow)."""

    def __init__(self, surf, ts, F, n_state: int, nq: int):
        if not eligible(surf):
            raise ValueError("NativeTableRHS: the scheme is not one the native stage computes (see eligible)")
        fv = surf.fv
        if surf.source is not None:                        # constant in time: its values once, as a stage sets them
            surf.f.x.array[surf.cells_0] = surf.source(0.0)
        ex = surf.smodel.model.exchange
        saturated = isinstance(ex, SaturatedExchange)
        arrays = {"X": surf.X, "cells_h": surf.cells_h, "cells_g": surf.cells_g, "h": surf.h.x.array,
                  "g": surf.grad_h.x.array.reshape(-1, 2), "weight_g": surf._weight_g, "node": surf._node_of_vertex,
                  "areas": surf.areas_cell, "cells_R": surf.cells_R, "R": surf.R.x.array, "H": surf._Hf.x.array,
                  "layer": surf._meanf.x.array, "Rcell": surf._Rcell, "weight": surf._weight,
                  "fixed": surf._fixed_mask, "ero": surf._ero, "dep": surf._dep, "exch": surf._exch_cell,
                  "inv_len": surf._inv_len, "inv_orient": surf._inv_orient, "f": surf.f.x.array,
                  "cells_0": surf.cells_0, "src": surf._fv_source, "rdof": fv.rdof, "xc": fv.xc, "nbr": fv.nbr,
                  "fmid": fv.fmid, "grad": fv.grad, "law": fv.law, "fcell": fv.fcell, "fvert": fv.fvert,
                  "fnormal": fv.fnormal, "flength": fv.flength, "fmid_f": fv.fmid_f, "ecell": fv.ecell,
                  "evert": fv.evert, "enormal": fv.enormal, "elength": fv.elength, "emid": fv.emid,
                  "eside": fv.eside, "inv_area": fv.inv_area, "outflow": fv.outflow, "rate": fv.rate,
                  "cache_x": np.zeros(n_state), "cache_f": np.zeros(n_state)}
        empty = {"i": (np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.int64)),
                 "f": (np.zeros(0), np.zeros((0, 0))), "b": (np.zeros(0, dtype=np.bool_), None)}
        fits = surf.fits if surf.fitted else None
        for name, kind, ndim in ARRAYS[SLOT["ptr"]:]:
            arrays[name] = empty[kind][ndim - 1] if fits is None else {
                "ptr": fits.ptr, "idx": fits.idx, "C": fits.C, "fit": fits.fit, "ell": fits.ell,
                "on_edge": fits.on_edge, "fg": fits.g, "trust": fits.trust, "kappa": fits.kappa,
                "limited": surf._limitedf.x.array}[name]
        if len(surf.h.x.array) != surf.nh or len(surf.R.x.array) != surf.nR or len(fv.outflow) < nq:
            raise ValueError("NativeTableRHS: one rank's Functions have no ghosts")
        self.arrays = arrays                               # keeps them alive: the context holds their addresses
        self.ctx = np.zeros(C_SIZE, dtype=np.int64)
        for k, (name, kind, ndim) in enumerate(ARRAYS):
            a = arrays[name]
            if a.dtype != DTYPES[kind] or a.ndim != ndim or not a.flags.c_contiguous:
                raise TypeError(f"NativeTableRHS: {name} is {a.dtype} {a.shape}, not a contiguous {ndim}-d "
                                f"{np.dtype(DTYPES[kind])} array")
            s = C_ARRAYS + 4 * k
            self.ctx[s] = a.ctypes.data
            self.ctx[s + 1: s + 1 + ndim] = a.shape
        self.floats = np.zeros(N_FLOATS)
        self.floats[[F_THETA_N, F_V_UH, F_XI_PRIME, F_D_DEPOSIT, F_EPS2, F_DEP_RATE]] = (
            surf.smodel.theta_n, ex.v_uh, 0.0 if saturated else ex.xi_prime, surf.d_deposit, fv.eps2, fv.dep_rate)
        if fits is not None:
            self.floats[F_ALPHA] = fits.alpha
        self.ints = np.zeros(N_INTS, dtype=np.int64)
        self.ints[[I_CORRECTED, I_CONTINUOUS, I_SATURATED, I_UNIFORM, I_POSITIVE, I_NH, I_NR, I_NQ, I_OWNED,
                   I_FITTED]] = (surf.corrected, True, saturated, surf._uniform_erosion, fv.positive, surf.nh,
                                 surf.nR, nq, fv.owned, fits is not None)
        self.ctx[C_FLOATS], self.ctx[C_INTS] = self.floats.ctypes.data, self.ints.ctypes.data
        self.ctx[[C_GET_READ, C_RESTORE_READ, C_GET, C_RESTORE]] = native_ts.accessor_addresses()
        self.fv = fv
        self.callback = _callback()
        native_ts.register_rhs(ts, F, self.callback, self.ctx)

    def evaluate(self, t: float, X, F) -> None:
        """F ← the rates at (t, X) now (the step bound's evaluation), kept for the next stage at (t, X)."""
        self.ints[I_CACHED] = 0
        err = self.callback.ctypes(0, float(t), X.handle, F.handle, self.ctx.ctypes.data)
        if err:
            raise RuntimeError(f"the table's native stage failed with PETSc error {err}")
        self.fv.top_rate = float(self.floats[F_TOP_RATE])
        self.arrays["cache_x"][:] = X.getArray(readonly=True)
        self.arrays["cache_f"][:] = F.getArray(readonly=True)
        self.floats[F_CACHE_T] = float(t)
        self.ints[I_CACHED] = 1

    @property
    def evaluations(self) -> int:
        """The stages evaluated (not taken from the cache) since the start."""
        return int(self.ints[I_EVALUATIONS])
