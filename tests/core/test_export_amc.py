"""Exporting AMC clips: each exported AMC opens again with its own skeleton, whatever the
destination already holds, and the export's summary says what was copied and renamed."""

import os
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from mocapsearch.core.asf import write_asf_amc
from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.export import ExportError, export_summary, plan_export, run_export
from mocapsearch.core.loading import load_clip

from ..conftest import DEMO


def _bvh(k):
    return read_bvh(sorted(DEMO.glob("*.bvh"))[k])


@pytest.fixture()
def amc_library(tmp_path):
    """CMU's layout (s01/s01.asf with s01_01.amc, s01_02.amc; s02/s02.asf with s02_14.amc) and
    a folder whose one skeleton is named after neither of its clips (x/skel.asf)."""
    lib = tmp_path / "lib"
    for folder, asf, amcs, k in (("s01", "s01", ["s01_01", "s01_02"], 0), ("s02", "s02", ["s02_14"], 5),
                                 ("x", "skel", ["take1", "take2"], 9)):
        (lib / folder).mkdir(parents=True)
        for i, amc in enumerate(amcs):
            write_asf_amc(_bvh(k + i), lib / folder / f"{asf}.asf", lib / folder / f"{amc}.amc")
    return lib


def _rows(paths):
    return [SimpleNamespace(path=p, rank=i + 1, sim=0.9 - i / 10, lsim=0.5, csim=0.5, label="")
            for i, p in enumerate(paths)]


def _same_motion(a, b):
    ca, cb = load_clip(a), load_clip(b)
    assert ca.skeleton.names == cb.skeleton.names
    np.testing.assert_array_equal(ca.motion, cb.motion)
    np.testing.assert_array_equal(ca.skeleton.offsets, cb.skeleton.offsets)


def _export(lib, paths, dest):
    plan = plan_export(str(lib), _rows(paths), str(dest), "q.bvh", 0.5, 4)
    run_export(plan)
    return plan


def test_every_exported_amc_opens_with_its_own_skeleton(amc_library, tmp_path):
    dest = tmp_path / "one"
    paths = ["x/take1.amc", "s01/s01_01.amc", "s02/s02_14.amc", "s01/s01_02.amc"]
    plan = _export(amc_library, paths, dest)
    clips = [it for it in plan.items if "skeleton_of" not in it.scores]
    assert [it.name for it in clips] == ["take1.amc", "s01_01.amc", "s02_14.amc", "s01_02.amc"]
    for it, p in zip(clips, paths):
        _same_motion(dest / it.name, amc_library / p)
    # CMU's subject skeletons keep their names and serve every trial; skel.asf (three ASFs
    # now lie in the folder) goes as take1.asf.
    assert sorted(n for n in os.listdir(dest) if n.endswith(".asf")) == ["s01.asf", "s02.asf", "take1.asf"]
    # A later export of the other clip of x/ into the same folder pairs as well.
    _export(amc_library, ["x/take2.amc"], dest)
    _same_motion(dest / "take2.amc", amc_library / "x/take2.amc")


def test_an_exported_amc_never_pairs_with_a_skeleton_that_was_there(amc_library, tmp_path):
    dest = tmp_path / "two"
    dest.mkdir()
    theirs = amc_library / "x" / "skel.asf"
    (dest / "s01.asf").write_bytes(theirs.read_bytes())  # the user's own s01.asf, another skeleton
    (dest / "s02_14.amc").write_text("the user's file")
    plan = _export(amc_library, ["s01/s01_01.amc", "s02/s02_14.amc"], dest)
    assert (dest / "s01.asf").read_bytes() == theirs.read_bytes()
    assert (dest / "s02_14.amc").read_text() == "the user's file"
    _same_motion(dest / "s01_01.amc", amc_library / "s01/s01_01.amc")       # with s01_01.asf
    # With its own skeleton: the user's s02_14.amc is named after s02.asf, CMU's name.
    _same_motion(dest / "s02_14 (2).amc", amc_library / "s02/s02_14.amc")
    assert {n for n in os.listdir(dest) if n.endswith(".asf")} == {"s01.asf", "s01_01.asf", "s02_14 (2).asf"}
    msg = export_summary(plan)
    assert msg.startswith(f"Exported 2 clip(s), 2 skeleton file(s) and mocapsearch-export.json to {dest}")
    assert msg.endswith("; 1 renamed to avoid overwriting: s02_14 (2).amc")


