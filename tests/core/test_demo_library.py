"""The bundled demo library (resources/demo), made by tools/make_demo_library.py.

- the committed files are exactly what the generator writes (deterministic and current);
- every clip reads, has the expected skeleton, 30 fps, 2-4 s, and its roles map by name;
- for each action, forward kinematics shows the property that defines it; and each of
  those checks fails on the clips of every other action, so none of them is vacuous.
"""

from __future__ import annotations

import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.features import compute_features
from mocapsearch.core.labels import label_from_name
from mocapsearch.core.roles import map_roles

from ..conftest import DEMO, REPO

TOOL = REPO / "tools" / "make_demo_library.py"

ACTIONS = (
    "wave-right-hand", "wave-left-hand", "wave-both-hands",
    "raise-up-right-hand", "raise-up-left-hand", "raise-up-both-hands",
    "walk", "run", "jump", "kick", "bow",
)
VARIATIONS = ("slow-small", "slow-large", "fast-small", "fast-large")
NAMES = [f"{a}_{v}" for a in ACTIONS for v in VARIATIONS]

JOINTS = ["Hips",
          "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
          "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
          "Spine", "Spine1", "Neck", "Head",
          "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
ANKLE_REST = 6.0  # ankle height above the floor standing (cm)


# --------------------------------------------------------------------------- helpers

@lru_cache(maxsize=None)
def load(name: str):
    return read_bvh(DEMO / f"{name}.bvh")


@lru_cache(maxsize=None)
def fk(name: str) -> dict[str, np.ndarray]:
    """World positions (F, 3) by joint name."""
    clip = load(name)
    pos = clip.positions()
    return {n: pos[:, j] for j, n in enumerate(clip.skeleton.names)}


def swings(x: np.ndarray, h: float) -> int:
    """Number of direction reversals of ``x`` that each travel at least ``h``
    (a hysteresis count, blind to jitter smaller than ``h``)."""
    count = 0
    lo = hi = x[0]
    direction = 0
    for v in x[1:]:
        hi, lo = max(hi, v), min(lo, v)
        if direction >= 0 and v <= hi - h:
            count += direction > 0
            direction, lo = -1, v
        elif direction <= 0 and v >= lo + h:
            count += direction < 0
            direction, hi = 1, v
    return count


def arm_length(name: str, side: str) -> float:
    sk = load(name).skeleton
    return float(sum(np.linalg.norm(sk.offsets[sk.index(side + j)]) for j in ("ForeArm", "Hand")))


def stationary(P, tol=10.0) -> bool:
    hips = P["Hips"][:, [0, 2]]
    return bool(np.ptp(hips, axis=0).max() < tol)


def hand_above_shoulder(P, side):
    return P[side + "Hand"][:, 1] > P[side + "Arm"][:, 1]


def waves(P, side) -> bool:
    """The hand is above its shoulder most of the time and swings sideways there."""
    up = hand_above_shoulder(P, side)
    lateral = (P[side + "Hand"] - P[side + "Arm"])[up, 0]
    return bool(up.mean() > 0.55 and lateral.size > 10 and swings(lateral, 4.0) >= 3)


def raises(P, name, side) -> bool:
    """The straight arm goes up above the head, without waving, and comes down."""
    d = P[side + "Hand"] - P[side + "Arm"]
    straight = np.linalg.norm(d, axis=1) > 0.9 * arm_length(name, side)
    high = P[side + "Hand"][:, 1] - P["Head"][:, 1] > 10.0
    up = hand_above_shoulder(P, side)
    lateral = d[up, 0]
    return bool(np.any(straight & high) and swings(lateral, 4.0) <= 1 and not up[-1])


def stays_down(P, side) -> bool:
    return not np.any(hand_above_shoulder(P, side))


def on_floor(P, side, tol=3.0) -> bool:
    return bool(P[side + "Foot"][:, 1].max() < ANKLE_REST + tol)


def forward_speed(name, P) -> tuple[float, float]:
    dz = float(P["Hips"][-1, 2] - P["Hips"][0, 2])
    return dz, dz / 100.0 / load(name).duration


def clearance(P, side):
    return np.minimum(P[side + "Foot"][:, 1] - ANKLE_REST, P[side + "ToeBase"][:, 1])


def feet_alternate(P) -> bool:
    height = P["LeftFoot"][:, 1] - P["RightFoot"][:, 1]
    ahead = P["LeftFoot"][:, 2] - P["RightFoot"][:, 2]
    return swings(height, 5.0) >= 3 and swings(ahead, 10.0) >= 3


def trunk_tilt(P) -> np.ndarray:
    """Forward lean of pelvis->neck from the vertical, degrees (+ = towards +Z)."""
    d = P["Neck"] - P["Hips"]
    return np.degrees(np.arctan2(d[:, 2], d[:, 1]))


def check(label: str, name: str) -> dict[str, bool]:
    """The defining properties of ``label``, evaluated on the clip ``name``."""
    P = fk(name)
    if label.startswith("wave-"):
        sides = {"wave-right-hand": ["Right"], "wave-left-hand": ["Left"],
                 "wave-both-hands": ["Right", "Left"]}[label]
        out = {f"{s} hand waves above its shoulder": waves(P, s) for s in sides}
        for s in ("Right", "Left"):
            if s not in sides:
                out[f"{s} hand stays below its shoulder"] = stays_down(P, s)
        out["in place, feet on the floor"] = stationary(P) and on_floor(P, "Left") and on_floor(P, "Right")
        return out
    if label.startswith("raise-up-"):
        sides = {"raise-up-right-hand": ["Right"], "raise-up-left-hand": ["Left"],
                 "raise-up-both-hands": ["Right", "Left"]}[label]
        out = {f"{s} arm raised straight above the head": raises(P, name, s) for s in sides}
        for s in ("Right", "Left"):
            if s not in sides:
                out[f"{s} hand stays below its shoulder"] = stays_down(P, s)
        out["in place, feet on the floor"] = stationary(P) and on_floor(P, "Left") and on_floor(P, "Right")
        return out
    if label in ("walk", "run"):
        dz, speed = forward_speed(name, P)
        both_off = (clearance(P, "Left") > 2.0) & (clearance(P, "Right") > 2.0)
        bob = np.ptp(P["Hips"][:, 1])
        out = {"moves forward > 1 m" if label == "walk" else "moves forward > 2 m":
               dz > (100.0 if label == "walk" else 200.0),
               "feet alternate in height and in front": feet_alternate(P),
               "pelvis bobs 1-15 cm": bool(1.0 < bob < 15.0)}
        if label == "walk":
            out["walking speed 0.5-2 m/s"] = 0.5 < speed < 2.0
            out["always a foot on the floor"] = not np.any(both_off)
        else:
            out["running speed > 2 m/s"] = speed > 2.0
            out["flight phases (both feet off the floor)"] = int(both_off.sum()) >= 3
        return out
    if label == "jump":
        y = P["Hips"][:, 1]
        peak = int(np.argmax(y))
        both_up = (P["LeftFoot"][:, 1] > ANKLE_REST + 8) & (P["RightFoot"][:, 1] > ANKLE_REST + 8)
        return {
            "pelvis rises > 12 cm": bool(y[peak] - y[0] > 12.0),
            "crouches > 8 cm before": bool(peak > 0 and y[:peak].min() < y[0] - 8.0),
            "both feet off the floor together": int(both_up.sum()) >= 3,
            "feet together": bool(np.abs(P["LeftFoot"][:, 1] - P["RightFoot"][:, 1]).max() < 5.0),
            "in place": stationary(P, 20.0),
        }
    if label == "kick":
        ry = P["RightFoot"][:, 1]
        top = int(np.argmax(ry))
        return {
            "right foot raised > 30 cm": bool(ry[top] > 30.0),
            "forward of the pelvis > 30 cm": bool(P["RightFoot"][top, 2] - P["Hips"][top, 2] > 30.0),
            "left foot stays on the floor": on_floor(P, "Left"),
            "right foot on the floor at start and end": bool(ry[0] < ANKLE_REST + 2 and ry[-1] < ANKLE_REST + 2),
            "in place": stationary(P),
        }
    if label == "bow":
        tilt = trunk_tilt(P)
        return {
            "trunk tilts forward > 20 deg": bool(tilt.max() > 20.0),
            "upright at start and end": bool(abs(tilt[0]) < 8.0 and abs(tilt[-1]) < 10.0),
            "head goes forward > 15 cm and down": bool(
                np.max(P["Head"][:, 2] - P["Head"][0, 2]) > 15.0 and P["Head"][0, 1] - P["Head"][:, 1].min() > 3.0),
            "feet stay on the floor": on_floor(P, "Left") and on_floor(P, "Right"),
            "hands stay below the shoulders": stays_down(P, "Left") and stays_down(P, "Right"),
            "in place": stationary(P, 20.0),
        }
    raise AssertionError(label)


# --------------------------------------------------------------------------- files

def files(folder: Path) -> list[str]:
    """The library's files; hidden entries (the app's index cache, .mocapsearch/) are not."""
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


def test_committed_library_is_what_the_generator_writes(tmp_path):
    out = tmp_path / "demo"
    subprocess.run([sys.executable, str(TOOL), "--out", str(out)], check=True, capture_output=True)
    made = files(out)
    committed = files(DEMO)
    assert made == committed
    stale = [n for n in made if (out / n).read_bytes() != (DEMO / n).read_bytes()]
    assert not stale, f"resources/demo is out of date; rerun tools/make_demo_library.py: {stale}"


def test_the_file_set_and_its_size():
    bvh = sorted(p.stem for p in DEMO.glob("*.bvh"))
    assert bvh == sorted(NAMES)
    assert {label_from_name(n + ".bvh") for n in NAMES} == set(ACTIONS)
    total = sum((DEMO / n).stat().st_size for n in files(DEMO))
    assert total < 2_000_000, f"resources/demo holds {total} bytes"
    readme = (DEMO / "README.md").read_text(encoding="utf-8")
    assert "tools/make_demo_library.py" in readme and "MIT" in readme


@pytest.mark.parametrize("name", NAMES)
def test_every_clip_reads_and_has_the_demo_skeleton(name):
    clip = load(name)
    sk = clip.skeleton
    assert sk.names == JOINTS
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in sk.channels[1:])
    assert sorted(sk.names[p] for p, _ in sk.end_sites) == sorted(
        ["LeftToeBase", "RightToeBase", "Head", "LeftHand", "RightHand"])
    assert clip.frame_time == pytest.approx(1 / 30, rel=1e-6)
    assert 2.0 - 1e-3 <= clip.duration <= 4.0  # the frame time is written to 7 digits
    assert np.isfinite(clip.motion).all()
    # T-pose rest: arms along ±X, legs down, the left on +X, feet pointing +Z.
    off = {n: sk.offsets[j] for j, n in enumerate(sk.names)}
    assert off["LeftForeArm"][0] > 0 and off["RightForeArm"][0] < 0
    assert off["LeftLeg"][1] < 0 and off["LeftToeBase"][2] > 0

    P = fk(name)
    # First frame: arms down, and standing on the floor (a walk or run starts in mid-stride:
    # one foot down, or none in a run's flight; the arms swing, bent in a run).
    lowest = np.minimum(clearance(P, "Left"), clearance(P, "Right"))
    label = name.split("_")[0]
    if label not in ("walk", "run"):
        assert max(clearance(P, "Left")[0], clearance(P, "Right")[0]) < 1.0
    elif label == "walk":
        assert abs(lowest[0]) < 1.0
    for s in ("Left", "Right"):
        assert P[s + "Hand"][0, 1] < P[s + "Arm"][0, 1] - (10.0 if label == "run" else 30.0)
    # Facing +Z, its left on +X.
    assert np.all(P["LeftArm"][:, 0] > P["RightArm"][:, 0])
    assert np.mean(P["LeftToeBase"][:, 2] - P["LeftFoot"][:, 2]) > 5.0
    # Nothing goes through the floor, and the lowest foot is on it (but in flight).
    assert lowest.min() > -1.0
    assert np.median(lowest) < 1.0
    # The method finds every role by name, and the features can be computed.
    roles = map_roles(clip)
    assert set(roles.how.values()) == {"name"}
    assert roles.names["left_upper_arm"] == "LeftArm" and roles.names["right_foot"] == "RightFoot"
    compute_features(clip, roles)


