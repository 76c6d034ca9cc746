"""Quantizing and min-pooling the distance field for the branch and bound; JIT-compiled.

The pyramid (`localizer.pyramid`) is uint8 in multiples of a quantum, rounded *down*, so
that every pooled value stays a lower bound of the distances it pools. A pooled read is
a cache miss more often than not, so the smaller the planes the better.
"""

from __future__ import annotations

import math

import numpy as np

from .threads import share, split


def _quantize_down(src: np.ndarray, out: np.ndarray, quantum: float, cap: int) -> None:
    """``out`` = the largest integer q <= ``cap`` with ``q * quantum <= src``; JIT-compiled.

    NaN and values <= 0 become 0, +inf becomes ``cap``: ``out * quantum`` is never above
    ``src``, so every pooled value stays a lower bound.
    """
    split(_quantize_rows, src.shape[0], src, out, float(quantum), int(cap), min_share=64)


@share
def _quantize_rows(start, stride, src, out, quantum, cap):  # type: ignore[no-untyped-def]
    """The rows ``start, start + stride, ...`` of `_quantize_down`."""
    h, w = src.shape
    for r in range(start, h, stride):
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


def _sliding_min_cols(src: np.ndarray, out: np.ndarray, window: int) -> None:
    """``out[r, c] = min(src[r, c:c+window])``, truncated at the right edge; JIT-compiled.

    van Herk / Gil-Werman: the row is cut into blocks of ``window``; a prefix minimum
    ``g`` and a suffix minimum ``h`` per block give every window as ``min(h[c],
    g[c+window-1])`` in three comparisons per cell, whatever the window. Shared over
    rows between threads, each row written by one.
    """
    split(_min_cols_rows, src.shape[0], src, out, int(window), min_share=16)


@share
def _min_cols_rows(start, stride, src, out, window):  # type: ignore[no-untyped-def]
    """The rows ``start, start + stride, ...`` of `_sliding_min_cols`."""
    n_r, n_c = src.shape
    for r in range(start, n_r, stride):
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


def _sliding_min_rows(src: np.ndarray, out: np.ndarray, window: int) -> None:
    """``out[r, c] = min(src[r:r+window, c])``, truncated at the bottom; JIT-compiled.

    The same van Herk / Gil-Werman scheme as `_sliding_min_cols` down the columns, run
    on strips of 64 columns so that the inner loop stays contiguous. Shared over strips
    between threads; each strip is written by one.
    """
    split(_min_rows_strips, (src.shape[1] + 63) // 64, src, out, int(window))


@share
def _min_rows_strips(start, stride, src, out, window):  # type: ignore[no-untyped-def]
    """The strips ``start, start + stride, ...`` of `_sliding_min_rows`."""
    n_r, n_c = src.shape
    n_strips = (n_c + 63) // 64
    for s in range(start, n_strips, stride):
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
