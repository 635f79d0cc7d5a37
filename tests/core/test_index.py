"""The HDF5 index: layout, incremental updates, interrupted runs, damaged files, progress."""

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from mocapsearch.core import index as index_module
from mocapsearch.core.errors import IndexFileError
from mocapsearch.core.features import FEATURE_VERSION, compute_features
from mocapsearch.core.index import index_library, read_index, write_index
from mocapsearch.core.library import Library
from mocapsearch.core.loading import load_clip

from ..conftest import BN2, SPEC, need


def test_index_layout_is_columnar(small_library):
    rep = index_library(small_library, jobs=1)
    path = small_library / ".mocapsearch" / "index.h5"
    assert rep.index_path == str(path) and path.exists()
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "mocapsearch-index"
        assert f.attrs["feature_version"] == FEATURE_VERSION
        n = rep.clips
        assert f["features/ap"].shape == (n, 5, 127)
        assert f["features/sd"].shape == (n, 5, 127, 3)
        assert f["features/gsd"].shape == (n, 3)
        for col in ("size", "mtime_ns", "hash", "frames", "frame_time", "joints"):
            assert f[f"clips/{col}"].shape == (n,)
        # A string column: its distinct values' bytes and offsets, and each row's value.
        for col in ("path", "roles", "error", "label"):
            g = f[f"clips/{col}"]
            assert g["codes"].shape == (n,) and g["bytes"].dtype == np.uint8
            assert g["offsets"][-1] == g["bytes"].shape[0]
        assert f["clips/path/offsets"].shape == (n + 1,)  # paths are distinct
        # A few large datasets, not a group per clip.
        assert len(f["clips"]) + len(f["features"]) < 25
    table, _ = read_index(path)
    assert list(table["path"]) == sorted(table["path"])
    assert all(lab in ("wave-right-hand", "walk", "raise-up-both-hands") for lab in table["label"])


def test_stored_features_equal_fresh_ones(small_library):
    lib, _ = Library.open(small_library, jobs=1)
    for i, rel in enumerate(lib.paths):
        f = compute_features(load_clip(small_library / rel))
        np.testing.assert_allclose(lib.table["ap"][i], f.ap, atol=1e-6)
        np.testing.assert_allclose(lib.table["sd"][i], f.sd, atol=1e-6)
        np.testing.assert_allclose(lib.table["gsd"][i], f.gsd, rtol=1e-12)
        assert lib.table["frames"][i] == f.local_positions.shape[0]


def test_incremental_touch_change_delete_add(small_library):
    first = index_library(small_library, jobs=1)
    assert first.indexed == first.clips and first.reused == 0
    again = index_library(small_library, jobs=1)
    assert again.indexed == 0 and again.reused == first.clips

    files = sorted((small_library / "data").glob("*.bvh"))
    touched, changed, deleted = files[0], files[1], files[2]
    os.utime(touched, ns=(time.time_ns(), time.time_ns() + 5_000_000_000))
    text = changed.read_text()
    changed.write_text(text.replace("Frame Time:\t0.0333333", "Frame Time:\t0.0166667"))
    assert changed.read_text() != text
    deleted.unlink()
    added = small_library / "data" / "copy of one.bvh"
    shutil.copy2(files[3], added)

    rep = index_library(small_library, jobs=1)
    assert rep.removed == 1
    assert rep.indexed == 3  # touched (hash same: kept), changed, added
    assert rep.reused == first.clips - 3
    lib = Library.open(small_library, update=False)[0]
    assert "data/" + deleted.name not in lib.paths
    i = lib.row_of("data/" + changed.name)
    assert lib.table["frame_time"][i] == pytest.approx(0.0166667)
    j = lib.row_of("data/copy of one.bvh")
    k = lib.row_of("data/" + files[3].name)
    np.testing.assert_array_equal(lib.table["ap"][j], lib.table["ap"][k])
    t = lib.row_of("data/" + touched.name)
    assert lib.table["mtime_ns"][t] == os.stat(touched).st_mtime_ns


def test_changed_feature_version_rebuilds(small_library, monkeypatch):
    index_library(small_library, jobs=1)
    import mocapsearch.core.index as index_mod

    monkeypatch.setattr(index_mod, "FEATURE_VERSION", FEATURE_VERSION + 1)
    rep = index_mod.index_library(small_library, jobs=1)
    assert "feature version" in rep.rebuilt
    assert rep.indexed == rep.clips


