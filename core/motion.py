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
    "motion_descriptor", "mirror_descriptor", "resample", "heading_angles",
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
    pos = np.linspace(0.0, n_frames - 1, n)
    i0 = np.minimum(pos.astype(np.int64), n_frames - 2)
    w = (pos - i0).reshape((-1,) + (1,) * (x.ndim - 1))
    return x[i0] * (1.0 - w) + x[i0 + 1] * w


def heading_angles(forward: np.ndarray, e: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Per-frame heading (rad, unwrapped) of the upper-body forward ``forward`` (F, 3) in the
    clip's ground frame (right ``e``, initial heading ``h``): 0 = the initial heading, positive
    towards the right."""
    return np.unwrap(np.arctan2(forward @ e, forward @ h))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 1e-12 else 0.0


def _sign_changes(v: np.ndarray) -> np.ndarray:
    """Sign changes of each column of ``v`` (T, K), ignoring samples below ``_STILL``."""
    s = np.where(np.abs(v) > _STILL, np.sign(v), 0.0)
    if len(s) == 0:
        return np.zeros(v.shape[1])
    t = np.arange(len(s))[:, None]
    last = np.maximum.accumulate(np.where(s != 0, t, -1), axis=0)  # last non-still sample
    held = np.where(last >= 0, np.take_along_axis(s, np.maximum(last, 0), axis=0), 0.0)
    return ((held[1:] != held[:-1]) & (held[:-1] != 0) & (held[1:] != 0)).sum(axis=0).astype(float)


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
    loc = resample(np.asarray(local, dtype=np.float64), frame_time, rate)
    g = resample(np.asarray(pelvis, dtype=np.float64), frame_time, rate)
    yaw = resample(np.asarray(heading, dtype=np.float64), frame_time, rate)
    dt = 1.0 / rate
    n = len(loc)
    X = loc.reshape(n, 15)
    out = []
    out.append(X.mean(axis=0))
    out.append(X.std(axis=0))
    lo, hi = np.percentile(X, [5.0, 95.0], axis=0)
    out.append(hi - lo)
    if n >= 3:
        v = np.diff(loc, axis=0) / dt
        a = np.diff(v, axis=0) / dt
    else:  # a single frame (or two) does not move
        v = np.zeros((1, 5, 3))
        a = np.zeros((1, 5, 3))
    speed = np.linalg.norm(v, axis=-1)
    out.append(speed.mean(axis=0))
    out.append(v.reshape(len(v), 15).std(axis=0))
    out.append(np.linalg.norm(a, axis=-1).mean(axis=0) / 10.0)
    out.append(np.array([_corr(speed[:, 1], speed[:, 2]), _corr(speed[:, 3], speed[:, 4]),
                         _corr(speed[:, 1], speed[:, 4]), _corr(speed[:, 2], speed[:, 3])]))
    duration = max(n * dt, dt)
    vv = v.reshape(len(v), 15)
    out.append(_sign_changes(vv - vv.mean(axis=0)) / duration)

    if n >= 2:
        gv = np.diff(g, axis=0) / dt
        yaw_rate = np.diff(yaw) / dt
        yy = yaw[:-1]
    else:
        gv, yaw_rate, yy = np.zeros((1, 3)), np.zeros(1), yaw[:1]
    fwd = gv[:, 0] * np.sin(yy) + gv[:, 2] * np.cos(yy)
    side = gv[:, 0] * np.cos(yy) - gv[:, 2] * np.sin(yy)
    out.append(np.array([fwd.mean(), np.abs(fwd).mean(), side.mean(), np.abs(side).mean(),
                         np.abs(gv[:, 1]).mean(), gv[:, 1].std()]))
    turn = float(yaw[-1] - yaw[0])
    out.append(np.array([yaw_rate.mean(), np.abs(yaw_rate).mean(), turn, abs(turn)]))
    out.append(np.asarray(pelvis_sd, dtype=np.float64))
    out.append(np.array([g[:, 1].std(), g[:, 1].max() - g[:, 1].min()]))
    d = np.concatenate(out)
    assert d.shape == (DESCRIPTOR_DIM,)
    return d
