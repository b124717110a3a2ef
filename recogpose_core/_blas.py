"""BLAS thread limits for stages whose matrix products are many and small.

The chain's terms (eq 14, 15) are thousands of batched products of a few hundred rows per
video. OpenBLAS splits each one over its thread pool and its threads spin while they wait
for work; on a machine whose cores are busy with other processes the spinning threads are
descheduled and rescheduled in turn, so the same chain cost 5-20 times the CPU of one thread
and varied tenfold between runs (docs/bench/speed.md). One thread computes every product
with the same kernel, element by element, so the results are the same bits.
"""

from __future__ import annotations

import contextlib
import functools

__all__ = ["CHAIN_BLAS_THREADS", "limit_blas_threads"]

CHAIN_BLAS_THREADS: int | None = 1
"""BLAS threads while the chainer runs (None = the BLAS library's default)."""


@functools.lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def limit_blas_threads(n: int | None):
    """Context manager: at most ``n`` BLAS threads inside (``None``: no limit).

    Parameters
    ----------
    n : int or None

    Returns
    -------
    context manager
    """
    if n is None:
        return contextlib.nullcontext()
    return _controller().limit(limits=int(n), user_api="blas")
