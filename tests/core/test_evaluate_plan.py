"""Which clips of a labelled library query an evaluation, and why the others do not
(:func:`mocapsearch.core.evaluate.plan_queries`); no data needed."""

from __future__ import annotations

import numpy as np

from mocapsearch.core.evaluate import ALONE, FAILED, NO_LABEL, NO_STYLE, evaluate_scores, plan_queries

#        0       1       2      3      4      5     6       7
LABELS = ["walk", "walk", "run", "run", "",    "kick", "",  "run"]
VALID = [True,   True,   True,  True,  True,  True,  False, False]  # 6, 7 failed ('' or not)


def test_each_clip_is_a_query_or_dropped_for_one_reason():
    plan = plan_queries(LABELS, VALID)
    assert plan.clips == 6 and plan.labelled == 5 and plan.labels == 3  # walk, run, kick
    assert plan.queries.tolist() == [0, 1, 2, 3]
    assert {k: v.tolist() for k, v in plan.dropped.items()} == {FAILED: [6, 7], NO_LABEL: [4], ALONE: [5]}
    # A label whose other clip failed is alone: row 7's run does not count for the others.
    plan = plan_queries(["walk", "walk", "run", "", "", "", "", "run"], VALID)
    assert plan.dropped[ALONE].tolist() == [2]


def test_leave_one_style_out_also_needs_a_style():
    styles = ["normal", "", "active", "normal", "normal", "", "normal", "normal"]
    plan = plan_queries(LABELS, VALID, styles)
    assert plan.queries.tolist() == [0, 2, 3]
    # Row 5 has no style and is alone: counted once, under the first reason (no style).
    assert {k: v.tolist() for k, v in plan.dropped.items()} == {
        FAILED: [6, 7], NO_LABEL: [4], NO_STYLE: [1, 5], ALONE: []}
    every = np.concatenate([plan.queries, *plan.dropped.values()])
    assert sorted(every.tolist()) == list(range(len(LABELS)))


def test_the_planned_queries_are_those_the_metrics_average():
    rng = np.random.default_rng(3)
    n = len(LABELS)
    ls, cs = rng.random((n, n, 7)), rng.random((n, n))
    plan = plan_queries(LABELS, VALID)
    valid = np.array(VALID)
    m = evaluate_scores(ls, cs, LABELS, valid, 0.5, 4, queries=plan.queries)
    assert m.queries == len(plan.queries)
    # The same figures as letting the metrics skip what has nothing relevant.
    default = evaluate_scores(ls, cs, LABELS, valid, 0.5, 4)
    assert (m.map, m.p_at_10, m.r_precision, m.queries) == (default.map, default.p_at_10, default.r_precision,
                                                            default.queries)
