"""The features of a huge BVH file in bounded memory: read, FK and statistics chunk by chunk.

:func:`compute_features` holds a whole clip (its motion, then its positions) in memory, a few
kilobytes a frame. For files above :data:`STREAM_BYTES` the index uses
:func:`stream_bvh_features` instead: the motion is converted a chunk of lines at a time,
each chunk goes through forward kinematics for the eleven role joints, and what the features
need is accumulated, so memory does not grow with the clip's length:

* per (effector, region) cell: count, mean and M2 of the body-frame position, merged over
  chunks (Chan et al.'s pairwise update), which gives AP and the population SD;
* the pelvis trajectory's mean and 3x3 scatter matrix, from which the spread along any
  axis is ``sqrt(vᵀ C v)``: so σ needs the up axis and heading only at the end;
* the sum of the pelvis-to-head directions (the up axis), and for each world axis the
  upper-body forward of the first frame that is not parallel to it (the heading);
* the last valid body frame of each part, carried into the next chunk (METHOD.md §3).

The results equal :func:`compute_features` to rounding (a test compares them on real clips
cut into small chunks).
"""

from __future__ import annotations

import hashlib
import io
import os

import numpy as np

from .bvh import _HEADER_END, _diagnose_motion, decode_text, parse_header
from .errors import MotionFileError
from .motion import RATE, heading_angles, motion_descriptor
from .features import (
    N_REGIONS, ClipFeatures, _body_frames, _normalise, axis_of, axis_vector, cell_moments,
    check_finite, first_not_along, global_frame, ground_track, merge_moments, outward_positions,
    region_features, static_radii,
)
from .roles import map_roles
from .skeleton import Clip

__all__ = ["STREAM_BYTES", "stream_bvh_features"]

#: Files larger than this are indexed by streaming.
STREAM_BYTES = 64 << 20
#: Bytes of motion lines converted at once.
CHUNK_BYTES = 8 << 20
_N_CELLS = 5 * N_REGIONS


class _Moments:
    """Count, mean and M2 of values merged chunk by chunk (Chan et al.)."""

    def __init__(self, shape):
        self.n = np.zeros(shape[:1])
        self.mean = np.zeros(shape)
        self.m2 = np.zeros(shape)

    def merge(self, n, mean, m2):
        self.n, self.mean, self.m2 = merge_moments(self.n, self.mean, self.m2, n, mean, m2)


def _chunks(fh, rest: bytes, chunk_bytes: int, digest):
    """Blocks of whole lines from an open file, starting with ``rest`` (already read)."""
    buf = rest
    while True:
        more = fh.read(chunk_bytes)
        if more:
            digest.update(more)
            buf += more
            cut = buf.rfind(b"\n")
            if cut < 0 or len(buf) < chunk_bytes:
                continue
            yield buf[: cut + 1]
            buf = buf[cut + 1:]
        else:
            if buf:
                yield buf
            return


def stream_bvh_features(path: str, role_override: dict | None = None, up: str | None = None,
                        chunk_bytes: int = CHUNK_BYTES):
    """Features of a BVH file read in chunks.

    Returns
    -------
    (ClipFeatures, n_frames, frame_time, n_joints, sha256 hex) or None
        None when the clip needs the whole-clip path (a part radius that comes from the motion,
        or a first chunk with no usable body frame); the caller then uses compute_features.

    Raises
    ------
    MotionFileError, RoleMappingError
        As :func:`mocapsearch.core.bvh.read_bvh` and :func:`compute_features` would.
    """
    path = os.fspath(path)
    digest = hashlib.sha256()
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise MotionFileError(path, f"cannot be read: {exc.strerror or exc}") from None
    with fh:
        head = b""
        while True:
            block = fh.read(1 << 20)
            digest.update(block)
            head += block
            if not block or _HEADER_END.search(head):
                break
        if head[:2] in (b"\xff\xfe", b"\xfe\xff") or head[:3] == b"\xef\xbb\xbf" or (
                b"\r" in head and b"\n" not in head):
            return None  # other encodings and CR-only line ends: the whole-file path normalises them
        data = decode_text(head, path)
        skeleton, n_frames, frame_time, pos, lineno = parse_header(data, path)
        n_channels = skeleton.n_channels
        acc = None
        frames = 0
        line = lineno
        for block in _chunks(fh, data[pos:], chunk_bytes, digest):
            if not block.strip():
                line += block.count(b"\n")
                continue
            try:
                motion = np.loadtxt(io.BytesIO(block), dtype=np.float64, comments=None, ndmin=2)
            except ValueError:
                motion = None
            bad = (motion is None or motion.shape[1] != n_channels or not np.isfinite(motion).all()
                   or frames + motion.shape[0] > n_frames)
            if bad:
                # Name the line: walk this block as the whole-file reader would.
                _diagnose_motion(block, n_frames, n_channels, path, line + 1, frame_offset=frames)
                raise MotionFileError(path, "the motion data could not be read", line + 1)
            clip = Clip(skeleton, motion, frame_time, path=path)
            if acc is None:
                acc = _Accumulator(clip, role_override, path, n_frames)
                if acc.fallback:
                    return None
            if not acc.add(clip):
                return None
            frames += motion.shape[0]
            line += block.count(b"\n")
        if frames < n_frames:
            raise MotionFileError(
                path, f"the header declares {n_frames} frames but the file ends after {frames} (truncated?)", line)
    feats = acc.result(up)
    return feats, n_frames, frame_time, skeleton.n_joints, digest.hexdigest()


#: At most this many frames are kept for the motion descriptor of a streamed clip: a long
#: one is thinned further than to RATE fps (its descriptor then sees slower signals).
DESCRIPTOR_FRAMES = 65536


