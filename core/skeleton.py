"""Skeletons and clips as plain arrays, and vectorised forward kinematics.

A skeleton is arrays: joint ``names`` (J,), ``parents`` (J,) with -1 for a root and
``parents[i] < i`` (depth-first file order), rest ``offsets`` (J, 3), and each joint's
channel names in the order written. A clip is a skeleton plus a ``motion`` array
(F, C) of channel values and a frame time.

Each joint's local transform is ``T(t) · pre · R · post`` (METHOD.md §1): ``t`` is the
OFFSET with every position channel replacing the component it names, ``R`` the product
of the rotation channels in the order they are listed (degrees), and ``pre``/``post``
fixed matrices that are the identity for BVH and ``C`` / ``C⁻¹`` for an ASF bone's axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Skeleton", "Clip", "CHANNEL_NAMES", "rotation_matrices"]

#: Channel names as BVH writes them.
CHANNEL_NAMES = (
    "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation",
)
_AXIS = {"X": 0, "Y": 1, "Z": 2}

#: Frames computed at once by forward kinematics; bounds memory on very long clips.
FK_CHUNK = 65536


@dataclass
class Skeleton:
    """The hierarchy of a clip.

    Attributes
    ----------
    names : list of str, (J,)
    parents : (J,) int ndarray, -1 for a root; ``parents[i] < i``.
    offsets : (J, 3) float ndarray, rest offsets from the parent, in file units.
    channels : list of tuple of str, (J,)
        Channel names of each joint in file order (``"Zrotation"``, ...).
    end_sites : list of (int, (3,) ndarray)
        The End Site leaves: parent joint index and OFFSET.
    pre, post : (J, 3, 3) float ndarrays or None
        Fixed rotations around the channel rotation (ASF axis); None means identity.
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: list[tuple[int, np.ndarray]] = field(default_factory=list)
    pre: np.ndarray | None = None
    post: np.ndarray | None = None

    def __post_init__(self):
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        starts = np.zeros(len(self.names) + 1, dtype=np.int64)
        np.cumsum([len(c) for c in self.channels], out=starts[1:])
        self._channel_start = starts

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return int(self._channel_start[-1])

    def channel_slice(self, j: int) -> slice:
        """Columns of joint ``j``'s channels in a motion row."""
        return slice(int(self._channel_start[j]), int(self._channel_start[j + 1]))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def ancestors(self, j: int) -> list[int]:
        """Joints from ``j``'s parent up to its root."""
        out = []
        p = int(self.parents[j])
        while p >= 0:
            out.append(p)
            p = int(self.parents[p])
        return out

    def has_children(self, j: int) -> bool:
        return bool(np.any(self.parents == j)) or any(p == j for p, _ in self.end_sites)


@dataclass
class Clip:
    """A skeleton and its motion.

    Attributes
    ----------
    skeleton : Skeleton
    motion : (F, C) float ndarray
        Channel values per frame; rotations in degrees.
    frame_time : float
        Seconds per frame.
    path : str or None
        The file it was read from.
    source_format : str
        ``"bvh"`` or ``"asf"``.
    """

    skeleton: Skeleton
    motion: np.ndarray
    frame_time: float
    path: str | None = None
    source_format: str = "bvh"

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time if self.frame_time > 0 else 0.0

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def positions(self, joints=None, frames=None) -> np.ndarray:
        """World positions by forward kinematics.

        Parameters
        ----------
        joints : sequence of int, optional
            Joints wanted (default: all). Only they and their ancestors are computed.
        frames : slice or index array, optional
            Frames wanted (default: all).

        Returns
        -------
        (F, len(joints), 3) float64 ndarray
        """
        sk = self.skeleton
        wanted = list(range(sk.n_joints)) if joints is None else [int(j) for j in joints]
        motion = self.motion if frames is None else self.motion[frames]
        n = motion.shape[0]
        out = np.empty((n, len(wanted), 3))
        for start in range(0, max(n, 1), FK_CHUNK):
            block = motion[start:start + FK_CHUNK]
            if block.shape[0]:
                out[start:start + block.shape[0]] = _forward_kinematics(sk, block, wanted)
        return out


def rotation_matrices(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Right-handed rotations about one axis, (F,) degrees -> (F, 3, 3)."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def _local(sk: Skeleton, j: int, motion: np.ndarray, with_rotation: bool = True):
    """Local translation (F, 3) and rotation (F, 3, 3) or None of joint ``j``.

    Without ``with_rotation`` only the translation is computed (a joint none of whose
    children is needed).
    """
    n = motion.shape[0]
    cols = sk.channel_slice(j)
    t = np.broadcast_to(sk.offsets[j], (n, 3))
    rot = None
    replaced = False
    for k, name in enumerate(sk.channels[j]):
        values = motion[:, cols.start + k]
        axis = _AXIS[name[0]]
        if name.endswith("position"):
            if not replaced:
                t = t.copy()
                replaced = True
            t[:, axis] = values
        elif with_rotation:
            r = rotation_matrices(axis, values)
            rot = r if rot is None else rot @ r
    if not with_rotation:
        return t, None
    if sk.pre is not None:
        pre, post = sk.pre[j], sk.post[j]
        rot = np.broadcast_to(pre, (n, 3, 3)) if rot is None else pre @ rot
        rot = rot @ post
    return t, rot


def _forward_kinematics(sk: Skeleton, motion: np.ndarray, wanted: list[int]) -> np.ndarray:
    """FK of one block of frames; one loop over joints, vectorised over frames."""
    wanted_set = set(wanted)
    need = set()
    for j in wanted:
        if j not in need:
            need.add(j)
            need.update(sk.ancestors(j))
    order = sorted(need)  # parents come first (parents[i] < i)
    # World rotations and positions are kept only while a needed child is pending,
    # so a rig of hundreds of joints over many frames stays within memory.
    pending: dict[int, int] = {}
    for j in order:
        p = int(sk.parents[j])
        if p >= 0:
            pending[p] = pending.get(p, 0) + 1
    n = motion.shape[0]
    pos: dict[int, np.ndarray] = {}
    rot: dict[int, np.ndarray | None] = {}
    result = np.empty((n, len(wanted), 3))
    slots: dict[int, list[int]] = {}
    for k, j in enumerate(wanted):
        slots.setdefault(j, []).append(k)
    for j in order:
        has_kids = pending.get(j, 0) > 0
        t, r = _local(sk, j, motion, with_rotation=has_kids)
        p = int(sk.parents[j])
        if p < 0:
            here = np.array(t, dtype=np.float64)
            world = r
        else:
            pr = rot[p]
            here = pos[p] + (t if pr is None else np.einsum("fij,fj->fi", pr, t))
            world = None if not has_kids else (r if pr is None else (pr if r is None else pr @ r))
            pending[p] -= 1
            if pending[p] == 0:
                del rot[p], pos[p]
        for k in slots.get(j, ()):
            result[:, k] = here
        if has_kids:
            rot[j] = world
            pos[j] = here
    return result
