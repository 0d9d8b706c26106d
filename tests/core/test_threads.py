"""core.threads: the OpenBLAS threads of this process, set, restored, and per job step."""

import numpy as np
import pytest

from core.errors import InvalidInputError
from core.threads import blas_libraries, blas_threads, get_blas_threads, limited, set_blas_threads


@pytest.fixture()
def libraries():
    np.dot(np.ones((4, 4)), np.ones((4, 4)))     # numpy's OpenBLAS is loaded with numpy
    found = get_blas_threads()
    if not found:
        pytest.skip("no OpenBLAS library with a thread call in this process")
    yield found
    for path, count in found.items():            # leave the process as it was
        set_blas_threads(count)


def test_numpys_openblas_is_found(libraries):
    assert blas_libraries()
    assert all(count >= 1 for count in libraries.values())


def test_the_block_runs_with_one_thread_and_the_counts_come_back(libraries):
    set_blas_threads(2)
    before = get_blas_threads()
    with blas_threads(1):
        assert set(get_blas_threads().values()) == {1}
    assert get_blas_threads() == before
    with blas_threads(None):
        assert get_blas_threads() == before


def test_a_limited_job_runs_its_steps_with_the_threads_and_returns_its_value(libraries):
    set_blas_threads(2)
    seen = []

    def job():
        for step in range(3):
            seen.append(set(get_blas_threads().values()))
            yield step, 3, "step"
        return "done"

    outside = []
    gen = limited(job(), 1)
    try:
        while True:
            next(gen)
            outside.append(set(get_blas_threads().values()))
    except StopIteration as stop:
        result = stop.value
    assert result == "done"
    assert seen == [{1}] * 3                 # inside every step
    assert outside == [{2}] * 3              # between steps the caller's


@pytest.mark.parametrize("count", [0, -1, 1.5, True, "2"])
def test_bad_counts_are_refused(count):
    with pytest.raises(InvalidInputError, match="BLAS threads"):
        set_blas_threads(count)
