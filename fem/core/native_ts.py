"""PETSc's TS calling a compiled right-hand side: the pieces both wings' native stages share.

A numba `cfunc` with PETSc's signature

    PetscErrorCode rhs(TS ts, PetscReal t, Vec U, Vec F, void *ctx)

is registered with `TSSetRHSFunction` through ctypes (petsc4py only takes Python callables).  It reaches
U's and F's arrays through `VecGetArrayRead`/`VecGetArray`, whose addresses it finds in its `ctx`, an
int64 array of addresses and sizes.  Here: libpetsc as petsc4py loaded it, the call of a C function
at an address (`call2`), typed pointers from integer addresses, and the registration.
"""
from __future__ import annotations

import ctypes
import functools

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

SIGNATURE = types.int32(types.int64, types.float64, types.int64, types.int64, types.int64)
VEC_ACCESSORS = ("VecGetArrayRead", "VecRestoreArrayRead", "VecGetArray", "VecRestoreArray")


@intrinsic
def call2(typingctx, function, a, b):
    """int32 function(void *a, void *b) at an integer address."""
    sig = types.int32(function, a, b)

    def codegen(context, builder, signature, args):
        byte_ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [byte_ptr, byte_ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], byte_ptr), builder.inttoptr(args[2], byte_ptr)])

    return sig, codegen


def _pointer_intrinsic(dtype):
    @intrinsic
    def pointer(typingctx, address):
        sig = types.CPointer(dtype)(address)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return pointer


f64 = _pointer_intrinsic(types.float64)
i32 = _pointer_intrinsic(types.int32)
i64 = _pointer_intrinsic(types.int64)
b8 = _pointer_intrinsic(types.boolean)


@functools.lru_cache(maxsize=None)
def petsc():
    """libpetsc as loaded by petsc4py (found in this process's memory map)."""
    from petsc4py import PETSc  # noqa: F401  (loads the library)

    with open("/proc/self/maps") as fh:
        paths = sorted({line.split()[-1] for line in fh if "/libpetsc" in line and ".so" in line.split()[-1]})
    if not paths:
        raise RuntimeError("fem.core.native_ts: libpetsc is not loaded in this process")
    lib = ctypes.CDLL(paths[0])
    lib.TSSetRHSFunction.argtypes = [ctypes.c_void_p] * 4
    lib.TSSetRHSFunction.restype = ctypes.c_int
    return lib


def accessor_addresses() -> list[int]:
    """The addresses of VecGetArrayRead, VecRestoreArrayRead, VecGetArray and VecRestoreArray."""
    lib = petsc()
    return [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in VEC_ACCESSORS]


def register_rhs(ts, F, callback, ctx: np.ndarray) -> None:
    """TSSetRHSFunction(ts, F, callback, ctx): TS calls the compiled `callback` for every stage."""
    err = petsc().TSSetRHSFunction(ts.handle, F.handle, callback.address, ctx.ctypes.data)
    if err:
        raise RuntimeError(f"TSSetRHSFunction failed with PETSc error {err}")
