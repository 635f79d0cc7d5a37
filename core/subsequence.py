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
``2 Σ 1/w`` ≈ 10 windows per second of take, 10 kB each in the index (a minute of long takes
adds about 6 MB).

The scheme was chosen on the labelled Bandai-Namco data. ``tools/eval_subsequence.py`` builds
long takes by joining 3-5 real clips of different actions (:func:`join_clips`), indexes them and
queries them with other takes of the same actions and styles; the figures below are its share
of queries whose found range has IoU >= 0.5 with the true one (120 takes, 390 queries, seed 1,
t = 0.5, L = 4; 89 % at t = 0.75):

* **Length match** :data:`LENGTH_RATIO`: a query is compared with the windows whose length is
  within a factor √2 of its own (and with whole clips). 95 % of the pairs of takes of one action
  and style in bandai-namco-2 differ in duration by less than √2 (600 pairs; 90 %: 1.31).
  Taking the best of *all* windows favours short ones (a two-second piece of a wave has the
  occupancy of the whole wave, and there are many more pieces to be lucky with): 64 % instead
  of 83 %.
* **Lengths** :data:`WINDOW_SECONDS`: 2^(k/4) s for k = 1..16, 1.19 s to 16 s. The single-action
  clips of bandai-namco-2 last 1.17 s to 15.5 s (bandai-namco-1: median 5.1 s, 95 % under
  11.6 s), so a query of any of them has windows within √2 of its length; a longer query is
  compared with whole clips only.
* **Hop** :data:`HOP_FRACTION`: half the length (50 % overlap): a window of the right length lies
  within a quarter of its length of any stretch, so its IoU with it is at least 0.6.
  Against half-octave lengths with the same hop (4.3 windows a second: 81.3 %), or with a hop of
  a quarter (8.1 a second: 82.8 %), this scheme (9.5 a second: 83.3 %) is the cheapest with a
  margin over 80 %; quarter-octave lengths with a hop of a quarter give 84.9 % for twice the
  windows.
* **Long** :data:`LONG_TAKE_SECONDS`: 12 s, longer than 95 % of the single-action clips of both
  sets, so an ordinary library of single actions keeps one row per clip (and its query time).

Of the queries missed at t = 0.5 (the tool lists them), a quarter found their own stretch but
too little of it; most others are the method's own confusions: walk-turn-left with
walk-turn-right, raise-up with a wave of the same hand, and between standing actions ``CSim``,
whose pelvis spreads are a few millimetres of sway (so t = 0.75 does better).

