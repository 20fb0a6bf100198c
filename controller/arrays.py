"""Element-wise primitives that accept one float or a numpy array and give the same bits for
either. Each law, the encoder model, the estimator, the quantiser, the supervisor and the
metrics are written once over these, so the run of one rig (floats, fast in plain Python) and
the batched run of many (arrays) are the same code: tests/test_batch.py asserts their outputs
are equal with ``==``.

numpy's ``exp``, ``cos`` and ``sin`` are used for both (``math.exp`` differs from ``np.exp``
in the last bit for about 5 % of arguments), returned as a float for a scalar so that the rest of a
scalar run stays in fast Python floats; ``where``, ``clip``, ``maximum``, ``sign`` and ``rint``
pick plain Python for a scalar, which is exact, and numpy for an array.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def exp(v: Any) -> Any:
    """e**v with numpy's exp; a float for a scalar (the same bits as an array's element)."""
    return np.exp(v) if isinstance(v, np.ndarray) else float(np.exp(v))


def cos(v: Any) -> Any:
    """cos v with numpy's cos; a float for a scalar (the same bits as an array's element)."""
    return np.cos(v) if isinstance(v, np.ndarray) else float(np.cos(v))


def sin(v: Any) -> Any:
    """sin v with numpy's sin; a float for a scalar (the same bits as an array's element)."""
    return np.sin(v) if isinstance(v, np.ndarray) else float(np.sin(v))


def where(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` holds, else ``b`` (np.where for an array condition)."""
    if isinstance(cond, np.ndarray):
        return np.where(cond, a, b)
    return a if cond else b


def clip(v: Any, lo: float, hi: float) -> Any:
    """``v`` limited to [lo, hi]."""
    if isinstance(v, np.ndarray):
        return np.clip(v, lo, hi)
    return max(lo, min(hi, v))


def maximum(a: Any, b: Any) -> Any:
    """The larger of ``a`` and ``b``, element by element."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.maximum(a, b)
    return max(a, b)


def sign(v: Any) -> Any:
    """+1, -1 or 0 (sgn(0) = 0, as MATLAB's sign() that the paper used)."""
    if isinstance(v, np.ndarray):
        return np.sign(v)
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def rint(v: Any) -> Any:
    """Round half to even: an int for a scalar, a float array for an array (the same values)."""
    if isinstance(v, np.ndarray):
        return np.rint(v)
    return round(v)


def any_true(v: Any) -> bool:
    """True if any element holds."""
    return bool(v.any()) if isinstance(v, np.ndarray) else bool(v)


def all_true(v: Any) -> bool:
    """True if every element holds."""
    return bool(v.all()) if isinstance(v, np.ndarray) else bool(v)


def all_finite(v: Any) -> bool:
    """True if no element is NaN or infinite."""
    if isinstance(v, np.ndarray):
        return bool(np.isfinite(v).all())
    return math.isfinite(v)
