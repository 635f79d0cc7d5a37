"""The method's features of one clip (METHOD.md §3 and §4).

Local features: for each of the five effectors (head, left hand, right hand, left foot,
right foot) the occupancy probability ``AP`` and the per-axis standard deviations ``SD``
of its body-frame position in the 127 latitude/longitude regions of levels 0..6.
Global features: the standard deviations ``σ`` of the pelvis trajectory, in a frame of
the clip's up axis and initial heading, divided by the leg length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MotionFileError
from .motion import along, heading_angles, mirror_descriptor, motion_descriptor, motion_descriptors
from .roles import RoleMap, map_roles
from .skeleton import Clip

__all__ = [
    "EFFECTORS", "BASES", "N_LEVELS", "N_REGIONS", "LEVEL_START", "ClipFeatures",
    "compute_features", "compute_features_many", "region_indices", "MIRROR_EFFECTORS", "HEAD_MIRROR_REGIONS",
    "FEATURE_VERSION", "window_features", "merge_moments",
]

#: Bumped whenever a change alters any stored feature; an index of another version is rebuilt.
FEATURE_VERSION = 2

EFFECTORS = ("head", "left_hand", "right_hand", "left_foot", "right_foot")
BASES = ("neck", "left_upper_arm", "right_upper_arm", "left_upper_leg", "right_upper_leg")
_UPPER = (True, True, True, False, False)
_OUTWARD_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0])  # left limbs: x points outward too
N_LEVELS = 7
N_REGIONS = 2 ** N_LEVELS - 1  # 127
LEVEL_START = np.array([2 ** k - 1 for k in range(N_LEVELS + 1)])  # offsets, last = 127
_N_LAT = np.array([2 ** (k // 2) for k in range(N_LEVELS)])
_N_LON = np.array([2 ** ((k + 1) // 2) for k in range(N_LEVELS)])

#: Effector order of the mirror image: left and right exchange.
MIRROR_EFFECTORS = np.array([0, 2, 1, 4, 3])


def _head_mirror_regions() -> np.ndarray:
    """Region permutation of the head under mirroring: latitude bands reversed per level."""
    perm = np.empty(N_REGIONS, dtype=np.int64)
    for k in range(N_LEVELS):
        n_lat, n_lon = _N_LAT[k], _N_LON[k]
        m = np.arange(n_lat * n_lon)
        b_lat, b_lon = m // n_lon, m % n_lon
        perm[LEVEL_START[k] + m] = LEVEL_START[k] + (n_lat - 1 - b_lat) * n_lon + b_lon
    return perm


HEAD_MIRROR_REGIONS = _head_mirror_regions()

#: The level of each of the 127 regions.
REGION_LEVEL = np.repeat(np.arange(N_LEVELS), 2 ** np.arange(N_LEVELS))

_AXES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1), "+z": (2, 1), "-z": (2, -1)}


@dataclass
class ClipFeatures:
    """Features of one clip.

    Attributes
    ----------
    ap : (5, 127) ndarray
        Occupancy probability per effector and region (levels 0..6 concatenated).
    sd : (5, 127, 3) ndarray
        Population standard deviation of the outward body-frame x, y, z per region.
    gsd : (3,) ndarray
        σ of the normalised pelvis trajectory (right, up, heading).
    radii : (5,) ndarray
        Part radius ρ of each effector.
    scale : float
        Mean leg radius, the global scale.
    up : str
        The up axis used, ``"+y"`` etc.
    local_positions : (F, 5, 3) ndarray
        Outward body-frame effector positions ``p``.
    roles : RoleMap
    motion : (DESCRIPTOR_DIM,) ndarray or None
        The enhanced method's motion descriptor (:mod:`.motion`).
    track : (F, 3) ndarray or None
        The pelvis in the clip's ground frame (right, up, initial heading) in leg lengths
        (the ``g`` of §4); None for a clip read in chunks.
    heading : (F,) ndarray or None
        The upper body's heading per frame (rad, unwrapped; 0 = the initial heading).
    frame_time : float
        Seconds per frame.
    """

    ap: np.ndarray
    sd: np.ndarray
    gsd: np.ndarray
    radii: np.ndarray
    scale: float
    up: str
    local_positions: np.ndarray
    roles: RoleMap
    motion: np.ndarray | None = None
    track: np.ndarray | None = None
    heading: np.ndarray | None = None
    frame_time: float = 0.0

    def mirrored(self) -> "ClipFeatures":
        """Features of the mirror image (METHOD.md §5): left/right exchanged, head bands reversed."""
        ap = self.ap[MIRROR_EFFECTORS].copy()
        sd = self.sd[MIRROR_EFFECTORS].copy()
        ap[0] = ap[0, HEAD_MIRROR_REGIONS]
        sd[0] = sd[0, HEAD_MIRROR_REGIONS]
        lp = self.local_positions[:, MIRROR_EFFECTORS].copy()
        lp[:, 0, 0] *= -1
        motion = None if self.motion is None else mirror_descriptor(self.motion)
        track = None if self.track is None else self.track * np.array([-1.0, 1.0, 1.0])
        heading = None if self.heading is None else -self.heading
        return ClipFeatures(ap, sd, self.gsd.copy(), self.radii[MIRROR_EFFECTORS].copy(),
                            self.scale, self.up, lp, self.roles, motion, track, heading, self.frame_time)


def _normalise(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n[..., None], n


def _fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace rows where ``valid`` is False by the nearest earlier valid row (the first for leading ones)."""
    if valid.all():
        return values
    idx = np.where(valid, np.arange(valid.size), -1)
    np.maximum.accumulate(idx, out=idx)
    idx[idx < 0] = int(np.flatnonzero(valid)[0])
    return values[idx]


