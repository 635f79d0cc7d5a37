"""The motion descriptor of the enhanced method: how the effectors and the pelvis move.

The paper's features say *where* each effector spends its time (occupancy and spread per
region) and how far the pelvis wanders. They do not say how fast anything moves, whether
a hand oscillates or rises once, whether the two hands move together, or whether the body
turns or steps sideways, and that is most of what tells a wave from a raise, or a sidestep
from a walk, across styles. This module summarises a clip in a fixed-length vector of
such statistics (``DESCRIPTOR_DIM`` numbers), computed once when a clip is indexed:

=========  ====  =======================================================================
block      dims  what (per effector j and body-frame axis i where it says 15)
=========  ====  =======================================================================
mean        15   mean outward body-frame position ``p`` (METHOD.md §3), in part radii
std         15   its standard deviation
range       15   the 5th..95th percentile range
speed        5   mean speed |dp/dt| (radii per second)
vstd        15   standard deviation of dp/dt
accel        5   mean |d²p/dt²| / 10
coupling     4   correlation of the speeds: both hands, both feet, each hand with the
                 opposite foot (left hand - right foot, right hand - left foot)
zero_cross  15   sign changes of dp/dt per second (oscillation: a wave changes direction
                 several times a second, a raise twice per clip)
pelvis_vel   6   body-frame pelvis velocity (leg lengths per second): forward mean, |forward|
                 mean, sideways mean, |sideways| mean, |vertical| mean, vertical std
turning      4   heading rate (rad/s): mean and mean of its absolute value; heading change
                 over the clip and its absolute value (rad)
pelvis_sd    3   the paper's σ of the pelvis trajectory (METHOD.md §4)
height       2   std and range of the pelvis height (leg lengths)
=========  ====  =======================================================================

The first ``LOCAL_DIM`` numbers describe the effectors (the *local* part, weighed by
``t``), the rest the whole body's path (the *global* part, weighed by ``1 - t``).

All signals are first resampled to ``RATE`` frames per second (linear interpolation), so
clips captured at 30, 60 or 120 fps give the same numbers. :data:`MIRROR_INDEX` and
:data:`MIRROR_SIGN` give the descriptor of the mirror image (left and right exchanged,
sideways and turning negated), as exactly as METHOD.md §5 defines the mirror of the
paper's features.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "RATE", "BLOCKS", "BLOCK_TITLES", "DESCRIPTOR_DIM", "LOCAL_DIM", "MIRROR_INDEX", "MIRROR_SIGN",
    "motion_descriptor", "motion_descriptors", "mirror_descriptor", "resample", "heading_angles", "along",
]

#: Frames per second the signals are resampled to before any statistic.
RATE = 30.0

#: (name, dims) in descriptor order.
BLOCKS = (
    ("mean", 15), ("std", 15), ("range", 15), ("speed", 5), ("vstd", 15), ("accel", 5),
    ("coupling", 4), ("zero_cross", 15),
    ("pelvis_vel", 6), ("turning", 4), ("pelvis_sd", 3), ("height", 2),
)
#: What each block says, in a few words a user reads (the table above), by block name.
BLOCK_TITLES = {
    "mean": "where the effectors are", "std": "how far they spread", "range": "how far they reach",
    "speed": "speed", "vstd": "velocity variation", "accel": "acceleration",
    "coupling": "limbs moving together", "zero_cross": "oscillation",
    "pelvis_vel": "pelvis velocity", "turning": "turning", "pelvis_sd": "pelvis spread",
    "height": "pelvis height",
}
DESCRIPTOR_DIM = sum(n for _, n in BLOCKS)  # 104
LOCAL_DIM = sum(n for name, n in BLOCKS[:8])  # 89

_EFF_MIRROR = np.array([0, 2, 1, 4, 3])  # head, left hand <-> right hand, left foot <-> right foot
#: Velocity components smaller than this (part radii per second) do not count as a direction.
_STILL = 0.05


def _mirror_map() -> tuple[np.ndarray, np.ndarray]:
    index, sign = [], []
    start = 0
    per_coord = (_EFF_MIRROR[:, None] * 3 + np.arange(3)).ravel()  # (15,) source of each slot
    for name, n in BLOCKS:
        if n == 15:
            idx = start + per_coord
            sg = np.ones(15)
            if name == "mean":
                sg[0] = -1.0  # the head's x is the character's right: it flips
        elif n == 5:
            idx = start + _EFF_MIRROR
            sg = np.ones(5)
        elif name == "coupling":
            idx = start + np.array([0, 1, 3, 2])
            sg = np.ones(4)
        elif name == "pelvis_vel":
            idx = start + np.arange(6)
            sg = np.array([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])
        elif name == "turning":
            idx = start + np.arange(4)
            sg = np.array([-1.0, 1.0, -1.0, 1.0])
        else:
            idx = start + np.arange(n)
            sg = np.ones(n)
        index.append(idx)
        sign.append(sg)
        start += n
    return np.concatenate(index), np.concatenate(sign)


#: ``mirror(d) = d[MIRROR_INDEX] * MIRROR_SIGN``.
MIRROR_INDEX, MIRROR_SIGN = _mirror_map()


def mirror_descriptor(d: np.ndarray) -> np.ndarray:
    """The descriptor(s) of the mirror image, (..., DESCRIPTOR_DIM)."""
    return d[..., MIRROR_INDEX] * MIRROR_SIGN


def resample(x: np.ndarray, frame_time: float, rate: float = RATE) -> np.ndarray:
    """``x`` (F, ...) sampled every ``frame_time`` seconds, linearly resampled to ``rate`` fps."""
    n_frames = len(x)
    if n_frames < 2 or frame_time <= 0:
        return np.asarray(x, dtype=np.float64)
    duration = (n_frames - 1) * frame_time
    n = max(2, int(round(duration * rate)) + 1)
    if n == n_frames:  # at the rate already: the samples are the frames (x·1 + x'·0 below)
        return np.asarray(x, dtype=np.float64)
    pos = np.linspace(0.0, n_frames - 1, n)
    i0 = np.minimum(pos.astype(np.int64), n_frames - 2)
    w = (pos - i0).reshape((-1,) + (1,) * (x.ndim - 1))
    return x[i0] * (1.0 - w) + x[i0 + 1] * w


def along(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The component of each row of ``x`` (..., F, 3) along ``v`` ((..., 3) or (3,)): (..., F)."""
    return np.einsum("...nk,...k->...n", x, v)


