"""The memory settings of a ``vpr-mcap`` process: the C heap's and the garbage collector's, set for a batch job.

Three costs that are no part of the work, measured in one ``annotate`` run (24 frames, 16 pairs at 640x480,
about 18 s on this project's 2-core machine; docs/benchmarks.md):

- glibc's malloc serves a block above its mmap threshold (dynamic, at most 32 MiB) with a fresh ``mmap`` and
  unmaps it when freed, hands the heap's free top back above its trim threshold, and gives each thread an
  arena of its own whose heaps hold no block above 64 MiB. A frame allocates and frees tens of tensors of
  10-300 MB, so each frame's come back as new pages that the kernel faults in and zeroes on first touch: about
  a million page faults, 1.6-1.8 s of system time, in that run; 216 000 faults a frame and a fifth of
  SuperPoint's time at 1280x960 in a worker thread. :func:`keep_freed_memory` keeps them: one arena for every
  thread (the workers' blocks then obey the same thresholds), blocks up to 1 GiB from the heap, and up to
  1 GiB of freed memory kept at its top (the resident size stays near the run's peak instead of falling back
  between frames).
- Python's full collections walk every object alive; importing torch and scipy makes some 250 000 of them, and
  four full collections during those imports cost about 0.25 s, collecting nothing.
  :func:`fewer_full_collections` runs one after 100 younger collections instead of 10.
- At exit the interpreter collects once more over everything left; :func:`skip_exit_collections` moves it all
  out of the collector's reach first (the exit frees the memory anyway).

The CLI's entry point and its pool workers call these; the library itself changes no process setting.
"""

from __future__ import annotations

import ctypes
import functools
import gc

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8  # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD = 1 << 30  # blocks up to 1 GiB from the heap (SuperPoint's 64-channel 1280x960 maps: 315 MB)
TRIM_THRESHOLD = 1 << 30  # the heap keeps up to 1 GiB of freed memory at its top (a frame's worth at 1280x960)
ARENAS = 1  # one arena for all threads: torch allocates few, large blocks (Python's small objects use pymalloc)
FULL_COLLECTION_EVERY = 100  # younger (generation 1) collections between two full ones; Python's default is 10


@functools.cache
def keep_freed_memory() -> bool:
    """Ask the C library's malloc to keep large freed blocks for reuse (once per process, before the worker
    threads start: a thread's arena is chosen at its first allocation); False where it has no ``mallopt`` (not
    glibc: macOS, musl, Windows) or refuses."""
    try:  # the C library already loaded into this process (ctypes.util.find_library would run ldconfig)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no such symbol; TypeError: Windows takes no None
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settings = ((M_ARENA_MAX, ARENAS), (M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return all([bool(mallopt(parameter, value)) for parameter, value in settings])  # every one set, then checked


def fewer_full_collections() -> None:
    """Full garbage collections a tenth as often (young objects are collected as before)."""
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, FULL_COLLECTION_EVERY)


def skip_exit_collections() -> None:
    """Leave every object alive now out of the collections the interpreter runs at exit: call it last."""
    gc.freeze()


def tune_for_batch_job() -> None:
    """The settings of a process that runs one command and exits (the CLI's, a pool worker's)."""
    keep_freed_memory()
    fewer_full_collections()
