"""Fixtures shared by the test packages."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def dask_cluster(tmp_path_factory):
    """A standalone Dask cluster, the way a multi-machine one is run: ``dask scheduler`` and
    ``dask worker`` (two single-threaded processes) started as command-line processes
    (:func:`recogpose_core._executor.standalone_cluster`); yields the ``tcp://`` address."""
    pytest.importorskip("dask.distributed")
    from recogpose_core._executor import standalone_cluster

    with standalone_cluster(tmp_path_factory.mktemp("dask_cluster"), workers=2) as address:
        yield address
