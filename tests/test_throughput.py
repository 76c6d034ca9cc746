"""The plain gather of `localizer.bench.throughput`, and the warm-up estimate."""

import numpy as np

from localizer import kernel_cache
from localizer.kernels.common import GAUSSIAN
from localizer.kernels.gather import _plain_gather


def test_plain_gather_sums_the_loss_of_each_read():
    rng = np.random.default_rng(3)
    levels = rng.integers(0, 255, (2, 9, 11)).astype(np.uint8)
    lo_r = rng.integers(-2, 3, (3, 5)).astype(np.int32)
    lo_c = rng.integers(-2, 3, (3, 5)).astype(np.int32)
    w2 = rng.uniform(0.5, 2.0, 5)
    orr = rng.integers(0, 9, 7)
    occ = rng.integers(0, 11, 7)
    got = _plain_gather(levels, 2, 0.01, lo_r, lo_c, w2, orr, occ, GAUSSIAN, 0.0)
    for q in range(7):
        row = q % 3
        a = np.clip(orr[q] + lo_r[row], 0, 8)
        b = np.clip(occ[q] + lo_c[row], 0, 10)
        d = levels[1, a, b] * 0.01
        assert abs(got[q] - np.sum(d * d * w2)) < 1e-12


def test_warm_up_estimate_lies_between_loading_and_compiling():
    share = kernel_cache.cached_fraction()
    assert 0.0 <= share <= 1.0
    est = kernel_cache.warm_up_estimate_s()
    assert kernel_cache.LOAD_S <= est <= kernel_cache.LOAD_S + kernel_cache.COMPILE_S
    assert len(kernel_cache._dispatchers()) >= 10  # the entry kernels, not the inlined helpers
