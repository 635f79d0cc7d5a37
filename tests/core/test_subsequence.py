"""Sub-sequence search: long takes indexed in windows as well as whole, on takes joined from
real bandai-namco-2 clips (written to tmp_path)."""

from __future__ import annotations

import os
import shutil

import h5py
import numpy as np
import pytest

from mocapsearch.core import subsequence as ss
from mocapsearch.core.errors import IndexFileError
from mocapsearch.core.features import compute_features
from mocapsearch.core.index import INDEX_FORMAT_VERSION, WINDOW_COLUMNS, index_library, read_index
from mocapsearch.core.loading import load_clip
from mocapsearch.core.skeleton import Clip

from ..conftest import BN2, TAKE_A, TAKE_B, need, write_long_take

pytestmark = pytest.mark.realdata


@pytest.fixture
def take_library(tmp_path):
    """Two long takes and two ordinary clips."""
    root = tmp_path / "lib"
    write_long_take(root / "takes" / "take_a.bvh", TAKE_A)
    write_long_take(root / "takes" / "take_b.bvh", TAKE_B)
    for n in ("dataset-2_walk_normal_006", "dataset-2_wave-left-hand_normal_007"):
        shutil.copy2(need(BN2) / "data" / f"{n}.bvh", root / f"{n}.bvh")
    return root


def _windows_by_path(table) -> dict[str, dict[str, np.ndarray]]:
    w = table.windows
    out = {}
    for i, p in enumerate(table["path"]):
        rows = np.flatnonzero(w["parent"] == i)
        if rows.size:
            out[p] = {c: w[c][rows] for c in w.columns if c != "parent"}
    return out


def _assert_same_windows(a: dict, b: dict, where: str = "") -> None:
    """Equal windows: of one take ({column: array}) or of several ({path: {column: array}})."""
    assert a.keys() == b.keys(), where
    for k in a:
        if isinstance(a[k], dict):
            _assert_same_windows(a[k], b[k], k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{where} {k}")


# --------------------------------------------------------------------------- the windows of a take


def test_windows_cover_a_long_take_at_every_length_with_half_overlap():
    ft = 1 / 30
    assert len(ss.window_ranges(int(ss.LONG_TAKE_SECONDS * 30), ft)) == 0  # not long: no windows
    n = 30 * 40
    r = ss.window_ranges(n, ft)
    lengths = r[:, 1] - r[:, 0]
    expected = {int(round(w * 30)) for w in ss.WINDOW_SECONDS if round(w * 30) < n}
    assert set(lengths.tolist()) == expected
    for m in expected:
        mine = r[lengths == m]
        starts = np.sort(mine[:, 0])
        assert starts[0] == 0 and mine[:, 1].max() == n  # the start and the end of the take
        assert np.diff(starts).max() <= m / 2  # neighbours overlap by half or more
    assert len(np.unique(r, axis=0)) == len(r)
    # About 2 Σ 1/w windows a second, as the module says.
    assert len(r) == pytest.approx(40 * sum(2 / w for w in ss.WINDOW_SECONDS), rel=0.1)


def test_a_window_has_the_features_of_its_frames_as_a_clip_of_their_own():
    src = need(BN2) / "data"
    take, _ = ss.join_clips([load_clip(src / f"{n}.bvh") for n in TAKE_A])
    shared = ss.TakeFrames(take)
    whole = compute_features(shared)
    for a, b in ((0, 36), (250, 450), (take.n_frames - 95, take.n_frames)):
        cut = Clip(take.skeleton, take.motion[a:b].copy(), take.frame_time)
        want = compute_features(cut, roles=whole.roles, up=whole.up)
        got = compute_features(shared.frames(a, b), roles=whole.roles, up=whole.up)
        for name in ("ap", "sd", "gsd", "radii", "local_positions"):
            np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=0, atol=1e-12, err_msg=name)
    # One forward-kinematics pass for the take and all its windows: one cached joint set.
    assert len(shared._cache) == 1 and next(iter(shared._cache.values())).shape[0] == take.n_frames


