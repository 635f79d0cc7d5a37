"""The paper's query through its cell-major store (similarity.PaperStore) against straightforward
computations of METHOD.md §5: real clips, synthetic rows with many empty cells, the mirror
image, row ranges (the windows of one length) and the Library's window path."""

import numpy as np
import pytest

from mocapsearch.core import similarity as sim_mod
from mocapsearch.core.features import N_REGIONS, REGION_LEVEL, compute_features
from mocapsearch.core.loading import load_clip
from mocapsearch.core.similarity import (PaperStore, QueryScores, csim, level_sums, lsim, lsim_table,
                                         mirror_arrays, score_store)

from ..conftest import BN2, TAKE_A, need, write_long_take


def spec_level_sums(q_ap, q_sd, ap, sd):
    """§5 written out cell by cell, in float64: the reference the store must meet (1e-6: the
    store computes per cell in the library's float32)."""
    q_ap, q_sd = np.asarray(q_ap, np.float64), np.asarray(q_sd, np.float64)
    ap, sd = np.asarray(ap, np.float64), np.asarray(sd, np.float64)
    out = np.zeros((len(ap), 7))
    for j in range(5):
        for m in range(N_REGIONS):
            if not q_ap[j, m] > 0:
                continue
            b = ap[:, j, m]
            hi = np.maximum(q_sd[j, m], sd[:, j, m])
            lo = np.minimum(q_sd[j, m], sd[:, j, m])
            with np.errstate(invalid="ignore", divide="ignore"):
                r = np.where(hi < 1e-6, 1.0, lo / hi).mean(axis=1)
            out[:, REGION_LEVEL[m]] += np.where(b > 0, (q_ap[j, m] + b) / 2 * r, 0.0) / 5
    return np.clip(out, 0.0, 1.0)


@pytest.fixture(scope="module")
def real_rows():
    """Features of 48 real clips (of every action and style), float32 as an index keeps them."""
    files = sorted((need(BN2) / "data").glob("*.bvh"))[::5]
    feats = [compute_features(load_clip(f)) for f in files]
    ap = np.array([f.ap for f in feats], np.float32)
    sd = np.array([f.sd for f in feats], np.float32)
    gsd = np.array([f.gsd for f in feats])
    return ap, sd, gsd


