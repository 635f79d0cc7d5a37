"""Reading Acclaim ASF/AMC pairs (the CMU library's format) and writing them.

An ASF file is the skeleton (bones with a direction, a length, a fixed ``axis`` frame and
degrees of freedom); an AMC file is the motion (for each frame, its number, then one line of
values per moving bone). The pair maps to :class:`~mocapsearch.core.skeleton.Skeleton` as
METHOD.md §1 defines:

- Joint 0 is ``root``, at the root position: OFFSET = the ``position`` line, channels from the
  ``order`` line (its translations replace the OFFSET, as for any position channel), and
  ``pre`` / ``post`` = ``C_root`` / ``C_root⁻¹``, with ``C_root`` the ``orientation`` angles in
  the order of the root's ``axis`` line. So ``M_root = C_root · R · C_root⁻¹``: the orientation
  is the frame the root's rotation is written in, and it does not move the rest pose.
- Each bone ``b`` of the ``:hierarchy`` is a joint named after it, at the bone's *start*: its
  parent is the joint of its parent bone, its OFFSET is the parent bone's
  ``length · direction`` (zero for a child of root, which starts at the root position), its
  ``pre`` / ``post`` are ``C_b`` / ``C_b⁻¹`` and its channels are its ``dof``. Forward
  kinematics then gives ``M_b = M_parent · C_b · R_dof · C_b⁻¹``, and a child's start
  ``start + M_b · length · direction`` is the bone's end, with ``direction`` in world rest
  axes as ASF writes it. A bone without children gets an End Site at its end.
- Joints are in depth-first order of the ``:hierarchy`` (``parents[i] < i``).

Rotation order. ASF lists Euler rotations in the order they are *applied* about fixed axes
(the Vicon notes on ASF; the CMU viewer builds ``axis 10 20 30 XYZ`` as
``Rz(30) · Ry(20) · Rx(10)`` and a bone's ``dof rx ry rz`` as ``Rz · Ry · Rx``). The Skeleton
multiplies its channels in the order they are listed, so an ASF order is stored reversed:
``dof rx ry rz`` becomes the channels ``Zrotation Yrotation Xrotation``, and each AMC value goes
to the column of its channel. The same holds for the ``axis`` and the root's ``order`` line.

Units: with ``:units`` ``angle rad`` the ASF's angles are radians, and so are the AMC's values
unless the AMC itself says ``:DEGREES`` (``:RADIANS`` says radians whatever the ASF says).
The motion array is always stored in degrees. Lengths are used as they are. An AMC has no
frame rate; CMU captured at 120 frames a second, the default of :func:`read_asf_amc`.

Not supported (a MotionFileError naming the line): translation (``tx ty tz``) and length
(``l``) degrees of freedom on bones other than root, which METHOD.md §1 does not define and the
CMU files do not use.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .bvh import _floats, _text, decode_text, read_bytes
from .errors import MotionFileError
from .skeleton import Clip, Skeleton, rotation_matrices

__all__ = ["read_asf_amc", "parse_asf", "parse_amc", "AsfSkeleton", "write_asf_amc", "CMU_FRAME_TIME"]

#: Seconds per frame of the CMU library (AMC files do not say).
CMU_FRAME_TIME = 1.0 / 120.0

_ROTATION_DOF = {"rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation"}
_POSITION_DOF = {"tx": "Xposition", "ty": "Yposition", "tz": "Zposition"}
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}
_ROOT = "root"
#: Sections whose second occurrence would silently replace the first.
_SINGLE_SECTIONS = (":units", ":root", ":bonedata", ":hierarchy")


# --------------------------------------------------------------------------- reading


def _q(text: str, limit: int = 40) -> str:
    """A word of the file quoted for a message, cut to ``limit`` characters (a line may be huge)."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "…"


def read_asf_amc(asf_path, amc_path, frame_time: float = CMU_FRAME_TIME, amc_data: bytes | None = None) -> Clip:
    """Read an ASF skeleton and an AMC motion of it.

    Parameters
    ----------
    asf_path, amc_path : str or os.PathLike
        The skeleton and the motion file.
    frame_time : float, optional
        Seconds per frame (AMC files do not say); CMU's 1/120 by default.
    amc_data : bytes, optional
        The AMC file's bytes, when they are already read.

    Returns
    -------
    Clip
        ``source_format == "asf"``, ``path`` the AMC file; ``motion`` is (F, C) with the
        root's translations in file units and every angle in degrees.

    Raises
    ------
    MotionFileError
        If either file cannot be read or is not valid; the message names the file, the line
        where that applies, and what is wrong.
    """
    seconds = float(frame_time)
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"frame_time must be a positive number of seconds, not {frame_time!r}")
    asf_path = os.fspath(asf_path)
    amc_path = os.fspath(amc_path)
    asf = parse_asf(read_bytes(asf_path), asf_path)
    motion = parse_amc(read_bytes(amc_path) if amc_data is None else amc_data, amc_path, asf)
    return Clip(asf.skeleton, motion, seconds, path=amc_path, source_format="asf")