def test_the_summary_counts_clips_and_names_a_few_renamed(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    dest = tmp_path / "dest"
    dest.mkdir()
    names = [f"c{k:02d}.bvh" for k in range(12)]
    for n in names:
        (lib / n).write_text("clip")
        (dest / n).write_text("theirs")
    plan = plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4)
    msg = export_summary(plan)
    assert msg == (f"Exported 12 clip(s) and mocapsearch-export.json to {dest}; 12 renamed to avoid overwriting: "
                   "c00 (2).bvh, c01 (2).bvh, c02 (2).bvh, c03 (2).bvh, c04 (2).bvh and 7 more "
                   "(the manifest lists each file)")
    inside = export_summary(plan_export(str(lib), _rows(names), str(lib / "picked"), "q.bvh", 0.5, 4), str(lib))
    assert inside.endswith("note: that folder is in the library, so the copies will be indexed as clips of it")
    assert "in the library" not in export_summary(plan, str(lib))


def test_the_manifest_says_which_clips_the_mirror_image_matched(tmp_path):
    import json

    lib = tmp_path / "lib"
    lib.mkdir()
    for n in ("a.bvh", "b.bvh"):
        (lib / n).write_text("clip")
    rows = _rows(["a.bvh", "b.bvh"])
    rows[1].mirrored = True
    plan = plan_export(str(lib), rows, str(tmp_path / "d"), "q.bvh", 0.5, 4, mirror=True)
    run_export(plan)
    clips = json.loads((tmp_path / "d" / plan.manifest_name).read_text())["clips"]
    assert [c.get("mirrored", False) for c in clips] == [False, True]


def test_a_failed_export_names_the_folder_not_its_temporary_file(tmp_path, monkeypatch):
    import shutil

    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "a.bvh").write_text("clip")
    dest = tmp_path / "dest"
    dest.mkdir()

    def refuse(src, dst, **kw):
        raise PermissionError(1, "Operation not permitted", dst)

    monkeypatch.setattr(shutil, "copyfile", refuse)
    with pytest.raises(ExportError) as err:
        run_export(plan_export(str(lib), _rows(["a.bvh"]), str(dest), "q.bvh", 0.5, 4))
    assert str(err.value) == f"{dest}: export failed (Operation not permitted); nothing was left behind"
    assert os.listdir(dest) == []
    # Folders it made for itself go too; the one that was there stays.
    with pytest.raises(ExportError):
        run_export(plan_export(str(lib), _rows(["a.bvh"]), str(dest / "new" / "deeper"), "q.bvh", 0.5, 4))
    assert os.listdir(dest) == []


def test_a_copy_of_a_read_only_clip_is_the_users_to_edit(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "a.bvh").write_text("clip")
    os.chmod(lib / "a.bvh", 0o444)
    run_export(plan_export(str(lib), _rows(["a.bvh"]), str(tmp_path / "d"), "q.bvh", 0.5, 4))
    assert os.stat(tmp_path / "d" / "a.bvh").st_mode & 0o200
    assert (tmp_path / "d" / "a.bvh").read_text() == "clip"


