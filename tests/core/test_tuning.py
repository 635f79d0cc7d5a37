"""mAP over t × L (core/tuning.py): the §6 protocol on real clips, a pluggable scorer, sampling."""

import shutil

import numpy as np
import pytest

from mocapsearch.core.evaluate import all_pairs, evaluate_scores
from mocapsearch.core.library import Library
from mocapsearch.core.tuning import (
    TUNING_LEVELS, TUNING_T, map_grid, paper_pair_scores, tuning_queries, untunable_reason,
)

from ..conftest import BN2, DEMO, need


@pytest.fixture(scope="module")
def bn2(tmp_path_factory):
    return Library.open(need(BN2), index_path=tmp_path_factory.mktemp("bn2") / "index.h5")[0]


@pytest.mark.realdata
def test_the_grid_gives_the_figures_of_method_md_on_bandai_namco_2(bn2):
    grid = map_grid(bn2)
    assert grid.ts == TUNING_T and len(grid.ts) == 11 and grid.ts[3] == 0.3
    assert grid.levels == TUNING_LEVELS == tuple(range(7))
    assert grid.map.shape == (11, 7)
    assert grid.queries == grid.candidates == 240 and not grid.sampled
    assert grid.value(0.5, 4) == pytest.approx(0.439, abs=0.005)
    np.testing.assert_allclose(grid.map[0], 0.351, atol=0.005)  # t = 0: global only, L is moot
    np.testing.assert_allclose(grid.map[5], [0.430, 0.429, 0.437, 0.438, 0.439, 0.438, 0.436], atol=0.005)
    np.testing.assert_allclose(grid.map[10], [0.436, 0.431, 0.442, 0.440, 0.439, 0.434, 0.429], atol=0.005)
    t, level, best = grid.best()
    assert best == np.nanmax(grid.map) and 0.6 <= t <= 0.9  # local-leaning mixes do best (§6 table)


def test_every_cell_is_the_evaluate_command_s_map(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    ls, cs, _ = all_pairs(lib)
    grid = map_grid(lib)
    for i, t in enumerate(grid.ts):
        for j, level in enumerate(grid.levels):
            m = evaluate_scores(ls, cs, lib.labels(), lib.valid, t, level)
            assert grid.map[i, j] == pytest.approx(m.map, abs=1e-12), (t, level)
    assert grid.queries == m.queries


def test_the_scores_come_from_the_scorer_it_is_given(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    labels = np.array(lib.labels())
    calls = []

    def oracle(lib_, rows):
        calls.append(list(rows))
        same = (labels[rows][:, None] == labels[None]).astype(float)

        def sim_at(t, level):  # a perfect method at t = 1, a useless one (all ties) at t = 0
            return t * same

        return sim_at

    grid = map_grid(lib, ts=(0.0, 1.0), levels=(0, 6), pair_scores=oracle)
    assert sorted(r for c in calls for r in c) == list(range(len(lib)))  # each query scored once
    np.testing.assert_allclose(grid.map[1], 1.0)
    assert grid.map[0, 0] < 0.9  # ties fall back to the path order
    # An object with sim_at() works the same, and the paper's scorer is the default.
    paper = map_grid(lib, ts=(0.5,), levels=(4,), pair_scores=paper_pair_scores)
    assert paper.map[0, 0] == map_grid(lib, ts=(0.5,), levels=(4,)).map[0, 0]


@pytest.mark.realdata
def test_a_big_library_evaluates_a_fixed_sample_of_queries(bn2):
    rows, candidates = tuning_queries(bn2, max_queries=40)
    again, _ = tuning_queries(bn2, max_queries=40)
    assert candidates == 240 and rows.size == 40 and len(set(rows)) == 40
    assert rows.tolist() == again.tolist() == sorted(rows.tolist())  # same seed, same sample
    assert tuning_queries(bn2, max_queries=40, seed=1)[0].tolist() != rows.tolist()
    grid = map_grid(bn2, ts=(0.5,), levels=(4,), queries=rows)
    assert grid.queries == 40 and grid.candidates == 240 and grid.sampled
    assert abs(grid.map[0, 0] - 0.439) < 0.1  # a sample estimates the whole


def test_progress_counts_up_and_cancel_stops(small_library):
    lib = Library.open(small_library, jobs=1)[0]
    seen = []
    grid = map_grid(lib, progress=lambda done, total: seen.append((done, total)))
    assert grid is not None
    total = len(lib) * 11 * 7
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert all(a[0] <= b[0] for a, b in zip(seen, seen[1:])) and len(seen) > 10
    polls = []
    assert map_grid(lib, cancelled=lambda: polls.append(1) or len(polls) > 3) is None


def test_a_library_without_shared_labels_says_why(tmp_path, small_library):
    lib = Library.open(small_library, jobs=1)[0]
    assert untunable_reason(lib) is None
    flat = tmp_path / "unlabelled"
    flat.mkdir()
    for k, name in enumerate(("walk_fast-large.bvh", "run_fast-small.bvh", "jump_slow-large.bvh")):
        shutil.copy2(need(DEMO) / name, flat / f"take{k}.bvh")  # no "_": no label
    lib = Library.open(flat, jobs=1)[0]
    assert "no labels" in untunable_reason(lib)
    assert map_grid(lib).queries == 0 and map_grid(lib).best() is None
    unique = tmp_path / "unique"
    unique.mkdir()
    for name in ("walk_fast-large.bvh", "run_fast-small.bvh", "jump_slow-large.bvh"):
        shutil.copy2(need(DEMO) / name, unique / name)
    assert "No two clips" in untunable_reason(Library.open(unique, jobs=1)[0])
