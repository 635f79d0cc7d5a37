"""What the fuzz harnesses share: the checks on a parsed clip, and the keep-going mode.

Any exception other than MotionFileError (RoleMappingError is one) is a crash. With
``MOCAPSEARCH_FUZZ_KEEP_GOING=1`` a crash is not fatal: its input is saved under
``fuzz/findings/`` (one file per distinct exception type and place) and the run goes on,
so that one run lists every distinct problem it meets.
"""

from __future__ import annotations

import hashlib
import os
import sys
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
FINDINGS = os.environ.get("MOCAPSEARCH_FUZZ_FINDINGS", os.path.join(HERE, "findings"))
KEEP_GOING = os.environ.get("MOCAPSEARCH_FUZZ_KEEP_GOING") == "1"
#: Features are computed for parsed clips up to this many frames x joints (they dominate the time).
FEATURE_BUDGET = int(os.environ.get("MOCAPSEARCH_FUZZ_FEATURE_BUDGET", "20000"))

_seen: set[str] = set()


def check_clip(clip) -> None:
    """Invariants of a clip a parser returned, and of its features if they can be computed."""
    from mocapsearch.core.errors import MotionFileError
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.similarity import score_library

    sk = clip.skeleton
    assert clip.motion.shape == (clip.n_frames, sk.n_channels), (clip.motion.shape, sk.n_channels)
    assert clip.n_frames > 0, "a clip without frames was returned"
    assert np.isfinite(clip.motion).all(), "non-finite motion values were returned"
    assert np.isfinite(clip.frame_time) and clip.frame_time > 0, clip.frame_time
    assert len(sk.names) == len(set(sk.names)) == len(sk.parents) == len(sk.channels)
    assert all(p < i for i, p in enumerate(sk.parents)), "parents[i] < i is broken"
    if clip.n_frames * sk.n_joints > FEATURE_BUDGET:
        return
    try:
        f = compute_features(clip)
    except MotionFileError:  # RoleMappingError included
        return
    for name in ("ap", "sd", "gsd", "radii"):
        assert np.isfinite(getattr(f, name)).all(), f"features {name} not finite"
    assert np.isfinite(f.scale) and f.scale > 0, f.scale
    s = score_library(f.ap, f.sd, f.gsd, f.ap[None], f.sd[None], f.gsd[None], np.zeros(1, int),
                      np.ones(1, bool), mirror=True)
    for t in (0.0, 0.5, 1.0):
        for level in (0, 4, 6):
            sim = s.scores(t, level, mirror=True)[0]
            assert np.all((sim >= 0) & (sim <= 1 + 1e-9)), f"Sim {sim} outside [0, 1]"
            own = s.scores(t, level)[0][0]
            assert abs(own - 1.0) < 1e-9, f"Sim(A, A) = {own!r} at t={t}, L={level}"


def crashed(data: bytes, exc: BaseException) -> None:
    """Save the input of an unexpected exception; re-raise unless keep-going."""
    if not KEEP_GOING:
        raise exc
    tb = traceback.extract_tb(exc.__traceback__)
    where = next((f"{os.path.basename(fr.filename)}:{fr.lineno}" for fr in reversed(tb)
                  if "mocapsearch" in fr.filename or "/core/" in fr.filename), "?")
    key = f"{type(exc).__name__}@{where}"
    if key in _seen:
        return
    _seen.add(key)
    os.makedirs(FINDINGS, exist_ok=True)
    digest = hashlib.sha1(data).hexdigest()[:12]
    stem = key.replace("@", "-").replace(":", "-")
    with open(os.path.join(FINDINGS, f"{stem}-{digest}.input"), "wb") as fh:
        fh.write(data)
    with open(os.path.join(FINDINGS, f"{stem}-{digest}.txt"), "w") as fh:
        fh.write("".join(traceback.format_exception(exc)))
    print(f"\n#### finding {key}: {type(exc).__name__}: {str(exc)[:200]}", file=sys.stderr, flush=True)
