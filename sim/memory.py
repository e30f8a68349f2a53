"""Handing freed heap back to the operating system between episodes, so that a worker's
resident set is what it uses, not what it once used."""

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
    no-op). The runner calls it after each episode, once the episode's world is let go.

    A scene build's compile leaves some 200 MB of freed temporaries, and making the two
    2048² ground textures about 150 MB more. glibc keeps freed heap for reuse, so without
    this a worker of a long run holds some 300 MB more than it uses between episodes.
    Trimming after the build and after the textures as well lowered a learned worker's
    peak by some 60-100 MiB more, but cost about 0.2 s per learned episode (the next
    allocations fault their pages in again): not done (``bench/bench_memory.py``,
    BENCHMARKS.md). A trim itself takes 5-20 ms.
    """
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is not None:
        trim(0)