def test_names_are_compared_without_case_and_trials_share_their_skeleton(amc_library, tmp_path, monkeypatch):
    """On a case-insensitive file system Walk.bvh is walk.bvh (the export failed: "a file of
    that name appeared meanwhile"), and an AMC's reader finds S01_01.ASF as s01_01.asf."""
    dest = tmp_path / "ci"
    dest.mkdir()
    (dest / "S01_01.ASF").write_text("the user's")     # the reader, ignoring case, would take it
    (dest / "TAKE1.AMC").write_text("the user's")
    plan = plan_export(str(amc_library), _rows(["s01/s01_01.amc", "x/take1.amc"]), str(dest), "q.bvh", 0.5, 4)
    names = [it.name for it in plan.items]
    assert names == ["s01_01 (2).amc", "s01_01 (2).asf", "take1 (2).amc", "take1 (2).asf"]
    # Two trials of one subject: one skeleton for both, under CMU's name.
    plan = plan_export(str(amc_library), _rows(["s01/s01_01.amc", "s01/s01_02.amc"]), str(tmp_path / "two"),
                       "q.bvh", 0.5, 4)
    assert [it.name for it in plan.items] == ["s01_01.amc", "s01.asf", "s01_02.amc"]


def test_two_exports_at_once_into_one_folder_keep_each_its_own_bytes(tmp_path):
    """Their temporary files had the same names (pid and position): one export's clip came
    out with the other's bytes."""
    import threading

    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "big.bvh").write_bytes(b"A" * (8 << 20))
    (lib / "small.bvh").write_bytes(b"B" * (8 << 20))
    dest = tmp_path / "dest"
    dest.mkdir()
    # (Each its own manifest: planned at once, they would both take the same free name, and
    # the second to place it fails cleanly, taking its files back.)
    plans = [plan_export(str(lib), _rows([n]), str(dest), "q.bvh", 0.5, 4, manifest_name=f"{n}.json")
             for n in ("big.bvh", "small.bvh")]
    errors = []

    def go(p):
        try:
            run_export(p)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=go, args=(p,)) for p in plans]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert (dest / "big.bvh").read_bytes() == b"A" * (8 << 20)
    assert (dest / "small.bvh").read_bytes() == b"B" * (8 << 20)


def test_the_amcs_already_in_the_destination_keep_their_skeletons(amc_library, tmp_path):
    """An AMC there that used the folder's only ASF lost it once an export added another
    (the library's own take1.amc, exported into its own folder, among them)."""
    dest = tmp_path / "dest"
    dest.mkdir()
    for n in ("skel.asf", "take1.amc"):
        (dest / n).write_bytes((amc_library / "x" / n).read_bytes())
    # A user's AMC named for CMU's s01.asf: a copy of another skeleton under that name would be its.
    (dest / "s01_77.amc").write_bytes((amc_library / "x" / "take2.amc").read_bytes())
    (dest / "s01_77.asf").write_bytes((amc_library / "x" / "skel.asf").read_bytes())
    plan = _export(amc_library, ["s01/s01_01.amc", "x/take2.amc"], dest)
    _same_motion(dest / "take1.amc", amc_library / "x/take1.amc")       # still with skel.asf
    _same_motion(dest / "s01_77.amc", amc_library / "x/take2.amc")      # still with s01_77.asf
    for it in plan.items:
        if "skeleton_of" not in it.scores:
            _same_motion(dest / it.name, amc_library / it.scores["path"])
    # Into the library's own folder: its clips all still open.
    _export(amc_library, ["s01/s01_02.amc"], amc_library / "x")
    for n in ("take1.amc", "take2.amc"):
        load_clip(amc_library / "x" / n)


def _skeleton(p):
    from mocapsearch.core.errors import MocapSearchError
    from mocapsearch.core.loading import find_asf_for

    try:
        return os.path.basename(find_asf_for(str(p)))
    except MocapSearchError:
        return None


