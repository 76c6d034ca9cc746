"""The kernels' thread layer (`localizer.kernels.threads`): shares, thread counts, concurrent callers."""

from __future__ import annotations

import threading
import warnings

import numba
import numpy as np
import pytest

from localizer.kernels.cost import _batch_costs
from localizer.kernels.threads import share, split


@share
def _mark(start, stride, out):  # type: ignore[no-untyped-def]
    for i in range(start, out.shape[0], stride):
        out[i] += 1 + i


@pytest.fixture
def threads_at():
    old = numba.get_num_threads()

    def set_to(n: int) -> None:
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))

    yield set_to
    numba.set_num_threads(old)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 7, 64, 1000])
@pytest.mark.parametrize("shares", [0, 1, 5, 64, 10_000])
def test_every_item_once_whatever_the_shares(threads_at, n, shares):
    for count in (1, 2):
        threads_at(count)
        out = np.zeros(n, np.int64)
        split(_mark, n, out, shares=shares)
        np.testing.assert_array_equal(out, 1 + np.arange(n))


def test_small_work_stays_in_the_callers_thread(threads_at):
    threads_at(2)
    seen: set[str] = set()

    def kernel(start: int, stride: int, out: np.ndarray) -> None:
        seen.add(threading.current_thread().name)
        out[start::stride] += 1

    out = np.zeros(10, np.int64)
    split(kernel, 10, out, min_share=8)  # 10 < 2 * 8: not worth a hand-over
    assert seen == {threading.current_thread().name}
    np.testing.assert_array_equal(out, 1)


def test_first_call_compiles_without_numbas_parallel_warning():
    @share
    def fresh(start, stride, out):  # type: ignore[no-untyped-def]
        for i in range(start, out.shape[0], stride):
            out[i] = i

    out = np.zeros(5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        split(fresh, 5, out)
    np.testing.assert_array_equal(out, np.arange(5))


def test_two_python_threads_in_kernels_at_once(small_field_problem):
    """A server's search and the watchdog may call kernels at once; each gets its own answer."""
    field, pts, loss, poses = small_field_problem
    want = _batch_costs(field, pts, loss, poses)
    errors: list[BaseException] = []
    got: list[np.ndarray] = []

    def run() -> None:
        try:
            for _ in range(20):
                got.append(_batch_costs(field, pts, loss, poses))
        except BaseException as exc:  # pragma: no cover - the failure is reported below
            errors.append(exc)

    workers = [threading.Thread(target=run) for _ in range(3)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert not errors
    assert len(got) == 60
    for g in got:
        np.testing.assert_array_equal(g, want)


@pytest.fixture
def small_field_problem():
    from localizer.field import build_field
    from localizer.maps import OccupancyMap
    from localizer.model import ModelConfig, ScanPoints

    data = np.zeros((40, 40), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[10:12, 5:30] = 100
    field = build_field(OccupancyMap(data, 0.05, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.8, 0.8, (90, 2))
    ranges = np.hypot(xy[:, 0], xy[:, 1])
    pts = ScanPoints(xy, ranges, np.full(90, 0.01), np.zeros((90, 2)))
    poses = np.column_stack([rng.uniform(5, 35, 300), rng.uniform(5, 35, 300), rng.uniform(-3, 3, 300)])
    return field.view(), pts.view(), ModelConfig().view(), poses
