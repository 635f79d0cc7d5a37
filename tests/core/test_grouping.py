"""Near-duplicate groups of results (core/grouping.py) and the session's group_threshold."""

import numpy as np
import pytest

import mocapsearch.core.grouping as grouping
from mocapsearch.core.grouping import ResultPairs, assign_leaders, group_results
from mocapsearch.core.library import Library, top_results
from mocapsearch.core.search import SearchSession
from mocapsearch.core.similarity import csim, level_sums, sim

from ..conftest import BN2, need


@pytest.fixture(scope="module")
def bn2(tmp_path_factory):
    return Library.open(need(BN2), index_path=tmp_path_factory.mktemp("bn2") / "index.h5")[0]


def direct_sim(lib, a, b, t, level):
    """Sim of two library clips from their features alone (§5)."""
    f = lib.table
    ls = level_sums(f["ap"][a], f["sd"][a], f["ap"][b][None], f["sd"][b][None])
    return float(sim(ls, csim(f["gsd"][a], f["gsd"][b][None]), t, level)[0])


def test_greedy_leaders_in_rank_order():
    s = np.array([
        [1.0, 0.95, 0.20, 0.92, 0.10, 0.50],
        [0.95, 1.0, 0.30, 0.20, 0.10, 0.93],  # 5 resembles 1 (a member), not its leader 0
        [0.20, 0.30, 1.0, 0.91, 0.95, 0.20],  # 3 fits leaders 0 and 2: the first one wins
        [0.92, 0.20, 0.91, 1.0, 0.10, 0.10],
        [0.10, 0.10, 0.95, 0.10, 1.0, 0.10],
        [0.50, 0.93, 0.20, 0.10, 0.10, 1.0],
    ])
    assert assign_leaders(s, 0.9).tolist() == [0, 0, 2, 0, 2, 5]
    assert assign_leaders(s, 0.99).tolist() == list(range(6))
    assert assign_leaders(s, 0.0).tolist() == [0] * 6


@pytest.mark.realdata
def test_groups_on_real_takes(bn2):
    q = next(i for i, p in enumerate(bn2.paths) if "_walk_active_" in p)
    rows = top_results(bn2, bn2.score_row(q), 0.5, 4, top=100, exclude=q)
    groups = group_results(rows, bn2, 0.5, 4, 0.8)
    assert len(rows) > len(groups) >= 10  # the takes fold, the list does not collapse
    assert max(len(g) for g in groups) >= 4
    # Every result once; the groups ordered by their leaders' ranks; members in rank order.
    assert sorted(r.rank for g in groups for r in g.rows) == [r.rank for r in rows]
    assert [g.leader.rank for g in groups] == sorted(g.leader.rank for g in groups)
    leaders = [g.leader for g in groups]
    for g in groups:
        assert all(g.leader.rank < m.rank for m in g.members)  # the leader is the best-ranked
        assert [m.rank for m in g.members] == sorted(m.rank for m in g.members)
        for m, s in zip(g.members, g.member_sims):
            d = direct_sim(bn2, g.leader.row, m.row, 0.5, 4)
            assert d >= 0.8 - 1e-6 and s == pytest.approx(d, abs=1e-5)
            # ... and it did not fit any earlier leader.
            assert all(direct_sim(bn2, lead.row, m.row, 0.5, 4) < 0.8 + 1e-6
                       for lead in leaders if lead.rank < g.leader.rank)
    for k, a in enumerate(leaders):  # leaders are no near-duplicates of one another
        assert all(direct_sim(bn2, b.row, a.row, 0.5, 4) < 0.8 + 1e-6 for b in leaders[:k])
    assert [len(g) for g in group_results(rows, bn2, 0.5, 4, None)] == [1] * 100
    assert len(group_results(rows, bn2, 0.5, 4, 0.99)) == 100


@pytest.mark.realdata
def test_pairs_score_only_the_shown_results_and_only_once(bn2, monkeypatch):
    sizes = []
    real = grouping.level_sums

    def counting(q_ap, q_sd, ap, sd):
        sizes.append(ap.shape[0])
        return real(q_ap, q_sd, ap, sd)

    monkeypatch.setattr(grouping, "level_sums", counting)
    scores = bn2.score_row(5)
    pairs = ResultPairs(bn2)
    a = top_results(bn2, scores, 0.5, 4, top=30, exclude=5)
    group_results(a, bn2, 0.5, 4, 0.8, pairs)
    assert len(sizes) == 30 and max(sizes) == 30  # never against the whole library (240)
    b = top_results(bn2, scores, 0.9, 4, top=30, exclude=5)
    new = len({r.row for r in b} - {r.row for r in a})
    sizes.clear()
    again = group_results(b, bn2, 0.9, 4, 0.8, pairs)
    assert len(sizes) == new  # a re-rank scores only the clips that entered the list
    fresh = group_results(b, bn2, 0.9, 4, 0.8)
    assert [[r.row for r in g.rows] for g in again] == [[r.row for r in g.rows] for g in fresh]
    rows = [r.row for r in b]
    s = pairs.sim(rows, 0.9, 4)
    assert s.shape == (30, 30)
    np.testing.assert_allclose(np.diag(s), 1.0, atol=1e-6)
    np.testing.assert_allclose(s[3, 7], direct_sim(bn2, rows[3], rows[7], 0.9, 4), atol=1e-6)


def test_only_the_first_results_are_grouped(small_library, monkeypatch):
    lib = Library.open(small_library, jobs=1)[0]
    rows = top_results(lib, lib.score_row(0), 0.5, 4, exclude=0)
    monkeypatch.setattr(grouping, "MAX_GROUPED", 4)
    groups = group_results(rows, lib, 0.5, 4, 0.0)  # everything resembles everything at 0
    assert [len(g) for g in groups] == [4] + [1] * (len(rows) - 4)


def test_the_session_regroups_on_every_rerank(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    s = SearchSession()
    s.set_library(lib)
    assert s.group_threshold is None  # off unless asked for
    s.find_similar(0)
    assert [len(g) for g in s.groups] == [1] * len(s.rows)
    seen = []
    s.events.ranking.connect(lambda rows: seen.append(len(s.groups)))
    s.set_controls(group_threshold=0.5)
    assert seen and seen[-1] == len(s.groups) < len(s.rows)
    assert [r.rank for g in s.groups for r in g.rows] != [] and s.rows == top_results(
        lib, s.query.scores, s.t, s.level, top=s.top, exclude=0)  # the ranking itself is unchanged

    def shape(groups):
        return [[r.row for r in g.rows] for g in groups]

    for t, level in ((0.0, 0), (1.0, 6), (0.3, 2)):
        s.set_controls(t=t, level=level)
        assert shape(s.groups) == shape(group_results(s.rows, lib, t, level, 0.5, method=s.method))
    n = len(seen)
    s.set_controls(group_threshold=0.5)  # no change: no re-rank
    assert len(seen) == n
    s.set_controls(t=0.5)  # None elsewhere means "leave it": grouping stays on
    assert s.group_threshold == 0.5
    s.set_controls(group_threshold=None)
    assert s.group_threshold is None and [len(g) for g in s.groups] == [1] * len(s.rows)
    s.set_controls(group_threshold=2.0)
    assert s.group_threshold == 1.0
