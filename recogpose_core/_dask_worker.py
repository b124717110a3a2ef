"""Dask preload module of the LocalCluster workers that :class:`~recogpose_core._executor.DaskExecutor`
starts: each worker process exits with the command that started it (:func:`die_with_parent`)."""

from __future__ import annotations

import os

from ._executor import die_with_parent


def dask_setup(worker) -> None:
    """Called by Dask in the worker process as it starts (``preload``)."""
    die_with_parent(os.getppid())
