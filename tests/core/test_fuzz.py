"""Property-based fuzzing (hypothesis) of the readers and of the feature and similarity code.

- ``parse_bvh`` on mutated bytes of real files and on generated BVH text, ``parse_asf`` /
  ``parse_amc`` on mutated ASF/AMC pairs: a clip that satisfies its invariants, or exactly
  MotionFileError; never another exception.
- The features of any clip are finite (or the clip is refused with MotionFileError /
  RoleMappingError); Sim lies in [0, 1] for every t and L; Sim(A, A) = 1.

Each test is bounded by ``max_examples`` (the whole file runs in well under a minute). The
coverage-guided fuzzer for long runs is ``fuzz/`` (atheris). Inputs that broke a rule once are
kept below as explicit examples, with the bugs fuzzing found (now fixed) at the end.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from mocapsearch.core.asf import CMU_FRAME_TIME, parse_amc, parse_asf, write_asf_amc
from mocapsearch.core.bvh import parse_bvh, read_bvh
from mocapsearch.core.errors import MotionFileError
from mocapsearch.core.features import compute_features
from mocapsearch.core.similarity import score_library
from mocapsearch.core.skeleton import CHANNEL_NAMES, Clip

from ..conftest import BN2, SPEC, need

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                derandomize=True)


def _short(data: bytes, frames: int) -> bytes:
    """The hierarchy of a BVH file with only its first ``frames`` frames."""
    lines = data.split(b"\n")
    m = next(i for i, ln in enumerate(lines) if ln.strip() == b"MOTION")
    head = lines[:m + 1] + [b"Frames: %d" % frames, lines[m + 2]]
    return b"\n".join(head + lines[m + 3:m + 3 + frames]) + b"\n"


@lru_cache(maxsize=None)
def seeds() -> tuple[bytes, ...]:
    clips = sorted((need(SPEC) / "clips").glob("*.bvh"))
    out = [_short(p.read_bytes(), 4) for p in clips]
    out.append(_short(need(BN2 / "data" / "dataset-2_walk_normal_001.bvh").read_bytes(), 3))
    return tuple(out)


@lru_cache(maxsize=None)
def spec_clips() -> tuple[Clip, ...]:
    return tuple(read_bvh(p) for p in sorted((need(SPEC) / "clips").glob("*.bvh")))


@lru_cache(maxsize=None)
def asf_seeds() -> tuple[tuple[bytes, bytes], ...]:
    import tempfile
    from pathlib import Path

    out = []
    for clip in spec_clips()[:3]:
        short = Clip(clip.skeleton, clip.motion[:3], clip.frame_time, path=clip.path)
        with tempfile.TemporaryDirectory() as tmp:
            asf, amc = Path(tmp) / "x.asf", Path(tmp) / "x.amc"
            write_asf_amc(short, asf, amc, precision=8)
            out.append((asf.read_bytes(), amc.read_bytes()))
    return tuple(out)


# --------------------------------------------------------------------------- invariants

def check_clip(clip: Clip) -> None:
    sk = clip.skeleton
    assert clip.n_frames > 0
    assert clip.motion.shape == (clip.n_frames, sk.n_channels)
    assert np.isfinite(clip.motion).all()
    assert np.isfinite(clip.frame_time) and clip.frame_time > 0
    assert len(sk.names) == len(set(sk.names)) == len(sk.parents) == len(sk.channels) == len(sk.offsets)
    assert all(-1 <= p < i for i, p in enumerate(sk.parents))
    assert np.isfinite(sk.offsets).all()


def features_or_refusal(clip: Clip, finite: bool = True):
    """compute_features gives finite features, or refuses with MotionFileError."""
    if clip.n_frames * clip.skeleton.n_joints > 50_000:
        return None
    try:
        f = compute_features(clip)
    except MotionFileError:  # RoleMappingError is one
        return None
    if finite:
        for name in ("ap", "sd", "gsd", "radii"):
            assert np.isfinite(getattr(f, name)).all(), name
        assert np.isfinite(f.scale) and f.scale > 0
    return f


def check_parse(data: bytes, path: str = "fuzz.bvh"):
    try:
        clip = parse_bvh(data, path)
    except MotionFileError as exc:
        assert type(exc) is MotionFileError
        assert str(exc).startswith(path) and exc.reason
        return None
    check_clip(clip)
    return clip


# --------------------------------------------------------------------------- mutations

_TOKENS = [b"nan", b"inf", b"-inf", b"1e999", b"1e300", b"-0", b"0", b"{", b"}", b"MOTION", b"HIERARCHY",
           b"ROOT", b"JOINT", b"End Site", b"CHANNELS", b"CHANNELS 3", b"OFFSET", b"Frames:", b"Frame Time:",
           b"Xrotation", b"Xposition", b"\t", b"\r", b"\r\n", b"\n", b"\xff\xfe", b"\xef\xbb\xbf", b"\xe9",
           b"\x00", b"   ", b"9" * 30, b"1.5", b"-2.25e-3"]


@st.composite
def mutated(draw, base: bytes, tokens=tuple(_TOKENS)) -> bytes:
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "token", "dup_line", "swap_lines"]))
        n = len(data)
        pos = draw(st.integers(0, max(n - 1, 0)))
        if op == "flip" and n:
            data[pos] ^= draw(st.integers(1, 255))
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and n:
            data[pos:pos + draw(st.integers(1, 64))] = b""
        elif op == "truncate":
            del data[pos:]
        elif op == "token":
            data[pos:pos + draw(st.integers(0, 8))] = draw(st.sampled_from(tokens))
        elif op in ("dup_line", "swap_lines"):
            lines = bytes(data).split(b"\n")
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            if op == "dup_line":
                lines.insert(j, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            data = bytearray(b"\n".join(lines))
    return bytes(data)


@st.composite
def mutated_bvh(draw) -> bytes:
    return draw(mutated(draw(st.sampled_from(seeds()))))


@pytest.mark.realdata
@settings(max_examples=1000, **SETTINGS)
@given(mutated_bvh())
@example(b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n\n")
@example(b"\xff\xfe")
def test_parse_bvh_of_mutated_real_files(data):
    clip = check_parse(data)
    if clip is not None:
        features_or_refusal(clip, finite=False)  # no exception but MotionFileError


# --------------------------------------------------------------------------- generated BVH text

_NAME_CHARS = st.characters(codec="utf-8", categories=["L", "N"], include_characters="_-.:ü日")


@st.composite
def skeletons(draw):
    """A BVH skeleton in depth-first order with its text: names, parents, offsets, channels."""
    n = draw(st.integers(1, 14))
    depth = [0]
    for _ in range(1, n):
        depth.append(draw(st.integers(1, depth[-1] + 1)))
    parents = [-1]
    for j in range(1, n):
        parents.append(max(i for i in range(j) if depth[i] == depth[j] - 1))
    role_names = ["Hips", "Spine", "Neck", "Head", "LeftArm", "LeftHand", "RightArm", "RightHand",
                  "LeftUpLeg", "LeftFoot", "RightUpLeg", "RightFoot"]
    names = []
    for j in range(n):
        base = draw(st.one_of(st.sampled_from(role_names), st.text(_NAME_CHARS, min_size=1, max_size=10)))
        names.append(f"{base}{j}" if base in names or draw(st.booleans()) else base)
    assume(len(set(names)) == n)
    offsets = draw(st.lists(st.lists(st.floats(-100, 100, allow_nan=False), min_size=3, max_size=3),
                            min_size=n, max_size=n))
    channels = [tuple(draw(st.permutations(CHANNEL_NAMES))[:draw(st.integers(0, 6))]) for _ in range(n)]
    return names, parents, depth, offsets, channels


def bvh_text(names, parents, depth, offsets, channels, motion, frame_time) -> bytes:
    out = ["HIERARCHY"]
    stack = []
    for j, name in enumerate(names):
        while stack and depth[stack[-1]] >= depth[j]:
            k = stack.pop()
            if not any(p == k for p in parents):
                out += ["End Site", "{", "OFFSET 0 1 0", "}"]
            out.append("}")
        out += [f"{'ROOT' if parents[j] < 0 else 'JOINT'} {name}", "{",
                "OFFSET " + " ".join(repr(v) for v in offsets[j])]
        if channels[j]:
            out.append(f"CHANNELS {len(channels[j])} {' '.join(channels[j])}")
        stack.append(j)
    while stack:
        k = stack.pop()
        if not any(p == k for p in parents):
            out += ["End Site", "{", "OFFSET 0 1 0", "}"]
        out.append("}")
    out += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time!r}"]
    out += [" ".join(repr(float(v)) for v in row) for row in motion]
    return ("\n".join(out) + "\n").encode("utf-8")


@st.composite
def generated_bvh(draw):
    names, parents, depth, offsets, channels = draw(skeletons())
    n_channels = sum(len(c) for c in channels)
    assume(n_channels > 0)
    frames = draw(st.integers(1, 12))
    values = st.floats(-1e4, 1e4, allow_nan=False, width=64)
    motion = np.array(draw(st.lists(st.lists(values, min_size=n_channels, max_size=n_channels),
                                    min_size=frames, max_size=frames)))
    frame_time = draw(st.floats(1e-4, 1.0))
    return (names, parents, offsets, channels, motion, frame_time,
            bvh_text(names, parents, depth, offsets, channels, motion, frame_time))


@settings(max_examples=300, **SETTINGS)
@given(generated_bvh(), st.sampled_from(["plain", "crlf", "utf-16", "bom"]))
def test_parse_bvh_of_generated_text_reads_it_exactly(gen, encoding):
    names, parents, offsets, channels, motion, frame_time, text = gen
    if encoding == "crlf":
        text = text.replace(b"\n", b"\r\n")
    elif encoding == "utf-16":
        text = text.decode("utf-8").encode("utf-16")
    elif encoding == "bom":
        text = b"\xef\xbb\xbf" + text
    clip = parse_bvh(text, "gen.bvh")
    check_clip(clip)
    assert clip.skeleton.names == names
    assert list(clip.skeleton.parents) == parents
    np.testing.assert_array_equal(clip.skeleton.offsets, np.array(offsets))
    assert [tuple(c) for c in clip.skeleton.channels] == channels
    np.testing.assert_array_equal(clip.motion, motion)
    assert clip.frame_time == frame_time
    features_or_refusal(clip)


@settings(max_examples=300, **SETTINGS)
@given(generated_bvh(), st.data())
def test_parse_bvh_of_generated_text_with_mutations(gen, data):
    check_parse(data.draw(mutated(gen[-1])))


# --------------------------------------------------------------------------- ASF/AMC

_ASF_TOKENS = [b"begin", b"end", b":bonedata", b":hierarchy", b":root", b":units", b"dof rx ry rz", b"dof l",
               b"dof tx", b"axis 0 0 0 XYZ", b"axis 0 0 0 QQQ", b"length -1", b"direction 0 0", b"name root",
               b"root", b"nan", b"1e999", b"(", b")", b",", b"#", b":DEGREES", b":RADIANS", b"0", b"-1",
               b"99999999999999999999", b"\xe9", b"\x00"]


@pytest.mark.realdata
@settings(max_examples=800, **SETTINGS)
@given(st.data())
def test_asf_amc_readers_on_mutated_pairs(data):
    asf, amc = data.draw(st.sampled_from(asf_seeds()))
    which = data.draw(st.sampled_from(["asf", "amc", "both"]))
    if which in ("asf", "both"):
        asf = data.draw(mutated(asf, tuple(_ASF_TOKENS)))
    if which in ("amc", "both"):
        amc = data.draw(mutated(amc, tuple(_ASF_TOKENS + _TOKENS)))
    try:
        skeleton = parse_asf(asf, "fuzz.asf")
        motion = parse_amc(amc, "fuzz.amc", skeleton)
    except MotionFileError as exc:
        assert type(exc) is MotionFileError and str(exc).startswith(("fuzz.asf", "fuzz.amc")), str(exc)
        assert len(str(exc)) < 1000, str(exc)[:200]
        return
    clip = Clip(skeleton.skeleton, motion, CMU_FRAME_TIME, path="fuzz.amc", source_format="asf")
    check_clip(clip)
    features_or_refusal(clip, finite=False)


@pytest.mark.realdata
@settings(max_examples=300, **SETTINGS)
@given(st.data())
def test_asf_reader_on_keyword_soup(data):
    """ASF text made of its own keywords in random order: MotionFileError, never a crash."""
    asf = b"\n".join(data.draw(st.lists(st.lists(st.sampled_from(_ASF_TOKENS), min_size=1, max_size=5)
                                       .map(b" ".join), min_size=1, max_size=60)))
    asf = b":root\n" + asf if data.draw(st.booleans()) else asf
    try:
        skeleton = parse_asf(asf, "soup.asf")
    except MotionFileError:
        return
    assert skeleton.skeleton.names[0] == "root"


# --------------------------------------------------------------------------- features and Sim


@st.composite
def random_motion_clips(draw):
    """A real skeleton (the spec clips') moving at random, within plausible magnitudes."""
    base = draw(st.sampled_from(spec_clips()))
    frames = draw(st.integers(1, 40))
    kind = draw(st.sampled_from(["random", "zeros", "constant", "small", "rest+noise"]))
    c = base.skeleton.n_channels
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    if kind == "random":
        motion = rng.uniform(-720, 720, (frames, c))
    elif kind == "zeros":
        motion = np.zeros((frames, c))
    elif kind == "constant":
        motion = np.tile(rng.uniform(-180, 180, c), (frames, 1))
    elif kind == "small":
        motion = rng.normal(0, 1e-6, (frames, c))
    else:
        motion = base.motion[np.arange(frames) % base.n_frames] + rng.normal(0, 5, (frames, c))
    is_pos = np.array([ch.endswith("position") for chans in base.skeleton.channels for ch in chans])
    scale = draw(st.sampled_from([1.0, 1e-3, 1e3, 1e5]))
    motion[:, is_pos] = motion[:, is_pos] * scale / 100 + (base.motion[0, is_pos] if kind != "zeros" else 0)
    return Clip(base.skeleton, motion, base.frame_time, path="random.bvh")


@lru_cache(maxsize=None)
def _library_features():
    return [compute_features(c) for c in spec_clips()]


def _check_sim(fa, fb_list) -> None:
    lib = fb_list
    for dtype in (np.float64, np.float32):  # the index stores float32
        ap = np.array([f.ap for f in lib], dtype=dtype)
        sd = np.array([f.sd for f in lib], dtype=dtype)
        gsd = np.array([f.gsd for f in lib])
        s = score_library(fa.ap, fa.sd, fa.gsd, ap, sd, gsd, np.arange(len(lib)), np.ones(len(lib), bool))
        for t in (0.0, 0.3, 0.5, 1.0):
            for level in range(7):
                for mirror in (False, True):
                    sim, lsim, csim = s.scores(t, level, mirror)
                    for v in (sim, lsim, csim):
                        # Rounding may pass 1 by a hair (float32 features: 1e-7), see
                        # test_known_bug_sim_exceeds_1_by_rounding.
                        tol = 1e-12 if dtype is np.float64 else 1e-6
                        assert np.all(np.isfinite(v)) and np.all(v >= 0) and np.all(v <= 1 + tol), (t, level, v)


@settings(max_examples=150, **SETTINGS)
@given(random_motion_clips())
def test_features_are_finite_and_sim_is_in_0_1_with_self_similarity_1(clip):
    f = features_or_refusal(clip)
    if f is None:
        return
    _check_sim(f, [f] + _library_features())
    s = score_library(f.ap, f.sd, f.gsd, f.ap[None], f.sd[None], f.gsd[None], np.zeros(1, int), np.ones(1, bool))
    for t in (0.0, 0.5, 1.0):
        for level in range(7):
            assert s.scores(t, level)[0][0] == pytest.approx(1.0, abs=1e-12), (t, level)
    m = f.mirrored()
    sm = score_library(m.ap, m.sd, m.gsd, m.ap[None], m.sd[None], m.gsd[None], np.zeros(1, int), np.ones(1, bool))
    assert sm.scores(0.5, 4)[0][0] == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=80, **SETTINGS)