def test_a_new_skeleton_is_not_named_after_an_amc_there(amc_library, tmp_path):
    """take1.asf would be take1_9.amc's skeleton by the CMU rule (take1_9 -> take1.asf)."""
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(amc_library / "s02/s02.asf", dest / "other.asf")
    shutil.copy(amc_library / "s02/s02_14.amc", dest / "take1_9.amc")
    plan = _export(amc_library, ["x/take1.amc"], dest)
    assert "take1.asf" not in [it.name for it in plan.items]
    _same_motion(dest / "take1_9.amc", amc_library / "s02/s02_14.amc")
    _same_motion(dest / plan.items[0].name, amc_library / "x/take1.amc")


@pytest.mark.skipif(os.path.normcase("A") == "a", reason="needs a case-sensitive file system")
def test_trials_differing_in_case_each_find_their_skeleton(amc_library, tmp_path):
    """S01_03.amc finds S01.asf on Linux, never the s01.asf this export copies for s01_01.amc."""
    if (amc_library / "s01" / "S01.ASF").exists() or os.path.exists(str(tmp_path / "A").lower()):
        pytest.skip("this disk folds case")
    shutil.copy(amc_library / "s01/s01_02.amc", amc_library / "s01/S01_03.amc")
    dest = tmp_path / "dest"
    plan = _export(amc_library, ["s01/s01_01.amc", "s01/S01_03.amc", "x/take1.amc"], dest)
    for it in plan.items:
        if "skeleton_of" not in it.scores:
            _same_motion(dest / it.name, amc_library / it.scores["path"])


def test_a_failed_export_takes_back_every_folder_it_made(tmp_path):
    """A name too long for the disk at the deepest folder: out/ and out/new/ were left."""
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "a.bvh").write_text("clip")
    dest = tmp_path / "out" / "new" / ("x" * 300)
    with pytest.raises(ExportError, match="nothing was left behind"):
        run_export(plan_export(str(lib), _rows(["a.bvh"]), str(dest), "q.bvh", 0.5, 4))
    assert not (tmp_path / "out").exists()


def _many_takes(amc_library, folder, n):
    """A folder of two skeletons, s02.asf with s02_14.amc, and skel.asf (named after none) with
    ``n`` takes take0.amc...: the takes read skel.asf as the only skeleton no AMC is named after."""
    folder.mkdir(parents=True)
    shutil.copy(amc_library / "x/skel.asf", folder / "skel.asf")
    shutil.copy(amc_library / "s02/s02.asf", folder / "s02.asf")
    shutil.copy(amc_library / "s02/s02_14.amc", folder / "s02_14.amc")
    for k in range(n):
        shutil.copy(amc_library / "x/take1.amc", folder / f"take{k}.amc")
    return folder


def test_the_only_unclaimed_skeleton_rule_reads_one_listing(amc_library, tmp_path, monkeypatch):
    """With several ASFs, each AMC of the folder was looked up on disk for every lookup: a
    folder of 1,000 AMCs took 20 s to scan. The rule's answer is the same from the listing."""
    from mocapsearch.core import loading

    folder = _many_takes(amc_library, tmp_path / "many", 300)
    calls = []
    real = os.path.isfile
    monkeypatch.setattr(loading.os.path, "isfile", lambda p: calls.append(p) or real(p))
    assert _skeleton(folder / "take7.amc") == "skel.asf"
    assert len(calls) <= 8  # (its own name's lookups; none per other AMC)
    assert _skeleton(folder / "s02_14.amc") == "s02.asf"


def test_a_scan_lists_a_folder_of_amcs_once_and_keeps_their_skeletons(amc_library, tmp_path, monkeypatch):
    """Each AMC's lookup listed the folder again: 1,001 AMCs with 2 ASFs took 3.6 s to scan."""
    from mocapsearch.core import index as index_module
    from mocapsearch.core.loading import find_asf_for

    folder = _many_takes(amc_library, tmp_path / "mine" / "many", 200)
    listed = []
    real = os.scandir
    monkeypatch.setattr(os, "scandir", lambda p=".": listed.append(p) or real(p))
    entries, problems = index_module.scan_library(str(tmp_path / "mine"))
    monkeypatch.undo()
    assert not problems and len(entries) == 201
    assert len(listed) == 2  # (os.walk's own, of mine/ and many/)
    for e in entries:
        assert e.asf == find_asf_for(str(tmp_path / "mine" / e.relpath))
    assert {os.path.basename(e.asf) for e in entries} == {"skel.asf", "s02.asf"}


