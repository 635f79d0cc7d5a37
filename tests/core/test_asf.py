"""ASF/AMC reading (METHOD.md §1) and the writer that round-trips BVH clips."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mocapsearch.core.asf import CMU_FRAME_TIME, read_asf_amc, write_asf_amc
from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.errors import MotionFileError
from mocapsearch.core.skeleton import Clip, Skeleton

from ..conftest import SHARED  # (MOCAPSEARCH_SHARED, else ../shared)
BANDAI_WALK = SHARED / "data" / "bandai-namco-2" / "data" / "dataset-2_walk_normal_001.bvh"
CMU_WAVE = SHARED / "spec" / "clips" / "wave_left_cmu.bvh"

needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"shared data folder {SHARED} is missing")


# --------------------------------------------------------------------------- a tiny hand-made pair

# root -> upper (2 along +Y, dof rx ry rz) -> lower (3 along +X, axis rotated 90° about Z,
# dof rx) -> tip (1 along +Z, no dof). Root orientation is 90° about Z. {a} is an angle
# of 90° in the file's unit, {z} zero.
TINY_ASF = """\
# a hand-made skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 1.0
  angle {unit}
:documentation
  Three bones to check forward kinematics by hand.
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation {z} {z} {a}
:bonedata
  begin
    id 1
    name upper
    direction 0 1 0
    length 2
    axis {z} {z} {z} XYZ
    dof rx ry rz
    limits (-180.0 180.0)
           (-180.0 180.0)
           (-180.0 180.0)
  end
  begin
    id 2
    name lower
    direction 1 0 0
    length 3
    axis {z} {z} {a} XYZ
    dof rx
    limits (-180.0 180.0)
  end
  begin
    id 3
    name tip
    direction 0 0 1
    length 1
    axis {z} {z} {z} XYZ
  end
:hierarchy
  begin
    root upper
    upper lower
    lower tip
  end
