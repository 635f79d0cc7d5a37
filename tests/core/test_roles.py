"""Joint roles: every naming family of METHOD.md §2, topology, overrides and failures."""

import copy
import json

import numpy as np
import pytest

from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.errors import MotionFileError, RoleMappingError
from mocapsearch.core.features import compute_features
from mocapsearch.core.roles import ROLES, load_role_override, map_roles, normalise_name

from ..conftest import BN2, SPEC, need

CMU = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine",
       "Spine1", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
       "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
# The same 19 joints in each naming family, in the order of CMU above.
FAMILIES = {
    "mixamo": ["mixamorig:" + n for n in CMU],
    "bandai": ["Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
               "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
               "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"],
    "unreal": ["pelvis", "thigh_l", "calf_l", "foot_l", "thigh_r", "calf_r", "foot_r", "spine_01",
               "spine_02", "neck_01", "head", "clavicle_l", "upperarm_l", "lowerarm_l", "hand_l",
               "clavicle_r", "upperarm_r", "lowerarm_r", "hand_r"],
    "smpl": ["Pelvis", "L_Hip", "L_Knee", "L_Ankle", "R_Hip", "R_Knee", "R_Ankle", "Spine1", "Spine2",
             "Neck", "Head", "L_Collar", "L_Shoulder", "L_Elbow", "L_Wrist", "R_Collar", "R_Shoulder",
             "R_Elbow", "R_Wrist"],
    "biped": ["Bip01 Pelvis", "Bip01 L Thigh", "Bip01 L Calf", "Bip01 L Foot", "Bip01 R Thigh",
              "Bip01 R Calf", "Bip01 R Foot", "Bip01 Spine", "Bip01 Spine1", "Bip01 Neck", "Bip01 Head",
              "Bip01 L Clavicle", "Bip01 L UpperArm", "Bip01 L Forearm", "Bip01 L Hand",
              "Bip01 R Clavicle", "Bip01 R UpperArm", "Bip01 R Forearm", "Bip01 R Hand"],
    "blender": ["hips", "thigh.L", "shin.L", "foot.L", "thigh.R", "shin.R", "foot.R", "spine", "chest",
                "neck", "head", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L", "shoulder.R",
                "upper_arm.R", "forearm.R", "hand.R"],
    "asf": ["root", "lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot", "lowerback", "upperback",
            "lowerneck", "head", "lclavicle", "lhumerus", "lradius", "lwrist", "rclavicle", "rhumerus",
            "rradius", "rwrist"],
    "left-right-words": ["Hips", "Left_UpLeg", "Left_Leg", "Left Foot", "Right_UpLeg", "Right_Leg",
                         "Right Foot", "Spine", "Spine1", "Neck", "Head", "Left-Shoulder", "Left-Arm",
                         "Left-ForeArm", "Left-Hand", "Right-Shoulder", "Right-Arm", "Right-ForeArm",
                         "Right-Hand"],
}
EXPECTED = {"pelvis": 0, "neck": 9, "head": 10, "left_upper_arm": 12, "left_hand": 14,
            "right_upper_arm": 16, "right_hand": 18, "left_upper_leg": 1, "left_foot": 3,
            "right_upper_leg": 4, "right_foot": 6}


@pytest.fixture(scope="module")
def cmu_clip():
    clip = read_bvh(need(SPEC / "clips" / "wave_right_cmu.bvh"))
    assert clip.skeleton.names == CMU
    return clip


def renamed(clip, names):
    c = copy.deepcopy(clip)
    c.skeleton.names = list(names)
    return c


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_naming_family_maps_to_the_same_joints(cmu_clip, family):
    clip = renamed(cmu_clip, FAMILIES[family])
    roles = map_roles(clip)
    assert roles.joints == EXPECTED
    assert set(roles.how.values()) == {"name"}
    # Same joints, same features: the naming family changes nothing of the ranking.
    ref = compute_features(cmu_clip)
    got = compute_features(clip, roles=roles)
    np.testing.assert_array_equal(got.ap, ref.ap)
    np.testing.assert_allclose(got.sd, ref.sd)