class _Accumulator:
    def __init__(self, clip: Clip, role_override, path, n_frames: int):
        self.path = path
        self.roles = map_roles(clip, role_override)
        self.names = list(self.roles.joints)
        self.joints = [self.roles.joints[r] for r in self.names]
        self.radii = static_radii(clip, self.roles, path)
        self.fallback = bool(np.isnan(self.radii).any())  # a radius that comes from the whole motion
        self.cells = _Moments((_N_CELLS, 3))
        self.pelvis = _Moments((1, 3))
        self.pelvis_scatter = np.zeros((3, 3))
        self.up_sum = np.zeros(3)
        self.heading = {}  # world axis -> upper-body forward of the first frame not along it
        self.carry = None  # positions (dict of (1, 3)) of the last valid frame of each part
        self.n = 0
        # Every step-th frame, for the motion descriptor (which resamples to RATE fps anyway).
        self.step = max(1, int(1.0 / (clip.frame_time * RATE))) if clip.frame_time > 0 else 1
        self.step = max(self.step, -(-n_frames // DESCRIPTOR_FRAMES))
        self.frame_time = clip.frame_time
        self.kept = []  # (local (k, 5, 3), pelvis (k, 3), upper forward (k, 3)) float32 per chunk

    def add(self, clip: Clip) -> bool:
        pos = clip.positions(self.joints)
        if not np.isfinite(pos).all():
            raise MotionFileError(self.path, "forward kinematics gives non-finite positions")
        P = {r: pos[:, k] for k, r in enumerate(self.names)}
        f = pos.shape[0]
        # Carry the last valid frame of each part in front (in time order), so degenerate
        # frames at the chunk's start borrow from the frame before it (METHOD.md §3).
        extra = 0
        if self.carry is not None:
            extra = len(self.carry)
            P = {r: np.concatenate([np.stack([c[r] for c in self.carry]), P[r]]) for r in self.names}
        try:
            (u_up, r_up), (u_lo, r_lo) = _body_frames(P, self.path)
        except MotionFileError:
            if self.carry is None:
                return False  # no valid frame yet: the whole-clip path decides
            raise
        self._remember_valid(P)
        if extra:
            P = {r: v[extra:] for r, v in P.items()}
            u_up, r_up, u_lo, r_lo = (a[extra:] for a in (u_up, r_up, u_lo, r_lo))
        local = outward_positions(P, ((u_up, r_up), (u_lo, r_lo)), self.radii)
        self.cells.merge(*cell_moments(local))
        keep = slice((-self.n) % self.step, None, self.step)  # global frame numbers divisible by step
        self.kept.append((local[keep].astype(np.float32), P["pelvis"][keep].astype(np.float32),
                          np.cross(u_up[keep], r_up[keep]).astype(np.float32)))
        # Pelvis: mean and scatter (Chan's update for a covariance matrix).
        p = P["pelvis"]
        mean = p.mean(axis=0)
        dev = p - mean
        scatter = dev.T @ dev
        n0 = self.n
        delta = mean - self.pelvis.mean[0]
        tot = n0 + f
        self.pelvis_scatter += scatter + np.outer(delta, delta) * (n0 * f / tot)
        self.pelvis.mean[0] += delta * f / tot
        d, n = _normalise(P["head"] - P["pelvis"])
        self.up_sum += d[n > 0].sum(axis=0)
        f_up = np.cross(u_up, r_up)
        for axis in range(3):
            if axis not in self.heading:
                fwd = first_not_along(f_up, np.eye(3)[axis])
                if fwd is not None:
                    self.heading[axis] = fwd
        self.n = tot
        return True

    def _remember_valid(self, P):
        """Keep the positions of the last frame valid for each part (for the next chunk)."""
        keep = []
        u_raw = P["neck"] - P["pelvis"]
        u, u_len = _normalise(u_raw)
        for left, right in (("left_upper_arm", "right_upper_arm"), ("left_upper_leg", "right_upper_leg")):
            r0 = P[right] - P[left]
            rp = r0 - np.sum(r0 * u, axis=-1, keepdims=True) * u
            valid = (u_len > 0) & (np.linalg.norm(rp, axis=-1) > 1e-6 * np.linalg.norm(r0, axis=-1))
            k = int(np.flatnonzero(valid)[-1])
            keep.append((k, {r: P[r][k] for r in self.names}))
        keep.sort(key=lambda kv: kv[0])
        self.carry = [kv[1] for kv in keep]

    def result(self, up: str | None) -> ClipFeatures:
        ap, sd = region_features(self.cells.n, self.cells.m2, self.n)
        up_axis = up.lower() if up else axis_of(self.up_sum)
        U = axis_vector(up_axis)
        h, e = global_frame(U, self.heading.get(int(np.flatnonzero(U)[0])))
        scale = float((self.radii[3] + self.radii[4]) / 2)
        cov = self.pelvis_scatter / self.n  # the spread along v is sqrt(vᵀ C v)
        with np.errstate(over="ignore", invalid="ignore"):
            gsd = np.sqrt(np.maximum([v @ cov @ v for v in (e, U, h)], 0.0)) / scale
        empty = np.zeros((0, 5, 3))  # the per-frame positions are exactly what is not kept
        check_finite(gsd, empty, self.path)
        local, pelvis, fwd = (np.concatenate([k[i] for k in self.kept]).astype(np.float64) for i in range(3))
        g = ground_track(pelvis, U, h, e, scale)
        ft = self.frame_time * self.step
        rate = min(RATE, 1.0 / ft) if ft > 0 else RATE
        motion = motion_descriptor(local, g, heading_angles(fwd, e, h), ft, gsd, rate)
        return ClipFeatures(ap, sd, gsd, self.radii.copy(), scale, up_axis, empty, self.roles, motion)
