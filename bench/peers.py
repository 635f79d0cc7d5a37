"""Peer BVH libraries doing the same job (read + forward kinematics to world positions), for
the indexing benchmark. Each uses its library the way its documentation shows.

* ``bvh`` (0.3): parses; has no FK, so world positions come from a per-frame loop of 4x4
  matrices over its channel accessors (what its users write).
* ``bvhio``: ``readAsHierarchy``, then ``loadPose(frame)`` and ``PositionWorld`` per joint.
"""

from __future__ import annotations

import math

import numpy as np


def available() -> dict:
    out = {}
    try:
        import bvh  # noqa: F401

        out["bvh"] = bvh_positions
    except ImportError:
        pass
    try:
        import bvhio  # noqa: F401

        out["bvhio"] = bvhio_positions
    except ImportError:
        pass
    return out


def _rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def bvh_positions(path: str) -> int:
    """Frames converted to world positions with the ``bvh`` package; returns the frame count.

    ``bvh`` parses the file and gives the channel layout; it has no FK, so the values go to
    numpy and a per-frame loop composes 3x3 rotations down the hierarchy.
    """
    from bvh import Bvh

    with open(path) as fh:
        mocap = Bvh(fh.read())
    names = mocap.get_joints_names()
    index = {n: k for k, n in enumerate(names)}
    parent = []
    for n in names:
        p = mocap.joint_parent(n)
        parent.append(index[p.name] if p is not None else -1)
    offsets = [np.array(mocap.joint_offset(n), dtype=float) for n in names]
    channels = [mocap.joint_channels(n) for n in names]
    starts = np.cumsum([0] + [len(c) for c in channels])
    values = np.array(mocap.frames, dtype=float)
    for row in values:
        rot, pos = [None] * len(names), [None] * len(names)
        for k in range(len(names)):
            t = offsets[k].copy()
            R = np.eye(3)
            for ch, v in zip(channels[k], row[starts[k]:starts[k + 1]]):
                if ch.endswith("position"):
                    t["XYZ".index(ch[0])] = v
                else:
                    R = R @ _rot(ch[0], v)
            p = parent[k]
            if p < 0:
                rot[k], pos[k] = R, t
            else:
                rot[k], pos[k] = rot[p] @ R, pos[p] + rot[p] @ t
    return mocap.nframes


def bvhio_positions(path: str) -> int:
    import bvhio

    frames = bvhio.readAsBvh(path).FrameCount
    root = bvhio.readAsHierarchy(path)
    joints = [j[0] for j in root.layout()]
    for f in range(frames):
        root.loadPose(f)
        for j in joints:
            j.PositionWorld
    return frames
