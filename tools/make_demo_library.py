#!/usr/bin/env python
"""Generate the bundled demo library of motion clips (``resources/demo/``).

Everything here is synthetic: a skeleton of our own (CMU-style joint names, Y up,
centimetres, T-pose rest, facing +Z with its left on +X) is driven by parametric
joint-angle curves, and each clip is written as BVH at 30 fps. No recorded data is
used. The output is deterministic: the same files, byte for byte, on every run (the
noise of each take comes from a generator seeded by the file name).

Usage::

    python tools/make_demo_library.py [--out DIR]

Conventions of the angle curves (all in degrees). The right side is designed and the
left side is its mirror image (``M R M`` with ``M = diag(-1, 1, 1)``):

- hip ``Rx(-flex) Rz(-abd) Ry(twist)``: flexion swings the leg forward;
- knee ``Rx(knee)``: flexion takes the foot back; ankle ``Rx(-dorsi)``: toes up;
- shoulder ``Ry(hflex) Rx(-flex) Rz(90 - abd) Rx(twist)``: ``abd`` is measured from the
  arm hanging down (0) through horizontal (90) to straight up (180); ``flex`` raises the
  hanging arm forward; ``hflex`` swings an abducted arm forward;
- elbow ``Ry(flex)``: with the arm hanging, the forearm comes forward;
- pelvis ``Ry(yaw) Rx(pitch) Rz(roll)``, spine joints ``Rx(pitch) Rz(roll) Ry(yaw)``:
  positive pitch leans forward.

Every local rotation is converted to the file's ``Zrotation Xrotation Yrotation`` order,
choosing per frame the Euler solution nearest the previous frame so the curves stay
continuous.
"""

from __future__ import annotations

import argparse
import os
import sys
import zlib

import numpy as np

from mocapsearch.core.bvh import write_bvh
from mocapsearch.core.skeleton import Clip, Skeleton, rotation_matrices

FPS = 30
PRECISION = 4
GRAVITY = 981.0  # cm/s²

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")

