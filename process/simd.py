"""Explicit 4-lane vector arithmetic for numba kernels (LLVM vector IR, ``numba.extending.intrinsic``).

LLVM does not vectorise the 4-channel cubic of the pressure stage by itself (its loads are
rows of int16 codes, its results go to four channel rows), so :func:`cubic_row4` spells
the vector code out. Per lane it does exactly the IEEE operations of the scalar
expression it replaces, in the same order (no fused multiply-add, no reassociation):
the results are bit-identical to the scalar code, which the tests check.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

__all__ = ["cubic_row4"]

_I32 = ir.IntType(32)
_F64x4 = ir.VectorType(ir.DoubleType(), 4)


def _splat(builder, x):
    vec = ir.Constant(_F64x4, ir.Undefined)
    for i in range(4):
        vec = builder.insert_element(vec, x, ir.Constant(_I32, i))
    return vec


def _tuple_to_vec(builder, tup):
    vec = ir.Constant(_F64x4, ir.Undefined)
    for i in range(4):
        vec = builder.insert_element(vec, builder.extract_value(tup, i), ir.Constant(_I32, i))
    return vec


def _load_row(builder, data, index, dtype):
    """Row ``index`` (4 elements) of a C-contiguous (n, 4) array as <4 x double>."""
    if isinstance(dtype, types.Integer):
        elem = ir.IntType(dtype.bitwidth)
    elif dtype == types.float32:
        elem = ir.FloatType()
    else:
        elem = ir.DoubleType()
    ptr = builder.bitcast(builder.gep(data, [index]), ir.VectorType(elem, 4).as_pointer())
    row = builder.load(ptr, align=max(dtype.bitwidth // 8, 1))
    if isinstance(dtype, types.Integer):
        return builder.sitofp(row, _F64x4) if dtype.signed else builder.uitofp(row, _F64x4)
    return builder.fpext(row, _F64x4) if dtype == types.float32 else row


@intrinsic
def cubic_row4(typingctx: Any, codes: Any, k: Any, w0: Any, w1: Any, w2: Any, w3: Any, scale: Any,
               offset: Any) -> Any:  # numba types at compile time
    """``((w0 c[k-1] + w1 c[k]) + w2 c[k+1] + w3 c[k+2]) * scale + offset`` for the 4 columns
    of the C-contiguous (n, 4) numeric array ``c`` at once, as a 4-tuple of float64.

    ``k`` (an integer, the caller guarantees ``1 <= k <= n - 3``) is not bounds-checked;
    ``scale`` and ``offset`` are 4-tuples of float64.
    """
    quad = types.UniTuple(types.float64, 4)
    if not (isinstance(codes, types.Array) and codes.ndim == 2 and codes.layout == "C"
            and isinstance(codes.dtype, (types.Integer, types.Float)) and isinstance(k, types.Integer)
            and scale == quad and offset == quad):
        return None
    sig = quad(codes, k, w0, w1, w2, w3, scale, offset)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        c_val, k_val, *weights, scale_val, offset_val = args
        data = context.make_array(signature.args[0])(context, builder, c_val).data
        k64 = context.cast(builder, k_val, signature.args[1], types.int64)
        base = builder.mul(k64, ir.Constant(ir.IntType(64), 4))
        acc = None
        for r, (w, w_ty) in enumerate(zip(weights, signature.args[2:6])):
            w = context.cast(builder, w, w_ty, types.float64)
            index = builder.add(base, ir.Constant(ir.IntType(64), 4 * (r - 1)))
            term = builder.fmul(_splat(builder, w), _load_row(builder, data, index, signature.args[0].dtype))
            acc = term if acc is None else builder.fadd(acc, term)
        acc = builder.fadd(builder.fmul(acc, _tuple_to_vec(builder, scale_val)), _tuple_to_vec(builder, offset_val))
        res = context.get_constant_undef(signature.return_type)
        for i in range(4):
            res = builder.insert_value(res, builder.extract_element(acc, ir.Constant(_I32, i)), i)
        return res

    return sig, codegen