@dataclass
class _Bone:
    """One ``begin`` ... ``end`` block of ``:bonedata``, angles as written (deg or rad)."""

    name: str
    line: int  # of its ``begin``
    direction: np.ndarray  # (3,)
    length: float
    axis: np.ndarray  # (3,) x, y, z angles
    axis_order: str  # "XYZ", "ZYX", ...
    dof: tuple[str, ...]  # "rx", "ry", "rz" in file order


@dataclass
class AsfSkeleton:
    """A parsed ASF file: the Skeleton and where each AMC value of a bone goes.

    Attributes
    ----------
    path : str
    skeleton : Skeleton
    angle_unit : str
        ``"deg"`` or ``"rad"``, from ``:units``.
    joint_index : dict of str to int
        Joint of each name that may begin an AMC line (``root`` and every bone).
    value_columns : list of (n_j,) int ndarray, (J,)
        For joint ``j``, the motion column of each of its AMC values, in AMC order.
    dof_text : list of str, (J,)
        The dof (or root ``order``) tokens of each joint, for messages.
    rotation_columns : (C,) bool ndarray
        Motion columns that hold angles (converted from radians when needed).
    """

    path: str
    skeleton: Skeleton
    angle_unit: str
    joint_index: dict[str, int]
    value_columns: list[np.ndarray]
    dof_text: list[str]
    rotation_columns: np.ndarray = field(repr=False)


def parse_asf(data: bytes, path: str = "<memory>") -> AsfSkeleton:
    """Parse the bytes of an ASF file into a Skeleton and its AMC layout.

    Raises
    ------
    MotionFileError
        As :func:`read_asf_amc`.
    """
    lines = _text(decode_text(data, path)).split("\n")
    section = None
    section_lines: dict[str, int] = {}
    angle_unit = "deg"
    root_order: tuple[str, ...] = ()
    root_axis = "XYZ"
    root_position = np.zeros(3)
    root_orientation = np.zeros(3)
    bones: dict[str, _Bone] = {}
    block: dict | None = None  # the bone being read, between ``begin`` and ``end``
    hierarchy: list[tuple[int, str, list[str]]] = []
    hierarchy_open: int | None = None  # line of the :hierarchy's 'begin' until its 'end'
    last = 0

    for lineno, raw in enumerate(lines, 1):
        raw = raw.split("#", 1)[0].strip()
        if not raw:
            continue
        last = lineno
        if raw[0] == "(" and section == ":bonedata":
            continue  # a continuation line of ``limits``, which we do not use
        # ASF reads commas and parentheses as white space.
        tokens = raw.replace(",", " ").replace("(", " ").replace(")", " ").split()
        if not tokens:
            continue
        key = tokens[0].lower()

        if key.startswith(":"):
            if block is not None:
                raise MotionFileError(
                    path, f"the bone block opened on line {block['line']} is not closed with 'end'", lineno)
            if key in _SINGLE_SECTIONS and key in section_lines:
                raise MotionFileError(
                    path, f"a second {key} section (the first is on line {section_lines[key]})", lineno)
            section_lines.setdefault(key, lineno)
            section = key  # unknown sections (:version, :name, :documentation, ...) are skipped
            continue
        if section is None:
            raise MotionFileError(
                path, f"not an ASF file: expected a ':' keyword such as :version or :root, found {raw[:40]!r}",
                lineno)

        if section == ":units":
            if key == "angle":
                unit = tokens[1].lower() if len(tokens) == 2 else ""
                if unit not in ("deg", "rad"):
                    raise MotionFileError(path, "':units angle' must be 'deg' or 'rad'", lineno)
                angle_unit = unit
        elif section == ":root":
            if key == "order":
                root_order = _dof_tokens(tokens[1:], path, lineno, root=True)
            elif key == "axis":
                root_axis = _axis_order(tokens[1:], "axis", path, lineno)
            elif key == "position":
                root_position = np.array(_floats(tokens[1:], 3, "position", path, lineno))
            elif key == "orientation":
                root_orientation = np.array(_floats(tokens[1:], 3, "orientation", path, lineno))
        elif section == ":bonedata":
            if key == "begin":
                if block is not None:
                    raise MotionFileError(
                        path, f"'begin' inside the bone block opened on line {block['line']}", lineno)
                block = {"line": lineno}
            elif block is None:
                raise MotionFileError(path, f"expected 'begin' of a bone block, found {raw[:40]!r}", lineno)
            elif key == "end":
                bone = _finish_bone(block, path, lineno)
                if bone.name in bones:
                    raise MotionFileError(
                        path, f"bone {_q(bone.name)} is defined twice (first on line {bones[bone.name].line})",
                        block["name_line"])
                bones[bone.name] = bone
                block = None
            else:
                _bone_field(block, key, tokens, path, lineno)
        elif section == ":hierarchy":
            if key in ("begin", "end") and len(tokens) == 1:
                hierarchy_open = lineno if key == "begin" else None
                continue
            hierarchy.append((lineno, tokens[0], tokens[1:]))

    if block is not None:
        raise MotionFileError(path, f"the file ends inside the bone block opened on line {block['line']}", last)
    if hierarchy_open is not None:
        raise MotionFileError(
            path, f"the :hierarchy block opened on line {hierarchy_open} is not closed with 'end' (truncated?)", last)
    for needed in (":root", ":bonedata"):
        if needed not in section_lines:
            raise MotionFileError(path, f"not a complete ASF file: it has no {needed} section", last or 1)

    children = _hierarchy_children(hierarchy, bones, path)
    return _build_skeleton(
        path, bones, children, angle_unit, root_order, root_axis, root_position, root_orientation)


