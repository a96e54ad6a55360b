"""Process-level CPU runtime settings that the command line applies before any work.

glibc's malloc serves every allocation above its mmap threshold (128 KiB, rising only as far
as the largest block freed so far) with a fresh mmap, and gives freed memory at the top of
the heap back to the kernel. A training step allocates and frees thousands of tensors of
0.1–10 MB (gathered rows, BEV maps, gradients), and each fresh mapping is page-faulted in anew
(the cost PyTorch's CPU tuning guides avoid with jemalloc or tcmalloc). Keeping freed memory
mapped removes that; how much it buys is not settled: one in-process comparison of the small
preset's sparse encoder saw 15–20 %, the committed benchmarks (`results/speed/`) see nothing
above this machine's noise. The cost is that a process keeps its peak heap until it exits.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest allowed value on 64-bit
TRIM_THRESHOLD = 1 << 30
TOP_PAD = 64 << 20


def tune_allocator() -> bool:
    """Keep freed blocks up to 32 MiB in the heap and the heap's top mapped; True if applied
    (glibc on Linux), False elsewhere (a no-op: other allocators keep their own policy)."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others have no mallopt
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    ok = mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
    ok = mallopt(_M_TOP_PAD, TOP_PAD) == 1 and ok
    return ok
