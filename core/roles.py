"""Finding the eleven joints the method needs (METHOD.md §2).

By name first: a joint name is normalised (case, ``_ - .`` and spaces, and a ``prefix:``
ignored) and matched whole against a list per role, tried in order. Where names fail,
by topology: the pelvis is where two legs and the spine branch, and so on. A mapping
given by the user overrides both. The result says, for each role, which joint was chosen
and how.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass

import numpy as np

from .errors import MotionFileError, RoleMappingError
from .skeleton import Clip, Skeleton

__all__ = ["ROLES", "RoleMap", "map_roles", "normalise_name", "load_role_override"]

ROLES = (
    "pelvis", "neck", "head",
    "left_upper_arm", "left_hand", "right_upper_arm", "right_hand",
    "left_upper_leg", "left_foot", "right_upper_leg", "right_foot",
)


def _sided(stems: list[str], side: str) -> list[str]:
    """Names of a limb joint with the side written in every usual way."""
    word = "left" if side == "l" else "right"
    out = []
    for stem in stems:
        out += [word + stem, stem + side, stem + word, side + stem, "bip01" + side + stem]
    return out


# Per role, normalised names tried in order (the first present wins).
_NAMES: dict[str, list[str]] = {
    "pelvis": ["hips", "hip", "pelvis", "bip01pelvis", "bip001pelvis", "root"],
    "neck": ["neck", "neck1", "lowerneck", "neck01", "neckbase", "bip01neck", "bip001neck"],
    "head": ["head", "bip01head", "bip001head"],
}
for _s in ("l", "r"):
    _w = "left" if _s == "l" else "right"
    _NAMES[f"{_w}_upper_arm"] = (
        [_w + "arm", "upperarm" + _s, "upperarm" + _w, _w + "upperarm", _s + "upperarm",
         _s + "humerus", _w + "humerus", "bip01" + _s + "upperarm", "bip001" + _s + "upperarm",
         _s + "shoulder", "shoulder" + _s, "arm" + _s, _s + "arm"]
    )
    _NAMES[f"{_w}_hand"] = (
        _sided(["hand"], _s) + [_s + "wrist", "wrist" + _s, _w + "wrist", "bip001" + _s + "hand"]
    )
    _NAMES[f"{_w}_upper_leg"] = (
        [_w + "upleg", "upperleg" + _s, _w + "upperleg", _s + "upperleg", _s + "upleg",
         _s + "femur", _w + "femur", "thigh" + _s, _w + "thigh", _s + "thigh",
         "bip01" + _s + "thigh", "bip001" + _s + "thigh", _s + "hip", "hip" + _s, "upleg" + _s]
    )
    _NAMES[f"{_w}_foot"] = (
        _sided(["foot"], _s) + [_s + "ankle", "ankle" + _s, _w + "ankle", "bip001" + _s + "foot"]
    )

_STRIP = re.compile(r"[\s_\-.]+")


def normalise_name(name: str) -> str:
    """Lower case, without ``_ - .``, spaces, or a ``prefix:`` (``mixamorig:LeftArm`` -> ``leftarm``)."""
    if ":" in name:
        name = name.rsplit(":", 1)[1]
    return _STRIP.sub("", name).lower()


@dataclass
class RoleMap:
    """The joints chosen for the method's roles.

    Attributes
    ----------
    joints : dict role -> joint index
    names : dict role -> joint name
    how : dict role -> "name", "topology" or "override"
    """

    joints: dict[str, int]
    names: dict[str, str]
    how: dict[str, str]

    def indices(self, roles=ROLES) -> list[int]:
        return [self.joints[r] for r in roles]

    def to_json(self) -> str:
        return json.dumps({r: [self.names[r], self.how[r]] for r in ROLES})

    @classmethod
    def from_json(cls, text: str, skeleton: Skeleton | None = None) -> "RoleMap":
        d = json.loads(text)
        names = {r: v[0] for r, v in d.items()}
        how = {r: v[1] for r, v in d.items()}
        joints = {r: skeleton.index(n) for r, n in names.items()} if skeleton else {}
        return cls(joints, names, how)

    def describe(self) -> list[str]:
        return [f"{r:<16} {self.names[r]:<24} ({self.how[r]})" for r in ROLES]


def load_role_override(path) -> dict[str, str]:
    """Read a user's mapping file: JSON or TOML, ``{role: joint name}``.

    A TOML file may hold the pairs at the top or under ``[roles]``.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            text = fh.read()
    except OSError as exc:
        raise MotionFileError(path, f"cannot read the role mapping file: {exc.strerror or exc}") from None
    try:
        if path.lower().endswith(".toml"):
            try:
                import tomllib
            except ImportError:  # Python 3.10
                import tomli as tomllib

            data = tomllib.loads(text.decode("utf-8"))
        else:
            data = json.loads(text.decode("utf-8"))
    except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
        raise MotionFileError(path, f"the role mapping is not valid {'TOML' if path.endswith('.toml') else 'JSON'}: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("roles"), dict):
        data = data["roles"]
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise MotionFileError(path, "the role mapping must map role names to joint names")
    unknown = sorted(set(data) - set(ROLES))
    if unknown:
        raise MotionFileError(path, f"unknown role(s) {', '.join(unknown)}; roles are {', '.join(ROLES)}")
    return dict(data)


def map_roles(clip: Clip, override: dict[str, str] | None = None) -> RoleMap:
    """Find the eleven roles of ``clip``'s skeleton.

    Raises
    ------
    RoleMappingError
        If some roles cannot be found; the message lists them.
    """
    sk = clip.skeleton
    path = clip.path or "<memory>"
    joints: dict[str, int] = {}
    how: dict[str, str] = {}
    for role, name in (override or {}).items():
        if role not in ROLES:
            raise RoleMappingError(path, f"unknown role {role!r} in the mapping override")
        if name not in sk.names:
            raise RoleMappingError(path, f"the mapping sets {role} to {name!r}, which is not a joint of this clip")
        joints[role] = sk.index(name)
        how[role] = "override"

    normal = {}
    for j, n in enumerate(sk.names):
        normal.setdefault(normalise_name(n), j)
    used = set(joints.values())
    for role in ROLES:
        if role in joints:
            continue
        for candidate in _NAMES[role]:
            j = normal.get(candidate)
            if j is not None and j not in used:
                joints[role] = j
                how[role] = "name"
                used.add(j)
                break

    if len(joints) < len(ROLES):
        _by_topology(clip, joints, how)
    missing = [r for r in ROLES if r not in joints]
    if missing:
        raise RoleMappingError(
            path,
            f"cannot find the joint(s) for {', '.join(missing)} by name or topology; "
            "give them in a role mapping file: --roles FILE, with JSON such as "
            '{"left_hand": "L_Wrist", ...} (mocapsearch info CLIP lists the joints)')
    return RoleMap(joints, {r: sk.names[j] for r, j in joints.items()}, how)


def _chain(sk: Skeleton, j: int) -> list[int]:
    """Follow first children from ``j`` down to a leaf; the joints visited."""
    chain = [j]
    while True:
        kids = sk.children(chain[-1])
        if not kids:
            return chain
        chain.append(kids[0])


def _first_frame_with_end_sites(clip: Clip) -> tuple[np.ndarray, dict[int, int]]:
    """World positions at frame 0 of every joint and End Site (End Sites appended as extra rows).

    Returns the (J + E, 3) positions and, per joint, the row of its first End Site.
    """
    sk = clip.skeleton
    names = list(sk.names) + [f"<end {k}>" for k in range(len(sk.end_sites))]
    parents = np.concatenate([sk.parents, [p for p, _ in sk.end_sites]]).astype(np.int64)
    offsets = np.concatenate([sk.offsets, np.array([o for _, o in sk.end_sites]).reshape(-1, 3)])
    channels = list(sk.channels) + [()] * len(sk.end_sites)
    pre = post = None
    if sk.pre is not None:
        eye = np.broadcast_to(np.eye(3), (len(sk.end_sites), 3, 3))
        pre, post = np.concatenate([sk.pre, eye]), np.concatenate([sk.post, eye])
    ext = Skeleton(names, parents, offsets, channels, [], pre, post)
    pos = Clip(ext, clip.motion[:1], clip.frame_time).positions()[0]
    end_of = {}
    for k, (p, _) in enumerate(sk.end_sites):
        end_of.setdefault(p, sk.n_joints + k)
    return pos, end_of


def _limb(chain: list[int], pos: np.ndarray, nxt: dict[int, int]) -> tuple[int, int] | None:
    """(base, effector) of a limb chain: the two longest consecutive segments are
    upper arm + forearm (or thigh + shin); the effector is the joint after them."""
    points = chain + ([nxt[chain[-1]]] if chain[-1] in nxt else [])
    if len(points) < 3:
        return None
    seg = np.linalg.norm(np.diff(pos[points], axis=0), axis=1)
    pair = seg[:-1] + seg[1:]
    # Of the effectors, only joints count (not an End Site).
    pair = pair[: max(0, len(chain) - 2)]
    if pair.size == 0:
        return None
    i = int(np.argmax(pair))
    return chain[i], chain[i + 2]


def _by_topology(clip: Clip, joints: dict, how: dict) -> None:
    """Fill the roles still missing from the shape of the skeleton (METHOD.md §2)."""
    sk = clip.skeleton
    n = sk.n_joints
    pos, end_of = _first_frame_with_end_sites(clip)
    subtree = np.ones(n, dtype=int)
    for j in range(n - 1, 0, -1):
        if sk.parents[j] >= 0:
            subtree[sk.parents[j]] += subtree[j]
    nxt = {}  # the point after each joint along its chain: first child, else its End Site
    for j in range(n):
        kids = sk.children(j)
        if kids:
            nxt[j] = kids[0]
        elif j in end_of:
            nxt[j] = end_of[j]

    def found(role, j):
        if role not in joints and j not in joints.values():
            joints[role] = int(j)
            how[role] = "topology"

    pelvis = joints.get("pelvis")
    if pelvis is None:
        branching = [j for j in range(n) if len(sk.children(j)) >= 3]
        if not branching:
            return
        pelvis = branching[0]
    kids = sk.children(pelvis)
    if len(kids) < 3:
        return
    # The spine is the child with the largest subtree; the legs, the two others that
    # reach lowest along the pelvis-to-spine-end direction.
    spine = max(kids, key=lambda k: subtree[k])
    up = pos[_chain(sk, spine)[-1]] - pos[pelvis]
    if np.linalg.norm(up) < 1e-9:
        return
    up = up / np.linalg.norm(up)
    legs = sorted((k for k in kids if k != spine), key=lambda k: float((pos[_chain(sk, k)[-1]] - pos[pelvis]) @ up))[:2]
    # The upper spine: the first joint along the spine with three or more children.
    chest = spine
    while len(sk.children(chest)) == 1:
        chest = sk.children(chest)[0]
    chest_kids = sk.children(chest)
    if len(chest_kids) < 3:
        return
    # Arms: the two longest chains (a raised arm may reach above the head, so height
    # cannot tell them); the head: the highest-reaching of the rest.
    def length(k):
        pts = _chain(sk, k)
        pts = pts + ([nxt[pts[-1]]] if pts[-1] in nxt else [])
        return float(np.linalg.norm(np.diff(pos[pts], axis=0), axis=1).sum())

    arms = sorted(chest_kids, key=length, reverse=True)[:2]
    head_chain = max((k for k in chest_kids if k not in arms),
                     key=lambda k: float((pos[_chain(sk, k)[-1]] - pos[chest]) @ up))
    leg_parts = [_limb(_chain(sk, k), pos, nxt) for k in legs]
    arm_parts = [_limb(_chain(sk, k), pos, nxt) for k in arms]
    if None in leg_parts or None in arm_parts:
        return
    # Forward: the mean of the two ankle-to-toe vectors, made horizontal; right = f x u.
    fwd = np.zeros(3)
    for _, foot in leg_parts:
        if foot in nxt:
            fwd += pos[nxt[foot]] - pos[foot]
    fwd -= (fwd @ up) * up
    if np.linalg.norm(fwd) < 1e-9:
        return
    right = np.cross(fwd, up)

    def side(part):
        return float((pos[part[1]] - pos[pelvis]) @ right)

    found("pelvis", pelvis)
    hc = _chain(sk, head_chain)
    found("neck", hc[0])
    if len(hc) > 1:
        found("head", hc[1])
    (r_leg, l_leg) = sorted(leg_parts, key=side, reverse=True)
    (r_arm, l_arm) = sorted(arm_parts, key=side, reverse=True)
    for role_side, (base, eff) in (("right", r_leg), ("left", l_leg)):
        found(f"{role_side}_upper_leg", base)
        found(f"{role_side}_foot", eff)
    for role_side, (base, eff) in (("right", r_arm), ("left", l_arm)):
        found(f"{role_side}_upper_arm", base)
        found(f"{role_side}_hand", eff)
