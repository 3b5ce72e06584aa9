"""The numba options every compiled kernel of the product uses, in one place.

nopython, cached on disk next to the kernel's source (`make setup` fills the cache once per change), numpy's
error model (a division by zero gives inf or NaN, as the numpy references do under `np.errstate`, instead of
raising) and no fast-math (the kernels must agree with the references to the last bit).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

_JIT: dict[str, Any] = {"cache": True, "error_model": "numpy", "fastmath": False}
_F = TypeVar("_F", bound=Callable[..., Any])


def kernel(fn: _F) -> _F:
    """`numba.njit` with the product's options, typed for mypy."""
    return cast(_F, njit(**_JIT)(fn))


def parallel_kernel(fn: _F) -> _F:
    """`kernel` whose `numba.prange` loops run on numba's thread pool."""
    return cast(_F, njit(parallel=True, **_JIT)(fn))
