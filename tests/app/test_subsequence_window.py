"""The window with a library that holds a long take: the results name the matched stretch, and
playing such a result opens the player at the start of that stretch."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt

from mocapsearch.core.features import compute_features
from mocapsearch.core.loading import load_clip
from mocapsearch.core.playback import display_clip

from ..conftest import BN2, TAKE_A, need, write_long_take

pytestmark = pytest.mark.realdata

WAIT = 30_000


@pytest.fixture
def take_library(tmp_path):
    root = tmp_path / "lib"
    write_long_take(root / "take_a.bvh", TAKE_A)
    for n in ("dataset-2_walk_normal_006", "dataset-2_wave-left-hand_normal_007", "dataset-2_run_active_001"):
        shutil.copy2(need(BN2) / "data" / f"{n}.bvh", root / f"{n}.bvh")
    return root


def test_a_window_match_shows_its_range_and_plays_from_its_start(qtbot, make_window, take_library):
    w = make_window()
    with qtbot.waitSignal(w.library_loaded, timeout=WAIT):
        w.open_library(str(take_library))
    lib = w.session.library
    assert len(lib.windows) > 0
    with qtbot.waitSignal(w.ranking_shown, timeout=WAIT):
        w.open_query(str(need(BN2) / "data" / "dataset-2_run_normal_011.bvh"))
    rows = w.results_model.rows
    k = next(i for i, r in enumerate(rows) if r.path == "take_a.bvh")
    r = rows[k]
    assert r.start is not None
    text = w.results_model.index(k, 1).data()
    m = re.fullmatch(r"take_a  (\d+\.\d)–(\d+\.\d) s", text)  # (".bvh", which every name has, left out)
    assert m and (m.group(1), m.group(2)) == (f"{r.start:.1f}", f"{r.end:.1f}")
    assert "playing it starts there" in w.results_model.index(k, 1).data(Qt.ToolTipRole)
    others = [w.results_model.index(i, 1).data() for i, x in enumerate(rows) if x.path != "take_a.bvh"]
    assert others and all("–" not in t for t in others)  # whole clips: no range

    view = w.results_view
    rect = view.visualRect(w.results_model.index(k, 1))
    qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=rect.center())
    with qtbot.waitSignal(w.players_loaded, timeout=WAIT):
        qtbot.mouseDClick(view.viewport(), Qt.LeftButton, pos=rect.center())
    pb = w.player.playback
    qtbot.waitUntil(lambda: pb.playing, timeout=5000)
    played = pb.clips[1]
    a, z = lib.window_frames(r.window)
    assert (played.first_frame, played.n_frames) == (a, z - a)
    assert round(a * lib.table["frame_time"][r.row], 1) == float(m.group(1))
    # Its first frame is the take's frame at the start of the range (placed as a clip of its own).
    take = load_clip(take_library / "take_a.bvh")
    want = display_clip(take, compute_features(take), "take_a.bvh", (a, z))
    np.testing.assert_allclose(played.positions, want.positions, atol=1e-5)
    whole = display_clip(take, compute_features(take), "take_a.bvh")
    assert not np.allclose(played.positions[0], whole.positions[0], atol=1e-3)  # not the take's own start
    # It loops over the range: past the end of the timeline, it is back at the range's start.
    pb.pause()
    pb.seek(pb.duration)
    assert pb.frame_of(1) == played.n_frames - 1  # the last frame of the range, not of the take
    pb.play()
    pb.advance(0.05)
    assert pb.frame_of(1) <= 3
    # "Why this result" explains the window that matched.
    e = w.explain_panel.explanation
    assert e is not None and e.sim == pytest.approx(r.sim, abs=1e-9)