def test_takes_differ():
    """The noise and the variations make every take distinct."""
    rows = {n: load(n).motion for n in NAMES}
    for a in ACTIONS:
        takes = [rows[f"{a}_{v}"] for v in VARIATIONS]
        for i in range(len(takes)):
            for j in range(i + 1, len(takes)):
                k = min(len(takes[i]), len(takes[j]))
                assert np.abs(takes[i][:k, 3:] - takes[j][:k, 3:]).max() > 1.0


# --------------------------------------------------------------------------- motions

@pytest.mark.parametrize("name", NAMES)
def test_each_clip_shows_its_action(name):
    label = name.split("_")[0]
    result = check(label, name)
    failed = [k for k, ok in result.items() if not ok]
    assert not failed, f"{name}: {failed}"


@pytest.mark.parametrize("label", ACTIONS)
def test_each_check_rejects_the_other_actions(label):
    """A check that also passed on other actions would not show that the motion is right."""
    passing = [n for n in NAMES if n.split("_")[0] != label and all(check(label, n).values())]
    assert not passing


def test_amplitude_and_speed_variations_show():
    """Large takes move more than small ones; fast takes are shorter or quicker."""
    def reach(name):  # how far the hand / foot / pelvis / trunk goes
        P = fk(name)
        label = name.split("_")[0]
        if label.startswith("wave"):
            side = "Left" if "left" in label else "Right"
            up = hand_above_shoulder(P, side)
            return np.ptp((P[side + "Hand"] - P[side + "Arm"])[up][10:, 0])
        if label.startswith("raise"):
            side = "Left" if "left" in label else "Right"
            return P[side + "Hand"][:, 1].max()
        if label in ("walk", "run"):
            return np.ptp(P["LeftFoot"][:, 2] - P["RightFoot"][:, 2])
        if label == "jump":
            return P["Hips"][:, 1].max()
        if label == "kick":
            return P["RightFoot"][:, 1].max()
        return trunk_tilt(P).max()

    for a in ACTIONS:
        for speed in ("slow", "fast"):
            assert reach(f"{a}_{speed}-large") > reach(f"{a}_{speed}-small"), (a, speed)
        for size in ("small", "large"):
            assert load(f"{a}_fast-{size}").duration < load(f"{a}_slow-{size}").duration, (a, size)