def _body_frames(P: dict[str, np.ndarray], path: str, return_valid: bool = False):
    """Per-frame (u, r_upper, r_lower) unit vectors, (F, 3) each, with degenerate frames filled
    (and, with ``return_valid``, whether every frame had its own: none was filled)."""
    u_raw = P["neck"] - P["pelvis"]
    u, u_len = _normalise(u_raw)
    out = []
    all_valid = True
    for left, right in (("left_upper_arm", "right_upper_arm"), ("left_upper_leg", "right_upper_leg")):
        r0 = P[right] - P[left]
        rp = r0 - np.sum(r0 * u, axis=-1, keepdims=True) * u
        rp_len = np.linalg.norm(rp, axis=-1)
        valid = (u_len > 0) & (rp_len > 1e-6 * np.linalg.norm(r0, axis=-1)) & np.isfinite(rp_len)
        if not valid.any():
            raise MotionFileError(
                path, f"no frame has a usable body frame: the {left.split('_', 1)[1].replace('_', ' ')}s "
                "coincide or lie along the spine")
        all_valid = all_valid and bool(valid.all())
        uu = _fill_invalid(u, valid)
        r = _fill_invalid(rp / np.where(rp_len > 0, rp_len, 1.0)[:, None], valid)
        # Re-orthogonalise r to the (possibly borrowed) u.
        r = r - np.sum(r * uu, axis=-1, keepdims=True) * uu
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
        out.append((uu, r))
    return (out, all_valid) if return_valid else out


def part_radius(clip: Clip, base: int, effector: int) -> float:
    """Sum of the OFFSET lengths from ``base`` (exclusive) down to ``effector`` (inclusive); -1 if not an ancestor."""
    sk = clip.skeleton
    total = 0.0
    j = effector
    while j != base:
        if j < 0:
            return -1.0
        total += float(np.linalg.norm(sk.offsets[j]))
        j = int(sk.parents[j])
    return total


def region_indices(local: np.ndarray, levels=None) -> np.ndarray:
    """Global region index (into the 127) of each point at each level.

    Parameters
    ----------
    local : (..., 3) ndarray
        Outward body-frame positions.
    levels : sequence of int, optional
        Only these levels (default: all 7).

    Returns
    -------
    (..., 7) int ndarray (or (..., len(levels)))
    """
    rho = np.linalg.norm(local, axis=-1)
    small = rho < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = np.arcsin(np.clip(local[..., 0] / np.where(small, 1.0, rho), -1.0, 1.0))
    phi = np.arctan2(local[..., 1], local[..., 2])
    theta = np.where(small, 0.0, theta)
    phi = np.where(small, 0.0, phi)
    t = ((theta + np.pi / 2) / np.pi)[..., None]
    f = ((phi + np.pi) / (2 * np.pi))[..., None]
    ks = np.arange(N_LEVELS) if levels is None else np.asarray(levels)
    n_lat, n_lon = _N_LAT[ks], _N_LON[ks]
    b_lat = np.minimum(np.floor(t * n_lat).astype(np.int64), n_lat - 1)
    b_lon = np.minimum(np.floor(f * n_lon).astype(np.int64), n_lon - 1)
    return LEVEL_START[ks] + b_lat * n_lon + b_lon