Across files, in a library of 40 such takes and 55 single clips (``--takes 40 --with-clips``),
windows raise mAP from 0.447 to 0.561 and P@10 from 0.431 to 0.601 (relevant: the clips of the
query's action and the takes that hold it); but takes without the action also rise, from 1.1 to
2.8 of the top ten: the best of many windows is a little optimistic, and nothing here corrects
for how many windows a take had to try.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .skeleton import Clip

__all__ = [
    "WINDOW_SECONDS", "HOP_FRACTION", "LENGTH_RATIO", "LONG_TAKE_SECONDS", "window_scheme",
    "is_long_take", "window_ranges", "eligible_windows", "TakeFrames", "window_rows",
    "join_clips", "iou", "format_range", "TakePlan", "group_clips", "plan_long_takes", "write_takes",
    "Localisation", "localise",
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
    r = np.concatenate(out).astype(np.int64)
    r = r[np.lexsort((r[:, 1], r[:, 0]))]  # sorted by start, then stop
    keep = np.ones(len(r), dtype=bool)
    keep[1:] = (r[1:] != r[:-1]).any(axis=1)  # no repeats (numpy.unique(axis=0) is 20x slower)
    return r[keep]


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


# --------------------------------------------------------------------------- evaluation


@dataclass
class TakePlan:
    """A long take to build from labelled clips, and how to test it.

    Attributes
    ----------
    name : str
        File name of the take.
    parts : list of str
        The clips joined, in order (each of another action).
    queries : list of str
        For each part, a clip of the same action and style that is in no take.
    labels : list of str
        The action of each part.
    """

    name: str
    parts: list[str]
    queries: list[str]
    labels: list[str]


#: Bandai-Namco file names: ``dataset-<n>_<action>_<style>_<take>.bvh``.
BANDAI_NAME = r"^dataset-\d+_(.+)_([^_]+)_(\d+)\.bvh$"


def group_clips(folder: str, pattern: str = BANDAI_NAME) -> dict[tuple[str, str], list[str]]:
    """The clips of ``folder`` by (action, style): the first two groups of ``pattern`` on the name."""
    import os
    import re

    rx = re.compile(pattern)
    groups: dict[tuple[str, str], list[str]] = {}
    for name in sorted(os.listdir(folder)):
        m = rx.match(name)
        if m:
            groups.setdefault((m.group(1), m.group(2)), []).append(os.path.join(folder, name))
    return groups


def plan_long_takes(groups: dict[tuple[str, str], list[str]], n_takes: int, seed: int = 0,
                    seconds: dict[str, float] | None = None, parts: tuple[int, int] = (3, 5)) -> list[TakePlan]:
    """Long takes of ``parts[0]..parts[1]`` clips of different actions of one style each.

    Parameters
    ----------
    groups : {(action, style): [clip paths]}
        Labelled clips; each group gives up to two clips as queries, which go into no take,
        and the others are joined into takes (each as rarely as it can).
    seconds : {clip path: duration}, optional
        With it, a take gets more parts (up to ``parts[1]``) until it is long
        (:data:`LONG_TAKE_SECONDS`), else it is drawn again.
    """
    rng = np.random.default_rng(seed)
    queries, pool = {}, {}
    for key, files in sorted(groups.items()):
        files = sorted(files)
        if len(files) < 2:
            continue
        order = [files[i] for i in rng.permutation(len(files))]
        k = 2 if len(files) >= 4 else 1
        queries[key], pool[key] = order[:k], order[k:]
    styles = sorted({s for _, s in pool})
    used = {f: 0 for files in pool.values() for f in files}
    asked = {key: 0 for key in queries}
    plans = []
    for n in range(n_takes):
        style = styles[n % len(styles)]
        actions = sorted(a for a, s in pool if s == style)
        for _attempt in range(100):
            count = int(rng.integers(parts[0], parts[1] + 1))
            chosen = [actions[i] for i in rng.permutation(len(actions))[:count]]
            if seconds is None:
                break
            total = 0.0
            for k, a in enumerate(chosen):
                total += min(seconds[f] for f in pool[(a, style)])
                if total > LONG_TAKE_SECONDS and k + 1 >= parts[0]:
                    chosen = chosen[:k + 1]
                    break
            if total > LONG_TAKE_SECONDS:
                break
        clips, qs = [], []
        for a in chosen:
            key = (a, style)
            # The least used clip of the group (ties at random), so takes share few clips.
            cand = pool[key]
            least = min(used[f] for f in cand)
            pick = [f for f in cand if used[f] == least]
            f = pick[int(rng.integers(len(pick)))]
            used[f] += 1
            clips.append(f)
            qs.append(queries[key][asked[key] % len(queries[key])])
            asked[key] += 1
        plans.append(TakePlan(f"take_{n:03d}.bvh", clips, qs, list(chosen)))
    return plans


def write_takes(folder: str, plans: list[TakePlan], clips: dict[str, Clip]) -> list[tuple]:
    """Write the takes of ``plans`` into ``folder`` (BVH); ``clips`` holds every part, read.

    Returns the test cases, sorted by query: (query path, take name, (start, stop) frames of
    its part, action).
    """
    import os

    from .bvh import write_bvh

    cases = []
    for p in plans:
        take, segments = join_clips([clips[f] for f in p.parts])
        write_bvh(os.path.join(folder, p.name), take)
        for q, (a, z), label in zip(p.queries, segments, p.labels):
            cases.append((q, p.name, (int(a), int(z)), label))
    return sorted(cases)


@dataclass
class Localisation:
    """Where queries found their take's stretch: ``iou`` (Q,) with the true range, ``found``
    (Q, 2) the ``[start, stop)`` frames found (the whole take when it matched whole)."""

    iou: np.ndarray
    found: np.ndarray


def localise(library, cases, ts=(0.5,), level: int = 4, mirror: bool = False,
             method: str = "paper") -> dict[float, Localisation]:
    """How well queries find their stretch of a take.

    Parameters
    ----------
    library : Library
    cases : iterable of (query path, take's library path, (start, stop) true frames, ...),
        sorted by query (each query is read and scored once)
    ts : the t values to rank at

    Returns
    -------
    {t: Localisation}
    """
    from .features import compute_features
    from .loading import load_clip

    ious = {t: [] for t in ts}
    found = {t: [] for t in ts}
    cache = {}
    for query, take, (a, z), *_ in cases:
        if query not in cache:
            clip = load_clip(query)
            cache = {query: library.score(compute_features(clip), mirror=mirror, duration=clip.duration,
                                          method=method)}
        scores = cache[query]
        row = library.row_of(take)
        for t in ts:
            w = int(scores.best(t, level, mirror).window[row])
            span = library.window_frames(w) if w >= 0 else (0, int(library.table["frames"][row]))
            ious[t].append(iou(span, (a, z)))
            found[t].append(span)
    return {t: Localisation(np.array(ious[t]), np.array(found[t], dtype=np.int64).reshape(-1, 2)) for t in ts}
