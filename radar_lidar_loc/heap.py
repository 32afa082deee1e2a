"""Keep freed large buffers in the process heap instead of returning them to the OS.

Per scan the matcher allocates and frees a few buffers of 2-10 MB (the rotated radar embeddings,
their spectra, the U-Net's activations). glibc serves blocks above its mmap threshold with fresh
`mmap`s and unmaps them on free, so every scan page-faults ~30 MB of new zeroed pages: on the 2-core
machine that was half of the per-scan time (docs/performance.md, "Allocator"). Raising the mmap
threshold and the trim threshold keeps those blocks in the heap for the next scan; resident memory
then stays at the per-scan peak instead of oscillating around it.

Every node process (`ros.node_main.run_node`) and every process that runs the networks
(`nn.weights.set_threads`) does this. It replaced the nodes' earlier opposite setting (a 1 MB mmap
threshold, against a 6.7 % creep of the global localizer's resident memory in a 30 minute soak
under glibc's dynamic threshold): with both thresholds fixed the same buffers are reused every
scan; the 30 minute soak of 2026-12-22 (`make soak`) measured +1.3 / +0.0 / +3.0 % resident memory
(map_server / global_localizer / tracker) after warm-up, within its limit (docs/performance.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

# mallopt parameters (glibc malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc's upper bound for the mmap threshold on 64-bit (4 * 1024 * 1024 * sizeof(long)).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024

_done = False


def keep_freed_memory() -> bool:
    """Tune glibc's malloc as the module docstring says (once per process; env RLL_KEEP_HEAP=0
    turns it off, e.g. to measure the difference). True when the settings took effect; False on
    a C library without `mallopt` (not glibc), where nothing changes."""
    global _done
    if _done:
        return True
    if os.environ.get("RLL_KEEP_HEAP", "1") == "0":
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD,
                                                                               TRIM_THRESHOLD_BYTES))
    _done = ok
    return ok
