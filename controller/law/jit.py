"""How the law is compiled: Numba's ``njit``, cached on disk in a directory of the law's own.

Numba keys a function's cache on its own file only, so a tick cached before a change to a function
it calls in another module (a limit in ``limits.py``, say) would go on running the old code, and a
stop code renumbered in the registry (:mod:`contract.stop_codes`, whose numbers the law freezes)
would go on latching the old number. So the law is cached under a directory named after a digest of
every module of the law and of the registry: any change to them compiles the law afresh.

Numba reads its cache directory when a function is decorated; :func:`jit` sets it for the law's
functions alone and puts the process's setting back, so other compiled code (the emulator's hand
and plant) caches where Numba would have put it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable, TypeVar

import numba

import contract.stop_codes

F = TypeVar("F", bound=Callable)

_NJIT = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


def cache_dir() -> str:
    """Where Numba caches the law: ``law-<digest>`` under ``NUMBA_CACHE_DIR`` if set, else this
    package's ``__pycache__``, else (an install that cannot be written to) ``~/.cache/cotrans/numba``."""
    here = Path(__file__).resolve().parent
    sources = [*sorted(here.glob("*.py")), Path(contract.stop_codes.__file__).resolve()]
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()[:16]
    base = os.environ.get("NUMBA_CACHE_DIR", "")
    if not base:
        pycache = here / "__pycache__"
        try:
            pycache.mkdir(exist_ok=True)
        except OSError:
            pass
        writable = pycache.is_dir() and os.access(pycache, os.W_OK)
        base = str(pycache) if writable else str(Path.home() / ".cache" / "cotrans" / "numba")
    return os.path.join(base, f"law-{digest}")


_CACHE_DIR = cache_dir()


def jit(fn: F) -> F:
    """``fn`` compiled as every function of the law is: cached under :func:`cache_dir`, without the
    GIL, IEEE arithmetic (no fast-math), NumPy's error model."""
    process_setting = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = _CACHE_DIR
    try:
        return _NJIT(fn)
    finally:
        numba.config.CACHE_DIR = process_setting
