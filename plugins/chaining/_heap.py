"""Keep the C heap's freed memory in the process (glibc ``mallopt``), so the chain's large numpy
temporaries do not page-fault afresh on every frame.

The chain's terms make several (K, K, P, 3) and (K, K, K) arrays per frame (1-3 MB each at
K ~ 80). glibc serves such blocks with ``mmap`` (or returns freed heap memory above
``M_TRIM_THRESHOLD`` to the system), so each new block is first touched page by page, and the
kernel's zeroing of those pages cost about half of the pair rotations' time in the replay
(docs/bench/chain_speed.md). With blocks up to 32 MB taken from the heap and freed memory kept
up to ``keep_mb``, the same pages are used again. Results are the same bits; the process's RSS
stays at its peak instead of shrinking after it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["keep_freed_heap"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: glibc's largest M_MMAP_THRESHOLD on 64-bit systems (HEAP_MAX_SIZE / 2)
_MMAP_MAX = 32 << 20


@functools.lru_cache(maxsize=None)
def keep_freed_heap(keep_mb: int) -> bool:
    """Serve blocks up to 32 MB from the heap and keep up to ``keep_mb`` MB of freed heap memory
    (process-wide, once per value). Returns whether glibc took both settings (False elsewhere).

    Parameters
    ----------
    keep_mb : int
        Megabytes of freed memory the heap keeps (``M_TRIM_THRESHOLD``); > 0.
    """
    if keep_mb <= 0:
        raise ValueError(f"keep_mb must be positive, got {keep_mb}")
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):  # not glibc: nothing to set
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, min(_MMAP_MAX, keep_mb << 20)) == 1
    return mallopt(_M_TRIM_THRESHOLD, keep_mb << 20) == 1 and ok
