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
        text = open(path, "rb").read()
    except OSError as exc:
        raise MotionFileError(path, f"cannot read the role mapping file: {exc.strerror or exc}") from None
    try:
        if path.lower().endswith(".toml"):
            import tomllib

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
            "give them in a role mapping file (--roles FILE)")
    return RoleMap(joints, {r: sk.names[j] for r, j in joints.items()}, how)


def _chain_end(sk: Skeleton, j: int) -> list[int]:
    """Follow first children from ``j`` down to a leaf; the joints visited."""
    chain = [j]
    while True:
        kids = sk.children(chain[-1])
        if not kids:
            return chain
        chain.append(kids[0])


def _by_topology(clip: Clip, joints: dict, how: dict) -> None:
    """Fill the roles still missing from the shape of the skeleton (METHOD.md §2)."""
    sk = clip.skeleton
    n = sk.n_joints
    pos = clip.positions(frames=[0])[0]  # (J, 3) first frame
    n_children = np.array([len(sk.children(j)) for j in range(n)])
    subtree = np.ones(n, dtype=int)
    for j in range(n - 1, 0, -1):
        if sk.parents[j] >= 0:
            subtree[sk.parents[j]] += subtree[j]

    def found(role, j):
        if role not in joints:
            joints[role] = int(j)
            how[role] = "topology"

    # Pelvis: the first joint (file order) with three or more child chains.
    pelvis = joints.get("pelvis")
    if pelvis is None:
        branching = [j for j in range(n) if n_children[j] >= 3]
        if not branching:
            return
        pelvis = branching[0]
    kids = sk.children(pelvis)
    if len(kids) < 3:
        return
    # The up direction for this test: from the pelvis to the centre of its subtree's joints.
    drop = {k: pos[k] - pos[pelvis] for k in kids}
    end = {k: pos[_chain_end(sk, k)[-1]] - pos[pelvis] for k in kids}
    # Legs go down: the two child chains whose ends are lowest along the spine direction.
    # Spine: the child with the largest subtree among the rest.
    order = sorted(kids, key=lambda k: -subtree[k])
    spine = order[0]
    up = pos[_chain_end(sk, spine)[-1]] - pos[pelvis]
    norm = np.linalg.norm(up)
    if norm < 1e-9:
        return
    up /= norm
    legs = sorted([k for k in kids if k != spine], key=lambda k: float(end[k] @ up))[:2]
    if len(legs) < 2:
        return
    found("pelvis", pelvis)

    # Upper spine: the first joint along the spine chain with three or more children.
    j = spine
    while len(sk.children(j)) == 1:
        j = sk.children(j)[0]
    chest_kids = sk.children(j)
    if len(chest_kids) < 3:
        return
    # Head chain: the child chain that reaches highest; arms: the two others that reach
    # farthest sideways.
    reach = {k: pos[_chain_end(sk, k)[-1]] - pos[j] for k in chest_kids}
    head_chain = max(chest_kids, key=lambda k: float(reach[k] @ up))
    arms = sorted([k for k in chest_kids if k != head_chain],
                  key=lambda k: -float(np.linalg.norm(reach[k] - (reach[k] @ up) * up)))[:2]
    if len(arms) < 2:
        return
    found("neck", head_chain)
    hc = _chain_end(sk, head_chain)
    found("head", hc[1] if len(hc) > 1 else hc[0])

    def limb(chain_root, base_level):
        chain = _chain_end(sk, chain_root)
        return chain

    leg_chains = [_chain_end(sk, k) for k in legs]
    arm_chains = [_chain_end(sk, k) for k in arms]

    def foot_of(chain):
        # The ankle: the last joint with a child or End Site ahead of it (the toes).
        cands = [c for c in chain if sk.has_children(c)]
        return cands[-2] if len(cands) >= 2 else chain[-1]

    def hand_of(chain):
        # The wrist: the third joint of clavicle-shoulder-elbow-wrist chains, else the last but one.
        return chain[min(len(chain) - 1, 3 if len(chain) > 4 else len(chain) - 1)]

    def upper_arm_of(chain):
        return chain[1] if len(chain) >= 4 else chain[0]

    feet = [foot_of(c) for c in leg_chains]
    toes = [pos[sk.children(f)[0]] if sk.children(f) else pos[f] for f in feet]
    fwd = sum(toes[i] - pos[feet[i]] for i in range(2))
    fwd = fwd - (fwd @ up) * up
    if np.linalg.norm(fwd) < 1e-9:
        return
    right = np.cross(fwd, up)

    def side(chain):
        return float((pos[chain[-1]] - pos[pelvis]) @ right)

    leg_r, leg_l = sorted(range(2), key=lambda i: -side(leg_chains[i]))
    arm_r, arm_l = sorted(range(2), key=lambda i: -side(arm_chains[i]))
    found("right_upper_leg", leg_chains[leg_r][0])
    found("left_upper_leg", leg_chains[leg_l][0])
    found("right_foot", feet[leg_r])
    found("left_foot", feet[leg_l])
    found("right_upper_arm", upper_arm_of(arm_chains[arm_r]))
    found("left_upper_arm", upper_arm_of(arm_chains[arm_l]))
    found("right_hand", hand_of(arm_chains[arm_r]))
    found("left_hand", hand_of(arm_chains[arm_l]))
