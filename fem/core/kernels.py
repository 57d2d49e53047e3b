"""Compiled-kernel helpers shared by the fused stages of both dimensions: a call of an FFCx kernel
(`tabulate_tensor`) at its address from numba, with every argument an integer address, and the
address of an array or of a cffi function pointer."""
from __future__ import annotations

import cffi
import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

_ffi = cffi.FFI()


@intrinsic
def tabulate(typingctx, address, A, w, c, coords, local, perm):
    """Call the FFCx kernel at `address` on six data addresses (integers, no array views, so no
    reference counting in the loops): tabulate_tensor(A, w, c, coordinate_dofs,
    entity_local_index, quadrature_permutation)."""
    if not all(isinstance(t, types.Integer) and t.signed for t in (address, A, w, c, coords, local, perm)):
        raise numba.core.errors.TypingError("tabulate takes seven signed integer addresses")
    sig = types.void(address, A, w, c, coords, local, perm)

    def codegen(context, builder, signature, args):
        byte_ptr = ir.IntType(8).as_pointer()
        pointers = [builder.inttoptr(v, byte_ptr) for v in args[1:]]
        function = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [byte_ptr] * 6).as_pointer())
        builder.call(function, pointers)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, inline="always")
def address(a):
    return np.int64(a.ctypes.data)


def kernel_address(kernel) -> int:
    """The address of a cffi function pointer, as an integer."""
    return int(_ffi.cast("uintptr_t", kernel))