def sparse_rows(n, rng, dtype=np.float32, share=0.06):
    """Rows with most cells empty: a few popular cells and many rare ones, zero and tiny SDs,
    empty rows, and garbage (negative or NaN AP counts as empty)."""
    p = np.where(rng.random(5 * N_REGIONS) < 0.1, 0.9, share)
    occ = rng.random((n, 5 * N_REGIONS)) < p
    occ[: n // 10] = False                      # some rows with no cell at all
    ap = np.where(occ, rng.uniform(0.001, 1.0, occ.shape), 0.0)
    sd = np.where(occ[..., None], rng.uniform(0.0, 0.5, occ.shape + (3,)), 0.0)
    sd[rng.random(sd.shape) < 0.05] = 0.0       # one frame in the region: SD 0
    sd[rng.random(sd.shape) < 0.05] = 3e-7      # below the 1e-6 of ratio's guard
    bad = rng.random(ap.shape) < 0.002
    ap[bad] = np.where(rng.random(bad.sum()) < 0.5, -0.3, np.nan)
    gsd = rng.uniform(0.0, 0.3, (n, 3))
    gsd[rng.random(gsd.shape) < 0.05] = 0.0
    return (ap.reshape(n, 5, N_REGIONS).astype(dtype), sd.reshape(n, 5, N_REGIONS, 3).astype(dtype), gsd)


def check_store(store, ap, sd, queries, spec_tol):
    for q_ap, q_sd in queries:
        ls, ls_m = store.level_sums(q_ap, q_sd, mirror=True)
        m_ap, m_sd = mirror_arrays(np.asarray(q_ap), np.asarray(q_sd))
        # The previous dense query (same per-cell arithmetic, another summation order) ...
        np.testing.assert_allclose(ls, level_sums(q_ap, q_sd, ap, sd), rtol=0, atol=1e-12)
        np.testing.assert_allclose(ls_m, level_sums(m_ap, m_sd, ap, sd), rtol=0, atol=1e-12)
        # ... and §5 cell by cell.
        np.testing.assert_allclose(ls, spec_level_sums(q_ap, q_sd, ap, sd), rtol=0, atol=spec_tol)
        np.testing.assert_allclose(ls_m, spec_level_sums(m_ap, m_sd, ap, sd), rtol=0, atol=spec_tol)
        # Without the mirror image: the same sums.
        alone, none = store.level_sums(q_ap, q_sd)
        assert none is None
        np.testing.assert_array_equal(alone, ls)


@pytest.mark.parametrize("share", [0.0, sim_mod.DENSE_SHARE, 2.0])  # all dense, as shipped, all listed
def test_store_on_real_clips(real_rows, monkeypatch, share):
    ap, sd, gsd = real_rows
    monkeypatch.setattr(sim_mod, "DENSE_SHARE", share)
    monkeypatch.setattr(sim_mod, "STORE_CHUNK", 16)  # many chunks and a ragged last one
    store = PaperStore.from_arrays(ap, sd, gsd)
    assert store.nbytes < (ap.nbytes + sd.nbytes) / 3  # most cells are empty
    queries = [(ap[i], sd[i]) for i in (0, 7, 23, 47)]
    check_store(store, ap, sd, queries, 1e-6)
    np.testing.assert_allclose(store.csim(gsd[3]), csim(gsd[3], gsd), rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_store_on_rows_with_many_empty_cells(monkeypatch, dtype):
    rng = np.random.default_rng(4)
    ap, sd, gsd = sparse_rows(300, rng, dtype)
    monkeypatch.setattr(sim_mod, "STORE_CHUNK", 64)
    store = PaperStore.from_arrays(ap, sd, gsd, block=97)  # blocks of rows that cut the cells' lists
    assert 0 < len(store.dense_cells) < len(store.sparse_cells)
    q_ap, q_sd, _ = sparse_rows(6, np.random.default_rng(5), dtype, share=0.3)
    q_ap[:, 0, 0] = 0.5
    q_sd[:, 0, 0] = [0.0, 2e-7, 0.3]            # a query cell that takes ratio's guard ...
    q_sd[1, 2, 5] = [np.inf, 0.1, 0.2]          # ... and one that is not finite
    q_ap[1, 2, 5] = 0.2
    queries = [(q_ap[i], q_sd[i]) for i in range(1, 6)] + [(ap[i], sd[i]) for i in (40, 41, 299)]
    queries.append((np.zeros_like(q_ap[0]), q_sd[0]))  # occupies nothing: all zero
    check_store(store, ap, sd, queries, 1e-6 if dtype == np.float32 else 1e-12)
    np.testing.assert_array_equal(store.level_sums(*queries[-1])[0], 0.0)


def test_store_rows_range_and_blocks(real_rows, monkeypatch):
    """Rows [start, stop) (the windows of one length) score as the same rows of the whole; a
    store built in blocks is the store built at once."""
    monkeypatch.setattr(sim_mod, "STORE_CHUNK", 8)
    ap, sd, gsd = real_rows
    a = PaperStore.from_arrays(ap, sd, gsd)
    b = PaperStore.from_blocks(len(ap), lambda i, j: (ap[i:j], sd[i:j]), gsd, np.float32, block=5)
    for name in ("dense_cells", "dense_ap", "dense_sd", "sparse_cells", "sparse_ptr", "sparse_rows",
                 "sparse_ap", "sparse_sd", "gsd"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    full, full_m = a.level_sums(ap[9], sd[9], mirror=True)
    for start, stop in ((0, 48), (5, 30), (13, 14), (40, 48), (20, 20)):
        ls, ls_m = a.level_sums(ap[9], sd[9], mirror=True, start=start, stop=stop)
        np.testing.assert_allclose(ls, full[start:stop], rtol=0, atol=1e-15)
        np.testing.assert_allclose(ls_m, full_m[start:stop], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(a.csim(gsd[9], start, stop), csim(gsd[9], gsd[start:stop]))


def test_lsim_table_is_lsim_at_every_level():
    ls = np.random.default_rng(0).random((50, 7))
    tab = lsim_table(ls)
    for level in range(7):
        np.testing.assert_allclose(tab[level], lsim(ls, level), rtol=0, atol=1e-15)


def test_score_store_ranks_as_the_reference(real_rows):
    ap, sd, gsd = real_rows
    n = len(ap)
    # Duplicates tie exactly and then go by path.
    ap, sd, gsd = np.concatenate([ap, ap[:5]]), np.concatenate([sd, sd[:5]]), np.concatenate([gsd, gsd[:5]])
    tiebreak = np.random.default_rng(1).permutation(len(ap))
    valid = np.ones(len(ap), bool)
    valid[3] = False
    store = PaperStore.from_arrays(ap, sd, gsd)
    for q in (2, n - 1):
        got = score_store(ap[q], sd[q], gsd[q], store, tiebreak, valid, mirror=True)
        m_ap, m_sd = mirror_arrays(ap[q], sd[q])
        ref = QueryScores(spec_level_sums(ap[q], sd[q], ap, sd), csim(gsd[q], gsd),
                          spec_level_sums(m_ap, m_sd, ap, sd), tiebreak, valid)
        for t, level, mirror in ((0.5, 4, False), (0.0, 0, False), (1.0, 6, True), (0.37, 3, True)):
            s_got, s_ref = got.scores(t, level, mirror)[0], ref.scores(t, level, mirror)[0]
            np.testing.assert_allclose(s_got, s_ref, rtol=0, atol=1e-6)
            order = got.rank(t, level, mirror, exclude=q)
            # The reference's order, up to clips whose scores lie within the float32 arithmetic.
            ref_order = ref.rank(t, level, mirror, exclude=q)
            close = np.abs(np.diff(s_ref[ref_order])) < 1e-6
            if not close.any():
                np.testing.assert_array_equal(order, ref_order)
            assert set(order) == set(ref_order)
            assert np.all(np.diff(np.round(s_got[order], 12)) <= 0)
            top = got.rank(t, level, mirror, top=7, exclude=q)
            np.testing.assert_array_equal(top, order[:7])


def test_library_windows_go_through_the_store(tmp_path):
    from mocapsearch.core.library import Library
    from mocapsearch.core.subsequence import eligible_windows

    write_long_take(tmp_path / "lib" / "take_a.bvh", TAKE_A)
    for name in TAKE_A[:2]:
        write_long_take(tmp_path / "lib" / f"{name}.bvh", [name])
    lib, _ = Library.open(tmp_path / "lib", index_path=tmp_path / "index.h5", jobs=1)
    w = lib.windows
    assert len(w) > 4
    query = load_clip(need(BN2) / "data" / "dataset-2_wave-left-hand_normal_013.bvh")
    q = compute_features(query)
    for duration in (query.duration, 1.3, 3.9, 1e9):
        scores = lib.score(q, mirror=True, duration=duration)
        t_ = lib.table
        np.testing.assert_allclose(scores.ls, level_sums(q.ap, q.sd, t_["ap"], t_["sd"]), rtol=0, atol=1e-12)
        index = np.flatnonzero(eligible_windows(w["duration"], duration))
        if not index.size:
            assert scores.windows is None
            continue
        ws = scores.windows
        np.testing.assert_array_equal(ws.index, index)
        np.testing.assert_array_equal(ws.parent, w["parent"][index])
        np.testing.assert_allclose(ws.ls, level_sums(q.ap, q.sd, w["ap"][index], w["sd"][index]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(ws.ls_mirror, level_sums(*mirror_arrays(q.ap, q.sd), w["ap"][index], w["sd"][index]),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(ws.cs, csim(q.gsd, w["gsd"][index]), rtol=0, atol=0)
    # score_row: a clip against the library, itself included (Sim = 1 with itself).
    own = lib.score_row(1, mirror=False)
    assert own.scores(0.5, 4)[0][1] == pytest.approx(1.0, abs=1e-6)


def test_a_top_k_rank_equals_the_full_sort_with_near_ties():
    """rank(top=k) partitions on the unrounded Sims and rounds only the clips near the last
    place: the same clips, in the same order, as sorting every clip by (rounded Sim, path),
    with ties and differences below the rounding (1e-13 .. 6e-13), failed clips and an
    excluded one."""
    from mocapsearch.core.similarity import Best, RankedScores

    class Fixed(RankedScores):
        def __init__(self, sim, valid, tiebreak):
            self.sim, self.valid, self.tiebreak = sim, valid, tiebreak

        def best(self, t, level, mirror=False):
            z = np.zeros(len(self.sim))
            return Best(self.sim, z, z, np.full(len(z), -1), np.zeros(len(z), bool))

    rng = np.random.default_rng(0)
    for trial in range(100):
        n = int(rng.integers(10, 2000))
        sim = np.round(rng.random(n), int(rng.integers(1, 4))) + rng.choice([0, 1e-13, 3e-13, 6e-13], n)
        valid = rng.random(n) > rng.choice([0.0, 0.3])
        scores = Fixed(sim, valid, rng.permutation(n))
        exclude = int(rng.integers(0, n)) if trial % 2 else None
        keep = valid.copy()
        if exclude is not None:
            keep[exclude] = False
        idx = np.flatnonzero(keep)
        full = idx[np.lexsort((scores.tiebreak[idx], -np.round(sim[idx], 12)))]
        for top in (1, 3, 10, None):
            got = scores.rank(top=top, exclude=exclude)
            np.testing.assert_array_equal(got, full if top is None else full[:top])


def test_the_store_and_the_projection_from_columns_left_in_the_index_file(real_rows, tmp_path, monkeypatch):
    """A library leaves its SDs and APs in the index file: the store and the enhanced
    projection read them in blocks through one reused buffer (block_reader); what they build
    is what the arrays in memory give, at any block size."""
    from mocapsearch.core import enhanced as E
    from mocapsearch.core.index import IndexTable, read_index, write_index

    ap, sd, gsd = real_rows
    n = len(ap)
    rows = [{"path": f"c{i:03d}.bvh", "roles": "{}", "label": "", "error": "", "size": 1, "mtime_ns": 1,
             "frames": 10, "frame_time": 0.01, "duration": 0.1, "joints": 20, "hash": b"a" * 32, "up": b"+y",
             "ap": ap[i], "sd": sd[i], "gsd": gsd[i], "radii": np.ones(5), "scale": 1.0,
             "motion": np.random.default_rng(i).random(E.DESCRIPTOR_DIM)} for i in range(n)]
    table = IndexTable.from_rows(rows)
    write_index(tmp_path / "i.h5", table, {}, str(tmp_path))
    disk, _ = read_index(tmp_path / "i.h5", on_disk=("sd", "ap"))
    assert not isinstance(disk["ap"], np.ndarray) and not isinstance(disk["sd"], np.ndarray)
    for block in (7, 8192):
        a = PaperStore.from_arrays(table["ap"], table["sd"], table["gsd"], block=block)
        b = PaperStore.from_arrays(disk["ap"], disk["sd"], disk["gsd"], block=block)
        for name in ("dense_cells", "dense_ap", "dense_sd", "sparse_cells", "sparse_ptr", "sparse_rows",
                     "sparse_ap", "sparse_sd", "gsd"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    params = E.default_params()
    for chunk in (7, E._EMBED_CHUNK):  # (7: blocks that cut the rows unevenly)
        monkeypatch.setattr(E, "_EMBED_CHUNK", chunk)
        want = E.embed(params, table["motion"], table["ap"])
        got = E.embed(params, disk["motion"], disk["ap"])
        np.testing.assert_array_equal(got.local, want.local)
        np.testing.assert_array_equal(got.glob, want.glob)
        np.testing.assert_array_equal(got.sq, want.sq)