def test_an_amc_there_that_loses_its_skeleton_is_said_with_the_way_to_keep_it(amc_library, tmp_path):
    """walk.amc read 07.asf as the folder's only skeleton (07_01.amc is named after it): with
    another skeleton beside it, it finds none. The export cannot avoid that; it says so."""
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(amc_library / "s01/s01.asf", dest / "07.asf")
    shutil.copy(amc_library / "s01/s01_01.amc", dest / "07_01.amc")
    shutil.copy(amc_library / "s01/s01_02.amc", dest / "walk.amc")
    assert _skeleton(dest / "walk.amc") == "07.asf"
    plan = _export(amc_library, ["s02/s02_14.amc"], dest)
    assert _skeleton(dest / "walk.amc") is None
    msg = export_summary(plan)
    assert "note: walk.amc, already in that folder, no longer finds its skeleton 07.asf: an AMC not named" in msg
    assert msg.endswith("a copy of 07.asf under its name (walk.asf) makes it readable again")
    shutil.copy(dest / "07.asf", dest / "walk.asf")  # the advice works
    _same_motion(dest / "walk.amc", amc_library / "s01/s01_02.amc")
    assert _skeleton(dest / "07_01.amc") == "07.asf"
    _same_motion(dest / "s02_14.amc", amc_library / "s02/s02_14.amc")


def test_an_amc_there_with_no_skeleton_that_gets_one_is_said(amc_library, tmp_path):
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(amc_library / "s01/s01_01.amc", dest / "orphan.amc")
    plan = _export(amc_library, ["s02/s02_14.amc"], dest)
    assert _skeleton(dest / "orphan.amc") == "s02.asf"
    assert plan.notes == ["orphan.amc, already in that folder with no skeleton, now opens with s02.asf, which "
                          "may not be its own"]
    # An export into a folder whose AMCs keep their skeletons says nothing of them.
    assert not _export(amc_library, ["s01/s01_01.amc"], tmp_path / "fresh").notes


def test_exporting_a_subject_again_copies_no_second_skeleton(amc_library, tmp_path):
    """Each export of a trial of s01 into the same folder added a copy of s01.asf under the
    trial's name (s01_02.asf, s01_01 (2).asf)."""
    dest = tmp_path / "dest"
    for paths in (["s01/s01_01.amc"], ["s01/s01_02.amc"], ["s01/s01_01.amc", "x/take1.amc"], ["x/take2.amc"]):
        _export(amc_library, paths, dest)
    asfs = sorted(n for n in os.listdir(dest) if n.endswith(".asf"))
    assert asfs == ["s01.asf", "take1.asf", "take2.asf"]
    for n, src in (("s01_01.amc", "s01/s01_01.amc"), ("s01_02.amc", "s01/s01_02.amc"),
                   ("s01_01 (2).amc", "s01/s01_01.amc"), ("take1.amc", "x/take1.amc"), ("take2.amc", "x/take2.amc")):
        _same_motion(dest / n, amc_library / src)
    # Another skeleton under the name a trial is read by is never taken for the same.
    (dest / "s01.asf").write_bytes((amc_library / "x" / "skel.asf").read_bytes())
    plan = _export(amc_library, ["s01/s01_02.amc"], dest)
    assert [it.name for it in plan.items] == ["s01_02 (2).amc", "s01_02 (2).asf"]
    _same_motion(dest / "s01_02 (2).amc", amc_library / "s01/s01_02.amc")


