"""Row blocks for scoring and preparing very large libraries in bounded memory."""

from __future__ import annotations

from typing import Iterator

__all__ = ["BLOCK_ROWS", "CACHE_ROWS", "row_blocks"]

BLOCK_ROWS: int = 1 << 18
"""Library rows processed at once (262,144): temporaries stay at a few hundred MB whatever the
library size, and a 60,000-entry library is one block (no overhead at the paper's size)."""

CACHE_ROWS: int = 2048
"""Library rows a distance kernel handles at once (about 0.5 MB of 64-sample descriptors): its
temporaries stay in the CPU cache instead of streaming (E, n) arrays through memory."""


def row_blocks(n_rows: int, *, block: int | None = None) -> Iterator[slice]:
    """Consecutive slices ``[i, i + block)`` covering ``range(n_rows)``.

    Parameters
    ----------
    n_rows : int
        Rows to cover (>= 0); no slice for 0.
    block : int, optional, keyword-only
        Rows per slice (>= 1); default :data:`BLOCK_ROWS`, read at call time.
    """
    block = BLOCK_ROWS if block is None else int(block)
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    for i in range(0, int(n_rows), block):
        yield slice(i, min(i + block, int(n_rows)))
