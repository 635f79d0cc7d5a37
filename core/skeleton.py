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
#: The two axes a rotation about each axis mixes, in right-handed order.
_PLANE = ((1, 2), (2, 0), (0, 1))

#: Frames computed at once by forward kinematics; bounds memory on very long clips.
FK_CHUNK = 65536  # frames at once; lowered for rigs with many joints (see positions)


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
        # Frames per step: the batched temporaries are (frames, needed joints, 3, 3).
        # A block's temporaries, about 500 bytes a joint and frame, stay in the CPU's cache:
        # 2.3x faster than blocks of 20k frames on a long clip (bench_core's FK figure).
        chunk = max(256, min(FK_CHUNK, 20_000 // max(_plan(sk, wanted).K, 1)))
        for start in range(0, max(n, 1), chunk):
            block = motion[start:start + chunk]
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


class _FKPlan:
    """What FK of some wanted joints needs, worked out once per skeleton and joint set.

    The needed joints (the wanted ones and their ancestors) are renumbered 0..K-1 and
    grouped by depth, so FK runs one batched step per depth level rather than one per joint:
    a handful of numpy calls per clip whatever its joint count.
    """

    def __init__(self, sk: Skeleton, wanted: tuple[int, ...]):
        need = set()
        parents = sk.parents.tolist()
        for j in wanted:
            while j >= 0 and j not in need:  # up to the first joint already needed: linear in joints
                need.add(j)
                j = parents[j]
        order = sorted(need)  # parents come first (parents[i] < i)
        compact = {j: k for k, j in enumerate(order)}
        K = len(order)
        self.K = K
        self.parent = np.array([compact.get(int(sk.parents[j]), -1) for j in order], dtype=np.int64)
        self.wanted = np.array([compact[j] for j in wanted], dtype=np.int64)
        self.offsets = sk.offsets[order]
        has_child = np.zeros(K, dtype=bool)
        has_child[self.parent[self.parent >= 0]] = True
        depth = np.zeros(K, dtype=np.int64)
        for k in range(K):
            if self.parent[k] >= 0:
                depth[k] = depth[self.parent[k]] + 1
        # The joints of each depth, ascending (one pass: a 20,000-joint chain has as many depths).
        by_depth = np.argsort(depth, kind="stable")
        self.levels = np.split(by_depth, np.cumsum(np.bincount(depth))[:-1]) if K else []
        # Position channels replace the OFFSET component they name.
        pos_joint, pos_axis, pos_col = [], [], []
        # Rotation channels (their order and columns) of the joints whose children are needed.
        rotations: dict[int, tuple[str, list[int]]] = {}
        for k, j in enumerate(order):
            start = sk.channel_slice(j).start
            rot_axes, rot_cols = [], []
            for c, name in enumerate(sk.channels[j]):
                if name.endswith("position"):
                    pos_joint.append(k)
                    pos_axis.append(_AXIS[name[0]])
                    pos_col.append(start + c)
                else:
                    rot_axes.append(name[0])
                    rot_cols.append(start + c)
            if has_child[k] and rot_axes:
                rotations[k] = ("".join(rot_axes), rot_cols)
        self.pos = (np.array(pos_joint, dtype=np.int64), np.array(pos_axis, dtype=np.int64),
                    np.array(pos_col, dtype=np.int64))
        # Per depth level: the joints whose world rotation is needed, their parents, and their
        # rotation channels grouped by order: (positions among the level's joints or None for
        # all of them, the order, the channels' columns (k, len(order))).
        self.rot_levels = []
        for idx in self.levels:
            ks = idx[has_child[idx]]
            if not ks.size:
                self.rot_levels.append(None)
                continue
            by_order: dict[str, list[int]] = {}
            for i, k in enumerate(ks.tolist()):
                if k in rotations:
                    by_order.setdefault(rotations[k][0], []).append(i)
            level_groups = [(None if len(sel) == ks.size else np.array(sel), key,
                             np.array([rotations[int(ks[i])][1] for i in sel]))
                            for key, sel in by_order.items()]
            self.rot_levels.append((ks, self.parent[ks], level_groups))
        self.pre = self.post = None
        if sk.pre is not None:
            self.pre, self.post = sk.pre[order], sk.post[order]


def _plan(sk: Skeleton, wanted: list[int]) -> _FKPlan:
    cache = sk.__dict__.setdefault("_fk_plans", {})
    # The offsets are part of the key: a copied skeleton whose offsets were then changed
    # (copy.deepcopy copies this cache too) must not reuse the plan of the old ones.
    key = (tuple(wanted), sk.offsets.tobytes(), sk.parents.tobytes())
    plan = cache.get(key)
    if plan is None:
        if len(cache) > 8:
            cache.clear()
        plan = cache[key] = _FKPlan(sk, tuple(wanted))
    return plan


def _mix_columns(M: np.ndarray, axis: int, c: np.ndarray, s: np.ndarray) -> None:
    """``M ← M · R_axis`` in place, frames last: ``M`` (k, 3, 3, n), cosines and sines (k, n).

    An elementary rotation mixes only two columns of ``M``: four products a matrix element,
    each a numpy operation on rows of ``n`` contiguous frames.
    """
    u, v = _PLANE[axis]
    mu = M[:, :, u].copy()
    mv = M[:, :, v]
    c = c[:, None]
    s = s[:, None]
    M[:, :, u] = c * mu + s * mv
    M[:, :, v] = c * mv - s * mu


def _forward_kinematics(sk: Skeleton, motion: np.ndarray, wanted: list[int]) -> np.ndarray:
    """FK of one block of frames (F, C) -> (F, len(wanted), 3), batched per depth level.

    The arrays are laid out frames last ((joints, 3, 3, frames)), so that every numpy
    operation runs over rows of contiguous frames rather than over 3×3 matrices.
    """
    plan = _plan(sk, wanted)
    n = motion.shape[0]
    K = plan.K
    m = np.ascontiguousarray(motion.T)  # (C, n)
    t = np.empty((K, 3, n))
    t[:] = plan.offsets[:, :, None]
    pj, pa, pc = plan.pos
    if pj.size:
        t[pj, pa] = m[pc]
    # A joint's world rotation is its parent's times its channels' rotations in order
    # (identity for a root's parent), applied one elementary rotation at a time.
    P = np.empty((K, 3, n))
    W = np.empty((K, 3, 3, n))
    for d, idx in enumerate(plan.levels):
        if d == 0:
            P[idx] = t[idx]
        else:
            par = plan.parent[idx]
            Wp, tk = W[par], t[idx]
            P[idx] = P[par] + Wp[:, :, 0] * tk[:, None, 0] + Wp[:, :, 1] * tk[:, None, 1] + Wp[:, :, 2] * tk[:, None, 2]
        rot = plan.rot_levels[d]
        if rot is None:
            continue
        ks, parents, groups = rot
        if d == 0:
            Wk = np.zeros((len(ks), 3, 3, n))
            Wk[:, [0, 1, 2], [0, 1, 2]] = 1.0
        else:
            Wk = W[parents]
        if plan.pre is not None:  # an ASF bone's axis: the local rotation is pre · R · post
            Wk = np.einsum("kimn,kmj->kijn", Wk, plan.pre[ks])
        for sel, order, cols in groups:
            a = np.radians(m[cols])  # (k, len(order), n)
            c, s = np.cos(a), np.sin(a)
            G = Wk if sel is None else Wk[sel]
            for i, axis in enumerate(order):
                _mix_columns(G, _AXIS[axis], c[:, i], s[:, i])
            if sel is not None:
                Wk[sel] = G
        if plan.post is not None:
            Wk = np.einsum("kimn,kmj->kijn", Wk, plan.post[ks])
        W[ks] = Wk
    return P[plan.wanted].transpose(2, 0, 1)
