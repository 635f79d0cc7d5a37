"""The Qt-free models behind the window: search session, playback clock, export, explanation."""

import json
import os

import numpy as np
import pytest

from mocapsearch.core.errors import MotionFileError
from mocapsearch.core.explain import explain_pair
from mocapsearch.core.export import ExportError, plan_export, run_export
from mocapsearch.core.library import Library
from mocapsearch.core.playback import Playback, display_clip
from mocapsearch.core.search import SearchSession, run_query

from ..conftest import SPEC, need


@pytest.fixture
def session(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    s = SearchSession()
    s.set_library(lib)
    return s


def test_query_ranks_as_the_library_and_controls_rerank(session):
    lib = session.library
    seen = []
    session.events.ranking.connect(lambda rows: seen.append([r.path for r in rows]))
    path = os.path.join(lib.root, lib.paths[0])
    q = run_query(lib, path, session.next_request_id())
    assert session.set_query(q)
    assert q.library_row == 0
    assert (session.t, session.level) == (lib.params.t, lib.params.level)  # the enhanced method's
    assert [r.path for r in session.rows] == [lib.paths[i] for i in q.scores.rank(session.t, session.level, exclude=0)]
    assert lib.paths[0] not in seen[-1]  # the query itself is not a result
    for t, L in ((0.0, 0), (1.0, 6), (0.25, 2)):
        session.set_controls(t=t, level=L)
        assert seen[-1] == [lib.paths[i] for i in q.scores.rank(t, L, exclude=0)]
    n = len(seen)
    session.set_controls(t=0.25, level=2)  # no change: no re-rank
    assert len(seen) == n
    session.set_controls(top=3)
    assert len(session.rows) == 3


def test_a_stale_query_is_discarded(session):
    lib = session.library
    old_id = session.next_request_id()
    new_id = session.next_request_id()
    old = run_query(lib, os.path.join(lib.root, lib.paths[1]), old_id)
    new = run_query(lib, os.path.join(lib.root, lib.paths[2]), new_id)
    assert session.set_query(new)
    assert not session.set_query(old)
    assert session.query is new


def test_a_broken_query_raises_and_leaves_the_session(session, tmp_path):
    lib = session.library
    q = run_query(lib, os.path.join(lib.root, lib.paths[0]), session.next_request_id())
    session.set_query(q)
    before = [r.path for r in session.rows]
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT x\n{\n")
    with pytest.raises(MotionFileError):
        run_query(lib, bad, session.next_request_id())
    assert session.query is q and [r.path for r in session.rows] == before


def test_mirror_toggle_marks_rows_won_by_the_mirror_image(session):
    lib = session.library
    wave = next(i for i, p in enumerate(lib.paths) if "wave-right-hand" in p)
    session.find_similar(wave)
    plain = {r.path: r.sim for r in session.rows}
    session.set_controls(mirror=True)
    for r in session.rows:
        assert r.sim >= plain[r.path] - 1e-12
        assert r.mirrored == (r.sim > plain[r.path])


def test_playback_clock():
    from mocapsearch.core.playback import DisplayClip

    a = DisplayClip(np.zeros((31, 2, 3), np.float32), np.array([[0, 1]]), np.zeros(5, int), 1 / 30, "a")
    b = DisplayClip(np.zeros((61, 2, 3), np.float32), np.array([[0, 1]]), np.zeros(5, int), 1 / 60, "b")
    p = Playback()
    p.set_clips([a, b])
    assert p.duration == pytest.approx(1.0)
    p.play()
    p.advance(0.5)
    assert p.frame_of(0) == 15 and p.frame_of(1) == 30
    p.set_speed(2.0)
    p.advance(0.4)  # 0.5 + 0.8 = 1.3 -> loops to 0.3
    assert p.time == pytest.approx(0.3)
    p.set_loop(False)
    p.advance(1.0)
    assert p.time == pytest.approx(1.0) and not p.playing
    assert p.frame_of(0) == 30
    p.step(-1)
    assert p.frame == 29
    p.set_speed(10)
    assert p.speed == 4.0
    p.set_speed(0.01)
    assert p.speed == 0.25


def test_display_positions_are_normalised(session):
    lib = session.library
    from mocapsearch.core.features import compute_features
    from mocapsearch.core.loading import load_clip

    clip = load_clip(os.path.join(lib.root, lib.paths[0]))
    f = compute_features(clip)
    d = display_clip(clip, f)
    # Bandai-Namco's joint_Root stays on the floor at the origin while the hips travel: it is
    # not shown (it drew a line from the hips to the origin and widened the framing).
    assert clip.skeleton.names[0] == "joint_Root" and d.joints is not None
    assert [clip.skeleton.names[j] for j in d.joints] == clip.skeleton.names[1:]
    pelvis = d.positions[:, list(d.joints).index(f.roles.joints["pelvis"])]
    np.testing.assert_allclose(pelvis[0, :2], 0, atol=1e-6)  # starts over the origin
    assert d.positions[..., 2].min() == pytest.approx(0, abs=1e-6)  # on the floor
    head = d.positions[:, d.effectors[0], 2]
    assert d.joints[d.effectors[0]] == f.roles.joints["head"]
    assert 1.5 < head.mean() < 3.0  # z up, in leg lengths
    assert d.bones.shape == (clip.skeleton.n_joints - 2, 2)  # (a tree of the joints shown)
    length = np.linalg.norm(d.positions[:, d.bones[:, 1]] - d.positions[:, d.bones[:, 0]], axis=-1)
    assert (length.max(0) - length.min(0)).max() < 1e-3  # every bone drawn is rigid (the root-hips link was not)
    # A clip whose root is its pelvis (the demo's, CMU's) shows every joint.
    demo = load_clip(os.path.join(SPEC, "clips", "wave_left_cmu.bvh"))
    dd = display_clip(demo, compute_features(demo))
    assert dd.joints is None and dd.bones.shape == (demo.skeleton.n_joints - 1, 2)


def test_export_copies_keeps_names_never_overwrites_and_writes_a_manifest(session, tmp_path):
    lib = session.library
    session.find_similar(0)
    rows = session.rows[:3]
    dest = tmp_path / "out dir ü"
    dest.mkdir()
    first = os.path.basename(rows[0].path)
    (dest / first).write_text("already here")
    plan = plan_export(lib.root, rows, dest, session.query.path, session.t, session.level,
                       method=session.method)
    names = [it.name for it in plan.items]
    assert names[0] == first.replace(".bvh", " (2).bvh")
    assert names[1:] == [os.path.basename(r.path) for r in rows[1:]]
    written = run_export(plan)
    assert (dest / first).read_text() == "already here"
    for r, name in zip(rows, names):
        assert (dest / name).read_bytes() == open(os.path.join(lib.root, r.path), "rb").read()
    manifest = json.loads((dest / plan.manifest_name).read_text())
    assert manifest["t"] == session.t and manifest["level"] == session.level
    assert manifest["method"] == "enhanced"  # t, L and the scores are that method's
    assert [c["file"] for c in manifest["clips"]] == names
    assert manifest["clips"][0]["sim"] == pytest.approx(rows[0].sim)
    assert len(written) == 4
    again = run_export(plan_export(lib.root, rows, dest, "q", 0.5, 4))
    assert len(set(written) & set(again)) == 0  # a second export adds, never replaces


def test_a_failed_export_leaves_nothing(session, tmp_path):
    lib = session.library
    session.find_similar(0)
    rows = session.rows[:3]
    dest = tmp_path / "dest"
    plan = plan_export(lib.root, rows, dest, "q", 0.5, 4)
    plan.items[2].source = str(tmp_path / "vanished.bvh")
    with pytest.raises(ExportError, match="nothing was left behind"):
        run_export(plan)
    assert not dest.exists()  # (it made the folder: that goes too)


def test_explanation_adds_up(session):
    lib = session.library
    t_ = lib.table
    for j in range(1, 4):
        e = explain_pair(t_["ap"][0], t_["sd"][0], t_["gsd"][0], t_["ap"][j], t_["sd"][j], t_["gsd"][j], 0.5, 4)
        q = lib.score_row(0)
        np.testing.assert_allclose(e.effector_level.sum(axis=0), q.ls[j], atol=1e-9)
        assert e.effector_lsim.sum() == pytest.approx(e.lsim)
        assert e.csim == pytest.approx(q.cs[j]) and e.global_ratios.mean() == pytest.approx(e.csim)
        assert e.sim == pytest.approx(q.scores(0.5, 4)[0][j])


def test_switching_the_method_rescores_and_resets_the_controls(session):
    lib = session.library
    assert session.method == "enhanced"
    q = session.find_similar(0)
    assert q.method == "enhanced" and type(q.scores).__name__ == "EnhancedScores"
    session.set_controls(t=0.9)
    events = []
    session.events.controls.connect(lambda: events.append("controls"))
    session.set_controls(method="paper")
    assert events and session.method == "paper" and (session.t, session.level) == (0.5, 4)
    assert type(session.query.scores).__name__ == "QueryScores"
    assert [r.path for r in session.rows] == [lib.paths[i] for i in lib.score_row(0).rank(0.5, 4, top=session.top, exclude=0)]
    session.set_controls(method="enhanced", t=0.3)  # a t given with the method is kept
    assert (session.t, session.level) == (0.3, lib.params.level)
    assert session.rows[0].sim <= 1.0
    # A query that finished under the other method is scored by the current one.
    stale = run_query(lib, os.path.join(lib.root, lib.paths[1]), session.next_request_id(), method="paper")
    assert session.set_query(stale) and session.query.method == "enhanced"


def test_a_method_switch_without_rescoring_ranks_nothing_until_the_rescored_query_arrives(session):
    from mocapsearch.core.search import rescored

    lib = session.library
    q = session.find_similar(0)
    assert session.rows and not session.awaiting_rescore
    shown = []
    session.events.ranking.connect(lambda rows: shown.append(list(rows)))
    session.set_controls(method="paper", rescore=False)
    assert session.method == "paper" and (session.t, session.level) == (0.5, 4)
    assert session.query is q and session.awaiting_rescore  # the enhanced scores, kept as they are
    assert session.rows == [] and shown[-1] == []  # never the old method's ranking under the new name
    session.set_controls(t=0.7)  # the controls still move; still nothing ranked
    assert session.rows == [] and session.t == 0.7
    done = rescored(lib, q, "paper", q.request_id)  # what the window runs on a worker
    assert session.set_query(done) and not session.awaiting_rescore
    assert session.query.method == "paper"
    assert [r.path for r in session.rows] == \
        [lib.paths[i] for i in lib.score_row(0).rank(0.7, 4, top=session.top, exclude=0)]
    # Switching back before a rescoring arrives: the query is that method's again, nothing awaits.
    session.set_controls(method="enhanced", rescore=False)
    assert session.awaiting_rescore
    session.set_controls(method="paper", rescore=False)
    assert not session.awaiting_rescore and session.rows
    # A rescoring that a newer query overtook is dropped.
    late = rescored(lib, session.query, "enhanced", session.query.request_id)
    session.find_similar(1)
    assert not session.set_query(late) and session.query.library_row == 1


@pytest.mark.parametrize("method", ["enhanced", "paper"])
def test_a_query_of_a_library_with_nothing_searchable_is_one_typed_error(tmp_path, method):
    """An empty folder, or one whose every file failed: the window shows the message (it
    showed numpy's "cannot reshape array of size 0")."""
    from mocapsearch.core.errors import MocapSearchError

    clip = need(SPEC) / "clips" / "wave_right_cmu.bvh"
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "cut.bvh").write_text("HIERARCHY\n")
    for folder, why in ((empty, "the library holds no .bvh or .amc file"),
                        (broken, "the library holds no clip that could be indexed (1 file(s) failed)")):
        lib, _ = Library.open(folder, jobs=1)
        with pytest.raises(MocapSearchError) as info:
            run_query(lib, str(clip), method=method)
        assert str(info.value) == f"{folder}: {why}"


def test_unique_tails_name_a_clip_by_as_few_folders_as_tell_it_apart():
    from mocapsearch.core.library import unique_tails

    paths = ["walk.bvh", "sub/walk.bvh", "a/x/run.bvh", "b/x/run.bvh", "x/run.bvh", "z/jump.bvh",
             "hero/take/01.amc", "villain/take/01.amc"]
    assert unique_tails(paths) == ["walk.bvh", "sub/walk.bvh", "a/x/run.bvh", "b/x/run.bvh", "x/run.bvh",
                                   "jump.bvh", "hero/take/01.amc", "villain/take/01.amc"]
    assert unique_tails([]) == []


def test_shared_ends_are_whole_words_every_name_has():
    from mocapsearch.core.library import shared_ends

    bn = ["dataset-2_walk_active_001.bvh", "dataset-2_wave-left-hand_normal_001.bvh", "dataset-2_run_tired_001.bvh"]
    assert shared_ends(bn) == (len("dataset-2_"), len("001.bvh"))
    assert shared_ends(bn, tail=False) == (len("dataset-2_"), 0)
    # Whole words only: "walk_fast" and "walk_free" share "walk_", not "walk_f".
    assert shared_ends(["walk_fast", "walk_free"]) == (5, 0)
    assert shared_ends(["take 1", "take 2"]) == (5, 0)
    # Each name keeps a character: a name that is all shared words keeps its last one.
    assert shared_ends(["a_b", "a_b_c"]) == (2, 0)
    assert shared_ends(["same", "same"]) == (0, 0)
    assert shared_ends(["x_same", "x_same"]) == (2, 0)
    assert shared_ends(["walk.bvh"]) == (0, 0) and shared_ends([]) == (0, 0)


def test_a_list_leaves_out_the_extension_only_when_every_name_has_it():
    from mocapsearch.core.library import list_ends, shared_extension, trimmed

    assert shared_extension(["a_1.bvh", "b_2.BVH"]) == 4
    assert shared_extension(["a_1.bvh", "s01_02.amc"]) == 0   # two formats: the extension tells them apart
    assert shared_extension(["a_1.bvh", "README"]) == 0
    assert shared_extension(["only.bvh"]) == 0
    assert trimmed("dataset-2_walk_001.bvh", len("dataset-2_"), 4) == "walk_001"
    assert list_ends(["dataset-2_walk_001.bvh", "dataset-2_run_002.bvh"]) == (len("dataset-2_"), 4)
    assert list_ends([]) == (0, 0)
    assert trimmed("x.bvh", 0, 4) == "x" and trimmed(".bvh", 0, 4) == ".bvh"
