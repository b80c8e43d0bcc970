"""Process-level memory settings the console applies at start-up (not a library side effect)."""

from __future__ import annotations

import ctypes
import ctypes.util

M_ARENA_MAX = -8  # glibc <malloc.h>
CONSOLE_MALLOC_ARENAS = 2


def _libc() -> ctypes.CDLL | None:
    """glibc (or the platform's C library), or None where there is none to load."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def limit_malloc_arenas(arenas: int = CONSOLE_MALLOC_ARENAS) -> bool:
    """Cap glibc's malloc arenas (as MALLOC_ARENA_MAX does); True if applied.

    The console's threads (sim thread, GUI workers, viser's pool) each grow a malloc arena of their
    own, and large short-lived arrays (frames, clouds) left the process's memory stepping up with
    every new scene (``benchmarks.session_soak`` measures it); with two arenas it levels off. Call it
    before threads start. A no-op off glibc.
    """
    libc = _libc()
    try:
        return libc is not None and bool(libc.mallopt(M_ARENA_MAX, int(arenas)))
    except AttributeError:
        return False


def release_free_memory() -> bool:
    """Hand freed heap pages back to the OS (glibc ``malloc_trim``); True if any were released.

    Called after each long command (new scene, execute): frames, clouds and physics buffers of the
    finished step are freed by then, but glibc keeps their pages mapped, so the resident size only
    ever climbs. A no-op off glibc.
    """
    libc = _libc()
    try:
        return libc is not None and bool(libc.malloc_trim(0))
    except AttributeError:
        return False


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")
    ]


def heap_in_use_mb() -> float | None:
    """MB that glibc's malloc has handed out and not had back (``mallinfo2``: arena blocks in use plus
    mmapped blocks), or None off glibc. Beside the resident size it tells a leak (this grows) from
    memory freed but kept by the allocator (it does not)."""
    libc = _libc()
    try:
        fn = libc.mallinfo2 if libc is not None else None
    except AttributeError:
        return None
    if fn is None:
        return None
    fn.restype = _MallInfo2
    info = fn()
    return (info.uordblks + info.hblkhd) / 2**20
