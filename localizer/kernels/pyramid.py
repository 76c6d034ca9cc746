"""Quantizing and min-pooling the distance field for the branch and bound; JIT-compiled.

The pyramid (`localizer.pyramid`) is uint8 in multiples of a quantum, rounded *down*, so
that every pooled value stays a lower bound of the distances it pools. A pooled read is
a cache miss more often than not, so the smaller the planes the better.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def _quantize_down(src, out, quantum, cap):  # type: ignore[no-untyped-def]
    """``out`` = the largest integer q <= ``cap`` with ``q * quantum <= src``; JIT-compiled.

    NaN and values <= 0 become 0, +inf becomes ``cap``: ``out * quantum`` is never above
    ``src``, so every pooled value stays a lower bound.
    """
    h, w = src.shape
    for r in prange(h):
        for c in range(w):
            v = src[r, c]
            if v != v or v <= 0.0:
                out[r, c] = 0
            elif v >= cap * quantum:
                out[r, c] = cap
            else:
                q = int(math.floor(v / quantum))
                while q > 0 and q * quantum > v:
                    q -= 1
                out[r, c] = q


@njit(cache=True, parallel=True)
def _sliding_min_cols(src, out, window):  # type: ignore[no-untyped-def]
    """``out[r, c] = min(src[r, c:c+window])``, truncated at the right edge; JIT-compiled.

    van Herk / Gil-Werman: the row is cut into blocks of ``window``; a prefix minimum
    ``g`` and a suffix minimum ``h`` per block give every window as ``min(h[c],
    g[c+window-1])`` in three comparisons per cell, whatever the window. Parallel over
    rows, each row written by one thread.
    """
    n_r, n_c = src.shape
    for r in prange(n_r):
        g = np.empty(n_c, src.dtype)
        h = np.empty(n_c, src.dtype)
        for start in range(0, n_c, window):
            end = min(start + window, n_c)
            m = src[r, start]
            g[start] = m
            for j in range(start + 1, end):
                v = src[r, j]
                if v < m:
                    m = v
                g[j] = m
            m = src[r, end - 1]
            h[end - 1] = m
            for j in range(end - 2, start - 1, -1):
                v = src[r, j]
                if v < m:
                    m = v
                h[j] = m
        for start in range(0, n_c, window):
            end = min(start + window, n_c)
            out[r, start] = h[start]
            for j in range(start + 1, end):
                last = min(j + window - 1, n_c - 1)
                v = h[j]
                if last >= end and g[last] < v:
                    v = g[last]
                out[r, j] = v


@njit(cache=True, parallel=True)
def _sliding_min_rows(src, out, window):  # type: ignore[no-untyped-def]
    """``out[r, c] = min(src[r:r+window, c])``, truncated at the bottom; JIT-compiled.

    The same van Herk / Gil-Werman scheme as `_sliding_min_cols` down the columns, run
    on strips of 64 columns so that the inner loop stays contiguous. Parallel over
    strips; each strip is written by one thread.
    """
    n_r, n_c = src.shape
    n_strips = (n_c + 63) // 64
    for s in prange(n_strips):
        c0 = s * 64
        c1 = min(c0 + 64, n_c)
        g = np.empty((n_r, c1 - c0), src.dtype)
        h = np.empty((n_r, c1 - c0), src.dtype)
        for start in range(0, n_r, window):
            end = min(start + window, n_r)
            for c in range(c0, c1):
                g[start, c - c0] = src[start, c]
                h[end - 1, c - c0] = src[end - 1, c]
            for j in range(start + 1, end):
                for c in range(c0, c1):
                    v = src[j, c]
                    m = g[j - 1, c - c0]
                    g[j, c - c0] = v if v < m else m
            for j in range(end - 2, start - 1, -1):
                for c in range(c0, c1):
                    v = src[j, c]
                    m = h[j + 1, c - c0]
                    h[j, c - c0] = v if v < m else m
        for j in range(n_r):
            last = min(j + window - 1, n_r - 1)
            spans = last >= (j // window + 1) * window
            for c in range(c0, c1):
                v = h[j, c - c0]
                if spans and g[last, c - c0] < v:
                    v = g[last, c - c0]
                out[j, c] = v