def test_cmu_clavicle_and_dummy_hip_joint_are_not_chosen(cmu_clip):
    # CMU's LeftShoulder is the clavicle; LHipJoint a dummy before the femur.
    roles = map_roles(cmu_clip)
    assert roles.names["left_upper_arm"] == "LeftArm"
    names = list(CMU)
    names[1] = "LHipJoint"  # if the femur were missing, the dummy must not pass as the upper leg by name
    roles = map_roles(renamed(cmu_clip, names))
    assert roles.how["left_upper_leg"] == "topology"
    assert roles.names["left_upper_leg"] == "LHipJoint"  # that joint *is* the hip here


def test_normalisation():
    assert normalise_name("mixamorig:Left_Arm") == "leftarm"
    assert normalise_name("Bip01 L UpperArm") == "bip01lupperarm"
    assert normalise_name("upper_arm.L") == "upperarml"


@pytest.mark.parametrize("clip_file", ["clips/wave_right_cmu.bvh", "clips/raise_both_bandai.bvh"])
def test_topology_finds_the_roles_without_names(clip_file):
    clip = read_bvh(need(SPEC / clip_file))
    ref = map_roles(clip)
    anon = renamed(clip, [f"joint{i:03d}" for i in range(clip.skeleton.n_joints)])
    roles = map_roles(anon)
    assert roles.joints == ref.joints
    assert set(roles.how.values()) == {"topology"}


def test_topology_on_a_real_rig_with_a_dummy_root():
    clip = read_bvh(need(BN2 / "data" / "dataset-2_walk_normal_001.bvh"))
    ref = map_roles(clip)
    roles = map_roles(renamed(clip, [f"b{i}" for i in range(clip.skeleton.n_joints)]))
    assert roles.joints == ref.joints


def test_override_by_argument_wins(cmu_clip):
    roles = map_roles(cmu_clip, {"left_hand": "LeftForeArm"})
    assert roles.names["left_hand"] == "LeftForeArm"
    assert roles.how["left_hand"] == "override"
    assert roles.how["right_hand"] == "name"


def test_override_files(tmp_path, cmu_clip):
    j = tmp_path / "roles.json"
    j.write_text(json.dumps({"head": "Neck", "neck": "Spine1"}))
    t = tmp_path / "roles.toml"
    t.write_text('[roles]\nhead = "Neck"\nneck = "Spine1"\n')
    for f in (j, t):
        over = load_role_override(f)
        roles = map_roles(cmu_clip, over)
        assert roles.names["head"] == "Neck" and roles.how["head"] == "override"


def test_bad_override_files(tmp_path, cmu_clip):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(MotionFileError, match="not valid JSON"):
        load_role_override(bad)
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"tail": "Hips"}))
    with pytest.raises(MotionFileError, match="unknown role"):
        load_role_override(unknown)
    with pytest.raises(RoleMappingError, match="not a joint of this clip"):
        map_roles(cmu_clip, {"head": "Skull"})


def test_override_that_breaks_the_chain_is_an_error(cmu_clip):
    with pytest.raises(MotionFileError, match="not an ancestor"):
        compute_features(cmu_clip, role_override={"right_upper_arm": "LeftArm", "left_upper_arm": "RightArm"})


def test_unmappable_clip_is_reported_with_the_missing_roles(cmu_clip):
    # A bare chain: no branching, names of nothing.
    from mocapsearch.core.skeleton import Clip, Skeleton

    sk = Skeleton(["a", "b", "c"], [-1, 0, 1], np.eye(3), [("Xrotation",)] * 3)
    clip = Clip(sk, np.zeros((4, 3)), 1 / 30, path="chain.bvh")
    with pytest.raises(RoleMappingError) as err:
        map_roles(clip)
    msg = str(err.value)
    assert "chain.bvh" in msg
    for role in ROLES:
        assert role in msg