def test_failures_are_listed_and_good_files_indexed(small_library):
    (small_library / "data" / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    (small_library / "data" / "empty.bvh").write_bytes(b"")
    rep = index_library(small_library, jobs=1)
    failed = dict(rep.failures)
    assert set(failed) == {"data/broken.bvh", "data/empty.bvh"}
    assert "MOTION" in failed["data/broken.bvh"] and "empty" in failed["data/empty.bvh"]
    lib = Library.open(small_library, update=False)[0]
    assert lib.valid.sum() == rep.clips - 2
    scores = lib.score_row(0)
    assert all(lib.paths[i] not in failed for i in scores.rank())


@pytest.fixture
def force_pool(monkeypatch):
    """A small test library through the process pool all the same (it would be indexed in
    this process: too little work to gain from workers)."""
    monkeypatch.setattr(index_module, "_POOL_MIN_BYTES", {})


def test_process_pool_gives_the_same_index(small_library, tmp_path, force_pool, monkeypatch):
    pools = []
    real = index_module.cf.ProcessPoolExecutor
    monkeypatch.setattr(index_module.cf, "ProcessPoolExecutor", lambda *a, **k: pools.append(1) or real(*a, **k))
    a = index_library(small_library, index_path=tmp_path / "one.h5", jobs=1)
    b = index_library(small_library, index_path=tmp_path / "two.h5", jobs=2)
    assert a.clips == b.clips
    assert pools == [1]  # the second run went through the pool
    ta, tb = read_index(tmp_path / "one.h5")[0], read_index(tmp_path / "two.h5")[0]
    assert list(ta["path"]) == list(tb["path"])
    np.testing.assert_array_equal(ta["ap"], tb["ap"])


def test_a_library_too_small_to_gain_from_processes_is_indexed_in_this_one(small_library, monkeypatch):
    def no_pool(*a, **k):
        raise AssertionError("a pool was started for a small library")

    monkeypatch.setattr(index_module.cf, "ProcessPoolExecutor", no_pool)
    size = sum(p.stat().st_size for p in (small_library / "data").glob("*.bvh"))
    assert size < index_module._pool_min_bytes()
    rep = index_library(small_library, jobs=2)
    assert rep.clips == len(list((small_library / "data").glob("*.bvh"))) and not rep.cancelled


def test_progress_and_cancel(small_library):
    events = []
    rep = index_library(small_library, jobs=1, progress=events.append)
    phases = [e.phase for e in events]
    assert phases[0] == "scan" and phases[-1] == "done"
    idx = [e for e in events if e.phase == "index"]
    assert [e.done for e in idx] == list(range(1, rep.clips + 1))
    assert all(e.total == rep.clips for e in idx)

    total = rep.clips
    os.unlink(rep.index_path)
    seen = []
    rep = index_library(small_library, jobs=1, progress=seen.append,
                        cancel=lambda: sum(e.phase == "index" for e in seen) >= 3)
    # The cancel is seen between batches of files (their features are computed together):
    # the first batch is finished, nothing after it is started.
    assert rep.cancelled and rep.clips == min(total, index_module._SERIAL_BATCH)
    assert rep.clips < total
    # What was done is kept; the next run finishes the job.
    rep2 = index_library(small_library, jobs=1)
    assert rep2.reused == rep.clips and rep2.clips == total and not rep2.cancelled


def test_damaged_index_is_detected_and_rebuilt(small_library):
    rep = index_library(small_library, jobs=1)
    path = rep.index_path
    data = open(path, "rb").read()
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 3])
    with pytest.raises(IndexFileError, match="damaged or truncated"):
        read_index(path)
    rep2 = index_library(small_library, jobs=1)
    assert rep2.rebuilt == "the old index is damaged or truncated" and rep2.clips == rep.clips
    with open(path, "wb") as fh:
        fh.write(b"garbage" * 100)
    with pytest.raises(IndexFileError):
        read_index(path)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(IndexFileError, match="not a MocapSearch index"):
        read_index(path)
    # The motion files were never touched.
    assert all(p.stat().st_size > 0 for p in (small_library / "data").glob("*.bvh"))


def test_write_is_atomic_when_interrupted(tmp_path, small_library, monkeypatch):
    rep = index_library(small_library, jobs=1)
    before = open(rep.index_path, "rb").read()
    table, _ = read_index(rep.index_path)
    import mocapsearch.core.index as index_mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(index_mod.os, "fsync", boom)
    with pytest.raises(KeyboardInterrupt):
        write_index(rep.index_path, table.take([0]), {})
    assert open(rep.index_path, "rb").read() == before
    assert not [p for p in os.listdir(os.path.dirname(rep.index_path)) if p.endswith(".tmp")]


_KILL_SCRIPT = """
import sys
from mocapsearch.core.index import index_library
index_library(sys.argv[1], index_path=sys.argv[2], jobs=1, checkpoint_seconds=0.05)
print("finished")
"""


@pytest.mark.realdata
def test_killed_indexer_leaves_a_readable_index(tmp_path):
    lib = need(BN2)
    cache = tmp_path / "index.h5"
    full = tmp_path / "full.h5"
    index_library(lib, index_path=full, jobs=2)
    ref, _ = read_index(full)
    ref_row = {p: i for i, p in enumerate(ref["path"])}
    rng = np.random.default_rng(7)
    kills = 0
    for delay in sorted(rng.uniform(0.4, 2.5, size=4)):
        proc = subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, str(lib), str(cache)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
        if cache.exists():
            table, _ = read_index(cache)  # must open
            for i, p in enumerate(table["path"]):  # every entry complete and right
                np.testing.assert_array_equal(table["ap"][i], ref["ap"][ref_row[p]])
    assert kills >= 1, "the indexer finished before any kill: make the run longer"
    rep = index_library(lib, index_path=cache, jobs=2)
    assert rep.clips == len(ref)
    final, _ = read_index(cache)
    np.testing.assert_array_equal(final["ap"], ref["ap"])


_POOL_SCRIPT = """
import sys
from mocapsearch.core.index import index_library
index_library(sys.argv[1], index_path=sys.argv[2], jobs=2)
"""


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(x) for x in fh.read().split()]
    except OSError:
        return []


@pytest.mark.realdata
@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"),
                    reason="lists a process's children through Linux's /proc")