"""

# Frame 1 leaves `lower` out (it is then 0).
TINY_AMC = """\
#!OML:ASF tiny.asf
:FULLY-SPECIFIED
{header}
1
root 1 2 3 {z} {z} {z}
upper {z} {z} {z}
2
root 1 2 3 {z} {z} {z}
upper {z} {z} {a}
lower {a}
3
root 1 2 3 {z} {z} {z}
upper {a} {z} {a}
lower {z}
4
root 0 0 0 {a} {z} {z}
upper {z} {z} {z}
lower {z}
"""

# World positions of root, upper, lower, tip (the start of each bone), worked out by hand:
# 1. rest: upper goes up 2, lower along +X 3 from its start, so tip = (4, 4, 3).
# 2. upper rz 90 turns +Y to -X: lower starts at (-1, 2, 3). lower's rx 90 is about its axis
#    x, which C = Rz(90) turns into world +Y: Ry(90) sends +X to -Z, Rz(90) keeps -Z.
# 3. upper rx 90 then rz 90 (ASF applies dofs in the order listed): +Y -> +Z -> +Z, so lower
#    starts at (1, 2, 5); +X -> +X -> +Y, so tip = (1, 5, 5). (The other order would put
#    lower at (-1, 2, 3).)
# 4. root rx 90 with orientation Rz(90) is a turn about world +Y: +Y stays, +X -> -Z.
TINY_EXPECTED = np.array([
    [[1, 2, 3], [1, 2, 3], [1, 4, 3], [4, 4, 3]],
    [[1, 2, 3], [1, 2, 3], [-1, 2, 3], [-1, 2, 0]],
    [[1, 2, 3], [1, 2, 3], [1, 2, 5], [1, 5, 5]],
    [[0, 0, 0], [0, 0, 0], [0, 2, 0], [0, 2, -3]],
], dtype=float)


def write_tiny(folder: Path, unit: str = "deg", header: str = ":DEGREES", amc_unit: str | None = None):
    """The tiny pair in ``unit`` (ASF) and ``amc_unit`` (AMC values, default ``unit``)."""
    def angles(u):
        return {"a": "1.5707963267948966" if u == "rad" else "90", "z": "0"}
    asf = folder / "tiny.asf"
    amc = folder / "tiny.amc"
    asf.write_text(TINY_ASF.format(unit=unit, **angles(unit)))
    amc.write_text(TINY_AMC.format(header=header, **angles(amc_unit or unit)))
    return asf, amc


def test_tiny_skeleton_maps_bones_to_joints_at_their_start(tmp_path):
    clip = read_asf_amc(*write_tiny(tmp_path))
    sk = clip.skeleton
    assert clip.source_format == "asf"
    assert clip.path == str(tmp_path / "tiny.amc")
    assert clip.frame_time == CMU_FRAME_TIME and clip.n_frames == 4
    assert sk.names == ["root", "upper", "lower", "tip"]
    assert sk.parents.tolist() == [-1, 0, 1, 2]
    # A bone's OFFSET is its parent bone's length · direction; children of root start there.
    np.testing.assert_allclose(sk.offsets, [[0, 0, 0], [0, 0, 0], [0, 2, 0], [3, 0, 0]])
    # ASF dofs are applied in the order listed, so the Skeleton's (product) order is reversed.
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert sk.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    assert sk.channels[2] == ("Xrotation",) and sk.channels[3] == ()
    # The leaf bone's end is an End Site.
    assert len(sk.end_sites) == 1 and sk.end_sites[0][0] == 3
    np.testing.assert_allclose(sk.end_sites[0][1], [0, 0, 1])


@pytest.mark.parametrize("unit, header, amc_unit", [
    ("deg", ":DEGREES", None),
    ("rad", "", None),  # AMC values follow the ASF's units
    ("rad", ":RADIANS", None),
    ("deg", ":RADIANS", "rad"),  # the AMC's own header wins for its values
    ("rad", ":DEGREES", "deg"),
])
def test_tiny_positions_match_hand_computation(tmp_path, unit, header, amc_unit):
    clip = read_asf_amc(*write_tiny(tmp_path, unit, header, amc_unit))
    np.testing.assert_allclose(clip.positions(), TINY_EXPECTED, atol=1e-12)
    # Angles are stored in degrees whatever the files' unit; translations are not converted.
    np.testing.assert_allclose(clip.motion[1, clip.skeleton.channel_slice(1)], [90, 0, 0], atol=1e-12)
    np.testing.assert_allclose(clip.motion[3, :6], [0, 0, 0, 0, 0, 90], atol=1e-12)


@pytest.mark.parametrize("order, hand", [
    # XYZ: C = Rz(90) · Rx(90) takes the bone's x to world +Y, so rx 90 turns about +Y and
    # the bone's +X direction goes to -Z.
    ("XYZ", [0, 0, -2]),
    # ZYX: C = Rx(90) · Rz(90) takes x to world +Z, so rx 90 turns about +Z: +X goes to +Y.
    ("ZYX", [0, 2, 0]),
])
def test_axis_angles_apply_in_the_order_the_axis_line_names(tmp_path, order, hand):
    asf = tmp_path / "axis.asf"
    amc = tmp_path / "axis.amc"
    asf.write_text(f""":root
  order TX TY TZ
:bonedata
  begin
    name arm
    direction 1 0 0
    length 2
    axis 90 0 90 {order}
    dof rx
  end
  begin
    name hand
    direction 0 1 0
    length 1
  end
:hierarchy
  root arm
  arm hand
""")
    amc.write_text("1\narm 0\n2\narm 90\n")
    positions = read_asf_amc(asf, amc).positions()
    np.testing.assert_allclose(positions[0, 2], [2, 0, 0], atol=1e-12)  # rest: C · I · C⁻¹ = I
    np.testing.assert_allclose(positions[1, 2], hand, atol=1e-12)


def test_frame_time_argument(tmp_path):
    clip = read_asf_amc(*write_tiny(tmp_path), frame_time=1 / 30)
    assert clip.frame_time == pytest.approx(1 / 30)
    with pytest.raises(ValueError):
        read_asf_amc(*write_tiny(tmp_path), frame_time=0)


# --------------------------------------------------------------------------- BVH round trip


def assert_same_world_positions(bvh: Clip, asf: Clip, names: dict[str, str]):
    """World positions of every mapped joint, all frames, to 1e-6 of the motion's extent."""
    ib = [bvh.skeleton.index(n) for n in names]
    ia = [asf.skeleton.index(names[n]) for n in names]
    expected = bvh.positions(ib)
    got = asf.positions(ia)
    scale = np.abs(expected).max()
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() <= 1e-6 * scale


