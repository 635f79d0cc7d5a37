"""The window takes a role mapping and an up axis (``mocapsearch gui --roles FILE --up AXIS``)
for its libraries and queries, as the command line does: a rig whose joints are not found by
name could not be searched in the window at all, and its message pointed to an option the
window did not have."""

from __future__ import annotations

import os

import numpy as np

from mocapsearch.core.features import compute_features
from mocapsearch.core.index import default_index_path, options_index_path
from mocapsearch.core.loading import load_clip

from .test_window import WAIT, open_library, run_query

#: Left and right exchanged: a mapping unlike the one found by name, so its effect shows.
SWAP = {"pelvis": "Hips", "neck": "Neck", "head": "Head", "left_upper_arm": "RightArm", "left_hand": "RightHand",
        "right_upper_arm": "LeftArm", "right_hand": "LeftHand", "left_upper_leg": "RightUpLeg",
        "left_foot": "RightFoot", "right_upper_leg": "LeftUpLeg", "right_foot": "LeftFoot"}


def test_a_role_mapping_reaches_the_index_the_query_and_the_player(qtbot, make_window, demo_lib):
    w = make_window(role_override=SWAP, up="+y")
    lib = open_library(qtbot, w, demo_lib)
    assert lib.role_override == SWAP and lib.up == "+y"
    # Its own index beside the main one, which is neither made nor changed.
    assert lib.index_path == options_index_path(str(demo_lib), SWAP, "+y") != default_index_path(str(demo_lib))[0]
    assert os.path.isfile(lib.index_path) and not os.path.exists(default_index_path(str(demo_lib))[0])
    assert "11 role(s) mapped, up +y" in w.library_label.text()
    q = demo_lib / "wave-right-hand_slow-large.bvh"
    run_query(qtbot, w, q)
    clip = load_clip(q)
    swapped, plain = compute_features(clip, role_override=SWAP, up="+y"), compute_features(clip)
    np.testing.assert_array_equal(w.session.query.features.ap, swapped.ap)
    assert not np.array_equal(swapped.ap, plain.ap)  # (the mapping matters)
    # The library's rows were made with it too: the clip itself scores 1 against itself.
    row = lib.row_of("wave-right-hand_slow-large.bvh")
    np.testing.assert_array_equal(lib.table["ap"][row], swapped.ap.astype(np.float32))
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w.select_results([0, 1])
    shown = w.player.canvas.clips
    assert len(shown) == 3
    # The player's skeletons mark their effectors by the mapping: the "left hand" is RightHand.
    sk = clip.skeleton
    for d in shown:  # (every demo clip has the same rig)
        assert [int(j) for j in d.effectors[1:3]] == [sk.index("RightHand"), sk.index("LeftHand")]


def test_a_rig_without_roles_is_told_how_the_window_takes_a_mapping(qtbot, make_window, demo_lib, tmp_path):
    tiny = tmp_path / "tiny.bvh"
    tiny.write_bytes(b"HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                     b" JOINT B\n {\n  OFFSET 0 1 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n }\n}\n"
                     b"MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0 0 0 0\n0 0 0 0 0 0\n")
    w = make_window()
    open_library(qtbot, w, demo_lib)
    with qtbot.waitSignal(w.query_failed, timeout=WAIT) as sig:
        w.open_query(str(tiny))
    assert "start the window with mocapsearch gui --roles FILE" in sig.args[0]
    assert sig.args[0] == w.message_bar.label.text()
