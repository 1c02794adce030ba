"""Memory hints for the compiled loops (numba has no prefetch of its own)."""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


@intrinsic
def prefetch_write(typingctx, arr, idx):
    """Hint (no effect on results): the cache line holding ``arr[idx]`` (1-D array) is
    about to be written, so fetch it for ownership now (LLVM's ``llvm.prefetch``)."""
    if not isinstance(arr, types.Array) or arr.ndim != 1 or not isinstance(idx, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]])
        i8p = builder.bitcast(ptr, ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p.type, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        builder.call(fn, [i8p, i32(1), i32(3), i32(1)])  # write, keep in all caches, data
        return context.get_dummy_value()

    return types.void(arr, idx), codegen


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's ``llvm.fma.f64``): explicit, so the same in every
    build, unlike contractions that fastmath leaves to the compiler [float64]."""
    if not all(isinstance(x, types.Float) for x in (a, b, c)):
        return None

    def codegen(context, builder, sig, args):
        f64 = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module,
                                            ir.FunctionType(f64, [f64, f64, f64]),
                                            "llvm.fma.f64")
        return builder.call(fn, [builder.fpext(x, f64) if x.type != f64 else x
                                 for x in args])

    return types.float64(types.float64, types.float64, types.float64), codegen
