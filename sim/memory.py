"""Handing freed heap back to the operating system between the big allocations of an
episode (a scene build, the ground textures), so that a worker's resident set is what
it uses, not what it once used."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """The C library, loaded once per process (None where it cannot be)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def release_freed_memory() -> None:
    """Hands the heap freed so far back to the OS (glibc's ``malloc_trim``; elsewhere a
    no-op).

    A scene build's compile leaves some 200 MB of freed temporaries, and making the two
    2048² ground textures about 150 MB more. glibc keeps freed heap for reuse, so without
    this a worker holds them on top of what the episode then allocates: a learned
    worker's peak was 1.26-1.30 GiB with a trim after each episode alone, 1.10 GiB with
    one after the build and the textures as well (``bench/bench_memory.py``,
    BENCHMARKS.md). A trim costs 5-20 ms here.
    """
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is not None:
        trim(0)