def _one_window_at_a_time(take, feats):
    from mocapsearch.core import index as ix
    return ix._stack_windows(ss.window_rows(
        take, feats, ix._clip_motion_row, lambda c, roles, up: ix._features(c, {}, roles, up)))


def _assert_windows_close(got, want):
    assert got.keys() == want.keys()
    for k in want:
        assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
        if want[k].dtype.kind in "iu":
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
        else:  # float32 columns: one unit in the last place or so
            np.testing.assert_allclose(got[k], want[k], rtol=1e-5, atol=1e-6, err_msg=k)


@pytest.mark.parametrize("fps", [30, 50])
def test_all_windows_at_once_equal_each_window_computed_as_a_clip(fps):
    """The indexer's batched windows (features.window_features) against compute_features run
    on each window as a clip of its own, on a real 26 s take: every column of every window.
    At 50 fps (the take's channels interpolated) the descriptor's resampling to 30 fps is not
    the identity, and windows of one length start at different phases of it."""
    from mocapsearch.core import index as ix

    src = need(BN2) / "data"
    take, _ = ss.join_clips([load_clip(src / f"{n}.bvh") for n in TAKE_A + TAKE_B])
    if fps != 30:
        at = np.arange(0, (take.n_frames - 1) * take.frame_time, 1 / fps) / take.frame_time
        i0 = np.minimum(at.astype(int), take.n_frames - 2)
        w = (at - i0)[:, None]
        take = Clip(take.skeleton, take.motion[i0] * (1 - w) + take.motion[i0 + 1] * w, 1 / fps)
    shared = ss.TakeFrames(take)
    feats = ix._features(shared, {})
    want = _one_window_at_a_time(shared, feats)
    got = ix._take_windows(shared, feats, {})
    assert len(got["start"]) == len(ss.window_ranges(take.n_frames, take.frame_time)) > 100
    _assert_windows_close(got, want)
    # The descriptor differs from window to window (not one value broadcast).
    assert len(np.unique(got["motion"][:, 45])) > len(got["motion"]) // 2


def test_a_take_with_a_degenerate_frame_gets_its_windows_one_by_one():
    """A frame with no body frame of its own borrows an earlier frame's, and which one depends
    on where the window starts: such a take falls back to computing each window as a clip."""
    from mocapsearch.core import features as fe
    from mocapsearch.core import index as ix

    src = need(BN2) / "data"
    take, _ = ss.join_clips([load_clip(src / f"{n}.bvh") for n in TAKE_A])
    roles = fe.map_roles(take)
    names = list(roles.joints)
    shared = ss.TakeFrames(take)
    # Frame 300 degenerate: both upper arms at the neck (the positions the take's FK shares).
    pos = shared.positions([roles.joints[r] for r in names]).copy()
    for side in ("left_upper_arm", "right_upper_arm"):
        pos[300, names.index(side)] = pos[300, names.index("neck")]
    shared._cache[tuple(roles.joints[r] for r in names)] = pos
    feats = ix._features(shared, {})
    assert fe.window_features(shared, feats, ss.window_ranges(take.n_frames, take.frame_time)) is None
    _assert_windows_close(ix._take_windows(shared, feats, {}), _one_window_at_a_time(shared, feats))


def test_joined_clips_continue_along_the_floor():
    src = need(BN2) / "data"
    clips = [load_clip(src / f"{n}.bvh") for n in TAKE_A]
    take, seg = ss.join_clips(clips)
    ends = np.cumsum([c.n_frames for c in clips])
    assert seg.tolist() == [[int(e - c.n_frames), int(e)] for c, e in zip(clips, ends)]
    hips = take.skeleton.index("Hips")
    p = take.positions([hips])[:, 0]
    step = np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=1)
    joins = seg[1:, 0]
    # No jump at a join larger than the largest step within the clips.
    inside = np.delete(step, joins - 1)
    assert step[joins - 1].max() <= inside.max()
    # Each part moves as the original does (same shape, moved along the floor).
    for c, (a, b) in zip(clips, seg):
        q = c.positions([hips])[:, 0]
        np.testing.assert_allclose(p[a:b] - p[a], q - q[0], atol=1e-9)


# --------------------------------------------------------------------------- stored in the index


def test_windows_are_stored_with_their_take_and_read_back(take_library):
    rep = index_library(take_library, jobs=1)
    table, attrs = read_index(rep.index_path)
    paths = list(table["path"])
    w = table.windows
    assert set(np.unique(w["parent"]).tolist()) == {paths.index("takes/take_a.bvh"), paths.index("takes/take_b.bvh")}
    with h5py.File(rep.index_path, "r") as f:
        assert f["windows/parent"].shape == (len(w),) and attrs["window_rows"] == len(w)
        for c in WINDOW_COLUMNS:
            assert f[f"windows/{c}"].shape[0] == len(w)
    # Every motion column of a clip row is a window column, with the window's own values.
    for c in ("frames", "duration", "ap", "sd", "gsd", "radii", "scale"):
        assert c in WINDOW_COLUMNS
    np.testing.assert_array_equal(w["frames"], w["stop"] - w["start"])
    i = paths.index("takes/take_a.bvh")
    take = load_clip(take_library / "takes" / "take_a.bvh")
    mine = np.flatnonzero(w["parent"] == i)
    np.testing.assert_array_equal(np.stack([w["start"][mine], w["stop"][mine]], 1),
                                  ss.window_ranges(take.n_frames, take.frame_time))
    whole = compute_features(take)
    for k in mine[[0, len(mine) // 2, -1]]:
        a, b = int(w["start"][k]), int(w["stop"][k])
        f = compute_features(Clip(take.skeleton, take.motion[a:b], take.frame_time), roles=whole.roles, up=whole.up)
        np.testing.assert_allclose(w["ap"][k], f.ap, atol=1e-6)
        np.testing.assert_allclose(w["sd"][k], f.sd, atol=1e-6)
        np.testing.assert_allclose(w["gsd"][k], f.gsd, rtol=1e-12)
    # The ordinary clips (under 12 s) have none.
    assert not np.isin([paths.index(p) for p in paths if not p.startswith("takes/")], w["parent"]).any()


def test_process_pool_gives_the_same_windows(take_library, tmp_path, monkeypatch):
    from mocapsearch.core import index as index_module

    monkeypatch.setattr(index_module, "_POOL_MIN_BYTES", {})  # a small library: the pool all the same
    for n in sorted(os.listdir(need(BN2) / "data"))[:12]:  # enough files for the pool
        if n.endswith(".bvh"):
            shutil.copy2(need(BN2) / "data" / n, take_library / n)
    a = index_library(take_library, index_path=tmp_path / "one.h5", jobs=1)
    b = index_library(take_library, index_path=tmp_path / "two.h5", jobs=2)
    ta, tb = read_index(a.index_path)[0], read_index(b.index_path)[0]
    _assert_same_windows(_windows_by_path(ta), _windows_by_path(tb))
    assert len(ta.windows) > 0


def test_incremental_reindex_keeps_windows_in_sync(take_library):
    rep = index_library(take_library, jobs=1)
    before = _windows_by_path(read_index(rep.index_path)[0])
    assert set(before) == {"takes/take_a.bvh", "takes/take_b.bvh"}

    # A new file that sorts first moves every row: the windows follow their takes.
    shutil.copy2(need(BN2) / "data" / "dataset-2_run_active_001.bvh", take_library / "a_first.bvh")
    rep = index_library(take_library, jobs=1)
    assert rep.indexed == 1
    _assert_same_windows(_windows_by_path(read_index(rep.index_path)[0]), before)

    # A take whose content changes gets new windows; the other keeps its own.
    seg = write_long_take(take_library / "takes" / "take_a.bvh", TAKE_A[::-1] + TAKE_A[:1])
    st = os.stat(take_library / "takes" / "take_a.bvh")
    os.utime(take_library / "takes" / "take_a.bvh", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    rep = index_library(take_library, jobs=1)
    assert rep.indexed == 1
    after = _windows_by_path(read_index(rep.index_path)[0])
    _assert_same_windows(after["takes/take_b.bvh"], before["takes/take_b.bvh"])
    take = load_clip(take_library / "takes" / "take_a.bvh")
    assert take.n_frames == seg[-1, 1]
    np.testing.assert_array_equal(np.stack([after["takes/take_a.bvh"]["start"], after["takes/take_a.bvh"]["stop"]], 1),
                                  ss.window_ranges(take.n_frames, take.frame_time))
    assert len(after["takes/take_a.bvh"]["start"]) != len(before["takes/take_a.bvh"]["start"])

    # Touched but unchanged: the same windows, nothing recomputed.
    os.utime(take_library / "takes" / "take_b.bvh", ns=(st.st_atime_ns, st.st_mtime_ns + 5 * 10**9))
    rep = index_library(take_library, jobs=1)
    assert rep.indexed == 1 and rep.reused == 4
    _assert_same_windows(_windows_by_path(read_index(rep.index_path)[0]), after)

    # Deleted: its windows go with it; the rest are still in their places.
    os.unlink(take_library / "takes" / "take_a.bvh")
    rep = index_library(take_library, jobs=1)
    table = read_index(rep.index_path)[0]
    left = _windows_by_path(table)
    assert set(left) == {"takes/take_b.bvh"}
    _assert_same_windows(left["takes/take_b.bvh"], after["takes/take_b.bvh"])
    assert len(table.windows) == len(after["takes/take_b.bvh"]["start"])


@pytest.mark.parametrize("column", ["sd", "parent", "start"])
def test_a_damaged_windows_dataset_is_an_index_file_error_and_rebuilt(take_library, column):
    rep = index_library(take_library, jobs=1)
    ref = _windows_by_path(read_index(rep.index_path)[0])
    with h5py.File(rep.index_path, "r+") as f:
        ds = f[f"windows/{column}"]
        v = ds[3]
        ds[3] = v + 1 if column != "sd" else v + np.float32(0.25)
    with pytest.raises(IndexFileError, match=f"windows/{column} does not match its checksum"):
        read_index(rep.index_path)
    again = index_library(take_library, jobs=1)
    assert again.rebuilt.startswith("the old index is")
    _assert_same_windows(_windows_by_path(read_index(again.index_path)[0]), ref)


def test_windows_outside_their_take_are_an_index_file_error(take_library):
    """Even with a matching checksum (written so), a window past its take's end is refused."""
    import json

    from mocapsearch.core.index import _checksum

    rep = index_library(take_library, jobs=1)
    with h5py.File(rep.index_path, "r+") as f:
        stop = f["windows/stop"][...]
        stop[-1] += 10_000
        f["windows/stop"][...] = stop
        sums = json.loads(f.attrs["checksums"])
        sums["windows/stop"] = _checksum("stop", stop)
        f.attrs["checksums"] = json.dumps(sums, sort_keys=True)
    with pytest.raises(IndexFileError, match="does not lie in its clip"):
        read_index(rep.index_path)


def test_an_index_of_the_previous_format_is_rebuilt(take_library):
    rep = index_library(take_library, jobs=1)
    ref = read_index(rep.index_path)[0]
    with h5py.File(rep.index_path, "r+") as f:
        f.attrs["format_version"] = 2
        del f["windows"]
    again = index_library(take_library, jobs=1)
    assert again.rebuilt == f"index format version 2 -> {INDEX_FORMAT_VERSION}"
    assert again.indexed == len(ref)
    _assert_same_windows(_windows_by_path(read_index(again.index_path)[0]), _windows_by_path(ref))


def test_another_window_scheme_rebuilds(take_library, monkeypatch):
    index_library(take_library, jobs=1)
    monkeypatch.setattr(ss, "HOP_FRACTION", 0.25)
    rep = index_library(take_library, jobs=1)
    assert rep.rebuilt == "the windows of long takes changed" and rep.indexed == rep.clips
    table = read_index(rep.index_path)[0]
    take = load_clip(take_library / "takes" / "take_b.bvh")
    assert len(_windows_by_path(table)["takes/take_b.bvh"]["start"]) == len(ss.window_ranges(take.n_frames, take.frame_time))


# --------------------------------------------------------------------------- querying


def _query(name):
    path = need(BN2) / "data" / f"{name}.bvh"
    clip = load_clip(path)
    return path, clip, compute_features(clip)


def test_a_take_scores_as_the_best_of_its_whole_row_and_its_windows_of_about_the_query_length(take_library):
    from mocapsearch.core.library import Library
    from mocapsearch.core.similarity import csim, level_sums, lsim, mirror_arrays

    lib, _ = Library.open(take_library, jobs=1)
    _, clip, q = _query("dataset-2_wave-left-hand_normal_013")
    scores = lib.score(q, mirror=True, duration=clip.duration)
    w = lib.windows
    # Only the windows within a factor √2 of the query's length are compared.
    ratio = w["duration"][scores.windows.index] / clip.duration
    assert len(scores.windows.index) and np.all((ratio >= 2 ** -0.5 - 1e-12) & (ratio <= 2 ** 0.5 + 1e-12))
    assert len(scores.windows.index) < len(w) / 3
    ok = ss.eligible_windows(w["duration"], clip.duration)
    t_ = lib.table
    whole_ls = level_sums(q.ap, q.sd, t_["ap"], t_["sd"])
    whole_lsm = level_sums(*mirror_arrays(q.ap, q.sd), t_["ap"], t_["sd"])
    whole_cs = csim(q.gsd, t_["gsd"])
    win_ls = level_sums(q.ap, q.sd, w["ap"], w["sd"])
    win_lsm = level_sums(*mirror_arrays(q.ap, q.sd), w["ap"], w["sd"])
    win_cs = csim(q.gsd, w["gsd"])
    # Re-ranking needs none of the features: drop them.
    for table in (lib.table, lib.windows):
        table.columns["ap"] = table.columns["sd"] = None
    seen_windows = set()
    for t, L, mirror in ((0.5, 4, False), (0.0, 0, False), (1.0, 6, True), (0.75, 2, True)):
        b = scores.best(t, L, mirror)
        for i in range(len(lib)):
            whole = t * lsim(whole_ls[i], L) + (1 - t) * whole_cs[i]
            if mirror:
                whole = max(whole, t * lsim(whole_lsm[i], L) + (1 - t) * whole_cs[i])
            mine = np.flatnonzero(ok & (w["parent"] == i))
            ws = t * lsim(win_ls[mine], L) + (1 - t) * win_cs[mine]
            if mirror:
                ws = np.maximum(ws, t * lsim(win_lsm[mine], L) + (1 - t) * win_cs[mine])
            if mine.size and ws.max() > whole:
                assert b.window[i] == mine[np.argmax(ws)]
                assert b.sim[i] == pytest.approx(ws.max(), abs=1e-12)
                seen_windows.add(lib.paths[i])
            else:
                assert b.window[i] == -1 and b.sim[i] == pytest.approx(whole, abs=1e-12)
        order = scores.rank(t, L, mirror)
        assert np.all(np.diff(np.round(b.sim[order], 12)) <= 0)
    assert seen_windows == {"takes/take_a.bvh", "takes/take_b.bvh"}


def test_results_name_the_matched_range_of_a_take(take_library):
    from mocapsearch.core.library import Library, top_results

    lib, _ = Library.open(take_library, jobs=1)
    seg = write_long_take(take_library.parent / "scratch.bvh", TAKE_A)  # where each part lies
    path, clip, q = _query("dataset-2_run_normal_011")  # another take of TAKE_A's run
    rows = top_results(lib, lib.score(q, mirror=False, duration=clip.duration), 0.5, 4)
    top = rows[0]
    assert top.path == "takes/take_a.bvh" and top.window >= 0
    ft = lib.table["frame_time"][top.row]
    a, z = lib.window_frames(top.window)
    assert (top.start, top.end) == (a * ft, z * ft)
    true = seg[TAKE_A.index("dataset-2_run_normal_001")] * ft
    assert ss.iou((top.start, top.end), tuple(true)) >= 0.5
    # Ordinary clips match whole; one row per file.
    assert all(r.start is None and r.end is None and r.window == -1 for r in rows if not r.path.startswith("takes/"))
    assert len({r.path for r in rows}) == len(rows) == len(lib)
    # Without a duration (the caller does not say how long the query is): whole clips only.
    assert all(r.window == -1 for r in top_results(lib, lib.score(q, mirror=False), 0.5, 4))


def test_find_similar_compares_library_clips_with_windows_too(take_library):
    from mocapsearch.core.search import SearchSession

    s = SearchSession()
    from mocapsearch.core.library import Library

    s.set_library(Library.open(take_library, jobs=1)[0])
    row = s.library.row_of("dataset-2_wave-left-hand_normal_007.bvh")
    s.find_similar(row)
    by_path = {r.path: r for r in s.rows}
    assert by_path["takes/take_a.bvh"].start is not None  # TAKE_A holds another wave-left-hand
    # The evaluation protocol compares whole clips only.
    q = s.library.score_row(row, windows=False)
    assert q.windows is None


def test_the_cli_names_the_range_of_a_window_match(take_library, capsys):
    import json
    import re

    from mocapsearch.core.cli import main

    assert main(["index", str(take_library), "-q"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"2 long take\(s\) also indexed in \d+ overlapping windows", out)
    query = str(need(BN2) / "data" / "dataset-2_run_normal_011.bvh")
    assert main(["query", query, "-l", str(take_library), "-q"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split() == ["rank", "clip", "range", "Sim", "Local", "Global"]
    first = re.match(r"^\s+1\s+takes/take_a\.bvh\s+(\d+\.\d)–(\d+\.\d) s\s+\d\.\d{3}", lines[2])
    assert first, lines[2]
    start, end = float(first.group(1)), float(first.group(2))
    seg = write_long_take(take_library.parent / "scratch.bvh", TAKE_A) / 30.0
    assert ss.iou((start, end), tuple(seg[2])) >= 0.5  # the run
    whole = [ln for ln in lines[2:] if "dataset-2_walk_normal_006.bvh" in ln][0]
    assert "–" not in whole  # an ordinary clip matches whole: no range

    assert main(["query", query, "-l", str(take_library), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["results"]
    top = res[0]
    assert top["path"] == "takes/take_a.bvh" and f"{top['start']:.1f}" == first.group(1)
    assert f"{top['end']:.1f}" == first.group(2)
    assert all(r["start"] is None and r["end"] is None for r in res if not r["path"].startswith("takes/"))


def test_an_export_manifest_keeps_the_matched_range(take_library, tmp_path):
    import json

    from mocapsearch.core.export import plan_export, run_export
    from mocapsearch.core.library import Library, top_results

    lib, _ = Library.open(take_library, jobs=1)
    path, clip, q = _query("dataset-2_run_normal_011")
    rows = top_results(lib, lib.score(q, mirror=False, duration=clip.duration), 0.5, 4)[:2]
    plan = plan_export(lib.root, rows, tmp_path / "out", str(path), 0.5, 4)
    run_export(plan)
    clips = json.loads((tmp_path / "out" / plan.manifest_name).read_text())["clips"]
    assert (clips[0]["start"], clips[0]["end"]) == (rows[0].start, rows[0].end) and rows[0].start is not None
    assert all("start" not in c for c, r in zip(clips, rows) if r.start is None)


# --------------------------------------------------------------------------- how well it finds the stretch


def test_queries_find_their_stretch_of_long_takes_built_from_real_clips(tmp_path):
    """80 long takes of 3-5 bandai-namco-2 clips of different actions (one style each), queried
    with other takes of the same action and style that are in no long take: the found range
    overlaps the true one with IoU >= 0.5 for at least 80 % of the queries at the paper's
    t = 0.5, L = 4 (measured: 83 %; tools/eval_subsequence.py gives 81-84 % over other seeds).
    Comparing each query with windows of every length, the best of them is a short piece too
    often (64 % with 120 takes): the length match is what makes the figure."""
    from mocapsearch.core.library import Library

    groups = ss.group_clips(str(need(BN2) / "data"))
    assert len(groups) == 40
    clips = {f: load_clip(f) for files in groups.values() for f in files}
    plans = ss.plan_long_takes(groups, 80, seed=0, seconds={f: c.duration for f, c in clips.items()})
    queries = {q for p in plans for q in p.queries}
    assert not queries & {f for p in plans for f in p.parts}  # no query is part of a take
    root = tmp_path / "takes"
    root.mkdir()
    try:
        cases = ss.write_takes(str(root), plans, clips)
        rep = index_library(root, checkpoint_seconds=None)
        lib, _ = Library.open(root, index_path=rep.index_path, update=False)
        assert len(set(lib.windows["parent"].tolist())) == len(plans)  # every take is long
        assert len(cases) > 200
        labels = np.array([c[3] for c in cases])
        # The paper's method at its defaults, and the enhanced one (the app's default) at its own
        # (tools/eval_subsequence.py --method enhanced: 94.6 % of 390 queries).
        for method, level, want in (("paper", 4, 0.8), ("enhanced", lib.params.level, 0.9)):
            ious = ss.localise(lib, cases, ts=(0.5,), level=level, method=method)[0.5].iou
            share = float(np.mean(ious >= 0.5))
            print(f"{method}: IoU >= 0.5 for {share:.1%} of {len(cases)} queries; median {np.median(ious):.2f}")
            assert share >= want, method
            assert np.median(ious) >= 0.7, method
            # Every action is found more often than not.
            assert min(np.mean(ious[labels == a] >= 0.5) for a in set(labels)) > 0.5, method
    finally:
        shutil.rmtree(root)  # the index of 80 takes is over 150 MB


def test_a_long_take_is_read_once_and_goes_through_forward_kinematics_once(take_library, monkeypatch):
    from mocapsearch.core import index as index_module
    from mocapsearch.core import skeleton
    from mocapsearch.core.index import ScanEntry, index_file

    reads, passes = [], []
    real_read, real_fk = index_module.read_bytes, skeleton._forward_kinematics
    monkeypatch.setattr(index_module, "read_bytes", lambda p: reads.append(p) or real_read(p))
    monkeypatch.setattr(skeleton, "_forward_kinematics", lambda sk, m, w: passes.append(len(m)) or real_fk(sk, m, w))
    full = take_library / "takes" / "take_a.bvh"
    st = full.stat()
    kind, row = index_file(str(take_library), ScanEntry("takes/take_a.bvh", st.st_size, st.st_mtime_ns), {})
    assert kind == "row" and not row["error"]
    assert len(row["windows"]["start"]) > 100
    assert reads == [str(full)]
    assert passes == [row["frames"]]  # one pass over the whole take, for it and every window


def test_taking_rows_carries_their_windows_along(take_library):
    table = read_index(index_library(take_library, jobs=1).index_path)[0]
    a = list(table["path"]).index("takes/take_a.bvh")
    other = next(i for i, p in enumerate(table["path"]) if not p.startswith("takes/"))
    mine = table.windows["parent"] == a
    t = table.take([other, a, a])  # a row taken twice has its windows twice
    assert list(t["path"]) == [table["path"][other], "takes/take_a.bvh", "takes/take_a.bvh"]
    for k in (1, 2):
        np.testing.assert_array_equal(t.windows["start"][t.windows["parent"] == k], table.windows["start"][mine])
    assert len(t.windows) == 2 * mine.sum()
    assert list(t.windows["parent"]) == sorted(t.windows["parent"])
