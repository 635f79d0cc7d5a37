"""“Why this result” in the core: the parts of a pair's score, for either method."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mocapsearch.core.enhanced import mirror_inputs
from mocapsearch.core.explain import explain_enhanced
from mocapsearch.core.library import Library
from mocapsearch.core.motion import BLOCKS, LOCAL_DIM
from mocapsearch.core.search import run_query

CONTROLS = ((0.0, 0), (0.3, 2), (0.5, 4), (1.0, 6))


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    from ..conftest import copy_bandai_subset, need, BN2

    names = sorted(p.stem for p in (need(BN2) / "data").glob("dataset-2_*_00[12].bvh"))
    root = copy_bandai_subset(tmp_path_factory.mktemp("explain") / "lib", names)
    return Library.open(root, jobs=1)[0]


def block_columns(name):
    start = 0
    for n_, size in BLOCKS:
        if n_ == name:
            return slice(start, start + size)
        start += size
    raise KeyError(name)


def test_a_clip_against_itself_has_sim_one_and_no_difference(lib):
    t_ = lib.table
    for row in (0, 7):
        for t, level in CONTROLS:
            e = explain_enhanced(lib, t_["motion"][row], t_["ap"][row], row, t, level, query_row=row)
            assert e.sim == pytest.approx(1.0, abs=1e-12) and e.distance == pytest.approx(0.0, abs=1e-9)
            assert e.local_sim == pytest.approx(1.0, abs=1e-12) and e.global_sim == pytest.approx(1.0, abs=1e-12)
            assert np.all(e.block_difference == 0) and np.all(e.block_share == 0)
            assert (e.mahalanobis_share, e.lda_share) == (0.0, 0.0)


def test_the_numbers_are_the_ranking_s_and_the_shares_add_up(lib):
    path = os.path.join(lib.root, lib.paths[3])
    q = run_query(lib, path, method="enhanced")
    motion, ap = q.enhanced_inputs(lib)  # a library clip scores from its index row
    for t, level in CONTROLS:
        b = q.scores.best(t, level)
        s, local, glob = b.sim, b.lsim, b.csim
        for row in range(len(lib)):
            # The row the ranking used: the query's own projection, the window that won.
            e = explain_enhanced(lib, motion, ap, row, t, level, window=int(b.window[row]), query_row=q.library_row)
            # The ranking's arithmetic, to the last digit.
            assert (e.sim, e.local_sim, e.global_sim) == (s[row], local[row], glob[row])
            assert e.sim == pytest.approx(1 / (1 + e.distance / e.tau), abs=1e-12)
            assert 0 <= e.mahalanobis_share <= 1 and 0 <= e.lda_share <= 1
            if e.distance > 0:
                assert e.mahalanobis_share + e.lda_share == pytest.approx(1.0)
            assert e.block_difference.shape == e.block_share.shape == (len(BLOCKS),)
            assert np.all(e.block_difference >= 0) and np.all((0 <= e.block_share) & (e.block_share <= 1))
            if row != 3:
                assert e.block_share.sum() == pytest.approx(1.0)
    assert [n for n, _ in e.blocks] == [n for n, _ in BLOCKS]
    starts = np.cumsum([0] + [n for _, n in BLOCKS])[:-1]
    np.testing.assert_array_equal(e.block_local, starts < LOCAL_DIM)
    assert e.block_local[:8].all() and not e.block_local[8:].any()  # mean .. zero_cross are local


def test_block_differences_are_standardised_rms_of_that_block(lib):
    t_ = lib.table
    a, b = 1, 9
    e = explain_enhanced(lib, t_["motion"][a], t_["ap"][a], b, 0.5, 2)
    z = (t_["motion"][a].astype(float) - t_["motion"][b]) / lib.params.sd
    for k, (name, _) in enumerate(BLOCKS):
        assert e.block_difference[k] == pytest.approx(np.sqrt(np.mean(z[block_columns(name)] ** 2)))
    # A query that differs from clip b only in its speeds differs in the speed block alone.
    faster = t_["motion"][b].astype(float).copy()
    faster[block_columns("speed")] *= 1.5
    e = explain_enhanced(lib, faster, t_["ap"][b], b, 0.5, 2)
    k = [n for n, _ in BLOCKS].index("speed")
    assert e.block_share[k] == pytest.approx(1.0) and e.block_difference[k] > 0
    assert np.all(np.delete(e.block_difference, k) == 0)
    assert e.sim < 1 and e.mahalanobis_share > 0  # speed counts in the metric


def test_mirrored_explains_the_mirror_image_of_the_query(lib):
    q = run_query(lib, os.path.join(lib.root, lib.paths[5]), method="enhanced")
    motion, ap = q.enhanced_inputs(lib)
    m_motion, m_ap = mirror_inputs(motion, ap)
    best_m = q.scores.best(0.5, 2, mirror=True)
    s_mirror_query = best_m.sim
    for row in range(len(lib)):
        w = int(best_m.window[row])
        e = explain_enhanced(lib, motion, ap, row, 0.5, 2, mirrored=True, window=w)
        # The mirror image queried itself, with Mirror on as well (so the clips near either
        # image take the exact differences, as in the ranking that explained row came from).
        direct = explain_enhanced(lib, m_motion, m_ap, row, 0.5, 2, window=w, mirror=True)
        assert e.mirrored and not direct.mirrored
        assert e.sim == pytest.approx(direct.sim, abs=1e-12)
        np.testing.assert_allclose(e.block_difference, direct.block_difference)
        plain = explain_enhanced(lib, motion, ap, row, 0.5, 2, window=w, query_row=q.library_row, mirror=True)
        # The ranking with Mirror takes the better image: one of the two explanations is its
        # Sim, to the last digit (both take the ranking's projections of the two images).
        assert max(e.sim, plain.sim) == s_mirror_query[row]
    # A right-hand wave's mirror image is a left-hand wave: it explains differently.
    assert any(not np.allclose(explain_enhanced(lib, motion, ap, r, 0.5, 2, mirrored=True).block_difference,
                               explain_enhanced(lib, motion, ap, r, 0.5, 2).block_difference)
               for r in range(len(lib)))


def test_t_out_of_range_is_refused(lib):
    t_ = lib.table
    with pytest.raises(ValueError):
        explain_enhanced(lib, t_["motion"][0], t_["ap"][0], 1, 1.5, 2)


def test_a_query_from_outside_the_library_explains_with_its_own_features(lib, tmp_path):
    import shutil

    outside = tmp_path / "take.bvh"
    shutil.copy2(os.path.join(lib.root, lib.paths[2]), outside)
    q = run_query(lib, str(outside), method="enhanced")
    assert q.library_row is None
    motion, ap = q.enhanced_inputs(lib)
    assert motion is q.features.motion
    b = q.scores.best(0.5, 2)
    for row in range(len(lib)):
        e = explain_enhanced(lib, motion, ap, row, 0.5, 2, window=int(b.window[row]))
        assert e.sim == b.sim[row]  # the ranking's projection of the query: the same digits