def _dof_tokens(tokens, path, lineno, root=False) -> tuple[str, ...]:
    """Validated, lower-case ``dof`` / root ``order`` tokens of one line."""
    out: list[str] = []
    for raw in tokens:
        t = raw.lower()
        if t in _POSITION_DOF and not root:
            raise MotionFileError(
                path, f"translation dof {_q(raw)} on a bone is not supported (only root may translate)", lineno)
        if t == "l":
            raise MotionFileError(path, "length dof 'l' (a bone that stretches) is not supported", lineno)
        if t not in _ROTATION_DOF and t not in _POSITION_DOF:
            allowed = "TX TY TZ RX RY RZ" if root else "rx ry rz"
            raise MotionFileError(path, f"unknown degree of freedom {_q(raw)} (expected {allowed})", lineno)
        if t in out:
            raise MotionFileError(path, f"degree of freedom {_q(raw)} listed twice", lineno)
        out.append(t)
    return tuple(out)


def _axis_order(tokens, what, path, lineno) -> str:
    order = tokens[0].upper() if len(tokens) == 1 else ""
    if sorted(order) != ["X", "Y", "Z"]:
        raise MotionFileError(path, f"{what} order must be a permutation of XYZ, such as XYZ or ZYX", lineno)
    return order


def _bone_field(block: dict, key: str, tokens: list[str], path: str, lineno: int) -> None:
    """Store one line of a bone block; lines we do not use (id, limits, ...) are skipped."""
    if key == "name":
        if len(tokens) != 2:
            raise MotionFileError(path, "a bone's name must be one word", lineno)
        block["name"] = tokens[1]
        block["name_line"] = lineno
    elif key == "direction":
        block["direction"] = np.array(_floats(tokens[1:], 3, "direction", path, lineno))
    elif key == "length":
        (length,) = _floats(tokens[1:], 1, "length", path, lineno)
        if length < 0:
            raise MotionFileError(path, f"bone length {length} is negative", lineno)
        block["length"] = length
    elif key == "axis":
        block["axis"] = np.array(_floats(tokens[1:4], 3, "axis", path, lineno))
        block["axis_order"] = _axis_order(tokens[4:], "axis", path, lineno) if len(tokens) > 4 else "XYZ"
    elif key == "dof":
        block["dof"] = _dof_tokens(tokens[1:], path, lineno)


def _finish_bone(block: dict, path: str, lineno: int) -> _Bone:
    for needed in ("name", "direction", "length"):
        if needed not in block:
            raise MotionFileError(
                path, f"the bone block opened on line {block['line']} has no '{needed}' line", lineno)
    if block["name"] == _ROOT:
        raise MotionFileError(path, "a bone may not be named 'root' (the root is not a bone)", block["name_line"])
    return _Bone(
        name=block["name"], line=block["line"], direction=block["direction"], length=block["length"],
        axis=block.get("axis", np.zeros(3)), axis_order=block.get("axis_order", "XYZ"),
        dof=block.get("dof", ()))


