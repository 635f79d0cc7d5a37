"""The enhanced method: invariants, controls, fitting, figures, DTW baseline."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from mocapsearch.core import enhanced
from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.enhanced import EnhancedParams, embed, fit_params, mirror_inputs, part_terms, similarity
from mocapsearch.core.errors import MocapSearchError
from mocapsearch.core.evaluate import evaluate_enhanced, evaluate_enhanced_loso, library_labels
from mocapsearch.core.features import compute_features
from mocapsearch.core.labels import style_labels
from mocapsearch.core.library import Library
from mocapsearch.core.motion import DESCRIPTOR_DIM, LOCAL_DIM, mirror_descriptor
from mocapsearch.core.temporal import dtw_many, mirror_series, series

from ..conftest import BN1, BN2, REPO, SPEC, copy_bandai_subset, need

T_VALUES = (0.0, 0.3, 0.5, 0.8, 1.0)


@pytest.fixture(scope="module")
def bn2(tmp_path_factory):
    lib, _ = Library.open(need(BN2), index_path=tmp_path_factory.mktemp("bn2") / "index.h5")
    return lib


def test_similarity_of_a_clip_with_itself_is_one_and_all_lie_in_0_1(bn2):
    for i in (0, 57, 200):
        q = bn2.score_row(i, mirror=True, method="enhanced")
        for t in T_VALUES:
            for level in range(7):
                s, ls, cs = q.scores(t, level)
                assert s[i] == pytest.approx(1.0, abs=1e-12)
                assert ls[i] == pytest.approx(1.0, abs=1e-12) and cs[i] == pytest.approx(1.0, abs=1e-12)
                for v in (s, ls, cs, q.scores(t, level, mirror=True)[0]):
                    assert np.all(v > 0) and np.all(v <= 1.0 + 1e-12)


def test_a_clip_scores_the_same_wherever_it_lies_in_the_library(bn2, monkeypatch):
    # The library's pass goes in blocks of clips, the last one padded. A clip copied into
    # the first block, the middle of another and the padded last one gets the same terms
    # to the bit in every copy (equal clips tie, and then the path decides), at the
    # product's block size and at small ones.
    e = bn2.embedding()
    n = len(bn2.table)
    for clip in (57, 200):
        where = [0, 5, n // 2, n + 3]
        rows = np.arange(n + 5)
        rows[rows >= n] = rows[rows >= n] % n
        rows[where] = clip
        lib = e.take(rows)
        q = e.take(3)
        qm = enhanced.embed(bn2.params, *mirror_inputs(bn2.table["motion"][3], bn2.table["ap"][3]))
        # Block sizes are multiples of 16 (see _TERM_BLOCK): with 7, a query alone's products
        # sum one column of a block in another order. The terms are also the same at every
        # block size (a library smaller than a block is one block of its own size).
        first = {}
        for size in (enhanced._TERM_BLOCK_MIRROR, enhanced._TERM_BLOCK, 64, 16, 48):
            monkeypatch.setattr(enhanced, "_TERM_BLOCK", size)
            monkeypatch.setattr(enhanced, "_TERM_BLOCK_MIRROR", size)
            # With the mirror image the products run with the clips as BLAS's long
            # dimension; a query alone the other way round: both are checked.
            for qs in ([q, qm], [q]):
                for k, terms in enumerate(enhanced.part_terms_many(qs, lib)):
                    for i in where[1:]:
                        np.testing.assert_array_equal(terms[i], terms[where[0]])
                    np.testing.assert_array_equal(terms, first.setdefault((len(qs), k), terms))


def test_the_expanded_terms_agree_with_the_exact_differences(bn2):
    """part_terms_many expands the squares; _exact_terms takes the differences. Every clip's
    Sim agrees to 1e-4 at every t and L; clips equal or nearly equal to the query take the
    exact path and agree to the bit."""
    e = bn2.embedding()
    p = bn2.params
    worst = 0.0
    for i in (0, 57, 200, 239):
        q = e.take(i)
        qm = enhanced.embed(p, *mirror_inputs(bn2.table["motion"][i], bn2.table["ap"][i]))
        fast = enhanced.part_terms_many([q, qm], e)
        exact = enhanced._exact_terms([q, qm], e)
        np.testing.assert_array_equal(fast[0][i], exact[0][i])
        assert np.all(fast[0][i] == 0)
        for a, b in zip(fast, exact):
            for t in T_VALUES:
                for level in range(7):
                    worst = max(worst, np.abs(similarity(a, p.tau, t, level) - similarity(b, p.tau, t, level)).max())
    assert worst < 1e-4
    # A clip nearly equal to the query (one part in 1e5 of its descriptor changed) is
    # refined: its terms are those of the differences.
    near = bn2.table["motion"][57] * np.float32(1 + 1e-5)
    lib = enhanced.embed(p, np.vstack([bn2.table["motion"][:50], near]), np.vstack([bn2.table["ap"][:50], bn2.table["ap"][57][None]]))
    q = e.take(57)
    np.testing.assert_array_equal(enhanced.part_terms_many([q], lib)[0][50], enhanced._exact_terms([q], lib)[0][50])


def test_mirror_symmetry_sim_of_the_mirror_images_is_the_same(bn2):
    p = bn2.params
    t = bn2.table
    e = bn2.embedding()
    m_motion, m_ap = mirror_inputs(t["motion"], t["ap"])
    em = embed(p, m_motion, m_ap)
    for i in (3, 120, 239):
        plain = part_terms(e.take(i), e)
        mirrored = part_terms(em.take(i), em)
        for tt in T_VALUES:
            for level in (0, 2, 4, 6):
                np.testing.assert_allclose(similarity(mirrored, p.tau, tt, level),
                                           similarity(plain, p.tau, tt, level), atol=1e-5)
    # And the mirror query's score is the better of the two.
    q = bn2.score_row(5, mirror=True, method="enhanced")
    assert np.all(q.scores(0.5, 2, mirror=True)[0] >= q.scores(0.5, 2)[0])


def test_mirror_of_the_descriptor_matches_the_descriptor_of_a_mirrored_file():
    right = compute_features(read_bvh(need(SPEC / "clips" / "wave_right_cmu.bvh")))
    left = compute_features(read_bvh(need(SPEC / "clips" / "wave_left_cmu.bvh")))
    np.testing.assert_allclose(mirror_descriptor(right.motion), left.motion, atol=1e-6)
    np.testing.assert_allclose(right.mirrored().motion, left.motion, atol=1e-6)
    s_r = series(right.local_positions, right.track, right.heading, right.frame_time)
    s_l = series(left.local_positions, left.track, left.heading, left.frame_time)
    np.testing.assert_allclose(mirror_series(s_r), s_l, atol=1e-5)
    # A right-hand wave is not its own mirror image: the descriptor tells the hands apart.
    assert np.abs(right.motion - left.motion).max() > 0.1


def test_a_t_or_level_change_needs_no_feature_or_embedding(bn2, monkeypatch):
    q = bn2.score_row(10, mirror=True, method="enhanced")
    before = {(t, L): q.rank(t, L, mirror=True, top=20) for t in T_VALUES for L in range(7)}

    def boom(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(enhanced, "embed", boom)
    monkeypatch.setattr(enhanced, "part_terms", boom)
    saved = dict(bn2.table.columns)
    try:
        bn2.table.columns["motion"] = bn2.table.columns["ap"] = None
        for (t, L), order in before.items():
            assert q.rank(t, L, mirror=True, top=20).tolist() == order.tolist()
    finally:
        bn2.table.columns.update(saved)
    # The controls change the ranking (they mean something).
    assert len({tuple(v[:10]) for v in before.values()}) > 5


def test_t_weighs_local_against_global(bn2):
    """t = 1 sees only the effectors' part of the descriptor, t = 0 only the body's path."""
    p = bn2.params
    t = bn2.table
    motion = np.array(t["motion"][:40], dtype=np.float64)
    ap = t["ap"][:40]
    base = part_terms(embed(p, motion[0], ap[0]), embed(p, motion, ap))
    changed_global = motion.copy()
    changed_global[:, LOCAL_DIM:] += np.random.default_rng(0).normal(size=(40, DESCRIPTOR_DIM - LOCAL_DIM))
    g = part_terms(embed(p, motion[0], ap[0]), embed(p, changed_global, ap))
    np.testing.assert_allclose(similarity(g, p.tau, 1.0, 2), similarity(base, p.tau, 1.0, 2), atol=1e-6)
    assert np.abs(similarity(g, p.tau, 0.0, 2) - similarity(base, p.tau, 0.0, 2))[1:].min() > 1e-4
    changed_local = motion.copy()
    changed_local[:, :LOCAL_DIM] += np.random.default_rng(1).normal(size=(40, LOCAL_DIM))
    lo = part_terms(embed(p, motion[0], ap[0]), embed(p, changed_local, ap))
    np.testing.assert_allclose(similarity(lo, p.tau, 0.0, 2), similarity(base, p.tau, 0.0, 2), atol=1e-6)


def test_the_level_sets_the_resolution_of_the_occupancy(bn2):
    p = bn2.params
    t = bn2.table
    ap = np.array(t["ap"][:30], dtype=np.float64)
    q = embed(p, t["motion"][0], ap[0])
    base = part_terms(q, embed(p, t["motion"][:30], ap))
    # Moving occupancy between the two level-6 regions of one level-5 region (the same
    # longitude sector, latitude bands 2b and 2b + 1) changes level 6 only.
    pairs = [(63 + 16 * b + lon, 63 + 16 * b + 8 + lon) for b in range(4) for lon in range(8)]
    lo, hi = max(pairs, key=lambda pr: ap[:, 1, pr[0]].sum() * ap[:, 1, pr[1]].sum())
    moved = ap.copy()
    moved[:, 1, lo], moved[:, 1, hi] = ap[:, 1, lo] + ap[:, 1, hi], 0.0
    m = part_terms(q, embed(p, t["motion"][:30], moved))
    for level in range(6):
        np.testing.assert_allclose(similarity(m, p.tau, 0.5, level), similarity(base, p.tau, 0.5, level), atol=1e-6)
    assert np.abs(similarity(m, p.tau, 0.5, 6) - similarity(base, p.tau, 0.5, 6)).max() > 1e-4


def test_leave_one_style_out_on_bandai_namco_2_reaches_the_targets(bn2):
    labels = library_labels(bn2)
    folds = evaluate_enhanced_loso(bn2, labels, style_labels(bn2.root, bn2.paths))
    assert [f.style for f in folds] == ["active", "elderly", "exhausted", "normal"]
    for f in folds:
        assert f.metrics.queries == 60
        # Nothing of the scored style was used to fit: its clips are not among the training clips.
        assert f.params.meta["clips"] == 180
    mean_map = np.mean([f.metrics.map for f in folds])
    mean_p10 = np.mean([f.metrics.p_at_10 for f in folds])
    assert mean_map >= 0.80 and mean_p10 >= 0.90, (mean_map, mean_p10)


def test_shipped_parameters_fitted_on_dataset_2_carry_to_dataset_1(tmp_path):
    lib, _ = Library.open(need(BN1), index_path=tmp_path / "bn1.h5")
    p = lib.params
    assert p.meta["fitted_on"] == "bandai-namco-2"
    m = evaluate_enhanced(lib, library_labels(lib), p, p.t, p.level)
    assert m.map >= 0.55, m.line()
    paper = evaluate_enhanced(lib, library_labels(lib), p, 0.5, 2)
    assert paper.map == pytest.approx(m.map) if (p.t, p.level) == (0.5, 2) else True


def test_fitting_script_runs_on_a_small_subset_and_its_file_ranks(tmp_path):
    src = need(BN2) / "data"
    names = [p.stem for a in ("walk", "run", "wave-right-hand") for s in ("normal", "active", "elderly")
             for p in sorted(src.glob(f"dataset-2_{a}_{s}_*.bvh"))[:2]]
    lib_dir = copy_bandai_subset(tmp_path / "lib", names)
    out = tmp_path / "params.npz"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "fit_enhanced.py"), str(lib_dir), "-o", str(out),
                           "--regs", "0.1", "--alphas", "0.5,1"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "18 clips, 3 labels, 3 styles" in proc.stdout
    p = EnhancedParams.load(str(out))
    assert p.meta["reg"] == 0.1 and p.meta["alpha"] in (0.5, 1.0) and 0 <= p.t <= 1 and 0 <= p.level <= 6
    lib, _ = Library.open(lib_dir)
    lib.params = p
    q = lib.score_row(0, method="enhanced")
    order = q.rank(p.t, p.level, exclude=0)
    labels = library_labels(lib)
    assert labels[order[0]] == labels[0]  # its nearest clip is a take of the same action


def test_a_broken_parameter_file_is_one_typed_error(tmp_path):
    bad = tmp_path / "params.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(MocapSearchError, match="not a parameter file"):
        EnhancedParams.load(str(bad))
    with pytest.raises(MocapSearchError, match="missing.npz: no such file"):
        EnhancedParams.load(str(tmp_path / "missing.npz"))
    # A pickle (or any .npy) is not loaded, and numpy's hint to load it unsafely is not passed on.
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(MocapSearchError) as info:
        EnhancedParams.load(str(tmp_path / "obj.npy"))
    assert "not a parameter file" in str(info.value) and "pickle" not in str(info.value)


def test_fit_needs_two_labels():
    with pytest.raises(MocapSearchError, match="two labels"):
        fit_params(np.zeros((4, DESCRIPTOR_DIM)), np.zeros((4, 5, 127)), ["a"] * 4)


def _dtw_reference(a, b, band=0.25):
    n, m = len(a), len(b)
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0
    for i in range(n):
        for j in range(m):
            if abs(j - (i * (m - 1) / (n - 1) if n > 1 else j)) <= max(band * max(n, m), 1.0):
                D[i + 1, j + 1] = np.linalg.norm(a[i] - b[j]) + min(D[i, j + 1], D[i + 1, j], D[i, j])
    return D[n, m] / (n + m)


def test_dtw_matches_the_textbook_recursion():
    rng = np.random.default_rng(3)
    seqs = [rng.normal(size=(int(n), 17)) for n in rng.integers(1, 50, 30)]
    for q in (0, 7, 12):
        got = dtw_many(seqs[q], seqs)
        want = np.array([_dtw_reference(seqs[q], s) for s in seqs])
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-6)
        assert got[q] == pytest.approx(0.0, abs=1e-6)


def test_cli_query_defaults_to_the_enhanced_method(tmp_path, capsys):
    from mocapsearch.core.cli import main
    import json

    src = need(BN2) / "data"
    names = [p.stem for a in ("walk", "wave-left-hand") for p in sorted(src.glob(f"dataset-2_{a}_normal_*.bvh"))[:3]]
    lib_dir = copy_bandai_subset(tmp_path / "lib", names)
    q = lib_dir / "data" / (names[0] + ".bvh")
    assert main(["query", str(q), "--library", str(lib_dir), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "enhanced" and (out["t"], out["level"]) == (Library.open(lib_dir)[0].params.t,
                                                                         Library.open(lib_dir)[0].params.level)
    assert [r["path"].split("_")[1] for r in out["results"][:2]] == ["walk", "walk"]
    assert main(["evaluate", str(lib_dir), "--method", "dtw", "-q"]) == 0
    text = capsys.readouterr().out
    assert "method dtw" in text and text.strip().splitlines()[-1].startswith("mAP ")
    assert main(["evaluate", str(lib_dir), "--method", "dtw", "--grid", "-q"]) == 2
    assert "no t, level, grid or mirror" in capsys.readouterr().err


def test_streamed_and_whole_file_descriptors_agree(tmp_path, monkeypatch):
    """A huge file is read in chunks; its descriptor comes from every few frames: close to the
    whole-clip one."""
    from mocapsearch.core import streaming

    src = sorted((need(BN2) / "data").glob("dataset-2_walk_normal_*.bvh"))[0]
    whole = compute_features(read_bvh(str(src)))
    got = streaming.stream_bvh_features(str(src), chunk_bytes=20_000)
    assert got is not None
    motion = got[0].motion
    rel = np.abs(motion - whole.motion) / (np.abs(whole.motion) + 0.05)
    assert np.median(rel) < 0.02 and rel.max() < 0.35, rel.max()


def test_cli_query_with_a_fitted_parameter_file(tmp_path, capsys):
    import json

    from mocapsearch.core.cli import main

    src = need(BN2) / "data"
    names = [p.stem for a in ("walk", "wave-left-hand") for s in ("normal", "active")
             for p in sorted(src.glob(f"dataset-2_{a}_{s}_*.bvh"))[:2]]
    lib_dir = copy_bandai_subset(tmp_path / "lib", names)
    lib, _ = Library.open(lib_dir)
    p = fit_params(lib.table["motion"], lib.table["ap"], library_labels(lib), t=0.7, level=3)
    p.save(str(tmp_path / "mine.npz"))
    q = lib_dir / "data" / (names[0] + ".bvh")
    assert main(["query", str(q), "-l", str(lib_dir), "--params", str(tmp_path / "mine.npz"), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["t"], out["level"]) == (0.7, 3)  # the file's defaults
    assert main(["query", str(q), "-l", str(lib_dir), "--params", str(tmp_path / "mine.npz"), "--method", "paper"]) == 2
    assert "--params goes with --method enhanced" in capsys.readouterr().err


def test_a_re_rank_from_kept_level_sums_equals_one_from_the_terms():
    """EnhancedScores keeps the summed terms of the last levels asked for (a drag of t reads
    those): any sequence of (t, L, mirror) gives what a fresh object gives."""
    from mocapsearch.core.enhanced import EnhancedScores, EnhancedWindowScores

    rng = np.random.default_rng(4)
    n, w = 300, 40

    def make():
        terms, tm = np.abs(rng.standard_normal((n, 8, 3))), np.abs(rng.standard_normal((n, 8, 3)))
        wt, wtm = np.abs(rng.standard_normal((w, 8, 3))), np.abs(rng.standard_normal((w, 8, 3)))
        parent = np.sort(rng.integers(0, n, w))
        return terms, tm, wt, wtm, parent

    terms, tm, wt, wtm, parent = make()

    def scores():
        return EnhancedScores(terms, tm, np.linspace(1, 2, 7), np.arange(n), np.ones(n, bool),
                              EnhancedWindowScores(wt, wtm, parent, np.arange(w)))

    kept = scores()
    for t, level, mirror in [(0.5, 2, False), (0.2, 2, True), (0.9, 5, True), (0.5, 2, True),
                             (0.1, 6, False), (0.7, 0, True), (0.5, 5, False), (0.3, 2, True)]:
        a, b = kept.best(t, level, mirror), scores().best(t, level, mirror)
        np.testing.assert_array_equal(a.sim, b.sim)
        np.testing.assert_array_equal(a.lsim, b.lsim)
        np.testing.assert_array_equal(a.csim, b.csim)
        np.testing.assert_array_equal(a.window, b.window)
        np.testing.assert_array_equal(kept.rank(t, level, mirror, top=20), scores().rank(t, level, mirror, top=20))
        # And what d(t, L) of the terms gives, written out.
        want = similarity(terms, kept.tau, t, level)
        if mirror:
            want = np.maximum(want, similarity(tm, kept.tau, t, level))
        whole = a.window < 0
        np.testing.assert_allclose(a.sim[whole], want[whole], rtol=1e-12, atol=0)


def test_the_results_list_gets_the_numbers_of_every_clips_scores(bn2):
    """A ranking computes only Sim; the results list's local-only and global-only Sim, mirror
    flag and window are computed for its rows alone (Best.at). They are those of the full
    arrays, with and without the mirror image."""
    from mocapsearch.core.library import top_results

    with_windows = bn2.score_row(57, mirror=True, method="enhanced")
    assert with_windows.windows is not None and len(with_windows.windows.parent)
    e, p = bn2.embedding(), bn2.params
    qm = embed(p, *mirror_inputs(bn2.table["motion"][57], bn2.table["ap"][57]))
    clips_only = enhanced.score_embedding(e.take(57), qm, e, p.tau, bn2.tiebreak, bn2.valid)
    flipped = 0
    for q, (t, level, mirror) in itertools.product(
            (with_windows, clips_only), ((0.37, 3, True), (0.8, 0, False), (0.0, 6, True), (1.0, 2, True))):
        order = q.rank(t, level, mirror, top=40)
        full = q.best(t, level, mirror)
        ls, cs, mirrored, window = q.best(t, level, mirror).at(order)
        for got, every in ((ls, full.lsim), (cs, full.csim), (mirrored, full.mirrored), (window, full.window)):
            np.testing.assert_array_equal(got, every[order])
        if q is clips_only:  # the numbers themselves, from the terms by similarity() and distance()
            d, dm = enhanced.distance(q.terms, t, level), enhanced.distance(q.terms_mirror, t, level)
            won = (dm < d) if mirror else np.zeros(len(d), bool)
            for got, at in ((ls, 1.0), (cs, 0.0)):
                want = np.where(won, enhanced.similarity(q.terms_mirror, p.tau, at, level),
                                enhanced.similarity(q.terms, p.tau, at, level))
                np.testing.assert_allclose(got, want[order], rtol=0, atol=1e-12)
            np.testing.assert_array_equal(mirrored, won[order])
        rows = top_results(bn2, q, t, level, mirror, top=40)
        assert [r.row for r in rows] == order.tolist()
        assert [(r.sim, r.lsim, r.csim, r.mirrored) for r in rows] == list(
            zip(full.sim[order].tolist(), full.lsim[order].tolist(), full.csim[order].tolist(), full.mirrored[order].tolist()))
        flipped += int(full.mirrored[order].sum())
    assert flipped > 0  # some of the rows were the mirror image's


def test_a_clip_near_one_image_scores_alike_in_the_ranking_and_alone(bn2):
    """The explanation scores one clip with the images the ranking compared (explain_enhanced's
    ``mirror``): a clip near the query (its terms then from the exact differences, for both
    images) but won by the mirror image gets, alone, the ranking's terms to the bit."""
    p, t_ = bn2.params, bn2.table
    motion, ap = t_["motion"][57], t_["ap"][57]
    q, qm = enhanced.embed_query(p, motion, ap)
    m_motion, _ = mirror_inputs(motion, ap)
    # The query's local descriptor with the mirror image's global one: near the query by the
    # local Mahalanobis part (the refinement's test), won by the mirror image at t = 0.
    clip = np.concatenate([motion[:LOCAL_DIM], m_motion[LOCAL_DIM:]])
    lib = enhanced.embed(p, np.vstack([t_["motion"][:40], clip]), np.vstack([t_["ap"][:40], ap[None]]))
    r = 40
    ranked = enhanced.part_terms_many([q, qm], lib)
    alone = enhanced.part_terms_many([q, qm], lib.take([r]))
    assert enhanced.distance(ranked[1][r], 0.0, 2) < enhanced.distance(ranked[0][r], 0.0, 2)  # the mirror image wins
    np.testing.assert_array_equal(ranked[1][r], enhanced._exact_terms([q, qm], lib)[1][r])  # refined
    for img in (0, 1):
        np.testing.assert_array_equal(alone[img][0], ranked[img][r])