def _children() -> list[tuple[np.ndarray, np.ndarray]]:
    """For each level k < 6: the two regions of level k + 1 that make up each region of level k
    (each level doubles the latitude bands or the longitude sectors, and the bins nest)."""
    out = []
    for k in range(N_LEVELS - 1):
        m = np.arange(_N_LAT[k] * _N_LON[k])
        b_lat, b_lon = m // _N_LON[k], m % _N_LON[k]
        n_lon1 = _N_LON[k + 1]
        if _N_LON[k + 1] == 2 * _N_LON[k]:
            c1, c2 = b_lat * n_lon1 + 2 * b_lon, b_lat * n_lon1 + 2 * b_lon + 1
        else:
            c1, c2 = 2 * b_lat * n_lon1 + b_lon, (2 * b_lat + 1) * n_lon1 + b_lon
        out.append((LEVEL_START[k + 1] + c1, LEVEL_START[k + 1] + c2))
    return out


_CHILDREN = _children()
_FINEST = N_LEVELS - 1


def merge_moments(na, mean_a, m2a, nb, mean_b, m2b):
    """Count, mean and M2 of two sets of points merged (Chan et al.'s pairwise update):
    counts (...,), means and M2 (..., 3). An empty set (count 0, mean 0) leaves the other as is."""
    n = na + nb
    frac = (nb / np.where(n > 0, n, 1.0))[..., None]
    delta = mean_b - mean_a
    return n, mean_a + delta * frac, m2a + m2b + delta * delta * (na[..., None] * frac)


def fine_regions(local: np.ndarray) -> np.ndarray:
    """The finest level's region (0..63) of each point of ``local`` (..., 3)."""
    return region_indices(local, levels=(_FINEST,))[..., 0] - LEVEL_START[_FINEST]


def cell_moments(local: np.ndarray, segments: np.ndarray | None = None, fine: np.ndarray | None = None):
    """Per (effector, region) cell: count (C,), mean (C, 3) and M2 (C, 3) of the points.

    ``local`` (F, 5, 3) outward positions; C = 5 × 127. The points are binned at the finest
    level only, in two passes (mean, then squared deviations: no cancellation for tight
    clusters); each coarser region is then the merge of its two finer ones (Chan et al.'s
    pairwise update), since the levels' bins nest. Chunks of a streamed clip merge these.
    ``local`` (B, F, 5, 3), B clips of one length (the windows of a take), gives (B, C),
    (B, C, 3), (B, C, 3); so does ``local`` (F, 5, 3) with ``segments`` (F,), the clip
    0..B-1 of each frame (clips of any lengths joined, in order). ``fine``: the points'
    :func:`fine_regions` when known (the windows of a take share their frames').
    """
    batched = local.ndim == 4 or segments is not None
    n_fine = _N_LAT[_FINEST] * _N_LON[_FINEST]
    if segments is not None:
        B = int(segments[-1]) + 1 if len(segments) else 0
        fine = fine_regions(local) if fine is None else fine  # (F, 5)
        offset = (segments[:, None] * 5 + np.arange(5)[None, :]) * n_fine
    else:
        if not batched:
            local = local[None]
        B = local.shape[0]
        fine = fine_regions(local) if fine is None else fine.reshape(local.shape[:-1])  # (B, F, 5)
        offset = (np.arange(B)[:, None, None] * 5 + np.arange(5)[None, None, :]) * n_fine
    idx = (fine + offset).reshape(-1)
    coords = local.reshape(-1, 3)
    n_cells = B * 5 * n_fine
    count_f = np.bincount(idx, minlength=n_cells).astype(np.float64)
    safe = np.where(count_f > 0, count_f, 1.0)
    mean_f = np.empty((n_cells, 3))
    m2_f = np.empty((n_cells, 3))
    for i in range(3):
        mean_f[:, i] = np.bincount(idx, weights=coords[:, i], minlength=n_cells) / safe
        dev = coords[:, i] - mean_f[idx, i]
        m2_f[:, i] = np.bincount(idx, weights=dev * dev, minlength=n_cells)
    count = np.zeros((B * 5, N_REGIONS))
    mean = np.zeros((B * 5, N_REGIONS, 3))
    m2 = np.zeros((B * 5, N_REGIONS, 3))
    s = LEVEL_START[_FINEST]
    count[:, s:] = count_f.reshape(B * 5, n_fine)
    mean[:, s:] = mean_f.reshape(B * 5, n_fine, 3)
    m2[:, s:] = m2_f.reshape(B * 5, n_fine, 3)
    for k in range(_FINEST - 1, -1, -1):
        c1, c2 = _CHILDREN[k]
        r = slice(LEVEL_START[k], LEVEL_START[k + 1])
        count[:, r], mean[:, r], m2[:, r] = merge_moments(count[:, c1], mean[:, c1], m2[:, c1],
                                                          count[:, c2], mean[:, c2], m2[:, c2])
    C = 5 * N_REGIONS
    if batched:
        return count.reshape(B, C), mean.reshape(B, C, 3), m2.reshape(B, C, 3)
    return count.reshape(C), mean.reshape(C, 3), m2.reshape(C, 3)