def _hierarchy_children(hierarchy, bones: dict[str, _Bone], path: str) -> dict[str, list[str]]:
    """Children of root and of each bone, checked: every bone has one parent and hangs from root."""
    children: dict[str, list[str]] = {_ROOT: []}
    parent_line: dict[str, int] = {}
    for lineno, parent, kids in hierarchy:
        if parent != _ROOT and parent not in bones:
            raise MotionFileError(path, f"the :hierarchy names {_q(parent)}, which :bonedata does not define", lineno)
        for kid in kids:
            if kid == _ROOT:
                raise MotionFileError(path, "root cannot be the child of a bone", lineno)
            if kid not in bones:
                raise MotionFileError(path, f"the :hierarchy names {_q(kid)}, which :bonedata does not define", lineno)
            if kid in parent_line:
                raise MotionFileError(
                    path, f"bone {_q(kid)} is given a second parent (the first on line {parent_line[kid]})", lineno)
            parent_line[kid] = lineno
            children.setdefault(parent, []).append(kid)
    reached = set()
    stack = [_ROOT]
    while stack:
        name = stack.pop()
        reached.add(name)
        stack.extend(children.get(name, ()))
    for name, bone in bones.items():
        if name not in reached:
            raise MotionFileError(
                path, f"bone {_q(name)} is not connected to root by the :hierarchy", bone.line)
    return children


