"""Sub-sequence search: a long take is indexed in overlapping windows as well as whole.

A take that holds several actions (a walk, then a wave, then a run) scores poorly as a whole
against a query of one of them: its occupancy of the effector spheres and its pelvis spread
mix all the actions. So a take longer than :data:`LONG_TAKE_SECONDS` also gets *window rows*,
the features of frame ranges of it, computed by the very code that computes a whole clip's
features and row (:func:`~mocapsearch.core.features.compute_features` run on a
:class:`TakeFrames`, a clip that is a frame range of the take). A query scores the take as the
best of its whole-clip score and the scores of its windows of about the query's length
(:func:`eligible_windows`), and names the range that won.

Cost: the take is read once, and its forward kinematics runs once per set of joints asked for
(:class:`TakeFrames` keeps the positions of the whole take and hands out slices); each window
then costs only the statistics of its own frames. :func:`window_ranges` gives about
``2 Σ 1/w`` ≈ 10 windows per second of take.

The scheme was chosen on the labelled Bandai-Namco data (``tools/eval_subsequence.py``
measures it on long takes joined from real clips with :func:`join_clips`):

* **Lengths** :data:`WINDOW_SECONDS`: 2^(k/4) s for k = 1..16, 1.19 s to 16 s. The single-action
  clips of bandai-namco-2 last 1.17 s to 15.5 s (bandai-namco-1: median 5.1 s, 95 % under
  11.6 s), so a query of any of them has windows of about its length. A quarter-octave series
  was worth more than a finer hop at the same number of windows (IoU ≥ 0.5 for 79 % of the
  queries against 77 % with half-octave lengths and hops of a quarter, t = 0.5).
* **Hop** :data:`HOP_FRACTION`: half the length (50 % overlap): a window of the right length
  lies within a quarter of its length of any segment, so its IoU with it is at least 0.6.
  Halving the hop doubles the windows and gained 1.5 points.
* **Length match** :data:`LENGTH_RATIO`: a query is compared with the windows whose length is
  within a factor √2 of its own. 95 % of the pairs of takes of one action and style in
  bandai-namco-2 differ in duration by less than √2 (600 pairs; 90 %: 1.31). Without this, the
  best of all windows is too often a short one (a two-second piece of a wave has the same
  occupancy as the whole wave, and more of them to be lucky with): IoU ≥ 0.5 for 61 % of the
  queries instead of 79 %.
* **Long** :data:`LONG_TAKE_SECONDS`: 12 s, longer than 95 % of the single-action clips of both
  sets, so an ordinary library of single actions keeps one row per clip (and its query time).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .skeleton import Clip

__all__ = [
    "WINDOW_SECONDS", "HOP_FRACTION", "LENGTH_RATIO", "LONG_TAKE_SECONDS", "window_scheme",
    "is_long_take", "window_ranges", "eligible_windows", "TakeFrames", "window_rows",
    "join_clips", "iou", "format_range",
]

#: Window lengths, seconds: a quarter-octave series from 2^(1/4) to 16 s.
WINDOW_SECONDS = tuple(round(2 ** (k / 4), 4) for k in range(1, 17))
#: Hop between the starts of neighbouring windows of one length, as a fraction of the length.
HOP_FRACTION = 0.5
#: A query is compared with windows within this factor of its duration.
LENGTH_RATIO = math.sqrt(2)
#: A take longer than this (seconds) gets window rows.
LONG_TAKE_SECONDS = 12.0


def window_scheme() -> dict:
    """What decides the windows of a take; an index made with another scheme is rebuilt."""
    return {"seconds": list(WINDOW_SECONDS), "hop": HOP_FRACTION, "long_take": LONG_TAKE_SECONDS}


def is_long_take(n_frames: int, frame_time: float) -> bool:
    return n_frames * frame_time > LONG_TAKE_SECONDS


def window_ranges(n_frames: int, frame_time: float) -> np.ndarray:
    """The windows of a take: (W, 2) int64 ``[start, stop)`` frames, sorted by start, then stop.

    Each length of :data:`WINDOW_SECONDS` shorter than the take is laid from frame 0 with a hop
    of :data:`HOP_FRACTION` of it, plus one window ending at the last frame, so that the end of
    the take is covered as well as its start. Empty for a take that is not long.
    """
    if frame_time <= 0 or not is_long_take(n_frames, frame_time):
        return np.zeros((0, 2), dtype=np.int64)
    out = []
    for w in WINDOW_SECONDS:
        n = int(round(w / frame_time))
        if n < 2 or n >= n_frames:
            continue
        hop = max(1, int(n * HOP_FRACTION))  # rounded down: the overlap is never less
        starts = np.arange(0, n_frames - n + 1, hop)
        if starts[-1] != n_frames - n:
            starts = np.append(starts, n_frames - n)
        out.append(np.stack([starts, starts + n], axis=1))
    if not out:
        return np.zeros((0, 2), dtype=np.int64)
    r = np.unique(np.concatenate(out).astype(np.int64), axis=0)  # sorted rows, no repeats
    return r


def eligible_windows(window_seconds: np.ndarray, query_seconds: float) -> np.ndarray:
    """(W,) bool: the windows a query of ``query_seconds`` is compared with (see :data:`LENGTH_RATIO`)."""
    w = np.asarray(window_seconds, dtype=np.float64)
    return (w * LENGTH_RATIO >= query_seconds) & (w <= query_seconds * LENGTH_RATIO)


class TakeFrames(Clip):
    """Frames ``[start, stop)`` of a take, as a clip of their own whose forward kinematics is
    shared with the whole take.

    :meth:`positions` computes the world positions of the joints asked for over the *whole*
    take, once per set of joints, and returns the slice of this range; so the take and all
    its windows cost one forward-kinematics pass. ``motion`` is a view of the take's frames.

    Parameters
    ----------
    take : Clip
    start, stop : int, optional
        The frame range (default: all of it).
    """

    def __init__(self, take: Clip, start: int = 0, stop: int | None = None, _cache: dict | None = None):
        stop = take.n_frames if stop is None else int(stop)
        if not 0 <= start < stop <= take.n_frames:
            raise ValueError(f"frames {start}..{stop} are not a range of a take of {take.n_frames} frames")
        super().__init__(take.skeleton, take.motion[start:stop], take.frame_time, take.path, take.source_format)
        self.take = take
        self.start = int(start)
        self.stop = stop
        self._cache = {} if _cache is None else _cache

    def frames(self, start: int, stop: int) -> "TakeFrames":
        """Frames ``[start, stop)`` of the take (take frame numbers), sharing this one's positions."""
        return TakeFrames(self.take, start, stop, self._cache)

    def positions(self, joints=None, frames=None) -> np.ndarray:
        key = None if joints is None else tuple(int(j) for j in joints)
        whole = self._cache.get(key)
        if whole is None:
            whole = self._cache[key] = Clip.positions(self.take, joints)
        out = whole[self.start:self.stop]
        return out if frames is None else out[frames]