# (name, parent, offset of the left side / centre). Right joints mirror the left ones.
_LEFT_LEG = [
    ("LeftUpLeg", "Hips", (9.0, -4.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, -43.0, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -42.0, 0.0)),
    ("LeftToeBase", "LeftFoot", (0.0, -6.0, 13.0)),
]
_SPINE = [
    ("Spine", "Hips", (0.0, 10.0, 0.0)),
    ("Spine1", "Spine", (0.0, 16.0, 0.0)),
    ("Neck", "Spine1", (0.0, 20.0, 0.0)),
    ("Head", "Neck", (0.0, 9.0, 0.0)),
]
_LEFT_ARM = [
    ("LeftShoulder", "Spine1", (2.0, 17.0, 0.0)),
    ("LeftArm", "LeftShoulder", (15.0, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", (28.0, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (25.0, 0.0, 0.0)),
]
_END_SITES = {"LeftToeBase": (0.0, 0.0, 6.0), "Head": (0.0, 16.0, 0.0), "LeftHand": (17.0, 0.0, 0.0)}

#: Height of the ankle joint above the floor in the rest pose (the toe base is on it).
ANKLE_HEIGHT = 6.0

ACTIONS = (
    "wave-right-hand", "wave-left-hand", "wave-both-hands",
    "raise-up-right-hand", "raise-up-left-hand", "raise-up-both-hands",
    "walk", "run", "jump", "kick", "bow",
)
#: Variation name -> (speed factor, amplitude in [0, 1] between an action's small and large).
VARIATIONS = {
    "slow-small": (0.8, 0.0),
    "slow-large": (0.8, 1.0),
    "fast-small": (1.25, 0.0),
    "fast-large": (1.25, 1.0),
}

README = """\
# Demo library

{count} short synthetic motion clips (BVH, 30 fps, centimetres, Y up) bundled with
MocapSearch so that the application can be tried without a library of one's own:
{actions}, each in four variations of speed and amplitude
(`slow-small`, `slow-large`, `fast-small`, `fast-large`).

File names are `<action>_<variation>.bvh`; the label of a clip is everything before the
first underscore. The skeleton uses CMU-style joint names (`Hips`, `LeftUpLeg`, `LeftArm`,
`LeftHand`, ...), faces +Z and has its left on +X.

The clips contain no recorded motion capture: they are generated from parametric joint-angle
curves, deterministically, by `tools/make_demo_library.py` (run it to rebuild this folder;
the tests check that the files here are exactly what it writes).

Licence: the same as the project, MIT.
"""


# --------------------------------------------------------------------------- skeleton

def _mirror_name(name: str) -> str:
    return "Right" + name[4:] if name.startswith("Left") else name


def build_skeleton() -> Skeleton:
    """The demo skeleton: 21 joints in depth-first order, T-pose rest."""
    table = [("Hips", None, (0.0, 0.0, 0.0))]
    right_leg = [(_mirror_name(n), _mirror_name(p), (-o[0], o[1], o[2])) for n, p, o in _LEFT_LEG]
    right_arm = [(_mirror_name(n), _mirror_name(p), (-o[0], o[1], o[2])) for n, p, o in _LEFT_ARM]
    table += _LEFT_LEG + right_leg + _SPINE + _LEFT_ARM + right_arm
    names = [n for n, _, _ in table]
    parents = [-1 if p is None else names.index(p) for _, p, _ in table]
    offsets = [o for _, _, o in table]
    channels = [ROOT_CHANNELS if p is None else JOINT_CHANNELS for _, p, _ in table]
    ends = []
    for left, off in _END_SITES.items():
        ends.append((names.index(left), np.array(off)))
        right = _mirror_name(left)
        if right != left:
            ends.append((names.index(right), np.array((-off[0], off[1], off[2]))))
    ends.sort(key=lambda e: e[0])
    return Skeleton(names, np.array(parents), np.array(offsets, dtype=float), channels, ends)


# --------------------------------------------------------------------------- rotations

_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _rx(deg):
    return rotation_matrices(0, np.asarray(deg, dtype=float))


def _ry(deg):
    return rotation_matrices(1, np.asarray(deg, dtype=float))


def _rz(deg):
    return rotation_matrices(2, np.asarray(deg, dtype=float))


def euler_zxy(rot: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations -> (F, 3) degrees (z, x, y) with ``R = Rz(z) Rx(x) Ry(y)``.

    Of the two solutions of each frame (``(z, x, y)`` and ``(z+180, 180-x, y+180)``) the
    one nearest the previous frame is taken, and each angle is unwrapped by whole turns.
    """
    x = np.arcsin(np.clip(rot[:, 2, 1], -1.0, 1.0))
    z = np.arctan2(-rot[:, 0, 1], rot[:, 1, 1])
    y = np.arctan2(-rot[:, 2, 0], rot[:, 2, 2])
    a = np.degrees(np.stack([z, x, y], axis=1))
    b = a + np.array([180.0, 0.0, 180.0])
    b[:, 1] = 180.0 - a[:, 1]
    out = np.empty_like(a)
    prev = a[0]
    for f in range(a.shape[0]):
        best = None
        for cand in (a[f], b[f]):
            c = cand - 360.0 * np.round((cand - prev) / 360.0)
            dist = float(np.sum(np.abs(c - prev)))
            if best is None or dist < best[0] - 1e-9:
                best = (dist, c)
        out[f] = best[1]
        prev = out[f]
    # Keep the first frame's angles in (-180, 180] and shift the whole curve with it.
    shift = 360.0 * np.round(out[0] / 360.0)
    return out - shift


# --------------------------------------------------------------------------- curves

def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp(t, t0, t1):
    """0 before ``t0``, 1 after ``t1``, smooth in between."""
    return smoothstep((t - t0) / max(t1 - t0, 1e-9))


def track(t, keys):
    """Ease-in-out interpolation through ``keys`` [(time, value), ...] (sorted by time)."""
    out = np.full_like(t, float(keys[0][1]))
    for (t0, v0), (t1, v1) in zip(keys[:-1], keys[1:]):
        out += (v1 - v0) * ramp(t, t0, t1)
    return out


def window(phase, start, end):
    """A sin² bump over the cyclic phase interval [start, end) (phase in cycles)."""
    u = np.mod(phase - start, 1.0) / (end - start)
    return np.where(u < 1.0, np.sin(np.pi * np.clip(u, 0.0, 1.0)) ** 2, 0.0)


def plateau(phase, start, end, edge):
    """Cyclic: 1 over [start, end] of the phase, 0 elsewhere, with smooth edges of width
    ``2 * edge`` centred on ``start`` and ``end``."""
    u = np.mod(phase - (start - edge), 1.0)
    return ramp(u, 0.0, 2 * edge) - ramp(u, end - start, end - start + 2 * edge)


def gait_hip(phase, amp, drive):
    """Hip flexion over a gait cycle (phase 0 = the foot strikes): linear extension while
    the foot drives the body (0..drive), so that it moves back at a constant speed under
    the body, then a cubic Hermite swing forward, meeting the floor moving back."""
    u = np.mod(phase, 1.0)
    slope = -2.0 * amp / drive  # per cycle
    stance = amp + slope * u
    s = (u - drive) / (1.0 - drive)
    m = slope * (1.0 - drive)
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    swing = h00 * (-amp) + h10 * 0.25 * m + h01 * amp + h11 * m
    return np.where(u < drive, stance, swing)


def lerp(lo, hi, a):
    return lo + (hi - lo) * a


# --------------------------------------------------------------------------- poses

_SIDE_KEYS = ("hip_flex", "hip_abd", "hip_twist", "knee", "ankle", "toe", "clav",
              "sh_hflex", "sh_flex", "sh_abd", "sh_twist", "elbow", "wrist")
_TRUNK_KEYS = ("pelvis_pitch", "pelvis_roll", "pelvis_yaw", "spine_pitch", "spine_roll",
               "spine_yaw", "chest_pitch", "chest_roll", "chest_yaw", "neck_pitch", "head_pitch",
               "head_yaw")


class Pose(dict):
    """Joint-angle curves (degrees) by key, e.g. ``R_knee``; missing keys are neutral."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n
        for k in _TRUNK_KEYS:
            self[k] = np.zeros(n)
        for side in "RL":
            for k in _SIDE_KEYS:
                self[f"{side}_{k}"] = np.zeros(n)
            self[f"{side}_sh_abd"] += 6.0   # arms hang a little away from the body
            self[f"{side}_elbow"] += 8.0


def _right_side(p: Pose, s: str) -> dict[str, np.ndarray]:
    """Local rotations of one side's joints, designed for the right side."""
    g = lambda k: p[f"{s}_{k}"]  # noqa: E731
    return {
        "UpLeg": _rx(-g("hip_flex")) @ _rz(-g("hip_abd")) @ _ry(g("hip_twist")),
        "Leg": _rx(g("knee")),
        "Foot": _rx(-g("ankle")),
        "ToeBase": _rx(-g("toe")),
        "Shoulder": _rz(-g("clav")),
        "Arm": _ry(g("sh_hflex")) @ _rx(-g("sh_flex")) @ _rz(90.0 - g("sh_abd")) @ _rx(g("sh_twist")),
        "ForeArm": _ry(g("elbow")),
        "Hand": _ry(g("wrist")),
    }


def local_rotations(p: Pose) -> dict[str, np.ndarray]:
    rots = {
        "Hips": _ry(p["pelvis_yaw"]) @ _rx(p["pelvis_pitch"]) @ _rz(p["pelvis_roll"]),
        "Spine": _rx(p["spine_pitch"]) @ _rz(p["spine_roll"]) @ _ry(p["spine_yaw"]),
        "Spine1": _rx(p["chest_pitch"]) @ _rz(p["chest_roll"]) @ _ry(p["chest_yaw"]),
        "Neck": _rx(p["neck_pitch"]),
        "Head": _rx(p["head_pitch"]) @ _ry(p["head_yaw"]),
    }
    for name, r in _right_side(p, "R").items():
        rots["Right" + name] = r
    for name, r in _right_side(p, "L").items():
        rots["Left" + name] = _MIRROR @ r @ _MIRROR
    return rots


def smooth_noise(rng, n: int, amp: float) -> np.ndarray:
    """A slow wobble: three sinusoids of random frequency (0.2-1.2 Hz) and phase."""
    t = np.arange(n) / FPS
    out = np.zeros(n)
    for _ in range(3):
        f = rng.uniform(0.2, 1.2)
        ph = rng.uniform(0.0, 2 * np.pi)
        out += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * f * t + ph)
    return amp * out / 2.0


def add_noise(rots: dict[str, np.ndarray], rng, n: int) -> None:
    """Multiply every local rotation by a small smooth random rotation (< ~1°)."""
    for name in sorted(rots):
        amp = 0.4 if name in ("Hips", "LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase") else 0.7
        nz, nx, ny = (smooth_noise(rng, n, amp) for _ in range(3))
        rots[name] = rots[name] @ _rz(nz) @ _rx(nx) @ _ry(ny)


# --------------------------------------------------------------------------- assembly

class Builder:
    """Turns a pose into a clip, placing the root from the feet."""

    def __init__(self, skeleton: Skeleton):
        self.sk = skeleton
        self.feet = {
            "L": (skeleton.index("LeftFoot"), skeleton.index("LeftToeBase")),
            "R": (skeleton.index("RightFoot"), skeleton.index("RightToeBase")),
        }

    def motion(self, rots: dict[str, np.ndarray], root_pos: np.ndarray) -> np.ndarray:
        sk = self.sk
        n = root_pos.shape[0]
        motion = np.zeros((n, sk.n_channels))
        for j, name in enumerate(sk.names):
            cols = sk.channel_slice(j)
            ang = euler_zxy(rots[name])
            if j == 0:
                motion[:, cols.start:cols.start + 3] = root_pos
                motion[:, cols.start + 3:cols.stop] = ang
            else:
                motion[:, cols] = ang
        return motion

    def relative_feet(self, rots):
        """Ankle and toe positions with the root at the origin: {side: (ankle, toe)} (F, 3)."""
        n = next(iter(rots.values())).shape[0]
        clip = Clip(self.sk, self.motion(rots, np.zeros((n, 3))), 1.0 / FPS)
        idx = [self.feet["L"][0], self.feet["L"][1], self.feet["R"][0], self.feet["R"][1]]
        pos = clip.positions(idx)
        return {"L": (pos[:, 0], pos[:, 1]), "R": (pos[:, 2], pos[:, 3])}

    @staticmethod
    def clearance(feet, side):
        """Height of a foot's lowest point (heel under the ankle, or the toe base) above
        the floor when the root is at height 0."""
        ankle, toe = feet[side]
        return np.minimum(ankle[:, 1] - ANKLE_HEIGHT, toe[:, 1])

    def standing_root(self, rots, sides=("L", "R"), lift=None):
        """Root for an action in place: the planted feet ``sides`` keep their rest (x, z),
        the lowest foot touches the floor; ``lift`` (cm, per frame) raises the body off it."""
        feet = self.relative_feet(rots)
        n = feet["L"][0].shape[0]
        clear = np.minimum(self.clearance(feet, "L"), self.clearance(feet, "R"))
        root = np.zeros((n, 3))
        root[:, 1] = -clear + (0.0 if lift is None else lift)
        rest = {"L": np.array([_LEFT_LEG[0][2][0], 0.0]), "R": np.array([-_LEFT_LEG[0][2][0], 0.0])}
        want = np.mean([rest[s] for s in sides], axis=0)
        have = np.mean([feet[s][0][:, [0, 2]] for s in sides], axis=0)
        root[:, [0, 2]] = want - have
        return root

    def locomotion_root(self, rots, driving):
        """Root for walking/running: while a foot drives (``driving[side]`` True) the root
        moves so that it does not slide and the lowest foot touches the floor; in flight
        (no foot driving) the forward speed is held and the root flies a ballistic arc
        from the take-off height to the landing height."""
        feet = self.relative_feet(rots)
        n = feet["L"][0].shape[0]
        vel = np.zeros((n, 2))
        held = np.zeros(2)
        for f in range(n - 1):
            planted = [s for s in "LR" if driving[s][f] and driving[s][f + 1]]
            if planted:
                d = np.mean([feet[s][0][f + 1, [0, 2]] - feet[s][0][f, [0, 2]] for s in planted], axis=0)
                vel[f] = -d
                held = np.array([0.0, vel[f, 1]])
            else:
                vel[f] = held
        root = np.zeros((n, 3))
        root[1:, 0] = np.cumsum(vel[:-1, 0])
        root[1:, 2] = np.cumsum(vel[:-1, 1])
        height = -np.minimum(self.clearance(feet, "L"), self.clearance(feet, "R"))
        flight = ~(driving["L"] | driving["R"])
        y = height.copy()
        f = 0
        while f < n:
            if not flight[f]:
                f += 1
                continue
            end = f
            while end < n and flight[end]:
                end += 1
            a, b = f - 1, end  # the last frame before and the first after the flight
            y0 = height[a] if a >= 0 else height[b] if b < n else height[f]
            y1 = height[b] if b < n else y0
            span = (b - a) / FPS
            vy = (y1 - y0) / span + 0.5 * GRAVITY * span
            tau = (np.arange(f, end) - a) / FPS
            y[f:end] = y0 + vy * tau - 0.5 * GRAVITY * tau**2
            f = end
        root[:, 1] = y
        return root


# --------------------------------------------------------------------------- actions

def _sides(action: str) -> str:
    if action.endswith("both-hands"):
        return "RL"
    return "L" if "-left-" in action else "R"


def act_wave(t, speed, amp, rng, sides):
    n = t.size
    p = Pose(n)
    dur = t[-1] + 1.0 / FPS
    t_up = 0.1 + 0.55 / speed
    t_down = dur - 0.05 - 0.45 / speed
    w = ramp(t, 0.1, t_up) - ramp(t, t_down, dur - 0.05)
    freq = 2.0 * speed * (1 + 0.05 * rng.uniform(-1, 1))
    swing = lerp(16.0, 32.0, amp)
    phase0 = rng.uniform(0, 2 * np.pi)
    osc = np.sin(2 * np.pi * freq * (t - t_up) + phase0)
    for s in sides:
        p[f"{s}_sh_abd"] = lerp(6.0, 75.0, w)
        p[f"{s}_sh_hflex"] = 25.0 * w
        p[f"{s}_sh_twist"] = -90.0 * w
        p[f"{s}_clav"] = 6.0 * w
        p[f"{s}_elbow"] = lerp(8.0, 95.0, w) + swing * w * osc
        p[f"{s}_wrist"] = 12.0 * w * np.sin(2 * np.pi * freq * (t - t_up) + phase0 - 0.6)
    if len(sides) == 1:
        lean = 3.0 if sides == "R" else -3.0
        p["chest_roll"] = -lean * w  # lean away from the waving arm
        p["head_yaw"] = (-8.0 if sides == "R" else 8.0) * w  # a glance towards the hand
    return p


def act_raise(t, speed, amp, rng, sides):
    n = t.size
    p = Pose(n)
    t0 = 0.25
    t1 = t0 + 0.7 / speed
    t2 = t1 + 0.5 / speed
    t3 = t2 + 0.7 / speed
    w = track(t, [(t0, 0.0), (t1, 1.0), (t2, 1.0), (t3, 0.0)])
    top = lerp(140.0, 172.0, amp) + 3.0 * rng.uniform(-1, 1)
    for s in sides:
        p[f"{s}_sh_flex"] = top * w
        p[f"{s}_sh_abd"] = 6.0 + 6.0 * w
        p[f"{s}_clav"] = 10.0 * w
        p[f"{s}_elbow"] = 8.0 - 3.0 * w
    p["head_pitch"] = -8.0 * w  # look up a little
    if len(sides) == 1:
        p["chest_roll"] = (-2.0 if sides == "R" else 2.0) * w
    return p


def _even_drive(ph, hip_of, knee_of, drive):
    """Hip flexion of a leg over phases ``ph``, adjusted while the foot drives (phase in
    [0, drive)) so that the ankle moves back under the hip at a constant speed whatever the
    knee does; the body is then carried on evenly. ``hip_of``/``knee_of`` give the nominal
    curves; ``L1 sin(h) + L2 sin(h - k) = z`` is solved for ``h`` (Newton), with ``z``
    linear in the phase between its values at the strike and at the end of the drive."""
    l1, l2 = -_LEFT_LEG[1][2][1], -_LEFT_LEG[2][2][1]

    def reach(h, k):
        return l1 * np.sin(np.radians(h)) + l2 * np.sin(np.radians(h - k))

    ends = np.array([0.0, drive - 1e-9])
    z0, z1 = reach(hip_of(ends), knee_of(ends))
    u = np.mod(ph, 1.0)
    hip, knee = hip_of(ph), knee_of(ph)
    target = z0 + (z1 - z0) * u / drive
    h = hip.copy()
    for _ in range(8):
        slope = np.radians(1.0) * (l1 * np.cos(np.radians(h)) + l2 * np.cos(np.radians(h - knee)))
        h = h - (reach(h, knee) - target) / slope
    return np.where(u < drive, h, hip)


def _gait(t, speed, amp, rng, run: bool):
    """Walking or running along +Z. Phase 0 of a leg is its foot strike; the foot drives
    the body until ``drive`` (walk: 0.5, when the other foot strikes, then it rolls off its
    toes until 0.6; run: 0.35, then both feet are off the floor until the other strikes)."""
    n = t.size
    p = Pose(n)
    if run:
        freq, hip_amp, drive, toe_off = 1.35 * speed ** 0.5, lerp(22.0, 28.0, amp), 0.35, 0.35
        knee_swing, knee_stance, arm_amp, elbow = lerp(95.0, 115.0, amp), 35.0, lerp(30.0, 42.0, amp), 88.0
        knee_win, push_win, push_deg = (0.33, 0.98), (0.17, 0.45), 22.0
        stance_win = (-0.1, 0.45)  # the knee bends most in mid-stance
    else:
        freq, hip_amp, drive, toe_off = 0.9 * speed ** 0.6, lerp(16.0, 23.0, amp), 0.5, 0.6
        knee_swing, knee_stance, arm_amp, elbow = lerp(50.0, 58.0, amp), 12.0, lerp(14.0, 24.0, amp), 12.0
        knee_win, push_win, push_deg = (0.42, 0.95), (0.4, 0.68), 15.0
        stance_win = (0.0, 0.3)
    freq *= 1 + 0.04 * rng.uniform(-1, 1)
    phase = {"R": freq * t + rng.uniform(0, 1)}
    phase["L"] = phase["R"] + 0.5
    driving = {}
    for s in "RL":
        ph = phase[s]
        u = np.mod(ph, 1.0)
        driving[s] = u < drive
        drive_amp = lerp(15.0, 25.0, amp) if run else 0.0  # a runner's knee comes up high

        def hip_of(x):
            return gait_hip(x, hip_amp, drive) + 3.0 + drive_amp * window(x, drive + 0.05, 1.0)

        def knee_of(x):
            return knee_stance * window(x, *stance_win) + knee_swing * window(x, *knee_win) + 4.0

        hip = _even_drive(ph, hip_of, knee_of, drive)
        knee = knee_of(ph)
        p[f"{s}_hip_flex"] = hip
        p[f"{s}_knee"] = knee
        push = window(ph, *push_win)
        flat = 0.3 + 0.7 * plateau(ph, 0.0, drive, 0.05)  # the foot stays flat while it drives
        clear = 4.0 * window(ph, toe_off, 1.0)  # toes up in the swing
        p[f"{s}_ankle"] = flat * (p["pelvis_pitch"] - hip + knee) - push_deg * push + clear
        p[f"{s}_toe"] = 20.0 * push
        p[f"{s}_hip_abd"] = np.full(n, 2.0)
    for s, o in (("R", "L"), ("L", "R")):
        # Arms swing with the opposite leg.
        p[f"{s}_sh_flex"] = arm_amp * (p[f"{o}_hip_flex"] - p[f"{o}_hip_flex"].mean()) / hip_amp + (8.0 if run else 2.0)
        p[f"{s}_elbow"] = elbow + 0.3 * arm_amp * (p[f"{o}_hip_flex"] - p[f"{o}_hip_flex"].mean()) / hip_amp
        p[f"{s}_sh_abd"] = np.full(n, 10.0 if run else 7.0)
    rel = (p["R_hip_flex"] - p["L_hip_flex"]) / (2 * hip_amp)
    p["pelvis_yaw"] = (6.0 if run else 4.0) * rel
    p["spine_yaw"] = -0.5 * p["pelvis_yaw"]
    p["chest_yaw"] = -0.6 * p["pelvis_yaw"]
    p["pelvis_roll"] = 2.0 * np.sin(2 * np.pi * phase["R"])
    lean = 9.0 if run else 2.0
    p["spine_pitch"] = np.full(n, lean * 0.6)
    p["chest_pitch"] = np.full(n, lean * 0.4)
    p["neck_pitch"] = np.full(n, -lean * 0.7)
    return p, driving


def act_jump(t, speed, amp, rng):
    n = t.size
    p = Pose(n)
    height = lerp(18.0, 34.0, amp) * (1 + 0.05 * rng.uniform(-1, 1))
    t_flight = 2.0 * np.sqrt(2.0 * height / GRAVITY)
    ta = 0.3
    tb = ta + 0.45 / speed   # deepest crouch
    tc = tb + 0.16 / speed   # take-off
    td = tc + t_flight       # landing
    te = td + 0.25 / speed   # absorbed
    tf = te + 0.5 / speed    # standing again
    crouch = track(t, [(ta, 0.0), (tb, 1.0), (tc, 0.0), (tc + 0.5 * t_flight, 0.25), (td, 0.05),
                       (te, 0.65), (tf, 0.0)])
    point = track(t, [(tb, 0.0), (tc, 1.0), (tc + 0.4 * t_flight, 0.6), (td, 0.35), (td + 0.08, 0.0)])
    arms = track(t, [(ta, 0.0), (tb, -40.0), (tc, lerp(100.0, 130.0, amp)),
                     (tc + 0.5 * t_flight, lerp(120.0, 150.0, amp)), (td, 70.0), (te, 25.0), (tf, 0.0)])
    p["pelvis_pitch"] = 18.0 * crouch
    p["spine_pitch"] = 8.0 * crouch
    p["chest_pitch"] = 4.0 * crouch
    p["neck_pitch"] = -14.0 * crouch
    for s in "RL":
        thigh = 40.0 * crouch
        hip = thigh + p["pelvis_pitch"]
        knee = 80.0 * crouch
        p[f"{s}_hip_flex"] = hip
        p[f"{s}_hip_abd"] = np.full(n, 3.0)
        p[f"{s}_knee"] = knee
        p[f"{s}_ankle"] = p["pelvis_pitch"] - hip + knee - 38.0 * point
        p[f"{s}_toe"] = 25.0 * point * (t < tc)
        p[f"{s}_sh_flex"] = arms
        p[f"{s}_sh_abd"] = 6.0 + 8.0 * np.clip(arms, 0, None) / 150.0
        p[f"{s}_elbow"] = 8.0 + 20.0 * crouch
    u = (t - tc) / t_flight
    lift = np.where((u > 0) & (u < 1), 4.0 * height * u * (1 - u), 0.0)
    return p, lift


def act_kick(t, speed, amp, rng):
    n = t.size
    p = Pose(n)
    top = lerp(58.0, 80.0, amp) + 2.0 * rng.uniform(-1, 1)
    ta = 0.3
    tb = ta + 0.4 / speed    # chambered
    tc = tb + 0.18 / speed   # extended
    td = tc + 0.12 / speed   # held
    te = td + 0.25 / speed   # re-chambered
    tf = te + 0.45 / speed   # foot down
    hip = track(t, [(ta, 0.0), (tb, 50.0), (tc, top), (td, top), (te, 50.0), (tf, 0.0)])
    knee = track(t, [(ta, 0.0), (tb, 95.0), (tc, 6.0), (td, 6.0), (te, 95.0), (tf, 0.0)])
    k = track(t, [(ta, 0.0), (tb, 1.0), (te, 1.0), (tf + 0.2 / speed, 0.0)])
    p["pelvis_pitch"] = -6.0 * k
    p["spine_pitch"] = -3.0 * k
    p["chest_pitch"] = 2.0 * k
    p["neck_pitch"] = 6.0 * k
    p["R_hip_flex"] = hip
    p["R_knee"] = knee
    p["R_ankle"] = 10.0 * k - 25.0 * ramp(t, tb, tc) * (1.0 - ramp(t, td, te))  # toes pointed at the strike
    p["L_knee"] = 12.0 * k
    p["L_hip_flex"] = p["pelvis_pitch"] + 6.0 * k
    p["L_ankle"] = p["pelvis_pitch"] - p["L_hip_flex"] + p["L_knee"]
    for s in "RL":
        p[f"{s}_sh_abd"] = 6.0 + 22.0 * k
        p[f"{s}_sh_flex"] = 15.0 * k
        p[f"{s}_elbow"] = 8.0 + 50.0 * k
    p["L_sh_flex"] = p["L_sh_flex"] + 0.25 * hip  # the left arm comes forward with the kick
    return p


def act_bow(t, speed, amp, rng):
    n = t.size
    p = Pose(n)
    depth = lerp(32.0, 62.0, amp) + 2.0 * rng.uniform(-1, 1)
    ta = 0.3
    tb = ta + 0.7 / speed
    tc = tb + 0.45 / speed
    td = tc + 0.7 / speed
    b = track(t, [(ta, 0.0), (tb, 1.0), (tc, 1.0), (td, 0.0)]) * depth
    p["pelvis_pitch"] = 0.45 * b
    p["spine_pitch"] = 0.25 * b
    p["chest_pitch"] = 0.2 * b
    p["neck_pitch"] = 0.1 * b
    p["head_pitch"] = 0.05 * b
    back = 0.12 * b  # legs lean back a little: the hips go back to balance
    for s in "RL":
        p[f"{s}_hip_flex"] = p["pelvis_pitch"] + back
        p[f"{s}_knee"] = 0.06 * b
        p[f"{s}_ankle"] = p["pelvis_pitch"] - p[f"{s}_hip_flex"] + p[f"{s}_knee"]
        p[f"{s}_sh_flex"] = 0.5 * 0.9 * b
        p[f"{s}_sh_abd"] = 6.0 - 2.0 * b / depth
    return p


# --------------------------------------------------------------------------- clips

def duration(action: str, speed: float) -> float:
    fast = speed > 1.0
    table = {
        "wave": (2.7, 2.0), "raise-up": (3.0, 2.2), "walk": (2.8, 2.2), "run": (2.2, 2.0),
        "jump": (2.8, 2.2), "kick": (2.6, 2.0), "bow": (3.0, 2.2),
    }
    key = next(k for k in table if action.startswith(k))
    return table[key][1 if fast else 0]


def make_clip(skeleton: Skeleton, action: str, variation: str) -> Clip:
    """One take of ``action`` in ``variation``; deterministic in the two names."""
    name = f"{action}_{variation}"
    rng = np.random.RandomState(zlib.crc32(name.encode("ascii")))  # legacy generator: a frozen stream
    speed, amp = VARIATIONS[variation]
    speed *= 1 + 0.04 * rng.uniform(-1, 1)
    amp = float(np.clip(amp + 0.08 * rng.uniform(-1, 1), 0.0, 1.0))
    n = int(round(duration(action, speed) * FPS))
    t = np.arange(n) / FPS
    lift = driving = None
    if action.startswith("wave"):
        pose = act_wave(t, speed, amp, rng, _sides(action))
    elif action.startswith("raise-up"):
        pose = act_raise(t, speed, amp, rng, _sides(action))
    elif action in ("walk", "run"):
        pose, driving = _gait(t, speed, amp, rng, run=action == "run")
    elif action == "jump":
        pose, lift = act_jump(t, speed, amp, rng)
    elif action == "kick":
        pose = act_kick(t, speed, amp, rng)
    elif action == "bow":
        pose = act_bow(t, speed, amp, rng)
    else:
        raise ValueError(f"unknown action {action!r}")
    rots = local_rotations(pose)
    add_noise(rots, rng, n)
    b = Builder(skeleton)
    if driving is not None:
        root = b.locomotion_root(rots, driving)
    elif action == "kick":
        root = b.standing_root(rots, sides=("L",))  # the standing foot stays put
    else:
        root = b.standing_root(rots, lift=lift)
    motion = b.motion(rots, root)
    motion = np.round(motion, PRECISION) + 0.0  # no "-0.0000"
    return Clip(skeleton, motion, 1.0 / FPS)


def clip_names():
    return [f"{a}_{v}" for a in ACTIONS for v in VARIATIONS]


def generate(out_dir: str) -> list[str]:
    """Write every clip and the README into ``out_dir``; return the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    skeleton = build_skeleton()
    written = []
    for name in clip_names():
        action, variation = name.split("_", 1)
        path = os.path.join(out_dir, name + ".bvh")
        write_bvh(path, make_clip(skeleton, action, variation), precision=PRECISION)
        written.append(path)
    readme = README.format(count=len(written), actions=", ".join(f"`{a}`" for a in ACTIONS))
    path = os.path.join(out_dir, "README.md")
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(readme)
    written.append(path)
    return written


def default_out() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "resources", "demo")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=default_out(), help="output folder (default: resources/demo)")
    args = ap.parse_args(argv)
    paths = generate(args.out)
    total = sum(os.path.getsize(p) for p in paths)
    print(f"wrote {len(paths)} files, {total / 1e6:.2f} MB, to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