def region_features(count: np.ndarray, m2: np.ndarray, n_frames: int):
    """AP (5, 127) and population SD (5, 127, 3) from cell counts and M2."""
    sd = np.sqrt(m2 / np.where(count > 0, count, 1.0)[:, None])
    return (count / n_frames).reshape(5, N_REGIONS), sd.reshape(5, N_REGIONS, 3)


def _region_stats(local: np.ndarray):
    """AP (5, 127) and SD (5, 127, 3) from outward positions (F, 5, 3)."""
    count, _, m2 = cell_moments(local)
    return region_features(count, m2, local.shape[0])


def outward_positions(P: dict, frames, radii: np.ndarray) -> np.ndarray:
    """The outward body-frame positions ``p`` (F, 5, 3) of the five effectors (§3).

    ``frames``: ((u, r) upper, (u, r) lower) per frame, from :func:`_body_frames`.
    """
    (u_up, r_up), (u_lo, r_lo) = frames
    w_up, w_lo = cross(u_up, r_up), cross(u_lo, r_lo)
    local = np.empty((len(P["pelvis"]), 5, 3))
    for k, (eff, base) in enumerate(zip(EFFECTORS, BASES)):
        u, r, w = (u_up, r_up, w_up) if _UPPER[k] else (u_lo, r_lo, w_lo)
        d = P[eff] - P[base]
        local[:, k, 0] = np.sum(r * d, axis=-1) * _OUTWARD_SIGN[k] / radii[k]
        local[:, k, 1] = np.sum(u * d, axis=-1) / radii[k]
        local[:, k, 2] = np.sum(w * d, axis=-1) / radii[k]
    return local


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.cross`` of (..., 3) arrays, the same products, without its axis handling (which
    costs more than the products for a clip's few hundred frames)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def static_radii(clip: Clip, roles: RoleMap, path: str) -> np.ndarray:
    """Part radii ρ from the hierarchy's OFFSETs (5,); NaN where they sum below 1e-6 (the
    radius then comes from the motion: the largest |d|)."""
    radii = np.empty(5)
    for k, (eff, base) in enumerate(zip(EFFECTORS, BASES)):
        rho = part_radius(clip, roles.joints[base], roles.joints[eff])
        if rho < 0:
            raise MotionFileError(
                path, f"the {base} joint {roles.names[base]!r} is not an ancestor of the {eff} "
                f"joint {roles.names[eff]!r}; check the role mapping")
        radii[k] = rho if rho >= 1e-6 else np.nan
    return radii


def axis_vector(up_axis: str) -> np.ndarray:
    a, sign = _AXES[up_axis]
    U = np.zeros(3)
    U[a] = sign
    return U


def global_frame(U: np.ndarray, forward) -> tuple[np.ndarray, np.ndarray]:
    """Heading ``h`` and right ``e`` (§4) from the up axis and the upper-body forward of the
    first frame not parallel to it (None if there is none)."""
    has = forward is not None
    h, e = global_frames(U, np.asarray(forward if has else np.zeros(3), dtype=np.float64)[None], np.array([has]))
    return h[0], e[0]


def global_frames(U: np.ndarray, forward: np.ndarray, has: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`global_frame` of many clips at once: ``forward`` (B, 3), ``has`` (B,) False where
    a clip has no forward off the up axis. Returns ``h``, ``e`` (B, 3)."""
    a_vec = np.array([0.0, 0.0, 1.0]) if abs(U[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    f = np.where(has[:, None], forward, a_vec)
    h = f - (f @ U)[:, None] * U
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    return h, cross(h, np.broadcast_to(U, h.shape))


def off_axis(f_up: np.ndarray, U: np.ndarray) -> np.ndarray:
    """(F,) whether each row of ``f_up`` (F, 3) has a projection normal to ``U`` longer than 1e-9
    (a heading can be taken from it)."""
    proj = f_up - (f_up @ U)[:, None] * U
    return np.linalg.norm(proj, axis=-1) > 1e-9


def first_not_along(f_up: np.ndarray, U: np.ndarray):
    """The first row of ``f_up`` (F, 3) off the axis ``U`` (:func:`off_axis`), None if none is."""
    ok = np.flatnonzero(off_axis(f_up, U))
    return f_up[ok[0]] if ok.size else None


def ground_track(pelvis: np.ndarray, U: np.ndarray, h: np.ndarray, e: np.ndarray, scale: float) -> np.ndarray:
    """The pelvis (..., F, 3) in a clip's ground frame (right ``e``, up ``U``, heading ``h``;
    (..., 3) or (3,) each), in leg lengths ``scale``: the ``g`` of §4, (..., F, 3)."""
    return np.stack([along(pelvis, e), along(pelvis, U), along(pelvis, h)], axis=-1) / scale


def check_finite(gsd, local, path) -> None:
    if not (np.isfinite(gsd).all() and np.isfinite(local).all()):
        raise MotionFileError(path, "positions so large that their spread overflows: not a usable clip")


def detect_up_axis(head: np.ndarray, pelvis: np.ndarray) -> str:
    """The signed world axis closest to the mean pelvis-to-head direction."""
    d, n = _normalise(head - pelvis)
    d = d[n > 0]
    return axis_of(d.sum(axis=0) if len(d) else np.array([0.0, 1.0, 0.0]))


def axis_of(direction: np.ndarray) -> str:
    """The signed world axis with the largest dot product with ``direction``."""
    return max(_AXES, key=lambda a: _AXES[a][1] * direction[_AXES[a][0]])


def compute_features(clip: Clip, roles: RoleMap | None = None, up: str | None = None,
                     role_override: dict | None = None) -> ClipFeatures:
    """All features of a clip.

    Parameters
    ----------
    clip : Clip
    roles : RoleMap, optional
        Found with :func:`map_roles` (with ``role_override``) when not given.
    up : str, optional
        ``"+y"``, ``"-z"``, ... to override the detected up axis.

    Raises
    ------
    MotionFileError, RoleMappingError
    """
    path = clip.path or "<memory>"
    if roles is None:
        roles = map_roles(clip, role_override)
    P, frames, radii, local, _ = _frame_features(clip, roles, path)
    return _clip_features(clip, roles, up, P, frames, radii, local, path)


def _frame_features(clip: Clip, roles: RoleMap, path: str):
    """The per-frame part of the features: role joints' positions ``P``, body frames, part
    radii and outward positions, and whether they come from each frame alone (no frame
    borrowed a body frame, no radius came from the motion): then so do those of any run of
    frames."""
    names = list(roles.joints)
    pos = clip.positions([roles.joints[r] for r in names])  # (F, 11, 3)
    if not np.isfinite(pos).all():
        raise MotionFileError(path, "forward kinematics gives non-finite positions")
    P = {r: pos[:, k] for k, r in enumerate(names)}
    frames, all_valid = _body_frames(P, path, return_valid=True)
    radii = static_radii(clip, roles, path)
    from_motion = np.isnan(radii)
    for k in np.flatnonzero(from_motion):
        eff, base = EFFECTORS[k], BASES[k]
        radii[k] = float(np.linalg.norm(P[eff] - P[base], axis=-1).max())
        if radii[k] == 0:
            raise MotionFileError(path, f"the {eff} never leaves its base: the part has no length")
    return P, frames, radii, outward_positions(P, frames, radii), all_valid and not from_motion.any()


def _clip_features(clip, roles, up, P, frames, radii, local, path, stats=None) -> ClipFeatures:
    """The rest of a clip's features from its per-frame ones (``stats``: its AP and SD if known)."""
    ap, sd = _region_stats(local) if stats is None else stats

    # Global features (§4).
    up_axis = up.lower() if up else detect_up_axis(P["head"], P["pelvis"])
    if up_axis not in _AXES:
        raise ValueError(f"up axis must be one of {', '.join(_AXES)}, not {up!r}")
    U = axis_vector(up_axis)
    (u_up, r_up), _ = frames
    fwd = cross(u_up, r_up)
    h, e = global_frame(U, first_not_along(fwd, U))
    scale = float((radii[3] + radii[4]) / 2)
    g = ground_track(P["pelvis"], U, h, e, scale)
    with np.errstate(over="ignore", invalid="ignore"):
        gsd = g.std(axis=0)
    check_finite(gsd, local, path)
    yaw = heading_angles(fwd, e, h)
    motion = motion_descriptor(local, g, yaw, clip.frame_time, gsd)
    return ClipFeatures(ap, sd, gsd, radii, scale, up_axis, local, roles, motion, g, yaw, clip.frame_time)


#: Frames of short clips joined for one pass of the per-frame features (bounds its memory).
_JOIN_FRAMES = 20_000


def compute_features_many(clips: list[Clip], roles: list[RoleMap], up: str | None = None) -> list:
    """:func:`compute_features` of several clips: a ClipFeatures, or the exception it raised, each.

    Clips of one skeleton (the same object: the BVH reader shares a hierarchy's) and role
    map are joined and go through forward kinematics, body frames, outward positions and
    region statistics together, which for clips of a few hundred frames costs a fraction
    of one pass each. The results are those of one clip at a time; a group in which any
    clip would not be computed from its own frames alone (a borrowed body frame, a part
    radius from the motion, an error) is computed one clip at a time instead.
    """
    out: list = [None] * len(clips)
    groups: dict = {}
    for i, (clip, r) in enumerate(zip(clips, roles)):
        groups.setdefault((id(clip.skeleton), tuple(r.joints.items())), []).append(i)
    for members in groups.values():
        for part in _split_by_frames(members, clips):
            if len(part) > 1:
                try:
                    if _features_joined(part, clips, roles, up, out):
                        continue
                except Exception:  # noqa: BLE001 - an error joining them (a clip's, or MemoryError):
                    pass  # one clip at a time, each with its own error
            for i in part:
                try:
                    out[i] = compute_features(clips[i], roles=roles[i], up=up)
                except Exception as exc:  # noqa: BLE001 - the caller reports each clip's own error
                    out[i] = exc
    return out


def _split_by_frames(members: list[int], clips: list[Clip]) -> list[list[int]]:
    parts, part, n = [], [], 0
    for i in members:
        f = clips[i].n_frames
        if part and n + f > _JOIN_FRAMES:
            parts.append(part)
            part, n = [], 0
        part.append(i)
        n += f
    return parts + ([part] if part else [])


def _features_joined(part, clips, roles, up, out) -> bool:
    """The features of clips ``part`` joined (see :func:`compute_features_many`); False if not possible."""
    first = clips[part[0]]
    sk, r = first.skeleton, roles[part[0]]
    lengths = np.array([clips[i].n_frames for i in part])
    if (lengths == 0).any():
        return False
    joined = Clip(sk, np.concatenate([clips[i].motion for i in part]), first.frame_time, first.path)
    with np.errstate(all="ignore"):  # an error here: each clip meets its own on its own
        P, frames, radii, local, own = _frame_features(joined, r, first.path or "<memory>")
    if not own or not np.isfinite(local).all():
        return False
    ends = np.cumsum(lengths)
    starts = ends - lengths
    count, _, m2 = cell_moments(local, segments=np.repeat(np.arange(len(part)), lengths))
    sd_all = np.sqrt(m2 / np.where(count > 0, count, 1.0)[..., None])
    for b, (i, s, e) in enumerate(zip(part, starts.tolist(), ends.tolist())):
        clip = clips[i]
        Pi = {k: v[s:e] for k, v in P.items()}
        fi = tuple((u[s:e], rr[s:e]) for u, rr in frames)
        stats = ((count[b] / (e - s)).reshape(5, N_REGIONS), sd_all[b].reshape(5, N_REGIONS, 3))
        try:
            out[i] = _clip_features(clip, r, up, Pi, fi, radii.copy(), local[s:e], clip.path or "<memory>", stats)
        except Exception as exc:  # noqa: BLE001
            out[i] = exc
    return True


#: Frames (windows × window length) the window features handle per batch: bounds the memory
#: of the gathered windows (about 2 kB a frame) whatever the take's length.
_WINDOW_BATCH_FRAMES = 60_000


def window_features(take: Clip, feats: ClipFeatures, ranges: np.ndarray) -> dict | None:
    """The features of the windows ``ranges`` (W, 2) ``[start, stop)`` of a take, all at once.

    Each window gets the features :func:`compute_features` gives a clip of just its frames
    with the take's roles and up axis (``feats``); here the per-frame work (forward
    kinematics, body frames, outward positions) is done once for the take and each batch of
    windows of one length is reduced together. Returns columns ``ap`` (W, 5, 127), ``sd``
    (W, 5, 127, 3), ``gsd`` (W, 3), ``radii`` (W, 5), ``scale`` (W,), ``motion`` (W, D), or
    None when a window would not be computed from the take's frames as they are (a frame
    without a usable body frame, whose fill depends on the window, or a part radius from the
    motion): the caller then computes each window on its own.
    """
    P, frames, radii, local, own = _frame_features(take, feats.roles, take.path or "<memory>")
    if not own:
        return None
    fine = fine_regions(local)  # (F, 5): a window's points are some of the take's
    U = axis_vector(feats.up)
    (u_up, r_up), _ = frames
    fwd = cross(u_up, r_up)
    ok = off_axis(fwd, U)
    F = take.n_frames
    # First frame at or after each frame whose forward is not along the up axis (F if none).
    next_ok = np.minimum.accumulate(np.where(ok, np.arange(F), F)[::-1])[::-1]
    pelvis = P["pelvis"]
    scale = feats.scale
    W = len(ranges)
    out = {"ap": np.empty((W, 5, N_REGIONS)), "sd": np.empty((W, 5, N_REGIONS, 3)), "gsd": np.empty((W, 3)),
           "radii": np.broadcast_to(radii, (W, 5)).copy(), "scale": np.full(W, scale),
           "motion": np.empty((W, feats.motion.shape[0])), "finite": np.empty(W, dtype=bool)}
    lengths = ranges[:, 1] - ranges[:, 0]
    for n in np.unique(lengths):
        rows = np.flatnonzero(lengths == n)
        per = max(1, _WINDOW_BATCH_FRAMES // int(n))
        for k in range(0, len(rows), per):
            sel = rows[k:k + per]
            S = ranges[sel, 0]
            idx = S[:, None] + np.arange(n)  # (B, n)
            first = next_ok[S]
            has = first < S + n
            # Each window's ground frame from its first usable forward, as for a clip of its own.
            h, e = global_frames(U, fwd[np.minimum(first, F - 1)], has)
            g = ground_track(pelvis[idx], U, h, e, scale)  # (B, n, 3)
            with np.errstate(over="ignore", invalid="ignore"):
                gsd = g.std(axis=1)
            yaw = heading_angles(fwd[idx], e, h)
            loc = local[idx]  # (B, n, 5, 3)
            count, _, m2 = cell_moments(loc, fine=fine[idx])
            B = len(sel)
            sd = np.sqrt(m2 / np.where(count > 0, count, 1.0)[..., None])
            out["ap"][sel] = (count / n).reshape(B, 5, N_REGIONS)
            out["sd"][sel] = sd.reshape(B, 5, N_REGIONS, 3)
            out["gsd"][sel] = gsd
            out["finite"][sel] = np.isfinite(gsd).all(axis=1) & np.isfinite(loc).all(axis=(1, 2, 3))
            out["motion"][sel] = motion_descriptors(loc, g, yaw, take.frame_time, gsd)
    return out
