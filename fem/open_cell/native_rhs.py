"""PETSc's TS calls the fused stage itself: a compiled C callback, no Python per stage.

With `fem.open_cell.fused_stage` a Runge–Kutta stage is one compiled call, but it is still reached
through petsc4py's Python callback: about 4 µs per stage on this machine, more than the
stage itself on a mesh of 25 DG-P1 cells.  Here the right-hand side is a numba `cfunc`
with PETSc's signature

    PetscErrorCode rhs(TS ts, PetscReal t, Vec U, Vec F, void *ctx),

registered with `TSSetRHSFunction` through ctypes (fem.core.native_ts).  It takes U's and F's arrays with
`VecGetArrayRead`/`VecGetArray`, runs the fused stage on them and returns them; `ctx`
is an int64 array of the addresses of the stage's packed arrays.  TS still drives the
steps, and the post-step control (once per step) stays in Python.

Serial only: in parallel a stage must first scatter the ghost values (DOLFINx, Python),
and there the large meshes make the callback's cost negligible anyway.
"""
from __future__ import annotations

import ctypes
import functools

import numba
import numpy as np

from fem.core import native_ts
from fem.open_cell import fused_stage as fused

# the context: addresses and sizes of the fused stage's arrays, the PETSc Vec accessors,
# two out-slots for array addresses, and the largest rate of R seen since the last read
(_INTS, _NINTS, _FLOATS, _NFLOATS, _META, _WORK, _NWORK, _IWORK, _NU, _GET_READ, _RESTORE_READ,
 _GET, _RESTORE, _U_ARRAY, _F_ARRAY, _RATE, _SIZE) = range(17)


_call2, _f64, _i32, _i64 = native_ts.call2, native_ts.f64, native_ts.i32, native_ts.i64


@numba.njit(cache=True, inline="always")
def _body(U, F, ctx_address, block):
    ctx = numba.carray(_i64(ctx_address), (_SIZE,))
    slot_u = ctx_address + 8 * _U_ARRAY
    slot_f = ctx_address + 8 * _F_ARRAY
    err = _call2(ctx[_GET_READ], U, slot_u)
    if err:
        return err
    err = _call2(ctx[_GET], F, slot_f)
    if err:
        return err
    n = ctx[_NU]
    u = numba.carray(_f64(ctx[_U_ARRAY]), (n,))
    f = numba.carray(_f64(ctx[_F_ARRAY]), (n,))
    ints = numba.carray(_i32(ctx[_INTS]), (ctx[_NINTS],))
    floats = numba.carray(_f64(ctx[_FLOATS]), (ctx[_NFLOATS],))
    meta = numba.carray(_i64(ctx[_META]), (10,))
    work = numba.carray(_f64(ctx[_WORK]), (ctx[_NWORK],))
    iwork = numba.carray(_i32(ctx[_IWORK]), (4,))
    rate = fused._packed_stage(u, f, ints, floats, meta, block, work, iwork)
    stored = numba.carray(_f64(ctx_address + 8 * _RATE), (1,))
    if rate > stored[0]:
        stored[0] = rate
    err = _call2(ctx[_RESTORE], F, slot_f)
    if err:
        return err
    return _call2(ctx[_RESTORE_READ], U, slot_u)


# one callback per number of dofs per cell (2k for DG-Pk), so that it is a compile-time constant
def _rhs_p0(ts, t, U, F, ctx):
    return _body(U, F, ctx, (0, 0))


def _rhs_p1(ts, t, U, F, ctx):
    return _body(U, F, ctx, (0, 0, 0, 0))


def _rhs_p2(ts, t, U, F, ctx):
    return _body(U, F, ctx, (0, 0, 0, 0, 0, 0))


@functools.lru_cache(maxsize=None)
def _callback(dofs_per_cell: int):
    python = {2: _rhs_p0, 4: _rhs_p1, 6: _rhs_p2}[dofs_per_cell]
    return numba.cfunc(native_ts.SIGNATURE, cache=True)(python)


def set_ssp(ts, kind: str, stages: int) -> None:
    """TSSSPSetType and TSSSPSetNumStages (petsc4py has neither): the same choice as the options
    -ts_ssp_type and -ts_ssp_nstages, without a TSSetFromOptions per TS."""
    from petsc4py import PETSc

    lib = native_ts.petsc()
    integer = ctypes.c_int64 if np.dtype(PETSc.IntType).itemsize == 8 else ctypes.c_int32
    err = lib.TSSSPSetType(ctypes.c_void_p(ts.handle), ctypes.c_char_p(kind.encode()))
    if kind in ("rks2", "rks3"):                 # rk104 has its fixed ten stages
        err = err or lib.TSSSPSetNumStages(ctypes.c_void_p(ts.handle), integer(stages))
    if err:
        raise RuntimeError(f"TSSSPSetType/TSSSPSetNumStages failed with PETSc error {err}")


class NativeRHS:
    """Registers a `fused.FusedRHS` as the C right-hand side of a (serial) TS."""

    def __init__(self, stage: fused.FusedRHS, ts, F, n_local: int):
        self.stage = stage                        # keeps the arrays alive
        self.ctx = np.zeros(_SIZE, dtype=np.int64)
        for slot, a in ((_INTS, stage.ints), (_FLOATS, stage.floats), (_META, stage.meta), (_WORK, stage.work),
                        (_IWORK, stage.iwork)):
            self.ctx[slot] = a.ctypes.data
        self.ctx[_NINTS], self.ctx[_NFLOATS], self.ctx[_NWORK] = len(stage.ints), len(stage.floats), len(stage.work)
        self.ctx[_NU] = n_local
        self.ctx[[_GET_READ, _RESTORE_READ, _GET, _RESTORE]] = native_ts.accessor_addresses()
        self.rate_view = self.ctx[_RATE:_RATE + 1].view(np.float64)
        self.rate_view[0] = -np.inf
        self.callback = _callback(len(stage.block))
        native_ts.register_rhs(ts, F, self.callback, self.ctx)

    def take_rate(self) -> float:
        """The largest ∂R/∂t of the stages since the last call (−inf if none)."""
        rate = float(self.rate_view[0])
        self.rate_view[0] = -np.inf
        return rate