@needs_shared
@pytest.mark.realdata
def test_bandai_clip_round_trips_through_asf_amc(tmp_path):
    bvh = read_bvh(BANDAI_WALK)
    names = write_asf_amc(bvh, tmp_path / "walk.asf", tmp_path / "walk.amc")
    asf = read_asf_amc(tmp_path / "walk.asf", tmp_path / "walk.amc", frame_time=bvh.frame_time)
    # The dummy joint_Root (fixed at the origin while Hips translates) cannot be an ASF bone;
    # every other joint is written under its own name.
    assert set(bvh.skeleton.names) - set(names) == {"joint_Root"}
    assert all(names[n] == n for n in names)
    assert asf.n_frames == bvh.n_frames == 273
    assert_same_world_positions(bvh, asf, names)
    # Hips moves over 3 m in this clip: the check covers root translation, not only rotations.
    assert np.ptp(asf.positions([asf.skeleton.index("Hips")])[:, 0], axis=0).max() > 300


@needs_shared
@pytest.mark.realdata
def test_cmu_style_clip_round_trips_with_all_joints(tmp_path):
    bvh = read_bvh(CMU_WAVE)
    names = write_asf_amc(bvh, tmp_path / "w.asf", tmp_path / "w.amc")
    asf = read_asf_amc(tmp_path / "w.asf", tmp_path / "w.amc")
    assert set(names) == set(bvh.skeleton.names)
    assert_same_world_positions(bvh, asf, names)


@needs_shared
@pytest.mark.realdata
@pytest.mark.parametrize("angles", [(30.0, -50.0, 70.0), (20.0, 0.0, 90.0)])
def test_dummy_root_with_constant_rotation_round_trips(tmp_path, angles):
    # The dummy root's Zrotation Xrotation Yrotation set to a constant turn; Rz(20) · Ry(90) is
    # at gimbal lock of the ASF root's RX RY RZ. The dummy's turn must reach every joint.
    bvh = read_bvh(BANDAI_WALK)
    motion = bvh.motion.copy()
    motion[:, 3:6] = angles
    turned = Clip(bvh.skeleton, motion, bvh.frame_time)
    names = write_asf_amc(turned, tmp_path / "t.asf", tmp_path / "t.amc")
    asf = read_asf_amc(tmp_path / "t.asf", tmp_path / "t.amc")
    assert_same_world_positions(turned, asf, names)


def test_joint_with_several_children_and_awkward_names(tmp_path):
    # A root with two legs and an End Site, names with spaces and a number, odd rotation orders.
    sk = Skeleton(
        names=["Bip01 Pelvis", "L Thigh", "7", "R Thigh"],
        parents=[-1, 0, 1, 0],
        offsets=[[0, 90, 0], [10, -5, 0], [0, -40, 2], [-10, -5, 0]],
        channels=[("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"),
                  ("Xrotation", "Zrotation", "Yrotation"), ("Zrotation", "Yrotation"), ("Yrotation",)],
        end_sites=[(0, np.array([0.0, 20.0, 3.0])), (2, np.array([0.0, -8.0, 5.0])),
                   (3, np.array([1.0, -45.0, 0.0]))],
    )
    rng = np.random.default_rng(7)
    motion = rng.uniform(-170, 170, size=(25, sk.n_channels))
    motion[:, :3] = rng.normal(0, 50, size=(25, 3))
    clip = Clip(sk, motion, 1 / 60)
    names = write_asf_amc(clip, tmp_path / "b.asf", tmp_path / "b.amc")
    assert names == {"Bip01 Pelvis": "Bip01_Pelvis", "L Thigh": "L_Thigh", "7": "j_7", "R Thigh": "R_Thigh"}
    asf = read_asf_amc(tmp_path / "b.asf", tmp_path / "b.amc")
    assert_same_world_positions(clip, asf, names)
    # The End Sites land where the BVH ones do (rest pose, frame 0 of each skeleton's model).
    rest_bvh = Clip(sk, np.zeros((1, sk.n_channels)), 1.0)
    rest_asf = Clip(asf.skeleton, np.zeros((1, asf.skeleton.n_channels)), 1.0)
    ends_bvh = sorted(tuple(np.round(rest_bvh.positions([p])[0, 0] + o, 9)) for p, o in sk.end_sites)
    ends_asf = sorted(tuple(np.round(rest_asf.positions([p])[0, 0] + o, 9)) for p, o in asf.skeleton.end_sites
                      if np.any(o))
    assert ends_bvh == ends_asf