def test_the_pools_workers_end_when_the_indexer_is_killed(tmp_path):
    """kill -9 of the indexer had left its two workers running for good, blocked writing
    results nobody reads."""
    lib = tmp_path / "lib"
    lib.mkdir()
    for copy in range(3):  # 720 files, 150 MB: the pool works for seconds
        for p in sorted((need(BN2) / "data").glob("*.bvh")):
            os.symlink(p, lib / f"{copy}_{p.name}")
    proc = subprocess.Popen([sys.executable, "-c", _POOL_SCRIPT, str(lib), str(tmp_path / "i.h5")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    try:
        deadline = time.monotonic() + 60
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
            workers = _children(proc.pid)
        assert len(workers) >= 2, "no pool workers seen"
        time.sleep(0.5)  # at work
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while any(map(_running, workers)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if _running(w)], "workers outlived their indexer"
    finally:
        for w in workers:
            if _running(w):
                os.kill(w, signal.SIGKILL)


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (its state, after the parenthesised name)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@contextlib.contextmanager
def read_only(library):
    """``library`` and its index folder as on a read-only mount (their mode says so, which
    MocapSearch honours for root too)."""
    folders = [d for d in (library, library / ".mocapsearch") if d.is_dir()]
    for d in folders:
        os.chmod(d, 0o555)
    try:
        yield
    finally:
        for d in folders:
            os.chmod(d, 0o755)


def test_read_only_library_indexes_into_the_user_cache(tmp_path, small_library, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with read_only(small_library):
        rep = index_library(small_library, jobs=1)
    assert rep.index_path.startswith(str(tmp_path / "cache"))
    assert rep.note and "read-only" in rep.note
    assert not (small_library / ".mocapsearch").exists()


def test_an_index_that_is_up_to_date_is_not_written_again(small_library, tmp_path):
    """Nothing new, changed or gone: the file is left as it is (same inode and bytes), so a
    query of a large library does not rewrite gigabytes, and an index on read-only media works."""
    first = index_library(small_library, jobs=1)
    before = os.stat(first.index_path)
    data = open(first.index_path, "rb").read()
    again = index_library(small_library, jobs=1)
    after = os.stat(first.index_path)
    assert again.reused == first.clips and again.indexed == 0
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    assert open(first.index_path, "rb").read() == data
    # ... but one with a file gone is (a new file, a new label: the next test).
    gone = sorted((small_library / "data").glob("*.bvh"))[0]
    gone.unlink()
    third = index_library(small_library, jobs=1)
    assert third.removed == 1 and os.stat(first.index_path).st_ino != before.st_ino
    assert Library.open(small_library, update=False)[0].row_of("data/" + gone.name) is None


def test_a_read_only_librarys_own_index_is_used_and_updated_in_the_cache(tmp_path, small_library, monkeypatch):
    """A library made read-only after it was indexed (a shared mount, an archive): its index
    is searched where it is while it is up to date; a change goes to the user's cache, from
    that index (nothing read again but the change). Root too: the folder's mode says read-only."""
    first = index_library(small_library, jobs=1)
    beside = first.index_path
    written = os.stat(beside).st_mtime_ns
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with read_only(small_library):
        rep = index_library(small_library, jobs=1)
        assert rep.index_path == beside and rep.reused == first.clips and rep.indexed == 0
        assert "read-only" in rep.note and "used as it is" in rep.note
        assert not (tmp_path / "cache").exists()
        assert Library.open(small_library, update=False)[0].index_path == beside
        lib, _ = Library.open(small_library)
        assert lib.index_path == beside and int(lib.valid.sum()) == first.clips - len(first.failures)
        # A new clip (root can still add one): the index goes to the cache, seeded from the old one.
        src = sorted((small_library / "data").glob("*.bvh"))[0]
        shutil.copy(src, small_library / "data" / "new one.bvh")
        rep = index_library(small_library, jobs=1)
        assert rep.index_path.startswith(str(tmp_path / "cache")) and "kept in" in rep.note
        assert rep.indexed == 1 and rep.reused == first.clips
        again = index_library(small_library, jobs=1)  # the cache's index from now on
        assert again.index_path == rep.index_path and again.indexed == 0
        assert os.stat(beside).st_mtime_ns == written  # the library's own never touched


def test_a_read_only_library_s_damaged_index_is_made_anew_in_the_cache(tmp_path, small_library, monkeypatch):
    first = index_library(small_library, jobs=1)
    data = open(first.index_path, "rb").read()
    with open(first.index_path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with read_only(small_library):
        rep = index_library(small_library, jobs=1)
    assert rep.index_path.startswith(str(tmp_path / "cache")) and rep.indexed == first.clips
    assert rep.rebuilt.startswith("the library's own index cannot be used (")


def test_another_library_s_index_given_as_the_cache_is_left_alone(small_library, tmp_path):
    """--cache pointed at another library's index dropped its every row, silently (with other
    options too: it was rebuilt for them)."""
    cache = tmp_path / "idx.h5"
    first = index_library(small_library, index_path=cache, jobs=1)
    data = cache.read_bytes()
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(need(SPEC) / "clips" / "wave_right_cmu.bvh", other / "wave.bvh")
    copy = tmp_path / "copy"  # the same names, but the library it indexes is still there
    shutil.copytree(small_library, copy, copy_function=shutil.copy2,
                    ignore=shutil.ignore_patterns(".mocapsearch"))
    for lib, kw in ((other, {}), (other, {"up": "+z"}), (copy, {})):
        with pytest.raises(IndexFileError) as info:
            index_library(lib, index_path=cache, jobs=1, **kw)
        assert f"the index of another library ({small_library}, {first.clips} clips)" in str(info.value)
        assert cache.read_bytes() == data
    # A library moved to another folder keeps using its index; through a link too.
    moved = tmp_path / "moved"
    shutil.move(str(copy), str(moved))
    shutil.rmtree(small_library)  # (it is moved: not there any more)
    rep = index_library(moved, index_path=cache, jobs=1)
    assert rep.reused == first.clips and rep.removed == 0
    link = tmp_path / "link"
    os.symlink(moved, link)
    assert index_library(link, index_path=cache, jobs=1).reused == first.clips


def test_a_moved_library_keeps_its_own_index_whatever_changed(small_library, tmp_path):
    """The check for another library's index is for a --cache path only: a library moved
    with its .mocapsearch, then emptied or refilled, is indexed as usual."""
    index_library(small_library, jobs=1)
    moved = tmp_path / "moved"
    shutil.move(str(small_library), str(moved))
    for f in (moved / "data").glob("*.bvh"):
        f.unlink()
    shutil.copy(need(SPEC) / "clips" / "wave_right_cmu.bvh", moved / "new.bvh")
    rep = index_library(moved, jobs=1)
    assert rep.indexed == 1 and rep.clips == 1 and rep.index_path == str(moved / ".mocapsearch" / "index.h5")


def test_an_index_from_before_learns_its_library_in_place(small_library):
    first = index_library(small_library, jobs=1)
    with h5py.File(first.index_path, "r+") as f:
        del f.attrs["library"]
    rows_before = read_index(first.index_path)[0]
    index_library(small_library, jobs=1)
    with h5py.File(first.index_path, "r") as f:
        assert os.fsdecode(f.attrs["library"].tobytes()) == str(small_library)
    after = read_index(first.index_path)[0]  # (checksums still hold: only an attribute changed)
    assert list(after["path"]) == list(rows_before["path"])


def test_an_up_to_date_index_is_written_when_a_file_or_a_label_comes(small_library):
    first = index_library(small_library, jobs=1)
    ino = os.stat(first.index_path).st_ino
    src = sorted((small_library / "data").glob("*.bvh"))[0]
    shutil.copy(src, small_library / "data" / "nolabel.bvh")  # a name without "_": no label
    rep = index_library(small_library, jobs=1)
    assert rep.indexed == 1 and os.stat(first.index_path).st_ino != ino
    lib = Library.open(small_library, update=False)[0]
    assert lib.table["label"][lib.row_of("data/nolabel.bvh")] == ""
    ino = os.stat(first.index_path).st_ino
    (small_library / "data" / "nolabel.json").write_text('{"label": "walk"}')
    rep = index_library(small_library, jobs=1)
    assert rep.reused == len(lib) - 1 and os.stat(first.index_path).st_ino != ino  # the new label is written
    lib = Library.open(small_library, update=False)[0]
    assert lib.table["label"][lib.row_of("data/nolabel.bvh")] == "walk"


def test_an_edited_label_sidecar_gives_its_clip_the_new_label(small_library):
    src = sorted((small_library / "data").glob("*.bvh"))[0]
    shutil.copy(src, small_library / "data" / "nolabel.bvh")
    side = small_library / "data" / "nolabel.json"
    side.write_text('{"label": "walk"}')
    index_library(small_library, jobs=1)
    lib = Library.open(small_library, update=False)[0]
    assert lib.table["label"][lib.row_of("data/nolabel.bvh")] == "walk"
    features = lib.table["ap"][lib.row_of("data/nolabel.bvh")].copy()
    side.write_text('{"label": "run"}')
    st = os.stat(side)
    os.utime(side, ns=(st.st_atime_ns, st.st_mtime_ns + 2_000_000_000))  # (a later edit, whatever the clock's grain)
    rep = index_library(small_library, jobs=1)
    assert rep.reused == len(lib) - 1  # the others are not looked at again
    lib = Library.open(small_library, update=False)[0]
    row = lib.row_of("data/nolabel.bvh")
    assert lib.table["label"][row] == "run"
    np.testing.assert_array_equal(lib.table["ap"][row], features)  # the same content keeps its row
    side.unlink()  # no sidecar: the name's label (none for this name)
    index_library(small_library, jobs=1)
    lib = Library.open(small_library, update=False)[0]
    assert lib.table["label"][lib.row_of("data/nolabel.bvh")] == ""


def test_a_cache_path_that_is_not_an_index_is_never_replaced(small_library, tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("my notes")
    with pytest.raises(IndexFileError, match="not a MocapSearch index"):
        index_library(small_library, index_path=precious, jobs=1)
    assert precious.read_text() == "my notes"
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(IndexFileError, match="left alone"):
        index_library(small_library, index_path=other, jobs=1)
    with h5py.File(other, "r") as f:
        assert f["data"][2] == 2
    # Another program's HDF5 file cut short: its mark cannot be read, so it may be anyone's.
    # It had been replaced as a damaged index, with no copy kept: now it is set aside.
    with h5py.File(other, "w") as f:
        f["experiment/data"] = np.random.default_rng(0).random(20000)
    cut = other.read_bytes()[: other.stat().st_size // 2]
    other.write_bytes(cut)
    (tmp_path / "other.h5.damaged").write_text("an older one")  # never replaced either
    rep = index_library(small_library, index_path=other, jobs=1)
    assert rep.rebuilt == ("the old index is damaged or truncated; as it may be another program's file, "
                           "it is kept as other.h5.damaged-2")
    assert (tmp_path / "other.h5.damaged-2").read_bytes() == cut
    assert (tmp_path / "other.h5.damaged").read_text() == "an older one"
    assert read_index(other)[0]["path"].size == rep.clips
    # Ours cut short where only MocapSearch keeps its index: made anew.
    mine = index_library(small_library, jobs=1).index_path
    whole = open(mine, "rb").read()
    open(mine, "wb").write(whole[: len(whole) // 2])
    assert index_library(small_library, jobs=1).rebuilt == "the old index is damaged or truncated"


def test_an_unwritable_index_location_names_the_index(small_library, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    target = blocker / "sub" / "index.h5"  # a folder under a regular file cannot exist
    with pytest.raises(IndexFileError) as err:
        index_library(small_library, index_path=target, jobs=1)
    assert str(target) in str(err.value) and "cannot write" in str(err.value)


def test_a_pool_that_cannot_start_falls_back_to_indexing_here(small_library, monkeypatch, force_pool):
    import concurrent.futures as cf

    import mocapsearch.core.index as index_mod

    class BrokenPool:
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, *a, **k):
            raise cf.process.BrokenProcessPool("a child process terminated abruptly")

    monkeypatch.setattr(index_mod.cf, "ProcessPoolExecutor", BrokenPool)
    rep = index_library(small_library, jobs=2)
    assert rep.clips == len(list((small_library / "data").glob("*.bvh"))) and not rep.failures


def test_the_index_is_as_readable_as_the_users_other_files(small_library):
    old = os.umask(0o022)
    try:
        rep = index_library(small_library, jobs=1)
    finally:
        os.umask(old)
    assert os.stat(rep.index_path).st_mode & 0o777 == 0o644  # a team's shared library can read it
    os.chmod(rep.index_path, 0o640)
    (small_library / "data" / "new.bvh").write_bytes((small_library / "data").glob("*.bvh").__next__().read_bytes())
    rep = index_library(small_library, jobs=1)
    assert os.stat(rep.index_path).st_mode & 0o777 == 0o640  # a mode the user chose is kept


def test_a_changed_asf_reindexes_its_amc(tmp_path):
    from mocapsearch.core.asf import write_asf_amc
    from mocapsearch.core.bvh import read_bvh

    from ..conftest import SPEC

    lib = tmp_path / "cmu"
    lib.mkdir()
    write_asf_amc(read_bvh(need(SPEC / "clips" / "wave_right_cmu.bvh")), lib / "01.asf", lib / "01_01.amc")
    first = index_library(lib, jobs=1)
    assert first.clips == 1 and not first.failures
    before = read_index(first.index_path)[0]["radii"][0].copy()
    again = index_library(lib, jobs=1)
    assert again.indexed == 0 and again.reused == 1
    # Longer bones in the skeleton only: the AMC is untouched, its clip is not.
    out = []
    for ln in (lib / "01.asf").read_text().splitlines():
        parts = ln.split()
        if parts[:1] == ["length"]:
            ln = ln.replace(parts[1], repr(float(parts[1]) * 2))
        out.append(ln)
    (lib / "01.asf").write_text("\n".join(out) + "\n")
    st = os.stat(lib / "01.asf")
    os.utime(lib / "01.asf", ns=(st.st_atime_ns, st.st_mtime_ns + 2_000_000_000))
    third = index_library(lib, jobs=1)
    assert third.indexed == 1
    after = read_index(third.index_path)[0]["radii"][0]
    np.testing.assert_allclose(after, before * 2, rtol=1e-6)


# --------------------------------------------------------------------------- format 4: strings, checksums


def _flip_file_byte(path, offset: int) -> None:
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0x5A]))


def test_string_columns_keep_any_text(tmp_path):
    """Distinct values stored once, read back as str: empty, non-ASCII, a NUL inside, a file
    name that is not UTF-8 (surrogateescape), repeats."""
    from mocapsearch.core.index import IndexTable, _empty_row

    texts = ["", "walk", "naïve 名前", "latin1-\udce9.bvh", "a\x00b", "walk", "", "x" * 5000]
    rows = [_empty_row(f"d/{k:02d}_{t}", k, k, b"", t) for k, t in enumerate(texts)]
    for r, t in zip(rows, reversed(texts)):
        r["label"], r["roles"] = t, "{}"
    table = IndexTable.from_rows(rows)
    write_index(tmp_path / "i.h5", table)
    got, _ = read_index(tmp_path / "i.h5")
    for c in ("path", "roles", "label", "error"):
        assert list(got[c]) == list(table[c]) and all(type(v) is str for v in got[c]), c
    with h5py.File(tmp_path / "i.h5", "r") as f:
        assert f["clips/roles/offsets"].shape == (2,)  # one distinct value
    assert list(got.valid) == [not t for t in texts]


def test_the_checksum_of_a_column_written_in_blocks_is_that_of_the_whole(tmp_path):
    from mocapsearch.core.index import _CHUNK_ROWS, _checksum

    rng = np.random.default_rng(3)
    for name, shape, dt in (("sd", (5, 127, 3), np.float32), ("joints", (), np.int32), ("scale", (), np.float64)):
        col = rng.normal(size=(2 * _CHUNK_ROWS + 77,) + shape).astype(dt)
        crc = 0
        for start in range(0, len(col), _CHUNK_ROWS):
            crc = _checksum(name, col[start:start + _CHUNK_ROWS], crc)
        assert crc == _checksum(name, col), name


@pytest.mark.parametrize("column, part", [("path", "bytes"), ("roles", "bytes"), ("label", "offsets"),
                                          ("path", "codes")])
def test_a_flipped_byte_in_a_string_column_is_detected_and_rebuilt(small_library, column, part):
    rep = index_library(small_library, jobs=1)
    path = rep.index_path
    ref, _ = read_index(path)
    with h5py.File(path, "r") as f:
        ds = f[f"clips/{column}/{part}"]
        offset = ds.id.get_offset() + ds.id.get_storage_size() // 2
    _flip_file_byte(path, offset)
    with pytest.raises(IndexFileError, match=f"column {column} does not match its checksum") as exc:
        read_index(path)
    assert path in str(exc.value)
    again = index_library(small_library, jobs=1)
    assert again.rebuilt.startswith("the old index is") and again.clips == rep.clips
    table, _ = read_index(path)
    for c in ("path", "roles", "label", "error"):
        assert list(table[c]) == list(ref[c])


def test_two_swapped_pages_of_a_feature_column_are_detected(small_library):
    from mocapsearch.core.index import _PAGE

    rep = index_library(small_library, jobs=1)
    path = rep.index_path
    with h5py.File(path, "r") as f:
        start = f["features/sd"].id.get_chunk_info(0).byte_offset
    with open(path, "r+b") as fh:
        fh.seek(start)
        a, b = fh.read(_PAGE), fh.read(_PAGE)
        assert a != b
        fh.seek(start)
        fh.write(b + a)
    with pytest.raises(IndexFileError, match="column sd does not match its checksum"):
        read_index(path)


def test_an_index_without_checksums_is_damaged(small_library):
    rep = index_library(small_library, jobs=1)
    with h5py.File(rep.index_path, "r+") as f:
        del f.attrs["checksums"]
    with pytest.raises(IndexFileError, match="no checksums"):
        read_index(rep.index_path)


def test_an_index_of_format_3_is_refused_by_read_and_rebuilt_by_indexing(small_library):
    """Format 3 stored strings as variable-length HDF5 strings: never read as format 4."""
    from mocapsearch.core.errors import IndexVersionError
    from mocapsearch.core.index import INDEX_FORMAT_VERSION

    rep = index_library(small_library, jobs=1)
    with h5py.File(rep.index_path, "r+") as f:
        f.attrs["format_version"] = 3
        paths = [p.decode() for p in f["clips/path/bytes"][...].tobytes().split(b"\0")[:-1]]
        del f["clips/path"]
        f["clips"].create_dataset("path", data=paths, dtype=h5py.string_dtype("utf-8"))
    with pytest.raises(IndexVersionError, match=f"version 3 is not the supported {INDEX_FORMAT_VERSION}"):
        read_index(rep.index_path)
    again = index_library(small_library, jobs=1)
    assert again.rebuilt == f"index format version 3 -> {INDEX_FORMAT_VERSION}" and again.indexed == rep.clips
    assert list(read_index(rep.index_path)[0]["path"]) == paths


# --------------------------------------------------------------------------- columns left on disk


def test_a_column_left_on_disk_reads_as_the_array_would(small_library):
    from mocapsearch.core.index import DiskColumn

    rep = index_library(small_library, jobs=1)
    eager, _ = read_index(rep.index_path)
    lazy, _ = read_index(rep.index_path, on_disk=("sd",))
    col, want = lazy["sd"], eager["sd"]
    assert isinstance(col, DiskColumn) and not isinstance(lazy["ap"], DiskColumn)
    assert len(col) == len(want) and col.shape == want.shape and col.dtype == want.dtype
    n = len(want)
    np.testing.assert_array_equal(col[3], want[3])
    np.testing.assert_array_equal(col[-1], want[-1])
    np.testing.assert_array_equal(col[2:7], want[2:7])
    np.testing.assert_array_equal(col[::3], want[::3])
    rows = np.array([n - 1, 0, 5, 5, 2])  # unordered, repeated
    np.testing.assert_array_equal(col[rows], want[rows])
    mask = np.arange(n) % 2 == 0
    np.testing.assert_array_equal(col[mask], want[mask])
    assert col[np.array([], dtype=int)].shape == (0,) + want.shape[1:]
    np.testing.assert_array_equal(np.asarray(col), want)
    with pytest.raises(IndexError):
        col[n]
    # Everything else is read as before.
    for c in eager.columns:
        if c != "sd":
            np.testing.assert_array_equal(lazy[c], eager[c], err_msg=c)


def test_a_library_searches_the_same_with_its_sds_left_on_disk(small_library):
    from mocapsearch.core.index import DiskColumn

    lib, _ = Library.open(small_library)
    assert isinstance(lib.table["sd"], DiskColumn)
    eager = Library(lib.root, read_index(lib.index_path)[0], lib.index_path)
    for method in ("paper", "enhanced"):
        for i in (0, len(lib) - 1):
            a, b = lib.score_row(i, method=method), eager.score_row(i, method=method)
            np.testing.assert_array_equal(a.rank(0.5, 2), b.rank(0.5, 2))
            np.testing.assert_allclose(a.scores(0.5, 2), b.scores(0.5, 2), rtol=0, atol=1e-12)
    for k in range(3):
        for x, y in zip(lib.features_of(k, -1), eager.features_of(k, -1)):
            np.testing.assert_array_equal(x, y)


def test_a_damaged_column_left_on_disk_is_found_when_the_index_is_opened(small_library):
    rep = index_library(small_library, jobs=1)
    with h5py.File(rep.index_path, "r") as f:
        info = f["features/sd"].id.get_chunk_info(0)
    _flip_file_byte(rep.index_path, info.byte_offset + info.size // 2)
    with pytest.raises(IndexFileError, match="column sd does not match its checksum"):
        read_index(rep.index_path, on_disk=("sd",))
    # The library is indexed anew, with the same rows.
    lib, again = Library.open(small_library)
    assert again.rebuilt and len(lib) == len(read_index(rep.index_path)[0])


def test_a_column_left_on_disk_keeps_reading_its_own_file_after_a_reindex(small_library):
    """A re-index replaces the file (written aside, renamed over it): an open library keeps
    reading the rows it was opened with, not those of the new file."""
    lib, _ = Library.open(small_library)
    before = lib.table["sd"][0].copy()
    os.unlink(small_library / lib.paths[0])  # every row moves up by one in the new index
    index_library(small_library, jobs=1)
    np.testing.assert_array_equal(lib.table["sd"][0], before)
    assert len(read_index(lib.index_path)[0]) == len(lib) - 1


def test_cancel_is_seen_between_files_that_are_not_joined(small_library, monkeypatch):
    # Files indexed one at a time (long takes, long clips: here every file) cost the most;
    # a cancel must not wait for a whole batch of them, nor for a library under 8 files.
    monkeypatch.setattr(index_module, "_JOIN_MAX_FRAMES", 0)
    seen = []
    rep = index_library(small_library, jobs=1, progress=seen.append,
                        cancel=lambda: sum(e.phase == "index" for e in seen) >= 3)
    assert rep.cancelled and rep.clips == 3
    rep2 = index_library(small_library, jobs=1)
    assert rep2.reused == 3 and not rep2.cancelled


def test_a_cancel_within_the_last_batch_is_reported(small_library, monkeypatch):
    monkeypatch.setattr(index_module, "_JOIN_MAX_FRAMES", 0)
    monkeypatch.setattr(index_module, "_SERIAL_BATCH", 1000)  # one batch: the loop checks no more
    seen = []
    rep = index_library(small_library, jobs=1, progress=seen.append,
                        cancel=lambda: sum(e.phase == "index" for e in seen) >= 2)
    assert rep.cancelled and rep.clips == 2


def test_pool_batches_put_big_files_first_alone_and_keep_short_clips_together():
    from mocapsearch.core.index import _MIN_BATCH_BYTES, _plan_batches

    def plan(sizes, jobs=2):
        order, bounds = _plan_batches(sizes, jobs)
        assert sorted(order.tolist()) == list(range(len(sizes)))  # every file once
        assert bounds[0] == 0 and bounds[-1] == len(sizes) and all(np.diff(bounds) > 0)
        return [[sizes[i] for i in order[a:b]] for a, b in zip(bounds[:-1], bounds[1:])]

    # Ten takes of 50 MB: one a batch, so both workers share them (not 8 + 2).
    assert [len(b) for b in plan([50 << 20] * 10)] == [1] * 10
    # A library of short clips with a few long takes: the takes first, largest first; no
    # batch over 16 files; every batch but the last holds at least the minimum of bytes.
    sizes = [150 << 10] * 600 + [3 << 20, 900 << 10, 2 << 20]
    batches = plan(sizes)
    assert [b[0] for b in batches[:1]] == [3 << 20] and batches[0][:3] == [3 << 20, 2 << 20, 900 << 10]
    assert all(len(b) <= 16 for b in batches)
    assert all(sum(b) + (150 << 10) > _MIN_BATCH_BYTES for b in batches[:-1])
    # Towards the end, batches get smaller (a quarter of a worker's share of what is left).
    assert len(batches[-2]) < len(batches[1])
    assert plan([]) == []


@pytest.mark.skipif(os.name != "posix", reason="the SDs stay in the file on POSIX only")
def test_the_indexer_leaves_the_old_sds_and_aps_in_the_file(small_library, monkeypatch):
    """Nineteen twentieths of an index are SDs and APs: an up-to-date library's indexing reads
    none of them (at 100k clips the SDs were 760 MB held while a library opened), an update
    reads the rows it keeps, and they come out as they went in."""
    first = index_library(small_library, jobs=1)
    before, _ = read_index(first.index_path)
    reads = []
    real = index_module.DiskColumn._read
    monkeypatch.setattr(index_module.DiskColumn, "_read", lambda self, sel: reads.append(self._name) or real(self, sel))
    index_library(small_library, jobs=1)
    assert reads == []
    gone = sorted((small_library / "data").glob("*.bvh"))[0]
    gone.unlink()
    index_library(small_library, jobs=1)
    assert {r.rsplit("/", 1)[-1] for r in reads} == {"sd", "ap"}
    monkeypatch.undo()
    after, _ = read_index(first.index_path)
    for k, p in enumerate(after["path"]):
        j = list(before["path"]).index(p)
        np.testing.assert_array_equal(after["sd"][k], before["sd"][j])
        np.testing.assert_array_equal(after["ap"][k], before["ap"][j])


def test_an_options_index_is_the_librarys_own_when_the_library_is_copied(small_library, tmp_path):
    """--up or --roles has its own index beside the main one; a copy of the library takes it
    along, as it does the main one (it had been refused as "the index of another library")."""
    from mocapsearch.core.index import options_index_path

    first = index_library(small_library, jobs=1, up="+y")
    assert first.index_path == options_index_path(str(small_library), None, "+y")
    copy = tmp_path / "copy"
    shutil.copytree(small_library, copy)
    rep = index_library(copy, jobs=1, up="+y")
    assert rep.index_path == options_index_path(str(copy), None, "+y") and rep.reused == first.clips
    assert Library.open(copy, update=False, up="+y")[0].index_path == rep.index_path


def test_a_file_in_a_folder_named_like_the_cache_is_not_taken_for_ours(small_library, tmp_path, monkeypatch):
    """~/.cache/mocapsearch-notes/data.h5 matched the cache folder ~/.cache/mocapsearch by its
    prefix, and was replaced by an index."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    notes = tmp_path / "cache" / "mocapsearch-notes" / "data.h5"
    notes.parent.mkdir(parents=True)
    notes.write_text("my notes")
    with pytest.raises(IndexFileError, match="not a MocapSearch index"):
        index_library(small_library, index_path=notes, jobs=1)
    assert notes.read_text() == "my notes"


def test_merged_is_the_kept_rows_and_the_new_ones_sorted(tmp_path):
    """IndexTable.merged (an update's table, each column made once) against what it replaces,
    concat([old.take(rows), new]).sorted(): random tables with failed rows, windows that tie
    on their start, rows kept in any order, the old one read back with SDs and APs left in its
    file. (After the review's property check.)"""
    from mocapsearch.core.index import _FEATURE_COLUMNS, WINDOW_COLUMNS, IndexTable, _column_spec, write_index

    rng = np.random.default_rng(1)

    def rows_of(names):
        rows = []
        for p in names:
            r = {"path": p, "roles": "{}", "label": "", "error": "", "size": int(rng.integers(1e6)),
                 "mtime_ns": int(rng.integers(1e9)), "frames": 100, "frame_time": 0.01, "duration": 1.0,
                 "joints": 20, "hash": b"ab" * 16, "up": b"+y"}
            if rng.random() < 0.2:
                r["error"] = "bad"
                for c in _FEATURE_COLUMNS:
                    r[c] = None
            else:
                for c, (shape, dt) in _FEATURE_COLUMNS.items():
                    r[c] = rng.random(shape).astype(dt)
                if rng.random() < 0.5:
                    n = int(rng.integers(1, 5))
                    start = np.sort(rng.integers(0, 50, n)).astype(np.int64)
                    w = {"start": start, "stop": (start + rng.integers(1, 3, n)).astype(np.int64)}
                    for c in WINDOW_COLUMNS:
                        shape, dt = _column_spec(c)
                        w[c] = (rng.random((n,) + shape) * 100).astype(dt)
                    r["windows"] = w
            rows.append(r)
        return rows

    def same(a, b):
        assert a.columns.keys() == b.columns.keys() and a.windows.columns.keys() == b.windows.columns.keys()
        for x, y in ((a.columns, b.columns), (a.windows.columns, b.windows.columns)):
            for k in x:
                u, v = np.asarray(x[k]), np.asarray(y[k])
                assert u.dtype == v.dtype and u.shape == v.shape and (u == v).all(), k

    for trial in range(60):
        n_old, n_new = int(rng.integers(0, 12)), int(rng.integers(0, 8))
        names = [f"{c}{i}.bvh" for i, c in enumerate(rng.choice(list("abcdefg"), n_old + n_new))]
        old = IndexTable.from_rows(rows_of(names[:n_old])).sorted()
        if trial % 2 and len(old):
            write_index(tmp_path / f"i{trial}.h5", old, {}, str(tmp_path))
            old, _ = read_index(tmp_path / f"i{trial}.h5", on_disk=("sd", "ap"))
        keep = [int(k) for k in rng.permutation(n_old)[: int(rng.integers(0, n_old + 1))]]
        new = IndexTable.from_rows(rows_of(names[n_old:]))
        same(IndexTable.merged(old, keep, new), IndexTable.concat([old.take(keep), new]).sorted())


def test_an_index_that_cannot_be_updated_keeps_the_search_going_and_the_old_index(small_library, monkeypatch):
    """A --cache file on a read-only or full disk: the query used to be refused. The updated
    rows are kept in memory, with a note; the old index is left as it was; ``index`` itself
    (unwritable_ok=False) still fails."""
    first = index_library(small_library, jobs=1)
    before = open(first.index_path, "rb").read()
    src = sorted((small_library / "data").glob("*.bvh"))[0]
    shutil.copy(src, small_library / "data" / "added_take.bvh")

    tries = []

    def refuse(*a, **k):
        tries.append(1)
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(index_module.tempfile, "mkstemp", refuse)
    with pytest.raises(IndexFileError, match="Permission denied"):
        index_library(small_library, jobs=1)
    # A checkpoint after every batch (as a long run makes every 30 s) is no write error either,
    # and the write is not tried again.
    tries.clear()
    lib, rep = Library.open(small_library, jobs=1, unwritable_ok=True, checkpoint_seconds=0)
    assert len(tries) == 1
    assert rep.note == (f"the index {first.index_path} cannot be updated (Permission denied): the 1 new or "
                        "changed file is indexed for this run only, and will be read again next time")
    assert lib.row_of("data/added_take.bvh") is not None and len(lib) == first.clips + 1
    np.testing.assert_array_equal(lib.table["ap"][lib.row_of("data/added_take.bvh")],
                                  lib.table["ap"][lib.row_of("data/" + src.name)])  # (its copy: the same features)
    assert open(first.index_path, "rb").read() == before
