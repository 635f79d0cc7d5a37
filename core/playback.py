"""Playback of several clips on one timeline, and their positions made comparable.

:class:`Playback` is the clock (time, speed, loop, play/pause) the player view asks for the
frame of each clip; :func:`display_positions` puts a clip in a common display frame
(X right, Y forward, Z up, leg length 1, starting over the origin, feet on the floor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .events import EventGroup
from .features import EFFECTORS, ClipFeatures
from .skeleton import Clip

__all__ = ["Playback", "DisplayClip", "display_clip", "SPEEDS"]

#: Speeds offered by the player.
SPEEDS = (0.25, 0.5, 1.0, 1.5, 2.0, 4.0)
_AXES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1), "+z": (2, 1), "-z": (2, -1)}


@dataclass
class DisplayClip:
    """A clip ready to draw.

    Attributes
    ----------
    positions : (F, J, 3) float32 ndarray, display frame (X right, Y forward, Z up), legs = 1.
    bones : (B, 2) int ndarray, joint pairs to connect.
    effectors : (5,) int ndarray, joints of head, hands and feet (METHOD.md order).
    frame_time : float
    name : str
    first_frame : int
        The clip's frame shown as frame 0: the start of the range shown (0 for a whole clip).
    joints : (J,) int ndarray or None
        The skeleton's joint each shown joint is (a dummy root that only carries the body's
        travel is not shown); None: all of them, in order.
    """

    positions: np.ndarray
    bones: np.ndarray
    effectors: np.ndarray
    frame_time: float
    name: str
    first_frame: int = 0
    joints: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def duration(self) -> float:
        return max(self.n_frames - 1, 0) * self.frame_time


def display_clip(clip: Clip, features: ClipFeatures, name: str = "",
                 frames: tuple[int, int] | None = None) -> DisplayClip:
    """World positions of every joint, normalised for side-by-side display.

    ``frames``: only frames ``[start, stop)`` (the matched stretch of a long take), which then
    play from their own start, placed and turned as a clip of their own would be.
    """
    start, stop = (0, clip.n_frames) if frames is None else (int(frames[0]), int(frames[1]))
    pos = clip.positions(frames=slice(start, stop))  # (F, J, 3)
    a, sign = _AXES[features.up]
    U = np.zeros(3)
    U[a] = sign
    pelvis = pos[:, features.roles.joints["pelvis"]]
    # The clip's own heading at the start (as for the global features): faces +Y on screen.
    f0 = np.cross(*_upper_frame(pos[0], features))
    h = f0 - (f0 @ U) * U
    if np.linalg.norm(h) < 1e-9:
        h = np.array([0.0, 0.0, 1.0]) if abs(U[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        h = h - (h @ U) * U
    h /= np.linalg.norm(h)
    e = np.cross(h, U)
    rel = pos - pelvis[0]
    out = np.stack([rel @ e, rel @ h, pos @ U], axis=-1) / features.scale
    bones = np.array([(int(p), j) for j, p in enumerate(clip.skeleton.parents) if p >= 0],
                     dtype=np.int64).reshape(-1, 2)
    eff = np.array([features.roles.joints[r] for r in EFFECTORS], dtype=np.int64)
    out, bones, eff, joints = _body_only(out, bones, eff, clip.skeleton.parents, features.roles.joints["pelvis"])
    out[..., 2] -= out[..., 2].min()  # lowest point of the clip on the floor
    return DisplayClip(out.astype(np.float32), bones, eff, clip.frame_time, name, start, joints)


def _body_only(out, bones, eff, parents, pelvis):
    """Leave out the joints above the pelvis that lead only to it: a dummy root (Bandai-Namco's
    joint_Root, a MotionBuilder Reference, an Unreal root) that stays on the floor while the
    body travels drew a line from the hips to it and widened the framing. ``out`` (F, J, 3);
    returns (positions, bones, effectors) renumbered, and the joints kept (None: all)."""
    children = np.bincount(bones[:, 0], minlength=out.shape[1])
    drop = []
    j = int(parents[pelvis])
    while j >= 0 and children[j] == 1:
        drop.append(j)
        j = int(parents[j])
    if not drop:
        return out, bones, eff, None
    used = np.ones(out.shape[1], dtype=bool)
    used[drop] = False
    bones = bones[used[bones[:, 0]]]
    new = np.cumsum(used) - 1
    return out[:, used], new[bones], new[eff], np.flatnonzero(used)


def _upper_frame(p0: np.ndarray, features: ClipFeatures):
    j = features.roles.joints
    u = p0[j["neck"]] - p0[j["pelvis"]]
    u /= max(np.linalg.norm(u), 1e-12)
    r = p0[j["right_upper_arm"]] - p0[j["left_upper_arm"]]
    r = r - (r @ u) * u
    r /= max(np.linalg.norm(r), 1e-12)
    return u, r


class Playback:
    """One clock for several clips.

    Time runs in seconds from 0 to the longest clip's duration; each clip shows its frame at
    that time (held on its last frame once it ends). Events: ``time`` (the time moved) and
    ``state`` (playing, speed or loop changed).
    """

    def __init__(self):
        self.events = EventGroup("time", "state")
        self.clips: list[DisplayClip] = []
        self.time = 0.0
        self.playing = False
        self.speed = 1.0
        self.loop = True

    # -- content -------------------------------------------------------------------------
    def set_clips(self, clips: list[DisplayClip], start: float = 0.0) -> None:
        self.clips = list(clips)
        self.time = min(max(start, 0.0), self.duration)
        self.events.time.emit(self.time)

    @property
    def duration(self) -> float:
        return max((c.duration for c in self.clips), default=0.0)

    @property
    def frame_time(self) -> float:
        """The step of frame stepping: the first clip's (the query's) frame time."""
        return self.clips[0].frame_time if self.clips else 1 / 30

    def frame_of(self, i: int) -> int:
        c = self.clips[i]
        return int(min(round(self.time / c.frame_time), c.n_frames - 1)) if c.n_frames else 0

    @property
    def frame(self) -> int:
        """Frame of the first clip."""
        return self.frame_of(0) if self.clips else 0

    # -- control -------------------------------------------------------------------------
    def play(self) -> None:
        if not self.playing and self.clips:
            if self.time >= self.duration and not self.loop:
                self.time = 0.0
            self.playing = True
            self.events.state.emit()

    def pause(self) -> None:
        if self.playing:
            self.playing = False
            self.events.state.emit()

    def toggle(self) -> None:
        self.pause() if self.playing else self.play()

    def set_speed(self, speed: float) -> None:
        speed = float(min(4.0, max(0.25, speed)))
        if speed != self.speed:
            self.speed = speed
            self.events.state.emit()

    def set_loop(self, loop: bool) -> None:
        if bool(loop) != self.loop:
            self.loop = bool(loop)
            self.events.state.emit()

    def seek(self, time: float) -> None:
        t = min(max(float(time), 0.0), self.duration)
        if t != self.time:
            self.time = t
            self.events.time.emit(t)

    def seek_frame(self, frame: int) -> None:
        self.seek(frame * self.frame_time)

    def step(self, frames: int = 1) -> None:
        """Move by whole frames of the first clip (pauses playback)."""
        self.pause()
        self.seek_frame(self.frame + frames)

    def advance(self, wall_seconds: float) -> None:
        """Move the clock by elapsed wall time × speed (the view calls this per drawn frame)."""
        if not self.playing or not self.clips:
            return
        d = self.duration
        t = self.time + wall_seconds * self.speed
        if t > d:
            if self.loop and d > 0:
                t = t % d
            else:
                t = d
                self.playing = False
                self.events.state.emit()
        self.time = t
        self.events.time.emit(t)