@given(generated_bvh())
def test_features_of_generated_skeletons_are_finite_or_refused(gen):
    clip = parse_bvh(gen[-1], "gen.bvh")
    f = features_or_refusal(clip)
    if f is not None:
        _check_sim(f, [f] + _library_features()[:1])


# --------------------------------------------------------------------------- bugs fuzzing found (fixed)


def test_fixed_bug_channels_count_of_unicode_digits():
    text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3² Xposition Yposition Zposition\n}\n" \
           "MOTION\nFrames: 1\nFrame Time: 1\n1 2 3\n"
    with pytest.raises(MotionFileError):
        parse_bvh(text.encode("utf-8"), "a.bvh")


def test_fixed_bug_channels_count_of_5000_digits():
    text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS " + "9" * 5000 + " Xposition\n}\n"
    with pytest.raises(MotionFileError):
        parse_bvh(text.encode(), "a.bvh")


def test_fixed_bug_messages_quote_huge_joint_names_whole():
    name = "x" * 1_000_000
    for text in (f"HIERARCHY\nROOT {name}\nOFFSET 0 0 0\n", f"HIERARCHY\nROOT {name}\n{{\nJOINT {name}\n"):
        with pytest.raises(MotionFileError) as info:
            parse_bvh(text.encode(), "a.bvh")
        assert len(str(info.value)) < 1000


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_fixed_bug_large_positions_give_non_finite_features():
    base = spec_clips()[-1]
    motion = base.motion.copy()
    is_pos = np.array([ch.endswith("position") for chans in base.skeleton.channels for ch in chans])
    motion[:, np.flatnonzero(is_pos)[0]] += np.linspace(0, 1e200, base.n_frames)
    clip = Clip(base.skeleton, motion, base.frame_time, path="huge.bvh")
    try:
        f = compute_features(clip)
    except MotionFileError:
        return  # refusing it is right too
    assert np.isfinite(f.gsd).all()
    s = score_library(f.ap, f.sd, f.gsd, f.ap[None], f.sd[None], f.gsd[None], np.zeros(1, int), np.ones(1, bool))
    assert s.scores(0.5, 4)[0][0] == pytest.approx(1.0)


def test_fixed_bug_sim_exceeds_1_by_rounding():
    rng = np.random.default_rng(0)
    worst = 0.0
    for k in range(60):
        base = spec_clips()[k % 4]
        motion = rng.uniform(-720, 720, (int(rng.integers(1, 40)), base.skeleton.n_channels))
        try:
            f = compute_features(Clip(base.skeleton, motion, base.frame_time, path="r.bvh"))
        except MotionFileError:
            continue
        for dt in (np.float64, np.float32):
            s = score_library(f.ap, f.sd, f.gsd, f.ap.astype(dt)[None], f.sd.astype(dt)[None], f.gsd[None],
                              np.zeros(1, int), np.ones(1, bool))
            worst = max(worst, max(float(s.scores(1.0, level, True)[0][0]) for level in range(7)))
    assert worst <= 1.0, repr(worst)
