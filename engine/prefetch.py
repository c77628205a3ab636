"""A cache prefetch hint for numba kernels (``llvm.prefetch``).

The fused packing step reads the partners of each ball at random places in the centre array. Once the
centres outgrow the cores' caches (some 10^5 balls), the step waits on memory for them; a hint a few
balls ahead lets those loads overlap with the arithmetic. A prefetch never faults, changes nothing the
program can see, and so keeps every result bit for bit.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def prefetch(typingctx, arr, idx):
    """``prefetch(arr, i)``: ask for the cache line of ``arr[i]`` (1-D array, no bounds check), for reading,
    to be kept in all cache levels."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(idx, types.Integer)):
        return None
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]], wraparound=False,
                                       boundscheck=False)
        i32 = ir.IntType(32)
        i8p = ir.IntType(8).as_pointer()  # one declaration for every element type
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        # read (0), keep in every level (3), data cache (1)
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen
