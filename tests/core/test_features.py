"""Forward kinematics by hand, up axes, degenerate frames, mirror, ranking and re-ranking."""

import copy
import subprocess
import sys

import numpy as np
import pytest

from mocapsearch.core.bvh import read_bvh, write_bvh
from mocapsearch.core.errors import MotionFileError
from mocapsearch.core.features import compute_features
from mocapsearch.core.library import Library
from mocapsearch.core.similarity import QueryScores, score_library
from mocapsearch.core.skeleton import Clip, Skeleton

from ..conftest import BN2, REPO, SPEC, need


def test_fk_by_hand():
    # root at (1, 2, 3) turned 90° about Z; child offset (10, 0, 0) turned 90° about X.
    sk = Skeleton(["root", "arm", "hand"], [-1, 0, 1], [[0, 0, 0], [10, 0, 0], [0, 5, 0]],
                  [("Xposition", "Yposition", "Zposition", "Zrotation"), ("Xrotation",), ()])
    clip = Clip(sk, np.array([[1.0, 2.0, 3.0, 90.0, 90.0]]), 1 / 30)
    pos = clip.positions()[0]
    np.testing.assert_allclose(pos[0], [1, 2, 3], atol=1e-12)
    # Rz(90) maps +x to +y: the arm sits at root + (0, 10, 0).
    np.testing.assert_allclose(pos[1], [1, 12, 3], atol=1e-12)
    # hand: Rz(90)·Rx(90)·(0, 5, 0) = Rz(90)·(0, 0, 5) = (0, 0, 5).
    np.testing.assert_allclose(pos[2], [1, 12, 8], atol=1e-12)


def test_position_channels_replace_the_offset():
    sk = Skeleton(["root", "child"], [-1, 0], [[0, 0, 0], [7, 7, 7]],
                  [("Xposition", "Yposition", "Zposition"), ("Yposition",)])
    clip = Clip(sk, np.array([[0.0, 0.0, 0.0, 2.0]]), 1 / 30)
    np.testing.assert_allclose(clip.positions()[0, 1], [7, 2, 7])


def _to_z_up(clip):
    """The same motion in a Z-up world: a constant +90° X rotation above the root."""
    sk = clip.skeleton
    names = ["World"] + sk.names
    parents = np.concatenate([[-1], sk.parents + 1])
    parents[1] = 0
    offsets = np.vstack([[0, 0, 0], sk.offsets])
    channels = [("Xrotation",)] + sk.channels
    ends = [(p + 1, o) for p, o in sk.end_sites]
    motion = np.hstack([np.full((clip.n_frames, 1), 90.0), clip.motion])
    return Clip(Skeleton(names, parents, offsets, channels, ends), motion, clip.frame_time)


@pytest.mark.parametrize("name", ["wave_right_cmu", "raise_both_bandai"])
def test_z_up_world_gives_the_same_features(name, tmp_path):
    clip = read_bvh(need(SPEC / "clips" / f"{name}.bvh"))
    z = _to_z_up(clip)
    write_bvh(tmp_path / "z.bvh", z)
    z = read_bvh(tmp_path / "z.bvh")
    a, b = compute_features(clip), compute_features(z)
    assert a.up == "+y" and b.up == "+z"
    np.testing.assert_array_equal(a.ap, b.ap)
    np.testing.assert_allclose(a.sd, b.sd, atol=1e-6)
    np.testing.assert_allclose(a.gsd, b.gsd, atol=1e-6)


def test_up_axis_override_changes_the_global_features():
    clip = read_bvh(need(SPEC / "clips" / "walk_zup_mixamo.bvh"))
    auto = compute_features(clip)
    forced = compute_features(clip, up="+y")
    assert auto.up == "+z" and forced.up == "+y"
    assert not np.allclose(auto.gsd, forced.gsd)
    np.testing.assert_array_equal(auto.ap, forced.ap)


def test_degenerate_frames_borrow_the_previous_body_frame():
    from mocapsearch.core.features import _body_frames

    F = 8
    rng = np.random.default_rng(1)
    P = {"pelvis": np.zeros((F, 3)), "neck": np.tile([0.0, 1.0, 0.0], (F, 1))}
    P["neck"][:, 0] = rng.normal(0, 0.1, F)  # a spine that sways: u differs per frame
    for side, x in (("left", 1.0), ("right", -1.0)):
        P[f"{side}_upper_arm"] = np.tile([x, 0.9, 0.0], (F, 1))
        P[f"{side}_upper_leg"] = np.tile([x * 0.5, -0.1, 0.0], (F, 1))
    P["neck"][0] = 0.0  # frame 0: |neck - pelvis| = 0 -> takes frame 1 (the first valid one)
    P["left_upper_arm"][5] = P["right_upper_arm"][5]  # frame 5: r0 = 0 for the upper part only
    (u_up, r_up), (u_lo, r_lo) = _body_frames(P, "x.bvh")
    np.testing.assert_allclose(u_up[0], u_up[1])
    np.testing.assert_allclose(r_up[0], r_up[1])
    np.testing.assert_allclose(u_up[5], u_up[4])  # the upper part borrows frame 4 whole
    np.testing.assert_allclose(r_up[5], r_up[4])
    assert not np.allclose(u_lo[5], u_lo[4])  # the lower part was valid in frame 5
    np.testing.assert_allclose(np.sum(u_up * r_up, axis=1), 0, atol=1e-12)


def test_a_clip_with_no_usable_body_frame_is_an_error():
    clip = read_bvh(need(SPEC / "clips" / "wave_right_cmu.bvh"))
    bad = copy.deepcopy(clip)
    sk = bad.skeleton
    for name in ("LeftArm", "RightArm", "LeftShoulder", "RightShoulder"):
        sk.offsets[sk.index(name)] = 0  # both shoulders on one point in every frame
    with pytest.raises(MotionFileError, match="no frame has a usable body frame"):
        compute_features(bad)


def test_mirror_of_a_mirrored_file_matches_itself():
    right = compute_features(read_bvh(need(SPEC / "clips" / "wave_right_cmu.bvh")))
    left = compute_features(read_bvh(need(SPEC / "clips" / "wave_left_cmu.bvh")))
    m = right.mirrored()
    np.testing.assert_allclose(m.ap, left.ap, atol=1e-9)
    np.testing.assert_allclose(m.sd, left.sd, atol=1e-6)


def test_ties_sort_by_path_and_rerank_needs_no_features():
    ls = np.array([[0.5] * 7, [0.9] * 7, [0.5] * 7, [0.1] * 7])
    cs = np.array([0.5, 0.9, 0.5, 0.1])
    tiebreak = np.array([3, 2, 1, 0])  # path order: row 3 < row 2 < row 1 < row 0
    q = QueryScores(ls, cs, None, tiebreak, np.ones(4, bool))
    assert q.rank().tolist() == [1, 2, 0, 3]
    assert q.rank(exclude=1, top=2).tolist() == [2, 0]


def test_rerank_from_cached_sums_equals_full_recompute(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    t_ = lib.table
    fresh = {(t, L): score_library(t_["ap"][0], t_["sd"][0], t_["gsd"][0], t_["ap"], t_["sd"], t_["gsd"],
                                   lib.tiebreak, lib.valid).rank(t, L)
             for t in (0.0, 0.3, 1.0) for L in (0, 3, 6)}
    q = lib.score_row(0, windows=False)  # as the recompute (with windows: tests/core/test_subsequence.py)
    lib.table.columns["ap"] = lib.table.columns["sd"] = None  # features gone: ranking must not need them
    for (t, L), order in fresh.items():
        assert q.rank(t, L).tolist() == order.tolist()


def test_core_never_imports_a_gui_package():
    code = ("import sys, pkgutil, importlib, mocapsearch.core as c\n"
            "for m in pkgutil.iter_modules(c.__path__):\n"
            "    importlib.import_module('mocapsearch.core.' + m.name)\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('PySide6', 'PyQt5', 'PyQt6', 'vispy', 'pyqtgraph')]\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
    for path in (REPO / "core").rglob("*.py"):
        text = path.read_text()
        for pkg in ("PySide6", "PyQt", "vispy", "pyqtgraph"):
            assert f"import {pkg}" not in text and f"from {pkg}" not in text, path


def test_top_n_ranking_equals_the_head_of_the_full_ranking():
    rng = np.random.default_rng(3)
    n = 5000
    ls = np.round(rng.uniform(0, 1, (n, 7)), 2)  # coarse values: many exact ties
    cs = np.round(rng.uniform(0, 1, n), 2)
    q = QueryScores(ls, cs, None, rng.permutation(n), rng.uniform(size=n) > 0.05)
    for t, L in ((0.5, 4), (0.0, 0), (1.0, 6)):
        full = q.rank(t, L, exclude=7)
        for top in (1, 10, 100, 1000):
            assert q.rank(t, L, top=top, exclude=7).tolist() == full[:top].tolist()


def _direct_cell_moments(local):
    """Reference: every level binned on its own, two passes per cell."""
    from mocapsearch.core.features import N_REGIONS, region_indices

    regions = region_indices(local)  # (F, 5, 7)
    count = np.zeros((5, N_REGIONS))
    mean = np.zeros((5, N_REGIONS, 3))
    m2 = np.zeros((5, N_REGIONS, 3))
    for e in range(5):
        for k in range(7):
            for c in np.unique(regions[:, e, k]):
                pts = local[regions[:, e, k] == c, e]
                count[e, c] = len(pts)
                mean[e, c] = pts.mean(axis=0)
                m2[e, c] = ((pts - pts.mean(axis=0)) ** 2).sum(axis=0)
    return count.reshape(-1), mean.reshape(-1, 3), m2.reshape(-1, 3)


@pytest.mark.parametrize("source", ["walk_zup_mixamo", "wave_right_cmu", "edges"])
def test_coarse_regions_merged_from_the_finest_equal_each_level_binned_on_its_own(source):
    """cell_moments bins the points at level 6 only and merges pairs of regions up the levels:
    the counts (AP) must be exactly those of binning each level, the spreads equal to 1e-12,
    also for points on the bins' edges (poles, the ±180° meridian, region boundaries)."""
    from mocapsearch.core.features import cell_moments

    if source == "edges":
        rng = np.random.default_rng(5)
        lat = rng.choice(np.linspace(-np.pi / 2, np.pi / 2, 17), (400, 5))  # on band edges
        lon = rng.choice(np.linspace(-np.pi, np.pi, 17), (400, 5))  # on sector edges
        rho = rng.choice([0.0, 0.5, 1.0], (400, 5))
        local = np.stack([rho * np.sin(lat), rho * np.cos(lat) * np.sin(lon), rho * np.cos(lat) * np.cos(lon)], -1)
    else:
        local = compute_features(read_bvh(need(SPEC / "clips" / f"{source}.bvh"))).local_positions
    count, mean, m2 = cell_moments(local)
    want = _direct_cell_moments(local)
    np.testing.assert_array_equal(count, want[0])
    np.testing.assert_allclose(mean, want[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m2, want[2], rtol=1e-9, atol=1e-12)
    # Batched (the windows of a take): each batch row as on its own.
    two = np.stack([local, local[::-1] * 0.5])
    bc, bm, b2 = cell_moments(two)
    np.testing.assert_array_equal(bc[0], count)
    np.testing.assert_allclose(b2[1], cell_moments(local[::-1] * 0.5)[2], rtol=0, atol=1e-15)


def _same_features(a, b):
    for name in ("ap", "sd", "gsd", "radii", "local_positions", "motion", "track", "heading"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.scale, a.up, a.frame_time) == (b.scale, b.up, b.frame_time)


def _bn2_clips(pattern, n):
    from mocapsearch.core.loading import load_clip
    from mocapsearch.core.roles import map_roles

    clips = [load_clip(p) for p in sorted((need(BN2) / "data").glob(pattern))[:n]]
    assert len({id(c.skeleton) for c in clips}) == 1  # one hierarchy, shared: they can be joined
    return clips, [map_roles(c) for c in clips]


def test_clips_joined_for_their_features_get_each_the_features_of_its_own(monkeypatch):
    from mocapsearch.core import features

    clips, roles = _bn2_clips("dataset-2_*_normal_00[12].bvh", 6)
    clips.append(Clip(clips[2].skeleton, clips[2].motion[:1].copy(), clips[2].frame_time, "one_frame.bvh"))
    roles.append(roles[2])
    passes = []
    real = features._frame_features
    monkeypatch.setattr(features, "_frame_features", lambda c, *a: passes.append(c.n_frames) or real(c, *a))
    got = features.compute_features_many(clips, roles)
    assert passes == [sum(c.n_frames for c in clips)]  # one pass over the joined frames
    monkeypatch.setattr(features, "_frame_features", real)
    for clip, r, g in zip(clips, roles, got):
        _same_features(g, compute_features(clip, roles=r))


def test_a_clip_that_fails_among_joined_ones_gets_its_own_error_and_the_others_their_features():
    from mocapsearch.core.features import compute_features_many

    clips, roles = _bn2_clips("dataset-2_walk_*_001.bvh", 3)
    bad = copy.deepcopy(clips[1])
    bad.skeleton = clips[1].skeleton  # still the shared hierarchy: joined with the others
    bad.motion[:10, :3] = 1e200  # the hips far away: degenerate body frames, then an overflow
    group = [clips[0], bad, clips[1], clips[2]]
    got = compute_features_many(group, [roles[0], roles[1], roles[1], roles[2]])
    with pytest.raises(MotionFileError) as alone:
        compute_features(bad, roles=roles[1])
    assert isinstance(got[1], MotionFileError) and str(got[1]) == str(alone.value)
    for clip, r, g in zip(clips, roles, (got[0], got[2], got[3])):
        _same_features(g, compute_features(clip, roles=r))


def test_a_failure_of_the_joined_pass_itself_falls_back_to_one_clip_at_a_time(monkeypatch):
    from mocapsearch.core import features

    clips, roles = _bn2_clips("dataset-2_walk_*_001.bvh", 3)
    real = features.cell_moments

    def failing(local, segments=None, fine=None):
        if segments is not None:
            raise MemoryError("joined frames too many for this machine")
        return real(local, segments, fine)

    monkeypatch.setattr(features, "cell_moments", failing)
    got = features.compute_features_many(clips, roles)
    monkeypatch.setattr(features, "cell_moments", real)
    for clip, r, g in zip(clips, roles, got):
        _same_features(g, compute_features(clip, roles=r))