def _axis_matrix(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Rotation (3, 3) of Euler angles (x, y, z) applied in ``order`` about fixed axes."""
    m = np.eye(3)
    for letter in order:  # the first applied ends up rightmost
        axis = _AXIS_INDEX[letter]
        m = rotation_matrices(axis, np.asarray(angles_deg[axis], dtype=np.float64)) @ m
    return m


def _channel_layout(tokens: tuple[str, ...]):
    """Skeleton channels of ASF dof tokens, and the channel each AMC value goes to.

    Translations keep their order (they are applied before rotations anyway); rotations are
    reversed, because ASF lists them in the order they are applied and the Skeleton multiplies
    them in the order listed.

    Returns
    -------
    channels : tuple of str
    slot : (len(tokens),) int ndarray
        ``slot[k]`` is the channel of the k-th value on an AMC line.
    """
    positions = [k for k, t in enumerate(tokens) if t in _POSITION_DOF]
    rotations = [k for k, t in enumerate(tokens) if t in _ROTATION_DOF]
    order = positions + rotations[::-1]
    channels = tuple(_POSITION_DOF.get(tokens[k]) or _ROTATION_DOF[tokens[k]] for k in order)
    slot = np.empty(len(tokens), dtype=np.int64)
    slot[order] = np.arange(len(order))
    return channels, slot


def _build_skeleton(path, bones, children, angle_unit, root_order, root_axis, root_position,
                    root_orientation) -> AsfSkeleton:
    to_deg = 180.0 / math.pi if angle_unit == "rad" else 1.0
    names = [_ROOT]
    parents = [-1]
    offsets = [root_position]
    root_channels, root_slot = _channel_layout(root_order)
    channels = [root_channels]
    slots = [root_slot]
    dof_text = [" ".join(t.upper() for t in root_order)]
    c_root = _axis_matrix(root_orientation * to_deg, root_axis)
    pre = [c_root]
    end_sites: list[tuple[int, np.ndarray]] = []

    # Depth-first, children in the order the :hierarchy lists them.
    stack = [(kid, 0) for kid in reversed(children[_ROOT])]
    while stack:
        name, parent = stack.pop()
        bone = bones[name]
        j = len(names)
        names.append(name)
        parents.append(parent)
        if parent == 0:
            offsets.append(np.zeros(3))  # children of root start at the root position
        else:
            above = bones[names[parent]]
            offsets.append(above.length * above.direction)
        bone_channels, slot = _channel_layout(bone.dof)
        channels.append(bone_channels)
        slots.append(slot)
        dof_text.append(" ".join(bone.dof))
        pre.append(_axis_matrix(bone.axis * to_deg, bone.axis_order))
        kids = children.get(name, [])
        if not kids:
            end_sites.append((j, bone.length * bone.direction))
        stack.extend((kid, j) for kid in reversed(kids))

    pre_arr = np.array(pre)
    skeleton = Skeleton(names, np.array(parents), np.array(offsets), channels, end_sites,
                        pre=pre_arr, post=np.transpose(pre_arr, (0, 2, 1)))
    value_columns = [skeleton.channel_slice(j).start + slots[j] for j in range(len(names))]
    rotation_columns = np.array([c.endswith("rotation") for chans in channels for c in chans], dtype=bool)
    return AsfSkeleton(path, skeleton, angle_unit, {n: j for j, n in enumerate(names)},
                       value_columns, dof_text, rotation_columns)


def parse_amc(data: bytes, path: str, asf: AsfSkeleton) -> np.ndarray:
    """Parse the bytes of an AMC file of ``asf`` into a motion array.

    Lines are split one by one (to check each and name it when wrong); their values are
    converted and placed into the array in one vectorised step at the end.

    Returns
    -------
    (F, C) float ndarray
        Channel values in the Skeleton's column order; angles in degrees.

    Raises
    ------
    MotionFileError
        As :func:`read_asf_amc`.
    """
    lines = _text(decode_text(data, path)).split("\n")
    final = max((k for k, ln in enumerate(lines, 1) if ln.split("#", 1)[0].strip()), default=0)  # last line
    amc_unit = None
    n_values = np.array([len(c) for c in asf.value_columns], dtype=np.int64)
    n_frames = 0
    frame_number = None
    frame_line = 0
    seen: dict[int, int] = {}  # joint -> line, within the current frame
    previous: dict[int, int] = {}  # the same of the frame before
    fully_specified = False
    # One entry per bone line: frame, joint, line number, start in ``tokens``.
    line_frame: list[int] = []
    line_joint: list[int] = []
    line_no: list[int] = []
    line_start: list[int] = []
    tokens: list[str] = []
    last = 0

    for lineno, raw in enumerate(lines, 1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        last = lineno
        head = parts[0]
        if head.startswith(":"):
            if n_frames:
                raise MotionFileError(path, f"header keyword {_q(head)} after the first frame", lineno)
            if head.upper() == ":FULLY-SPECIFIED":
                fully_specified = True
            if head.upper() == ":DEGREES":
                amc_unit = "deg"
            elif head.upper() == ":RADIANS":
                amc_unit = "rad"
            continue  # others do not change how we read
        joint = asf.joint_index.get(head)
        if joint is None:
            if len(parts) == 1 and _looks_numeric(head):
                if not (head.isascii() and head.isdigit()):
                    raise MotionFileError(
                        path, f"frame number {_q(head)} is not a whole number of 0 or more", lineno)
                if len(head) > 18:  # int() refuses very long numbers; no file has 10^18 frames
                    raise MotionFileError(path, f"frame number {_q(head)} is too large", lineno)
                number = int(head)
                if frame_number is not None and number != frame_number + 1:
                    raise MotionFileError(
                        path, f"frame number {number} follows frame {frame_number} (line {frame_line}): "
                              f"the frame sequence is broken, expected {frame_number + 1}", lineno)
                frame_number, frame_line = number, lineno
                n_frames += 1
                previous = dict(seen)
                seen.clear()
                continue
            if not n_frames:
                raise MotionFileError(
                    path, f"not an AMC file of this skeleton: expected a frame number, found {raw.strip()[:40]!r}",
                    lineno)
            if lineno == final and any(name.startswith(head) for name in asf.joint_index):
                raise MotionFileError(
                    path, f"the file ends in the middle of frame {frame_number} (truncated?): {_q(head)} is "
                          "the start of a bone name", lineno)
            raise MotionFileError(
                path, f"unknown bone {_q(head)}: {os.path.basename(asf.path)} defines no such bone", lineno)
        if not n_frames:
            raise MotionFileError(path, f"values of {_q(head)} before the first frame number", lineno)
        if len(parts) - 1 < n_values[joint] and lineno == final:
            raise MotionFileError(
                path, f"the file ends in the middle of frame {frame_number} (truncated?): {_q(head)} has "
                      f"{len(parts) - 1} of its {n_values[joint]} values", lineno)
        if len(parts) - 1 != n_values[joint]:
            raise MotionFileError(
                path, f"frame {frame_number}: {_q(head)} has {len(parts) - 1} values, its dof line declares "
                      f"{n_values[joint]} ({asf.dof_text[joint] or 'none'})", lineno)
        if joint in seen:
            raise MotionFileError(
                path, f"frame {frame_number}: {_q(head)} appears twice (also on line {seen[joint]})", lineno)
        seen[joint] = lineno
        line_frame.append(n_frames - 1)
        line_joint.append(joint)
        line_no.append(lineno)
        line_start.append(len(tokens))
        tokens.extend(parts[1:])

    if not n_frames:
        raise MotionFileError(path, "the motion file holds no frames", last or 1)
    # An AMC has no frame count: a file cut at a line end is only seen by its last frame
    # lacking bones. A frame may leave bones out, but in a :FULLY-SPECIFIED file the last
    # one losing bones the frame before had, or having no values at all, is a cut.
    missing = [asf.skeleton.names[j] for j in previous if j not in seen]
    if fully_specified and (missing or (not seen and bool(np.any(n_values > 0)))):
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        what = (f"it gives {len(seen)} bones where frame {frame_number - 1} gave {len(previous)}: "
                f"{_q(missing[0])}{more} missing" if missing else "it has no values")
        raise MotionFileError(path, f"the file ends in the middle of frame {frame_number} (truncated?): {what}",
                              last)

    starts = np.array(line_start, dtype=np.int64)
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        values = None
    if values is None:
        # Walk the tokens only now, to name the first that is not a number.
        for k, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                line = line_no[int(np.searchsorted(starts, k, side="right")) - 1]
                raise MotionFileError(path, f"{tok[:40]!r} is not a number", line) from None
        raise MotionFileError(path, "the motion values could not be read", last)  # pragma: no cover
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        k = int(bad[0])
        line = line_no[int(np.searchsorted(starts, k, side="right")) - 1]
        raise MotionFileError(path, f"value {tokens[k]} is not finite", line)

    motion = np.zeros((n_frames, asf.skeleton.n_channels))
    if values.size:
        joints = np.array(line_joint, dtype=np.int64)
        counts = n_values[joints]
        flat_columns = np.concatenate(asf.value_columns)
        first_column = np.zeros(len(n_values), dtype=np.int64)
        np.cumsum(n_values[:-1], out=first_column[1:])
        within = np.arange(values.size) - np.repeat(starts, counts)
        columns = flat_columns[np.repeat(first_column[joints], counts) + within]
        motion[np.repeat(np.array(line_frame, dtype=np.int64), counts), columns] = values
    if (amc_unit or asf.angle_unit) == "rad":
        motion[:, asf.rotation_columns] = np.degrees(motion[:, asf.rotation_columns])
    return motion


def _looks_numeric(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------- writing


def write_asf_amc(clip: Clip, asf_path, amc_path, precision: int = 12) -> dict[str, str]:
    """Write a BVH clip as an ASF/AMC pair that :func:`read_asf_amc` reads back to the
    same world positions of its joints.

    Mapping (BVH: joint ``j`` at ``P_j = P_p + W_p · t_j`` with world rotation
    ``W_j = W_p · R_j``; ASF as in this module's docstring):

    - ASF ``root`` carries the translation: its TX TY TZ are the BVH root's position per frame,
      its RX RY RZ are zero (see the dummy root below for the one exception).
    - Every BVH joint ``j`` becomes a bone named after it (white space and ASF's separators
      replaced by ``_``, made unique; the returned dict says the names), with ``axis 0 0 0``
      and as dofs its BVH rotation channels in reverse order (ASF lists rotations in the order
      they are applied), so ``M_j = W_j`` exactly, with no Euler conversion. The bone starts
      at ``P_j``: the BVH root's bone is a child of ``root``.
    - If ``j`` has one successor (a child joint or an End Site) with offset ``t``, bone ``j``
      runs to it (direction ``t / |t|``, length ``|t|``, world rest axes being the BVH ones),
      and the child's bone hangs from it. With several successors, bone ``j`` has length 0
      and each successor gets a link bone ``<j>_to_<child>`` (or ``<j>_end``) without dofs,
      child of bone ``j``, running along its offset; the child's bone hangs from the link.
      A link inherits ``M_j``, so it ends at ``P_j + W_j · t`` as the BVH child does.
      A joint with no successor gets a bone of length 0.
    - The offsets must be constant: a non-root joint whose position channels vary over the
      clip cannot be expressed by rotations, and is a ValueError. The one exception is a
      dummy root (constant channels, one child joint, no End Site) whose child translates,
      as the Bandai-Namco ``joint_Root`` above ``Hips``: the dummy is dropped (it is not in
      the returned dict), ``root`` carries its child's world position and, as constant
      RX RY RZ, the dummy's rotation, and the child's bone hangs from ``root``.

    Parameters
    ----------
    clip : Clip
        A clip read from BVH (no ``pre``/``post`` rotations), with one root.
    asf_path, amc_path : str or os.PathLike
        Files to write (``angle deg``, the file's length unit).
    precision : int, optional
        Significant digits of the numbers written.

    Returns
    -------
    dict of str to str
        ASF joint name of each BVH joint written.

    Raises
    ------
    ValueError
        If the clip cannot be expressed as ASF/AMC (see above).
    """
    sk = clip.skeleton
    if sk.pre is not None:
        raise ValueError("write_asf_amc needs a BVH skeleton (no fixed pre/post rotations)")
    if int(np.sum(sk.parents < 0)) != 1:
        raise ValueError("ASF has a single root; this skeleton has several")
    if clip.n_frames == 0:
        raise ValueError("the clip has no frames")
    motion = np.asarray(clip.motion, dtype=np.float64)
    n = clip.n_frames
    translation = _local_translations(sk, motion)  # (F, J, 3)
    varying = [j for j in range(1, sk.n_joints) if not _constant(translation[:, j])]

    top = 0  # the BVH joint whose bone hangs from ASF root
    root_rotation = np.zeros(3)
    root_position = translation[:, 0]
    if varying:
        kids = sk.children(0)
        dummy = (len(kids) == 1 and varying == kids and _constant(motion[:, sk.channel_slice(0)])
                 and not any(p == 0 for p, _ in sk.end_sites))
        if not dummy:
            raise ValueError(
                f"joint {sk.names[varying[0]]!r} translates over the clip; ASF bones other than root "
                "can only rotate")
        top = kids[0]
        w_dummy = _rotation_of(sk, 0, motion[0])
        root_position = translation[0, 0] + translation[:, top] @ w_dummy.T
        root_rotation = _acclaim_xyz_degrees(w_dummy)

    subtree = [j for j in range(sk.n_joints) if j == top or top in sk.ancestors(j)]
    used = {_ROOT}
    asf_name = {j: _unique_name(sk.names[j], used) for j in subtree}
    successors: dict[int, list[tuple[str, int, np.ndarray]]] = {j: [] for j in subtree}
    for j in subtree[1:]:
        successors[int(sk.parents[j])].append(("joint", j, translation[0, j]))
    for k, (p, off) in enumerate(sk.end_sites):
        if p in successors:
            successors[p].append(("end", k, np.asarray(off, dtype=np.float64)))

    fmt = f"%.{precision}g"
    bones: list[tuple[str, np.ndarray, list[str]]] = []  # name, length · direction, dof tokens
    hierarchy: dict[str, list[str]] = {_ROOT: []}
    amc_columns: list[tuple[str, np.ndarray]] = []  # bone, (F, n) values in dof order
    hang_from = {top: _ROOT}
    for j in subtree:
        name = asf_name[j]
        hierarchy.setdefault(hang_from[j], []).append(name)
        succ = successors[j]
        rot = [k for k, c in enumerate(sk.channels[j]) if c.endswith("rotation")][::-1]
        dof = ["r" + sk.channels[j][k][0].lower() for k in rot]
        bones.append((name, succ[0][2] if len(succ) == 1 else np.zeros(3), dof))
        if rot:
            start = sk.channel_slice(j).start
            amc_columns.append((name, motion[:, [start + k for k in rot]]))
        if len(succ) == 1:
            if succ[0][0] == "joint":
                hang_from[succ[0][1]] = name
            continue
        ends = sum(kind == "end" for kind, _, _ in succ)
        for kind, k, off in succ:
            if kind == "joint":
                link = _unique_name(f"{name}_to_{asf_name[k]}", used)
                hang_from[k] = link
            else:
                link = _unique_name(f"{name}_end", used) if ends == 1 else _unique_name(f"{name}_end{k}", used)
            bones.append((link, off, []))
            hierarchy.setdefault(name, []).append(link)

    _write_asf(asf_path, clip, bones, hierarchy, root_position[0], fmt)
    root_values = np.hstack([root_position, np.broadcast_to(root_rotation, (n, 3))])
    _write_amc(amc_path, clip, [(_ROOT, root_values)] + amc_columns, fmt)
    return {sk.names[j]: asf_name[j] for j in subtree}


def _local_translations(sk: Skeleton, motion: np.ndarray) -> np.ndarray:
    """Each joint's translation from its parent, (F, J, 3): OFFSET with position channels in."""
    out = np.broadcast_to(sk.offsets, (motion.shape[0], sk.n_joints, 3)).copy()
    for j in range(sk.n_joints):
        start = sk.channel_slice(j).start
        for k, c in enumerate(sk.channels[j]):
            if c.endswith("position"):
                out[:, j, _AXIS_INDEX[c[0]]] = motion[:, start + k]
    return out


def _constant(values: np.ndarray) -> bool:
    """Whether (F, ...) values are the same in every frame (to rounding of the file)."""
    if values.size == 0:
        return True
    scale = max(1.0, float(np.abs(values).max()))
    return bool(np.ptp(values, axis=0).max() <= 1e-9 * scale)


def _rotation_of(sk: Skeleton, j: int, row: np.ndarray) -> np.ndarray:
    """Joint ``j``'s BVH rotation (3, 3) in one motion row (C,)."""
    m = np.eye(3)
    start = sk.channel_slice(j).start
    for k, c in enumerate(sk.channels[j]):
        if c.endswith("rotation"):
            m = m @ rotation_matrices(_AXIS_INDEX[c[0]], np.asarray(row[start + k]))
    return m


def _acclaim_xyz_degrees(m: np.ndarray) -> np.ndarray:
    """Angles (x, y, z) in degrees with ``Rz(z) · Ry(y) · Rx(x) = m`` (ASF ``RX RY RZ``)."""
    cos_y = math.hypot(m[0, 0], m[1, 0])
    y = math.atan2(-m[2, 0], cos_y)
    if cos_y > 1e-12:
        x = math.atan2(m[2, 1], m[2, 2])
        z = math.atan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: only x - z (or x + z) is defined; put it all in x
        x = math.atan2(-m[1, 2], m[1, 1])
        z = 0.0
    return np.degrees([x, y, z])


_NOT_IN_NAME = re.compile(r"[\s,()#]+")


def _unique_name(name: str, used: set[str]) -> str:
    """An ASF bone name: one word, not a number, not a keyword, not yet ``used``."""
    base = _NOT_IN_NAME.sub("_", name.strip()).lstrip(":") or "joint"
    if _looks_numeric(base):
        base = "j_" + base  # a number alone on an AMC line is a frame number
    out, k = base, 2
    while out in used:
        out, k = f"{base}_{k}", k + 1
    used.add(out)
    return out


def _write_asf(path, clip: Clip, bones, hierarchy, root_position: np.ndarray, fmt: str) -> None:
    def nums(values):
        return " ".join(fmt % v for v in values)

    source = os.path.basename(clip.path) if clip.path else "clip"
    out = [
        "# ASF written by mocapsearch from " + source,
        ":version 1.10",
        ":name " + (_NOT_IN_NAME.sub("_", os.path.splitext(source)[0]) or "clip"),
        ":units",
        "  mass 1.0",
        "  length 1.0",
        "  angle deg",
        ":documentation",
        f"  Converted from {source}; frame time {clip.frame_time:.9g} s.",
        ":root",
        "  order TX TY TZ RX RY RZ",
        "  axis XYZ",
        "  position " + nums(root_position),
        "  orientation 0 0 0",
        ":bonedata",
    ]
    for k, (name, vector, dof) in enumerate(bones, 1):
        length = float(np.linalg.norm(vector))
        direction = vector / length if length > 0 else np.array([1.0, 0.0, 0.0])
        out += ["  begin", f"    id {k}", f"    name {name}", "    direction " + nums(direction),
                "    length " + fmt % length, "    axis 0 0 0 XYZ"]
        if dof:
            out.append("    dof " + " ".join(dof))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    out += [f"    {parent} {' '.join(kids)}" for parent, kids in hierarchy.items() if kids]
    out += ["  end", ""]
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(out))


def _write_amc(path, clip: Clip, columns: list[tuple[str, np.ndarray]], fmt: str) -> None:
    """Write frames numbered from 1; ``columns`` is each bone with its (F, n) values."""
    template = "%d\n" + "".join(f"{name} " + " ".join([fmt] * v.shape[1]) + "\n" for name, v in columns)
    values = np.hstack([v for _, v in columns])
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(f"# AMC written by mocapsearch; frame time {clip.frame_time:.9g} s\n")
        fh.write(":FULLY-SPECIFIED\n:DEGREES\n")
        for f in range(values.shape[0]):
            fh.write(template % (f + 1, *values[f]))
