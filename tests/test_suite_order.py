"""The suite's own scheduling (tests/conftest.py): the longest files are collected first."""

import os

from tests.conftest import FILE_SECONDS, file_key

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_every_timed_file_exists_and_the_longest_come_first(request):
    missing = [p for p in FILE_SECONDS if not os.path.exists(os.path.join(ROOT, p))]
    assert not missing, f"FILE_SECONDS names files that are gone (rename or drop them): {missing}"
    # the collection this session made: the named files in descending time, then the rest
    order = []
    for item in request.session.items:
        path = file_key(item)
        if not order or order[-1] != path:
            order.append(path)
    assert len(order) == len(set(order)), "a file's tests were split up by the reordering"
    timed = [FILE_SECONDS.get(p, 0) for p in order]
    assert timed == sorted(timed, reverse=True), order
