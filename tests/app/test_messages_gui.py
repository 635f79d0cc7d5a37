"""The window's message bar says what happened, once: an export's summary is replaced by the
next query's answer, a drop of many files says which one was opened, and a damaged index
made anew says so as the command line does."""

from __future__ import annotations

from .test_window import WAIT, choose_method, open_library, run_query


def test_an_exports_message_goes_with_the_results_it_was_about(qtbot, make_window, demo_lib, tmp_path):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "jump_fast-small.bvh")
    w.select_results([0, 1])
    w.export_selected(str(tmp_path / "out"))
    assert w.message_bar.isVisible() and w.message_bar.label.text().startswith("Exported 2 clip(s)")
    run_query(qtbot, w, demo_lib / "walk_fast-small.bvh")
    assert not w.message_bar.isVisible()
    # Nor does it outlive a change of method (another ranking of the query).
    w.select_results([0])
    w.export_selected(str(tmp_path / "out2"))
    assert w.message_bar.isVisible()
    choose_method(qtbot, w, "paper")
    qtbot.waitUntil(lambda: not w.message_bar.isVisible(), timeout=WAIT)


def test_a_drop_of_several_files_says_which_one_opens(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    first, second = demo_lib / "jump_fast-small.bvh", demo_lib / "walk_fast-small.bvh"
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.open_paths([str(first), str(second)])
    assert w.session.query.path == str(first)
    assert w.message_bar.isVisible()
    assert w.message_bar.label.text() == ("2 files or folders were dropped; MocapSearch opens one at a time: "
                                          "jump_fast-small.bvh.")


def test_an_index_made_anew_says_why(qtbot, make_window, demo_lib):
    w = make_window()
    open_library(qtbot, w, demo_lib)
    index = demo_lib / ".mocapsearch" / "index.h5"
    data = index.read_bytes()
    index.write_bytes(data[: len(data) // 2])  # cut short
    open_library(qtbot, w, demo_lib)
    assert w.message_bar.isVisible()
    assert w.message_bar.label.text().startswith("The index was made anew: the old index is damaged")
    assert len(w.session.library) == 44


def test_a_big_export_copies_on_a_worker_with_progress_and_can_be_cancelled(qtbot, make_window, demo_lib,
                                                                           tmp_path, monkeypatch):
    """24,639 files took 12.5 s with the window frozen, and no way to stop it."""
    import os
    import shutil
    import time

    w = make_window()
    w.export_on_worker_above = 2
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "jump_fast-small.bvh")
    w.select_results(list(range(6)))
    dest = tmp_path / "big"
    with qtbot.waitSignal(w.exported, timeout=WAIT) as sig:
        assert w.export_selected(str(dest)) == []  # (it runs on)
    assert len(sig.args[0]) == 7 and all(os.path.isfile(p) for p in sig.args[0])
    assert w.message_bar.label.text().startswith("Exported 6 clip(s)") and not w.progress_bar.isVisible()
    # Slowed down, it shows its progress, and Cancel takes back what it had copied.
    real = shutil.copyfile

    def slow(src, dst, **kw):
        time.sleep(0.3)
        return real(src, dst, **kw)

    monkeypatch.setattr(shutil, "copyfile", slow)
    dest2 = tmp_path / "cancelled"
    w.export_selected(str(dest2))
    assert w.progress_bar.isVisible() and w.cancel_button.isVisible()
    assert w.message_bar.label.text().startswith("Exporting 6 files to")  # (not the last export's summary)
    qtbot.waitUntil(lambda: w.progress_bar.value() >= 1, timeout=WAIT)
    # One at a time: a second export while it runs is refused (it would plan the names the
    # first is taking), and the first goes on.
    assert w.export_selected(str(dest2)) == [] and "An export is running" in w.message_bar.label.text()
    assert "export" in w._workers
    w.cancel_button.click()
    qtbot.waitUntil(lambda: "export" not in w._workers, timeout=WAIT)
    assert w.message_bar.label.text() == f"{dest2}: export cancelled; nothing was left behind"
    assert not dest2.exists() and not w.progress_bar.isVisible()  # (the folder it made goes too)
    assert w.status_label.text() == "The export was cancelled"


def test_an_export_that_changes_an_amc_there_says_so(qtbot, make_window, demo_lib, tmp_path):
    """walk.amc in the destination read 07.asf as the folder's only skeleton; an exported
    AMC's skeleton beside it takes that away: the message says so, in the information colour."""
    import shutil

    from mocapsearch.core.asf import write_asf_amc
    from mocapsearch.core.bvh import read_bvh

    lib = tmp_path / "lib"
    lib.mkdir()
    clips = sorted(demo_lib.glob("*.bvh"))
    for i, src in enumerate(clips[:4]):
        write_asf_amc(read_bvh(src), lib / f"s{i:02d}.asf", lib / f"s{i:02d}_01.amc")
    dest = tmp_path / "dest"
    dest.mkdir()
    shutil.copy(lib / "s00.asf", dest / "07.asf")
    shutil.copy(lib / "s00_01.amc", dest / "07_01.amc")
    shutil.copy(lib / "s00_01.amc", dest / "walk.amc")
    w = make_window()
    open_library(qtbot, w, lib)
    run_query(qtbot, w, lib / "s01_01.amc")
    w.select_results([0])
    w.export_selected(str(dest))
    text = w.message_bar.label.text()
    assert text.startswith("Exported 1 clip(s), 1 skeleton file(s)")
    assert "note: walk.amc, already in that folder, no longer finds its skeleton 07.asf" in text
    assert w.message_bar.level == "info"