def test_writer_rejects_a_translating_joint(tmp_path):
    sk = Skeleton(["Hips", "Spine"], [-1, 0], [[0, 0, 0], [0, 10, 0]],
                  [("Xposition", "Yposition", "Zposition", "Zrotation"), ("Yposition", "Zrotation")])
    motion = np.zeros((3, 6))
    motion[:, 0] = [0, 1, 2]  # Hips walks, so it is no placement dummy
    motion[:, 4] = [10, 11, 12]  # Spine's Yposition varies: not a rotation
    with pytest.raises(ValueError, match="Spine"):
        write_asf_amc(Clip(sk, motion, 0.1), tmp_path / "x.asf", tmp_path / "x.amc")


# --------------------------------------------------------------------------- bad input


def expect_error(asf, amc, bad: Path, line: int | None):
    """Reading fails with a MotionFileError that names ``bad`` and ``line``."""
    with pytest.raises(MotionFileError) as info:
        read_asf_amc(asf, amc)
    err = info.value
    assert type(err) is MotionFileError
    assert err.path == str(bad)
    assert err.line == line
    where = str(bad) if line is None else f"{bad}:{line}"
    assert str(err).startswith(where + ": ")
    return str(err)


def replace_line(path: Path, old: str, new: str) -> int:
    """Replace the one line of ``path`` that reads ``old`` (stripped); return its number."""
    lines = path.read_text().split("\n")
    hits = [k for k, text in enumerate(lines) if text.strip() == old]
    assert len(hits) == 1, old
    lines[hits[0]] = new
    path.write_text("\n".join(lines))
    return hits[0] + 1


def test_missing_files(tmp_path):
    asf, amc = write_tiny(tmp_path)
    assert "no such file" in expect_error(tmp_path / "none.asf", amc, tmp_path / "none.asf", None)
    assert "no such file" in expect_error(asf, tmp_path / "none.amc", tmp_path / "none.amc", None)


@pytest.mark.parametrize("which", ["asf", "amc"])
def test_empty_file(tmp_path, which):
    asf, amc = write_tiny(tmp_path)
    bad = asf if which == "asf" else amc
    bad.write_text("  \n\n")
    assert "empty" in expect_error(asf, amc, bad, None)


@pytest.mark.parametrize("which", ["asf", "amc"])
def test_binary_garbage(tmp_path, which):
    asf, amc = write_tiny(tmp_path)
    bad = asf if which == "asf" else amc
    bad.write_bytes(bytes(range(256)) * 4)
    assert "binary" in expect_error(asf, amc, bad, None)


@pytest.mark.parametrize("which", ["asf", "amc"])
def test_text_garbage(tmp_path, which):
    # High bytes without NULs are read as Latin-1 text, then refused on the first line.
    asf, amc = write_tiny(tmp_path)
    bad = asf if which == "asf" else amc
    bad.write_bytes(bytes(range(128, 256)) * 4)
    assert "not an A" in expect_error(asf, amc, bad, 1)


@pytest.mark.parametrize("section", [":root", ":bonedata"])
def test_missing_section(tmp_path, section):
    asf, amc = write_tiny(tmp_path)
    text = asf.read_text()
    start = text.index(section)
    end = text.index(":", start + 1)  # the next section keyword
    asf.write_text(text[:start] + text[end:])
    last = len(asf.read_text().rstrip("\n").split("\n"))
    assert f"no {section} section" in expect_error(asf, amc, asf, last)


def test_hierarchy_names_undefined_bone(tmp_path):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(asf, "lower tip", "    lower tip finger")
    assert "'finger'" in expect_error(asf, amc, asf, line)


def test_hierarchy_parent_undefined(tmp_path):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(asf, "lower tip", "    lowr tip")
    assert "'lowr'" in expect_error(asf, amc, asf, line)