def heading_angles(forward: np.ndarray, e: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Per-frame heading (rad, unwrapped) of the upper-body forward ``forward`` (F, 3) in the
    clip's ground frame (right ``e``, initial heading ``h``): 0 = the initial heading, positive
    towards the right. Batched: ``forward`` (B, F, 3) with ``e``, ``h`` (B, 3) gives (B, F)."""
    return np.unwrap(np.arctan2(along(forward, e), along(forward, h)), axis=-1)


def _percentiles(x: np.ndarray, qs) -> list[np.ndarray]:
    """``numpy.percentile(x, 100 * q, axis=1)`` for each q (its default linear method, the same
    arithmetic), from one sort: the numpy function's own overhead is most of its time here."""
    s = np.sort(x, axis=1)
    n = s.shape[1]
    out = []
    for q in qs:
        v = (n - 1) * q
        lo = int(np.floor(v))
        t = v - lo
        a, b = s[:, lo], s[:, min(lo + 1, n - 1)]
        d = b - a
        out.append(b - d * (1 - t) if t >= 0.5 else a + d * t)
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Correlation of ``a`` and ``b`` (B, T, ...) along T, (B, ...); 0 where either does not vary."""
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    den = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    ok = den > 1e-12
    return np.where(ok, (a * b).sum(axis=1) / np.where(ok, den, 1.0), 0.0)


def _sq3(v: np.ndarray) -> np.ndarray:
    """``(v * v).sum(axis=-1)`` of (..., 3), the same sums in the same order, without numpy's
    slow reduction over so short an axis."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return x * x + y * y + z * z


def _sign_changes(v: np.ndarray) -> np.ndarray:
    """Sign changes of each column of ``v`` (B, T, K) along T, ignoring samples below ``_STILL``."""
    s = (v > _STILL).view(np.int8) - (v < -_STILL).view(np.int8)  # -1, 0 (still), 1
    if s.shape[1] == 0:
        return np.zeros((v.shape[0], v.shape[2]))
    # The sign of the last non-still sample so far: the running maximum of 4·t + sign + 1
    # over the non-still samples t carries that sign in its two low bits.
    t = np.arange(s.shape[1], dtype=np.int32 if s.shape[1] < 1 << 28 else np.int64)[None, :, None] << 2
    code = np.where(s != 0, t + s + 1, -1)
    last = np.maximum.accumulate(code, axis=1)
    held = np.where(last >= 0, (last & 3) - 1, 0).astype(np.int8)
    return ((held[:, 1:] != held[:, :-1]) & (held[:, :-1] != 0) & (held[:, 1:] != 0)).sum(axis=1).astype(float)


def motion_descriptor(local: np.ndarray, pelvis: np.ndarray, heading: np.ndarray,
                      frame_time: float, pelvis_sd: np.ndarray, rate: float = RATE) -> np.ndarray:
    """The descriptor (DESCRIPTOR_DIM,) of one clip.

    Parameters
    ----------
    local : (F, 5, 3) outward body-frame effector positions (METHOD.md §3), part radii.
    pelvis : (F, 3) pelvis in the clip's ground frame (right, up, initial heading), leg lengths
        (the ``g`` of METHOD.md §4).
    heading : (F,) heading angles (rad, unwrapped), see :func:`heading_angles`.
    frame_time : seconds per frame.
    pelvis_sd : (3,) the paper's σ.
    rate : the rate the signals are resampled to; lower only for a huge clip read in chunks,
        whose frames are thinned to bound memory (core/streaming.py).
    """
    return motion_descriptors(np.asarray(local)[None], np.asarray(pelvis)[None], np.asarray(heading)[None],
                              frame_time, np.asarray(pelvis_sd)[None], rate)[0]


def motion_descriptors(local: np.ndarray, pelvis: np.ndarray, heading: np.ndarray,
                       frame_time: float, pelvis_sd: np.ndarray, rate: float = RATE) -> np.ndarray:
    """The descriptors (B, DESCRIPTOR_DIM) of B clips of one length F (the windows of one
    length of a take): ``local`` (B, F, 5, 3), ``pelvis`` (B, F, 3), ``heading`` (B, F),
    ``pelvis_sd`` (B, 3); see :func:`motion_descriptor`, which is this with B = 1."""
    B, F = np.shape(heading)
    # One resampling of all 19 signals (frames first).
    sig = np.concatenate([np.reshape(local, (B, F, 15)), pelvis, np.reshape(heading, (B, F, 1))], axis=2)
    sig = np.swapaxes(resample(np.swapaxes(sig.astype(np.float64, copy=False), 0, 1), frame_time, rate), 0, 1)
    n = sig.shape[1]
    X = sig[:, :, :15]
    loc = X.reshape(B, n, 5, 3)
    g = sig[:, :, 15:18]
    yaw = sig[:, :, 18]
    dt = 1.0 / rate
    out = []
    out.append(X.mean(axis=1))
    out.append(X.std(axis=1))
    lo, hi = _percentiles(X, (0.05, 0.95))
    out.append(hi - lo)
    if n >= 3:
        v = np.diff(loc, axis=1) / dt
        a = np.diff(v, axis=1) / dt
    else:  # a single frame (or two) does not move
        v = np.zeros((B, 1, 5, 3))
        a = np.zeros((B, 1, 5, 3))
    speed = np.sqrt(_sq3(v))
    vv = v.reshape(B, v.shape[1], 15)
    out.append(speed.mean(axis=1))
    out.append(vv.std(axis=1))
    out.append(np.sqrt(_sq3(a)).mean(axis=1) / 10.0)
    # Both hands, both feet, each hand with the opposite foot.
    out.append(_corr(speed[:, :, [1, 3, 1, 2]], speed[:, :, [2, 4, 4, 3]]))
    duration = max(n * dt, dt)
    out.append(_sign_changes(vv - vv.mean(axis=1, keepdims=True)) / duration)

    if n >= 2:
        gv = np.diff(g, axis=1) / dt
        yaw_rate = np.diff(yaw, axis=1) / dt
        yy = yaw[:, :-1]
    else:
        gv, yaw_rate, yy = np.zeros((B, 1, 3)), np.zeros((B, 1)), yaw[:, :1]
    sin, cos = np.sin(yy), np.cos(yy)
    fwd = gv[..., 0] * sin + gv[..., 2] * cos
    side = gv[..., 0] * cos - gv[..., 2] * sin
    out.append(np.stack([fwd.mean(axis=1), np.abs(fwd).mean(axis=1), side.mean(axis=1),
                         np.abs(side).mean(axis=1), np.abs(gv[..., 1]).mean(axis=1), gv[..., 1].std(axis=1)], axis=1))
    turn = yaw[:, -1] - yaw[:, 0]
    out.append(np.stack([yaw_rate.mean(axis=1), np.abs(yaw_rate).mean(axis=1), turn, np.abs(turn)], axis=1))
    out.append(np.asarray(pelvis_sd, dtype=np.float64).reshape(B, 3))
    h = g[..., 1]
    out.append(np.stack([h.std(axis=1), h.max(axis=1) - h.min(axis=1)], axis=1))
    d = np.concatenate(out, axis=1)
    assert d.shape == (B, DESCRIPTOR_DIM)
    return d
