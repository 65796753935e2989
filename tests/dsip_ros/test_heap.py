"""dsip_ros.heap: the start-up heap frozen out of full collections, later garbage still freed."""

import gc
import weakref

import pytest

from dsip_ros.heap import freeze_startup_heap


@pytest.fixture
def unfrozen():
    yield
    gc.unfreeze()          # back into the oldest generation, as before the test


class _Node:
    def __init__(self):
        self.other = None


def test_freeze_keeps_what_lives_and_still_frees_later_cycles(unfrozen):
    kept = [object() for _ in range(10)]
    frozen = freeze_startup_heap()
    assert frozen >= len(kept) and gc.get_freeze_count() == frozen and gc.isenabled()
    # a garbage cycle made after the freeze is found by the next collection
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    alive = weakref.ref(a)
    del a, b
    assert alive() is not None           # only the cycle collector can free it
    gc.collect()
    assert alive() is None
