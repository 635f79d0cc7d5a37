"""Clips of one name in different folders are told apart wherever the window names a clip:
the results list, the query line and the player's labels (a new user read rank 1
"walk_fast-large.bvh" at Sim 1.000 as the query itself: it was sub/walk_fast-large.bvh)."""

from __future__ import annotations

import shutil

from .test_window import WAIT, open_library, run_query


def test_same_names_in_two_folders_read_apart(qtbot, make_window, demo_lib):
    sub = demo_lib / "sub"
    sub.mkdir()
    for name in ("walk_fast-large.bvh", "walk_fast-small.bvh"):
        shutil.copy(demo_lib / name, sub / name)
    w = make_window()
    lib = open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, demo_lib / "walk_fast-large.bvh")
    model = w.results_model
    names = [model.clip_name(r) for r in w.session.rows]
    # The copy in sub/ is the best match (equal to the query); the query's own file is left out.
    assert names[0] == "sub/walk_fast-large.bvh"
    assert "walk_fast-small.bvh" in names and "sub/walk_fast-small.bvh" in names
    shown = [model.index(k, 1).data() for k in range(model.rowCount())]
    assert shown[0] == "sub/walk_fast-large"  # (the ".bvh" every name has is left out)
    # Every other clip keeps its bare name.
    assert all("/" not in n for n in names if not n.startswith("sub/"))
    assert lib.short_names[lib.row_of("walk_fast-large.bvh")] == "walk_fast-large.bvh"
    # Find similar with the copy: the query line names its folder, and so do the player's labels.
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.find_similar(lib.row_of("sub/walk_fast-large.bvh"))
    assert "<b>sub/walk_fast-large.bvh</b>" in w.query_label.text() and "outside" not in w.query_label.text()
    rows = [r for r in w.session.rows if r.path.startswith("walk_fast-") or r.path.startswith("sub/")][:2]
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        w._play(rows)
    labels = [c.name for c in w.player.canvas.clips]
    assert labels[0] == "sub/walk_fast-large.bvh"
    assert {model.clip_name(r) for r in rows} <= set(labels[1:])


def test_a_query_from_outside_says_so(qtbot, make_window, demo_lib, tmp_path):
    """An outside walk.bvh beside a library's walk.bvh: the query line read the same name."""
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(demo_lib / "walk_fast-large.bvh", outside / "walk_fast-large.bvh")
    w = make_window()
    open_library(qtbot, w, demo_lib)
    run_query(qtbot, w, outside / "walk_fast-large.bvh")
    assert f"outside the library, in {outside}" in w.query_label.text()
    # The library's own copy is not left out: it ranks first, equal to the query.
    assert w.session.rows[0].path == "walk_fast-large.bvh"
