"""run_ahead: the front half of the pipeline in a second thread, in order, errors where they belong."""

import threading

import pytest

from recogpose_core._pipeline import run_ahead


def test_items_come_in_order_from_another_thread():
    threads = set()

    def items():
        for i in range(50):
            threads.add(threading.current_thread().name)
            yield i

    assert list(run_ahead(items(), depth=2)) == list(range(50))
    assert threads == {"recogpose-front"}


def test_an_error_in_the_worker_is_raised_in_the_consumer_after_the_items_before_it():
    def items():
        yield 1
        yield 2
        raise KeyError("boom")

    got = []
    with pytest.raises(KeyError, match="boom"):
        for x in run_ahead(items()):
            got.append(x)
    assert got == [1, 2]


def test_stopping_early_stops_the_worker():
    produced = []

    def items():
        for i in range(10_000):
            produced.append(i)
            yield i

    gen = run_ahead(items(), depth=1)
    assert next(gen) == 0
    gen.close()
    assert not any(t.name == "recogpose-front" for t in threading.enumerate())
    assert len(produced) < 10
    with pytest.raises(ValueError):
        list(run_ahead(iter(()), depth=0))
