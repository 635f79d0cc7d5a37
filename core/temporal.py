"""Dynamic time warping over body-frame trajectories: the temporal baseline.

Per frame, 17 numbers (resampled to ``SERIES_RATE`` = 15 fps):

* the 15 outward body-frame coordinates of the five effectors (METHOD.md §3), part radii;
* the heading's rate of change, 0.25 × rad/s;
* the pelvis's vertical speed, 0.5 × leg lengths per second.

Two clips of ``n`` and ``m`` frames are aligned by DTW with Euclidean frame cost, inside
a Sakoe–Chiba band of 25% of the longer clip around the diagonal ``j = i·m/n``; the
distance is the cheapest path's cost divided by ``n + m``.

:func:`dtw_many` aligns one series with many at once: the dynamic programme runs row by
row as a min-plus scan (a cumulative sum and a running minimum), vectorised over the
candidates and the cells, so its Python loop has ``n`` steps whatever the number of
candidates (see :func:`_dtw_batch`).
"""

from __future__ import annotations

import numpy as np

from .motion import resample

__all__ = ["SERIES_RATE", "SERIES_DIM", "BAND", "series", "dtw_many", "dtw_matrix", "mirror_series"]

SERIES_RATE = 15.0
SERIES_DIM = 17
BAND = 0.25
_YAW_WEIGHT = 0.25
_VERTICAL_WEIGHT = 0.5


def series(local: np.ndarray, track: np.ndarray, heading: np.ndarray, frame_time: float) -> np.ndarray:
    """The (T, 17) float32 series of a clip (see the module docstring)."""
    loc = resample(np.asarray(local, dtype=np.float64), frame_time, SERIES_RATE)
    n = len(loc)
    yaw = resample(np.asarray(heading, dtype=np.float64), frame_time, SERIES_RATE)
    height = resample(np.asarray(track, dtype=np.float64)[:, 1], frame_time, SERIES_RATE)
    if n >= 2:
        yaw_rate = np.gradient(yaw) * SERIES_RATE
        v_up = np.gradient(height) * SERIES_RATE
    else:
        yaw_rate = v_up = np.zeros(n)
    out = np.empty((n, SERIES_DIM), dtype=np.float32)
    out[:, :15] = loc.reshape(n, 15)
    out[:, 15] = _YAW_WEIGHT * yaw_rate
    out[:, 16] = _VERTICAL_WEIGHT * v_up
    return out


def mirror_series(s: np.ndarray) -> np.ndarray:
    """The series of the mirror image: left and right limbs exchanged, the head's x and the
    turning negated (the outward convention keeps the limbs' x)."""
    eff = np.array([0, 2, 1, 4, 3])
    out = np.array(s, copy=True)
    out[:, :15] = s[:, :15].reshape(-1, 5, 3)[:, eff].reshape(-1, 15)
    out[:, 0] *= -1
    out[:, 15] *= -1
    return out


def dtw_many(query: np.ndarray, candidates: list[np.ndarray], band: float = BAND) -> np.ndarray:
    """DTW distances (K,) of ``query`` (n, d) to each candidate (m_k, d), normalised by n + m_k."""
    q = np.asarray(query, dtype=np.float64)
    K = len(candidates)
    out = np.zeros(K)
    if K == 0:
        return out
    lens = np.array([len(c) for c in candidates])
    # Candidates of similar length together: padding to the longest of a batch costs little.
    order = np.argsort(lens, kind="stable")
    start = 0
    while start < K:
        stop = start + 1
        while stop < K and stop - start < 256 and lens[order[stop]] <= 2 * lens[order[start]] + 16:
            stop += 1
        idx = order[start:stop]
        out[idx] = _dtw_batch(q, [candidates[k] for k in idx], lens[idx], band)
        start = stop
    return out


def _dtw_batch(q, candidates, lens, band):
    n, d = q.shape
    K = len(candidates)
    m = int(lens.max())
    C = np.zeros((m, K, d))
    for k, c in enumerate(candidates):
        C[:len(c), k] = c
    # Frame costs (n, m, K): |a|² + |b|² − 2 a·b (one matrix product), clipped at 0 against
    # rounding. The candidates are the last axis, so every step below is one vector op over them.
    cost = (q @ C.reshape(m * K, d).T).reshape(n, m, K)
    cost *= -2.0
    cost += (q * q).sum(1)[:, None, None]
    cost += (C * C).sum(2)[None]
    np.maximum(cost, 0.0, out=cost)
    np.sqrt(cost, out=cost)
    i = np.arange(n)[:, None, None]
    j = np.arange(m)[None, :, None]
    mk = lens[None, None, :]
    # The band around the diagonal, never narrower than a step (so that the corner is reachable).
    off = np.abs(j - i * (mk - 1) / (n - 1)) if n > 1 else np.zeros((1, 1, 1))
    outside = (j >= mk) | (off > np.maximum(band * np.maximum(n, mk), 1.0))
    cost[outside] = 0.0
    # Row by row: D[i, j] = c[i, j] + min(a_j, D[i, j-1]) with a_j = min(D[i-1, j], D[i-1, j-1])
    # is a min-plus scan, D[i, j] = S_j + min_{k<=j} (a_k - S_{k-1}) with S the running sum of
    # the row's costs: one cumulative sum and one running minimum per row. The band is one
    # run of cells per row, so cells outside it (a = inf, cost 0) never enter a minimum.
    prev = np.full((m + 1, K), np.inf)
    prev[0] = 0.0
    a = np.empty((m, K))
    S = np.empty((m, K))
    for r in range(n):
        c = cost[r]
        np.minimum(prev[1:], prev[:-1], out=a)
        np.cumsum(c, axis=0, out=S)
        a -= S
        a += c
        a[outside[r]] = np.inf
        np.minimum.accumulate(a, axis=0, out=a)
        a += S
        a[outside[r]] = np.inf
        prev[1:] = a
        prev[0] = np.inf
    return prev[lens, np.arange(K)] / (n + lens)


def dtw_matrix(all_series: list[np.ndarray], queries=None, progress=None) -> np.ndarray:
    """(Q, N) DTW distances of the series ``queries`` (indices; default all) to every series."""
    queries = range(len(all_series)) if queries is None else queries
    out = []
    for q in queries:
        out.append(dtw_many(all_series[q], all_series))
        if progress:
            progress()
    return np.array(out)
