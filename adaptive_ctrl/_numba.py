"""How the package compiles with numba: cached on disk where it can be, in memory where not."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit

__all__ = ["jit", "jit_inlined"]


def _compile(function: Callable[..., Any], **options: Any) -> Any:
    """Compile with numba, cached on disk; without a writable cache folder, in memory only.

    numba caches next to the source when it can write there, else in the user's cache folder
    (``NUMBA_CACHE_DIR`` overrides both); on a read-only install with neither, every process
    compiles once. No fastmath: the compiled code must agree with its numpy oracle to rounding.
    """
    try:
        return njit(cache=True, nogil=True, error_model="numpy", **options)(function)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(cache=False, nogil=True, error_model="numpy", **options)(function)


def jit(function: Callable[..., Any]) -> Any:
    """A compiled function (see :func:`_compile`)."""
    return _compile(function)


def jit_inlined(function: Callable[..., Any]) -> Any:
    """A compiled function inlined where it is called (the views it returns stay local)."""
    return _compile(function, inline="always")