def window_rows(take: TakeFrames, features, row: Callable, compute: Callable) -> list[dict]:
    """The rows of the windows of ``take``: ``row(clip, feats)`` for each window, plus its
    ``start`` and ``stop`` frames.

    ``compute(clip, roles, up)`` gives a clip's features (the indexer's own feature path);
    each window is computed with the take's joint roles and up axis (``features``), as a
    file holding just those frames of the take would be with the same options. A window
    whose features cannot be computed or are not finite (a degenerate stretch) is left out.
    """
    from .errors import MotionFileError

    out = []
    for start, stop in window_ranges(take.n_frames, take.frame_time):
        part = take.frames(int(start), int(stop))
        try:
            feats = compute(part, features.roles, features.up)
        except MotionFileError:
            continue
        r = row(part, feats)
        if r is None:
            continue
        r["start"], r["stop"] = int(start), int(stop)
        out.append(r)
    return out


def join_clips(clips: list[Clip], up: str = "+y") -> tuple[Clip, np.ndarray]:
    """One take made of ``clips`` played one after the other (to build long takes for tests).

    The clips must share a skeleton (joints, parents and channels). Each clip after the first
    is moved along the floor so that its pelvis starts where the previous one's ended: the
    root's position channels of the two floor axes are shifted (they replace the root's
    OFFSET, so the shift moves the whole body); the height is left alone.

    Returns
    -------
    take : Clip
    segments : (len(clips), 2) int64 ndarray, ``[start, stop)`` frames of each clip in the take.
    """
    from .features import axis_vector
    from .roles import map_roles

    first = clips[0]
    sk = first.skeleton
    for c in clips[1:]:
        o = c.skeleton
        if o.names != sk.names or list(o.parents) != list(sk.parents) or o.channels != sk.channels:
            raise ValueError(f"{c.path}: not the skeleton of {first.path}")
        if abs(c.frame_time - first.frame_time) > 1e-9:
            raise ValueError(f"{c.path}: frame time {c.frame_time} differs from {first.frame_time}")
    pelvis = map_roles(first).joints["pelvis"]
    U = axis_vector(up)
    start0 = sk.channel_slice(0).start
    root_col = {ch[0].upper(): start0 + k for k, ch in enumerate(sk.channels[0]) if ch.lower().endswith("position")}
    floor = [a for a in range(3) if U[a] == 0]
    motions, segments, at, end = [], [], 0, None
    for c in clips:
        m = c.motion.copy()
        p = c.positions([pelvis])[:, 0]
        if end is not None:
            shift = np.zeros(3)
            for a in floor:
                col = root_col.get("XYZ"[a])
                if col is not None:
                    shift[a] = end[a] - p[0, a]
                    m[:, col] += shift[a]
            p = p + shift
        end = p[-1]
        motions.append(m)
        segments.append((at, at + c.n_frames))
        at += c.n_frames
    take = Clip(sk, np.concatenate(motions), first.frame_time, None, first.source_format)
    return take, np.array(segments, dtype=np.int64)


def iou(a, b) -> float:
    """Intersection over union of two intervals ``(start, end)``."""
    inter = max(0.0, min(a[1], b[1]) - max(a[0], b[0]))
    union = max(a[1], b[1]) - min(a[0], b[0])
    return float(inter / union) if union > 0 else 0.0


def format_range(start: float | None, end: float | None) -> str:
    """``12.3–15.8 s`` for a window match, '' for a whole clip."""
    if start is None or end is None:
        return ""
    return f"{start:.1f}–{end:.1f} s"