def test_a_skeleton_there_is_not_reused_when_that_takes_it_from_an_amc_there(amc_library, tmp_path):
    """walk.amc reads a.asf, the one skeleton no AMC there is named after. a_3.amc, whose
    skeleton has a.asf's bytes, would be named after it and claim it: it gets its own."""
    lib = amc_library
    write_asf_amc(_bvh(3), lib / "x" / "a.asf", lib / "x" / "a_3.amc")
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(lib / "x" / "a.asf", dest / "a.asf")
    shutil.copy(lib / "s02" / "s02.asf", dest / "b.asf")
    shutil.copy(lib / "s02" / "s02_14.amc", dest / "b.amc")
    shutil.copy(lib / "x" / "a_3.amc", dest / "walk.amc")
    assert _skeleton(dest / "walk.amc") == "a.asf"
    plan = _export(lib, ["x/a_3.amc"], dest)
    assert [it.name for it in plan.items] == ["a_3.amc", "a_3.asf"] and not plan.notes
    assert _skeleton(dest / "walk.amc") == "a.asf"
    _same_motion(dest / "a_3.amc", lib / "x/a_3.amc")


def test_an_amc_whose_skeleton_is_gone_is_copied_alone_and_said(amc_library, tmp_path):
    (amc_library / "s02" / "s02.asf").unlink()  # (gone since the library was indexed)
    plan = _export(amc_library, ["s02/s02_14.amc"], tmp_path / "dest")
    assert [it.name for it in plan.items] == ["s02_14.amc"]
    assert plan.notes == ["s02_14.amc is copied without its skeleton (it is no longer found in the library); "
                          "it does not open there"]


def test_an_amc_copied_alone_that_opens_with_a_skeleton_there_is_said_so(amc_library, tmp_path):
    """orphan.amc could not open (two skeletons beside it, no AMC named after either); a_9.amc,
    copied alone, is named after a.asf and claims it: orphan.amc opens with c.asf, which was
    there already (the note said 'one this export copies')."""
    lib = amc_library
    (lib / "y").mkdir()
    write_asf_amc(_bvh(3), lib / "y" / "a.asf", lib / "y" / "a_9.amc")
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(lib / "y" / "a.asf", dest / "a.asf")
    shutil.copy(lib / "s02" / "s02.asf", dest / "c.asf")
    shutil.copy(lib / "x" / "take1.amc", dest / "orphan.amc")
    (lib / "y" / "a.asf").unlink()  # (gone from the library since it was indexed)
    assert _skeleton(dest / "orphan.amc") is None
    plan = _export(lib, ["y/a_9.amc"], dest)
    assert _skeleton(dest / "orphan.amc") == "c.asf"
    assert plan.notes == [
        "orphan.amc, already in that folder with no skeleton, now opens with c.asf, which may not be its own",
        "a_9.amc is copied without its skeleton (it is no longer found in the library); there it opens with "
        "a.asf, a skeleton that was there already and may not be its own"]


