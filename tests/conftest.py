"""Shared fixtures: where the shared data lives, and small libraries built from it."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# The checkout sits beside ../shared (in CI too: a copy of shared/ beside the clone).
SHARED = Path(os.environ.get("MOCAPSEARCH_SHARED", REPO.parent / "shared"))
SPEC = SHARED / "spec"
DATA = SHARED / "data"
BN2 = DATA / "bandai-namco-2"
BN1 = DATA / "bandai-namco-1"
DEMO = REPO / "resources" / "demo"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data not found at {path} (set MOCAPSEARCH_SHARED)")
    return path


@pytest.fixture(scope="session")
def vectors():
    return json.loads((need(SPEC) / "vectors.json").read_text())


def copy_bandai_subset(dest: Path, names: list[str]) -> Path:
    """A small library in the Bandai-Namco layout (cfg/ + data/ with sidecars)."""
    src = need(BN2)
    (dest / "data").mkdir(parents=True, exist_ok=True)
    shutil.copytree(src / "cfg", dest / "cfg", dirs_exist_ok=True)
    for n in names:
        for ext in (".bvh", ".json"):
            shutil.copy2(src / "data" / (n + ext), dest / "data" / (n + ext))
    return dest


@pytest.fixture
def small_library(tmp_path):
    names = [f"dataset-2_{a}_{s}_{t}" for a in ("wave-right-hand", "walk") for s in ("normal", "elderly")
             for t in ("001",)]
    # take numbers differ per group: pick what exists
    src = need(BN2) / "data"
    chosen = []
    for a in ("wave-right-hand", "walk", "raise-up-both-hands"):
        for s in ("normal", "elderly"):
            found = sorted(src.glob(f"dataset-2_{a}_{s}_*.bvh"))[:2]
            chosen += [p.stem for p in found]
    del names
    return copy_bandai_subset(tmp_path / "lib", chosen)


def write_long_take(path: Path, names: list[str]):
    """One BVH at ``path`` joining the bandai-namco-2 clips ``names`` (file stems) one after
    the other (:func:`mocapsearch.core.subsequence.join_clips`). Returns the ``[start, stop)``
    frames of each clip in it, (len(names), 2)."""
    from mocapsearch.core.bvh import write_bvh
    from mocapsearch.core.loading import load_clip
    from mocapsearch.core.subsequence import join_clips

    src = need(BN2) / "data"
    take, segments = join_clips([load_clip(src / f"{n}.bvh") for n in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bvh(path, take)
    return segments


#: Long takes of four actions each (about 20 s), for the sub-sequence tests.
TAKE_A = ["dataset-2_walk_normal_001", "dataset-2_wave-left-hand_normal_001",
          "dataset-2_run_normal_001", "dataset-2_raise-up-both-hands_normal_001"]
TAKE_B = ["dataset-2_wave-right-hand_active_001", "dataset-2_walk-turn-left_active_001",
          "dataset-2_raise-up-right-hand_active_001", "dataset-2_wave-both-hands_active_001"]