def test_bone_not_attached_to_root(tmp_path):
    asf, amc = write_tiny(tmp_path)
    lines = asf.read_text().split("\n")
    tip_begin = lines.index("    name tip") - 1  # 1-based number of the 'begin' two lines above
    replace_line(asf, "lower tip", "")
    assert "'tip' is not connected" in expect_error(asf, amc, asf, tip_begin)


def test_length_dof_is_rejected(tmp_path):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(asf, "dof rx", "    dof rx l")
    assert "'l'" in expect_error(asf, amc, asf, line)


def test_bone_translation_dof_is_rejected(tmp_path):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(asf, "dof rx", "    dof tx rx")
    assert "translation" in expect_error(asf, amc, asf, line)


def test_bad_number_in_asf(tmp_path):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(asf, "length 3", "    length three")
    assert "'three'" in expect_error(asf, amc, asf, line)


@pytest.mark.parametrize("old, new, words", [
    ("lower 90", "lower 90 0", "'lower' has 2 values, its dof line declares 1 (rx)"),
    ("upper 90 0 90", "upper 90 0", "'upper' has 2 values, its dof line declares 3 (rx ry rz)"),
    ("lower 90", "elbow 90", "unknown bone 'elbow'"),
    ("lower 90", "lower ninety", "'ninety' is not a number"),
    ("lower 90", "lower nan", "value nan is not finite"),
    ("lower 90", "lower -inf", "value -inf is not finite"),
    ("lower 90", "lower 1e999", "not finite"),
    ("3", "4", "frame number 4 follows frame 2"),
    ("3", "2", "the frame sequence is broken"),
    ("3", "3.5", "not a whole number"),
    ("lower 90", "upper 0 0 0", "'upper' appears twice"),
])
def test_bad_amc_line(tmp_path, old, new, words):
    asf, amc = write_tiny(tmp_path)
    line = replace_line(amc, old, new)
    assert words in expect_error(asf, amc, amc, line)


def test_amc_without_frames(tmp_path):
    asf, amc = write_tiny(tmp_path)
    amc.write_text("#!OML:ASF tiny.asf\n:FULLY-SPECIFIED\n:DEGREES\n")
    assert "no frames" in expect_error(asf, amc, amc, 3)


def test_amc_values_before_first_frame(tmp_path):
    asf, amc = write_tiny(tmp_path)
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\nupper 0 0 0\n1\n")
    assert "before the first frame" in expect_error(asf, amc, amc, 3)


def test_frames_may_start_at_any_number(tmp_path):
    # Some exporters count from 0; what matters is that the numbers follow each other.
    asf, amc = write_tiny(tmp_path)
    amc.write_text(":DEGREES\n0\nroot 1 2 3 0 0 0\n1\nupper 0 0 90\n")
    clip = read_asf_amc(asf, amc)
    assert clip.n_frames == 2
    np.testing.assert_allclose(clip.positions()[1, 2], [-2, 0, 0], atol=1e-12)
    assert math.isclose(clip.motion[0, 0], 1.0)


def test_an_amc_cut_at_a_line_end_says_which_bones_its_last_frame_lacks(tmp_path):
    from ..conftest import DEMO

    clip = read_bvh(sorted(DEMO.glob("*.bvh"))[0])
    write_asf_amc(clip, tmp_path / "w.asf", tmp_path / "w.amc")
    lines = (tmp_path / "w.amc").read_text().splitlines()
    last = max(i for i, ln in enumerate(lines) if ln.strip().isdigit())  # the last frame's number
    bones = len(lines) - last - 1
    cut = lines[: last + 1 + 9]  # 9 of its bones
    (tmp_path / "w.amc").write_text("\n".join(cut) + "\n")
    with pytest.raises(MotionFileError) as err:
        read_asf_amc(tmp_path / "w.asf", tmp_path / "w.amc")
    n = int(lines[last])
    missing = lines[last + 10].split()[0]
    assert err.value.reason == (f"the file ends in the middle of frame {n} (truncated?): it gives 9 bones where "
                                f"frame {n - 1} gave {bones}: '{missing}' and {bones - 10} more missing")
    assert err.value.line == len(cut)