def test_an_export_into_the_librarys_folder_copies_no_skeleton_its_takes_share(amc_library, tmp_path):
    """walk.amc and run.amc read 07.asf as their folder's only skeleton (07_01.amc is named
    after it). Exported into that folder, walk (2).amc came with walk (2).asf, a copy of 07.asf,
    and walk.amc and run.amc no longer opened: with no skeleton added, all of them do."""
    folder = tmp_path / "lib" / "07"
    folder.mkdir(parents=True)
    shutil.copy(amc_library / "s01/s01.asf", folder / "07.asf")
    for n, src in (("07_01.amc", "s01_01.amc"), ("walk.amc", "s01_02.amc"), ("run.amc", "s01_01.amc")):
        shutil.copy(amc_library / "s01" / src, folder / n)
    plan = _export(tmp_path / "lib", ["07/walk.amc"], folder)
    assert [it.name for it in plan.items] == ["walk (2).amc"] and not plan.notes
    for n in ("walk.amc", "run.amc", "walk (2).amc", "07_01.amc"):
        assert _skeleton(folder / n) == "07.asf"
    _same_motion(folder / "walk (2).amc", amc_library / "s01/s01_02.amc")
    # Elsewhere too: a take of the same skeleton as the only one there adds none.
    dest = tmp_path / "dest"
    dest.mkdir()
    for n in ("07.asf", "07_01.amc", "walk.amc"):
        shutil.copy(folder / n, dest / n)
    plan = _export(tmp_path / "lib", ["07/run.amc"], dest)
    assert [it.name for it in plan.items] == ["run.amc"] and not plan.notes
    assert _skeleton(dest / "walk.amc") == "07.asf" and _skeleton(dest / "run.amc") == "07.asf"
    # But not when the export adds another skeleton anyway, which would leave run.amc without its.
    dest2 = tmp_path / "dest2"
    dest2.mkdir()
    for n in ("07.asf", "07_01.amc", "walk.amc"):
        shutil.copy(folder / n, dest2 / n)
    plan = _export(tmp_path / "lib", ["07/run.amc", "s02/s02_14.amc"], dest2)
    assert [it.name for it in plan.items] == ["run.amc", "run.asf", "s02_14.amc", "s02.asf"]
    _same_motion(dest2 / "run.amc", amc_library / "s01/s01_01.amc")
    _same_motion(dest2 / "s02_14.amc", amc_library / "s02/s02_14.amc")
    assert len(plan.notes) == 1 and plan.notes[0].startswith("walk.amc, already in that folder, no longer finds")


def test_several_amcs_that_lose_their_skeleton_are_listed_in_order_with_a_copy_for_each(amc_library, tmp_path):
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(amc_library / "s01/s01.asf", dest / "07.asf")
    shutil.copy(amc_library / "s01/s01_01.amc", dest / "07_01.amc")
    for n in ("walk.amc", "jog.amc", "run.amc", "skip.amc", "hop.amc"):
        shutil.copy(amc_library / "s01/s01_02.amc", dest / n)
    plan = _export(amc_library, ["s02/s02_14.amc"], dest)
    assert plan.notes == [
        "hop.amc, jog.amc, run.amc and 2 more, already in that folder, no longer find their skeleton 07.asf: "
        "an AMC not named after a skeleton reads the folder's only one, or its only one that no AMC is named "
        "after, and now there is none such; a copy of 07.asf under each one’s name (hop.asf, jog.asf, "
        "run.asf and 2 more) makes them readable again"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_pipe_named_like_a_skeleton_does_not_stop_the_plan(amc_library, tmp_path):
    """The plan opened s01.asf to compare it, and a named pipe blocks an open for ever."""
    import threading

    dest = tmp_path / "dest"
    dest.mkdir()
    os.mkfifo(dest / "s01.asf")
    got = []
    th = threading.Thread(target=lambda: got.append(
        plan_export(str(amc_library), _rows(["s01/s01_01.amc"]), str(dest), "q.bvh", 0.5, 4)), daemon=True)
    th.start()
    th.join(10)
    assert got, "the plan did not return"
    assert [it.name for it in got[0].items] == ["s01_01.amc", "s01_01.asf"]


def test_a_plan_lists_each_library_folder_once(amc_library, tmp_path, monkeypatch):
    """Each AMC of a folder whose skeleton is named after none of them listed the folder
    again: 10,000 such clips took 80 s to plan."""
    from mocapsearch.core import loading

    for k in range(3, 200):
        shutil.copy(amc_library / "x/take1.amc", amc_library / "x" / f"take{k}.amc")
    calls = []
    real = loading.os.scandir
    monkeypatch.setattr(loading.os, "scandir", lambda p=".": calls.append(p) or real(p))
    paths = [f"x/take{k}.amc" for k in range(3, 200)]
    plan = plan_export(str(amc_library), _rows(paths), str(tmp_path / "dest"), "q.bvh", 0.5, 4)
    assert len([c for c in calls if os.path.basename(str(c)) == "x"]) == 1
    assert len(plan.items) == 2 * len(paths)
