"""BVH reading: every way a file can be wrong gives one MotionFileError naming the file, the
line and the problem (METHOD.md §1); and files that are merely unusual are read right.

Bad inputs are built in ``tmp_path`` from a real Bandai-Namco clip, so each expected line
number is computed from how the file was made.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mocapsearch.core import bvh as bvh_module
from mocapsearch.core.bvh import parse_bvh, read_bvh, write_bvh
from mocapsearch.core.errors import MotionFileError

from ..conftest import SHARED  # (MOCAPSEARCH_SHARED, else ../shared)
REAL = SHARED / "data/bandai-namco-2/data/dataset-2_walk_normal_001.bvh"
SPEC_CLIPS = SHARED / "spec/clips"
VECTORS = SHARED / "spec/vectors.json"

if not REAL.is_file() or not SPEC_CLIPS.is_dir():
    pytest.skip(f"the shared data is not here ({SHARED}): these tests build their inputs from its clips",
                allow_module_level=True)

pytestmark = pytest.mark.realdata

ANY = object()  # "do not check the line number"


# --------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def real_bytes() -> bytes:
    return REAL.read_bytes()


@pytest.fixture(scope="module")
def real_clip():
    return read_bvh(REAL)


@pytest.fixture(scope="module")
def layout(real_bytes):
    """Where things are in the real file (0-based indices into its b"\\n"-split lines)."""
    lines = real_bytes.split(b"\n")
    motion = next(i for i, ln in enumerate(lines) if ln.strip() == b"MOTION")
    assert lines[motion + 1].strip().startswith(b"Frames:")
    assert lines[motion + 2].strip().startswith(b"Frame Time:")
    first_data = motion + 3
    data = [i for i in range(first_data, len(lines)) if lines[i].strip()]
    return {"lines": lines, "motion": motion, "first_data": first_data, "data": data,
            "n_frames": len(data)}


def lines_of(layout) -> list[bytes]:
    return list(layout["lines"])


def join(lines: list[bytes]) -> bytes:
    return b"\n".join(lines)


def write(tmp_path: Path, data: bytes, name: str = "clip.bvh") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def expect_error(path, phrase: str, line=ANY) -> MotionFileError:
    """read_bvh(path) raises exactly MotionFileError naming the file, the line and the problem."""
    with pytest.raises(MotionFileError) as info:
        read_bvh(path)
    err = info.value
    assert type(err) is MotionFileError, f"{type(err).__name__} instead of MotionFileError"
    assert os.fspath(path) in str(err)
    assert str(err).startswith(os.fspath(path))
    if line is not ANY:
        assert err.line == line, f"line {err.line}, expected {line}: {err}"
        if line is not None:
            assert f"{os.fspath(path)}:{line}:" in str(err)
    assert phrase.lower() in err.reason.lower(), f"{phrase!r} not in {err.reason!r}"
    return err


def replace_token(line: bytes, k: int, token: bytes) -> bytes:
    parts = line.split()
    parts[k] = token
    return b" ".join(parts)


# --------------------------------------------------------------------------- truncation


def test_truncated_in_the_middle_of_a_motion_line(tmp_path, layout):
    lines = lines_of(layout)
    k = layout["data"][99]  # frame 100 is cut
    cut = lines[k][: len(lines[k]) // 2].rsplit(b" ", 1)[0]
    path = write(tmp_path, join(lines[:k] + [cut]))
    err = expect_error(path, "truncated", line=k + 1)
    assert "frame 100" in err.reason


def test_truncated_mid_number_at_the_end_of_a_motion_line(tmp_path, layout):
    lines = lines_of(layout)
    k = layout["data"][99]
    cut = lines[k][: len(lines[k]) // 2]  # may end inside a number
    path = write(tmp_path, join(lines[:k] + [cut]))
    expect_error(path, "truncated", line=k + 1)


def test_truncated_inside_the_hierarchy_at_a_line_end(tmp_path, layout):
    lines = lines_of(layout)
    path = write(tmp_path, join(lines[:50]) + b"\n")
    err = expect_error(path, "ends inside the HIERARCHY", line=50)
    assert "truncated" in err.reason


def test_truncated_inside_the_hierarchy_mid_line(tmp_path, layout):
    lines = lines_of(layout)
    k = next(i for i in range(40, 80) if lines[i].strip().startswith(b"OFFSET"))
    cut = lines[k].rstrip().rsplit(b" ", 1)[0]  # OFFSET with two of its three numbers
    path = write(tmp_path, join(lines[:k] + [cut]))
    expect_error(path, "OFFSET needs 3 numbers, found 2", line=k + 1)


def test_file_ends_right_after_frame_time(tmp_path, layout):
    lines = lines_of(layout)
    path = write(tmp_path, join(lines[: layout["first_data"]]) + b"\n")
    err = expect_error(path, "ends before the first", line=layout["first_data"])  # the Frame Time line
    assert "truncated" in err.reason


def test_no_data_lines_gives_no_numpy_warning(tmp_path, layout, recwarn):
    lines = lines_of(layout)
    path = write(tmp_path, join(lines[: layout["first_data"]]) + b"\n\n  \n")
    expect_error(path, "ends before the first")
    assert not [w for w in recwarn if "loadtxt" in str(w.message)]


# --------------------------------------------------------------------------- bad frame lines


def test_frame_line_with_one_value_too_many(tmp_path, layout, real_clip):
    lines = lines_of(layout)
    k = layout["data"][99]
    lines[k] = lines[k].rstrip() + b" 1.0"
    path = write(tmp_path, join(lines))
    c = real_clip.skeleton.n_channels
    err = expect_error(path, f"has {c + 1} values", line=k + 1)
    assert f"{c} channels" in err.reason and "frame 100" in err.reason


def test_frame_line_with_one_value_too_few(tmp_path, layout, real_clip):
    lines = lines_of(layout)
    k = layout["data"][99]
    lines[k] = lines[k].rstrip().rsplit(b" ", 1)[0]
    path = write(tmp_path, join(lines))
    c = real_clip.skeleton.n_channels
    err = expect_error(path, f"has {c - 1} values", line=k + 1)
    assert f"{c} channels" in err.reason
    assert "truncated" not in err.reason  # it is not the end of the file


@pytest.mark.parametrize("token", [b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1e999"])
def test_non_finite_value(tmp_path, layout, token):
    lines = lines_of(layout)
    k = layout["data"][49]
    lines[k] = replace_token(lines[k], 7, token)
    path = write(tmp_path, join(lines))
    err = expect_error(path, "not finite", line=k + 1)
    assert "frame 50" in err.reason


@pytest.mark.parametrize("token", [b"abc", b"1,5", b"0x10", b"1.2.3", b"1_000", b"--1", b"\xe9"])
def test_non_numeric_token(tmp_path, layout, token):
    lines = lines_of(layout)
    k = layout["data"][49]
    lines[k] = replace_token(lines[k], 3, token)
    path = write(tmp_path, join(lines))
    err = expect_error(path, "is not a number", line=k + 1)
    assert "frame 50" in err.reason


def test_bad_offset_value(tmp_path, layout):
    lines = lines_of(layout)
    k = next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"OFFSET"))
    lines[k] = b"\tOFFSET 0.0 zero 0.0"
    path = write(tmp_path, join(lines))
    expect_error(path, "OFFSET value 'zero' is not a number", line=k + 1)


# --------------------------------------------------------------------------- MOTION header


def test_missing_motion_keyword(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    del lines[m]
    path = write(tmp_path, join(lines))
    expect_error(path, "expected MOTION", line=m + 1)  # the Frames: line, now where MOTION was


def test_missing_motion_section(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    path = write(tmp_path, join(lines[:m]) + b"\n")
    expect_error(path, "no MOTION section", line=m)  # the last line, the root's '}'


def test_frames_larger_than_the_data(tmp_path, layout):
    lines = lines_of(layout)
    n = layout["n_frames"]
    lines[layout["motion"] + 1] = f"Frames: {n + 10}".encode()
    path = write(tmp_path, join(lines))
    err = expect_error(path, f"declares {n + 10} frames", line=layout["data"][-1] + 1)
    assert f"ends after {n}" in err.reason


def test_frames_smaller_than_the_data(tmp_path, layout):
    lines = lines_of(layout)
    n = layout["n_frames"]
    lines[layout["motion"] + 1] = f"Frames: {n - 10}".encode()
    path = write(tmp_path, join(lines))
    err = expect_error(path, "more data lines", line=layout["data"][n - 10] + 1)
    assert f"{n - 10} frames" in err.reason


@pytest.mark.parametrize("with_data", [True, False])
def test_zero_frames(tmp_path, layout, with_data):
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 1] = b"Frames: 0"
    if not with_data:
        lines = lines[: m + 3] + [b""]
    path = write(tmp_path, join(lines))
    expect_error(path, "the clip has no frames", line=m + 2)


def test_negative_frame_count(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 1] = b"Frames: -5"
    path = write(tmp_path, join(lines))
    expect_error(path, "declares -5 frames: a frame count cannot be negative", line=m + 2)


def test_fractional_frame_count(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 1] = b"Frames: 27.5"
    path = write(tmp_path, join(lines))
    expect_error(path, "not a whole number", line=m + 2)


@pytest.mark.parametrize("value", [b"0", b"0.0", b"-0.0333333", b"nan", b"inf", b"-inf"])
def test_bad_frame_time(tmp_path, layout, value):
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 2] = b"Frame Time: " + value
    path = write(tmp_path, join(lines))
    # (inf is positive: it is said to be not finite; "nan must be a positive number" read oddly)
    expect_error(path, "frame time nan is not a number" if value == b"nan" else
                 "is not a finite number of seconds" if b"inf" in value else
                 "must be a positive number of seconds", line=m + 3)


@pytest.mark.parametrize("value", [b"1e5", b"1e300", b"2", b"1e-300", b"0.00005"])
def test_implausible_frame_time(tmp_path, layout, value):
    """A frame time no capture has is an error of the file: 1e5 s had the motion descriptor
    resample 48 frames to 141 million samples (the kernel killed the process), 1e300 raised
    numpy's ValueError mid-index."""
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 2] = b"Frame Time: " + value
    path = write(tmp_path, join(lines))
    err = expect_error(path, f"frame time {value.decode()} s is not that of a motion capture", line=m + 3)
    assert "between 0.0001 and 1 s" in err.reason


@pytest.mark.parametrize("value", [b"0.0001", b"1", b"0.008333"])
def test_frame_times_at_the_bounds_and_cmus_are_read(tmp_path, layout, value):
    lines = lines_of(layout)
    lines[layout["motion"] + 2] = b"Frame Time: " + value
    assert read_bvh(write(tmp_path, join(lines))).frame_time == float(value)


def test_an_emptied_frame_line_is_named(tmp_path, layout):
    """A frame's line emptied: the count falls one short, and the empty line is where."""
    lines = lines_of(layout)
    k = layout["data"][10]
    lines[k] = b""
    path = write(tmp_path, join(lines))
    n = len(layout["data"])
    expect_error(path, f"the header declares {n} frames but the file holds {n - 1}: this line between frames "
                       "is empty (a frame lost?)", line=k + 1)
    # Cut short as well, with a harmless empty line: more frames are missing than lines are
    # empty, so it is the cut that is named.
    short = lines_of(layout)[: layout["data"][30]]
    short.insert(layout["data"][2] + 1, b"")
    path = write(tmp_path, join(short), "short.bvh")
    expect_error(path, "the file ends after", line=ANY)


def test_a_joint_without_offset(tmp_path, layout):
    """A joint with no OFFSET line would be read at its parent's place, the skeleton changed
    without a word."""
    lines = lines_of(layout)
    j = next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT"))
    assert lines[j + 2].strip().startswith(b"OFFSET")
    name = lines[j].split(None, 1)[1].strip().decode()
    del lines[j + 2]
    path = write(tmp_path, join(lines))
    expect_error(path, f"joint '{name}' has no OFFSET line in its block", line=j + 1)


def test_a_joint_with_two_offsets(tmp_path, layout):
    lines = lines_of(layout)
    j = next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT"))
    lines.insert(j + 3, lines[j + 2])
    path = write(tmp_path, join(lines))
    expect_error(path, "a second OFFSET line for joint", line=j + 4)


def test_non_numeric_frame_time(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    lines[m + 2] = b"Frame Time: fast"
    path = write(tmp_path, join(lines))
    expect_error(path, "frame time 'fast' is not a number", line=m + 3)


def test_missing_frame_time(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    del lines[m + 2]
    path = write(tmp_path, join(lines))
    expect_error(path, "expected 'Frame Time", line=m + 3)


# --------------------------------------------------------------------------- HIERARCHY


def first_channels_line(lines) -> int:
    return next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"CHANNELS"))


def test_unknown_channel_name(tmp_path, layout):
    lines = lines_of(layout)
    k = first_channels_line(lines)
    lines[k] = lines[k].replace(b"Xrotation", b"Wrotation")
    path = write(tmp_path, join(lines))
    expect_error(path, "unknown channel 'Wrotation'", line=k + 1)


def test_channels_count_disagrees_with_names(tmp_path, layout):
    lines = lines_of(layout)
    k = first_channels_line(lines)
    assert b"CHANNELS 6" in lines[k]
    lines[k] = lines[k].replace(b"CHANNELS 6", b"CHANNELS 5")
    path = write(tmp_path, join(lines))
    expect_error(path, "says 5 channels but names 6", line=k + 1)


def test_channel_listed_twice(tmp_path, layout):
    lines = lines_of(layout)
    k = first_channels_line(lines)
    lines[k] = b"\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Xrotation"
    path = write(tmp_path, join(lines))
    expect_error(path, "Xrotation listed twice", line=k + 1)


def test_second_channels_line_in_one_joint(tmp_path, layout):
    lines = lines_of(layout)
    k = first_channels_line(lines)
    lines.insert(k + 1, b"\tCHANNELS 3 Zrotation Xrotation Yrotation")
    path = write(tmp_path, join(lines))
    expect_error(path, "second CHANNELS line", line=k + 2)


def test_duplicate_joint_names(tmp_path, layout):
    lines = lines_of(layout)
    joints = [i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT")]
    first_name = lines[joints[0]].split(None, 1)[1].strip()
    k = joints[3]
    lines[k] = lines[k].split(b"JOINT")[0] + b"JOINT " + first_name
    path = write(tmp_path, join(lines))
    err = expect_error(path, f"duplicate joint name {first_name.decode()!r}", line=k + 1)
    assert f"first on line {joints[0] + 1}" in err.reason


def test_extra_closing_brace(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    lines.insert(m, b"}")
    path = write(tmp_path, join(lines))
    expect_error(path, "unbalanced", line=m + 1)


def test_missing_closing_brace(tmp_path, layout):
    lines = lines_of(layout)
    m = layout["motion"]
    assert lines[m - 1].strip() == b"}"
    del lines[m - 1]
    path = write(tmp_path, join(lines))
    err = expect_error(path, "unbalanced", line=m)  # MOTION, one line up
    assert "1 '}' missing" in err.reason


def test_missing_opening_brace_of_a_joint(tmp_path, layout):
    lines = lines_of(layout)
    j = next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT"))
    assert lines[j + 1].strip() == b"{"
    del lines[j + 1]
    path = write(tmp_path, join(lines))
    # The OFFSET now follows the JOINT line; it must not be taken as the parent's.
    expect_error(path, "expected '{'", line=j + 2)


def test_not_starting_with_hierarchy(tmp_path, layout):
    lines = lines_of(layout)
    path = write(tmp_path, join(lines[1:]))
    expect_error(path, "does not start with HIERARCHY", line=1)


# --------------------------------------------------------------------------- not motion files at all


def test_binary_garbage(tmp_path):
    rng = np.random.default_rng(1234)
    data = bytearray(rng.integers(0, 256, 8192, dtype=np.uint8).tobytes())
    data[0:2] = b"\x89P"  # not a byte-order mark
    data[100] = 0
    data[3000] = 0
    path = write(tmp_path, bytes(data))
    expect_error(path, "binary", line=None)


def test_empty_file(tmp_path):
    path = write(tmp_path, b"")
    expect_error(path, "empty", line=None)


def test_whitespace_only_file(tmp_path):
    path = write(tmp_path, b"  \n\t\r\n\n   ")
    expect_error(path, "empty", line=None)


def test_whitespace_only_utf16_file(tmp_path):
    path = write(tmp_path, " \n\n ".encode("utf-16"))
    expect_error(path, "empty", line=None)


def test_directory_named_bvh(tmp_path):
    d = tmp_path / "x.bvh"
    d.mkdir()
    expect_error(d, "directory", line=None)


def test_nonexistent_file(tmp_path):
    expect_error(tmp_path / "nope.bvh", "no such file", line=None)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can read a file whatever its mode (and chmod needs POSIX)")
def test_unreadable_file(tmp_path, real_bytes):
    path = write(tmp_path, real_bytes)
    path.chmod(0)
    try:
        expect_error(path, "permission denied", line=None)
    finally:
        path.chmod(0o644)


def test_error_survives_pickling(tmp_path, layout):
    import pickle

    lines = lines_of(layout)
    lines[layout["data"][5]] += b" 1"
    path = write(tmp_path, join(lines))
    err = expect_error(path, "values")
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is MotionFileError and str(back) == str(err) and back.line == err.line


# --------------------------------------------------------------------------- unusual but valid files


def assert_same_clip(a, b, atol=0.0):
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.skeleton.parents, b.skeleton.parents)
    np.testing.assert_allclose(a.skeleton.offsets, b.skeleton.offsets, atol=atol, rtol=0)
    assert a.skeleton.channels == b.skeleton.channels
    assert len(a.skeleton.end_sites) == len(b.skeleton.end_sites)
    for (pa, oa), (pb, ob) in zip(a.skeleton.end_sites, b.skeleton.end_sites):
        assert pa == pb
        np.testing.assert_allclose(oa, ob, atol=atol, rtol=0)
    assert a.motion.shape == b.motion.shape
    np.testing.assert_allclose(a.motion, b.motion, atol=atol, rtol=0)
    assert a.frame_time == pytest.approx(b.frame_time)


def test_real_clip_reads(real_clip, layout):
    assert real_clip.n_frames == layout["n_frames"]
    assert real_clip.skeleton.names[:2] == ["joint_Root", "Hips"]
    assert all(len(c) == 6 for c in real_clip.skeleton.channels)
    assert real_clip.motion.shape == (layout["n_frames"], 6 * real_clip.skeleton.n_joints)
    assert real_clip.frame_time == pytest.approx(0.0333333)


def test_crlf_line_ends(tmp_path, real_bytes, real_clip):
    assert b"\r" not in real_bytes
    assert_same_clip(read_bvh(write(tmp_path, real_bytes.replace(b"\n", b"\r\n"))), real_clip)


def test_cr_only_line_ends(tmp_path, real_bytes, real_clip):
    assert_same_clip(read_bvh(write(tmp_path, real_bytes.replace(b"\n", b"\r"))), real_clip)


def test_crlf_error_line_numbers(tmp_path, layout):
    lines = lines_of(layout)
    k = layout["data"][20]
    lines[k] = replace_token(lines[k], 0, b"oops")
    path = write(tmp_path, b"\r\n".join(lines))
    expect_error(path, "not a number", line=k + 1)


def test_tabs_everywhere(tmp_path, real_bytes, real_clip):
    data = re.sub(rb"[ ]+", b"\t", real_bytes)  # 'End\tSite', 'Frame\tTime:', tab-separated values
    assert b" " not in data
    assert_same_clip(read_bvh(write(tmp_path, data)), real_clip)


def test_scientific_notation(tmp_path, layout, real_clip):
    lines = lines_of(layout)
    fmt = ["%.9e", "%.9E", "%+.9e"]
    for n, k in enumerate(layout["data"]):
        lines[k] = " ".join(fmt[n % 3] % v for v in real_clip.motion[n]).encode()
    clip = read_bvh(write(tmp_path, join(lines)))
    np.testing.assert_allclose(clip.motion, real_clip.motion, rtol=1e-9, atol=1e-12)
    assert b"e+" in lines[layout["data"][0]] and b"E" in lines[layout["data"][1]]


def test_utf8_bom(tmp_path, real_bytes, real_clip):
    assert_same_clip(read_bvh(write(tmp_path, b"\xef\xbb\xbf" + real_bytes)), real_clip)


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le-bom", "utf-16-be-bom"])
def test_utf16_with_bom(tmp_path, real_bytes, real_clip, encoding):
    text = real_bytes.decode("ascii")
    if encoding == "utf-16":
        data = text.encode("utf-16")
    elif encoding == "utf-16-le-bom":
        data = b"\xff\xfe" + text.encode("utf-16-le")
    else:
        data = b"\xfe\xff" + text.encode("utf-16-be")
    assert_same_clip(read_bvh(write(tmp_path, data)), real_clip)


def rename_joint(data: bytes, old: bytes, new: bytes) -> bytes:
    out, n = re.subn(rb"(JOINT\s+)" + re.escape(old) + rb"(\s*\n)", rb"\g<1>" + new + rb"\g<2>", data)
    assert n == 1
    return out


@pytest.mark.parametrize("encoding", ["latin-1", "utf-8"])
def test_non_ascii_joint_names(tmp_path, real_bytes, real_clip, encoding):
    data = rename_joint(real_bytes, b"Spine", "Hüfte Rücken".encode(encoding))
    data = rename_joint(data, b"Chest", "Brust°".encode(encoding))
    clip = read_bvh(write(tmp_path, data))
    names = list(real_clip.skeleton.names)
    names[names.index("Spine")] = "Hüfte Rücken"
    names[names.index("Chest")] = "Brust°"
    assert clip.skeleton.names == names
    np.testing.assert_array_equal(clip.motion, real_clip.motion)


def test_utf16_with_non_ascii_names(tmp_path, real_bytes):
    text = rename_joint(real_bytes, b"Spine", "脊椎".encode("utf-8")).decode("utf-8")
    clip = read_bvh(write(tmp_path, text.encode("utf-16")))
    assert "脊椎" in clip.skeleton.names


def test_joint_names_with_spaces(tmp_path, real_bytes):
    clip = read_bvh(write(tmp_path, rename_joint(real_bytes, b"Spine", b"Bip01 Spine")))
    assert "Bip01 Spine" in clip.skeleton.names


def test_blank_lines_in_motion(tmp_path, layout, real_clip):
    lines = lines_of(layout)
    for k in reversed(layout["data"][::10]):
        lines.insert(k, b"   ")
    assert_same_clip(read_bvh(write(tmp_path, join(lines))), real_clip)


def test_no_final_newline(tmp_path, real_bytes, real_clip):
    assert_same_clip(read_bvh(write(tmp_path, real_bytes.rstrip(b"\n"))), real_clip)


def test_parse_bvh_from_memory(real_bytes, real_clip):
    clip = parse_bvh(real_bytes)
    assert_same_clip(clip, real_clip)
    with pytest.raises(MotionFileError) as info:
        parse_bvh(b"HIERARCHY\n")
    assert str(info.value).startswith("<memory>")


@pytest.mark.parametrize("name", ["wave_right_cmu", "wave_left_cmu", "raise_both_bandai", "walk_zup_mixamo"])
def test_spec_clips_match_the_vectors(name):
    vec = json.loads(VECTORS.read_text())["clips"][name]
    clip = read_bvh(SHARED / "spec" / vec["file"])
    assert clip.n_frames == vec["frames"]
    assert clip.frame_time == pytest.approx(vec["frame_time"])
    assert clip.skeleton.names == vec["joints"]
    assert list(clip.skeleton.parents) == vec["parents"]
    for frame, expected in vec["positions"].items():
        got = clip.positions(frames=[int(frame)])[0]
        np.testing.assert_allclose(got, np.array(expected), atol=1e-4)


def test_three_and_six_channels_per_joint():
    clip = read_bvh(SPEC_CLIPS / "walk_zup_mixamo.bvh")
    counts = [len(c) for c in clip.skeleton.channels]
    assert counts[0] == 6 and set(counts[1:]) == {3}
    assert clip.motion.shape[1] == sum(counts)
    bandai = read_bvh(SPEC_CLIPS / "raise_both_bandai.bvh")
    assert {len(c) for c in bandai.skeleton.channels} == {6}
    assert bandai.motion.shape[1] == 6 * bandai.skeleton.n_joints


# --------------------------------------------------------------------------- forward kinematics by hand


def Rx(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


ROT = {"X": Rx, "Y": Ry, "Z": Rz}
ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def chain_bvh(order_a: str, order_b: str, motion: np.ndarray) -> bytes:
    """Root A (3 positions + rotations in order_a), joint B (rotations in order_b with a
    Yposition between the first and second), joint C (rotations in order_a), End Site."""
    ra = " ".join(f"{ax}rotation" for ax in order_a)
    rb = [f"{ax}rotation" for ax in order_b]
    rb.insert(1, "Yposition")
    text = (
        "HIERARCHY\n"
        "ROOT A\n{\n  OFFSET 1.0 2.0 3.0\n"
        f"  CHANNELS 6 Xposition Yposition Zposition {ra}\n"
        "  JOINT B\n  {\n    OFFSET 0.5 10.0 -2.0\n"
        f"    CHANNELS 4 {' '.join(rb)}\n"
        "    JOINT C\n    {\n      OFFSET 5.0 -1.0 2.5\n"
        f"      CHANNELS 3 {ra}\n"
        "      End Site\n      {\n        OFFSET 0.0 3.0 0.0\n      }\n"
        "    }\n  }\n}\n"
        f"MOTION\nFrames: {len(motion)}\nFrame Time: 0.04\n"
    )
    body = "\n".join(" ".join(repr(float(v)) for v in row) for row in motion)
    return (text + body + "\n").encode()


@pytest.mark.parametrize("order", ORDERS)
def test_every_rotation_order_against_hand_fk(tmp_path, order):
    other = ORDERS[(ORDERS.index(order) + 3) % 6]  # B uses another order: each joint has its own
    rng = np.random.default_rng(ORDERS.index(order))
    n = 5
    motion = np.column_stack([
        rng.uniform(-50, 50, (n, 3)),  # A positions
        rng.uniform(-180, 180, (n, 3)),  # A rotations in `order`
        rng.uniform(-180, 180, (n, 1)),  # B first rotation
        rng.uniform(-20, 20, (n, 1)),  # B Yposition
        rng.uniform(-180, 180, (n, 2)),  # B other rotations
        rng.uniform(-180, 180, (n, 3)),  # C rotations
    ])
    clip = read_bvh(write(tmp_path, chain_bvh(order, other, motion)))
    assert clip.skeleton.names == ["A", "B", "C"]
    assert list(clip.skeleton.parents) == [-1, 0, 1]
    pos = clip.positions()
    assert pos.shape == (n, 3, 3)
    for f in range(n):
        row = motion[f]
        # Root: position channels replace the whole OFFSET (1, 2, 3).
        pa = row[0:3]
        Ra = ROT[order[0]](row[3]) @ ROT[order[1]](row[4]) @ ROT[order[2]](row[5])
        # B: Yposition replaces the OFFSET's y only; it is applied before the rotations
        # although it is listed after the first.
        tb = np.array([0.5, row[7], -2.0])
        Rb = ROT[other[0]](row[6]) @ ROT[other[1]](row[8]) @ ROT[other[2]](row[9])
        pb = pa + Ra @ tb
        pc = pb + Ra @ Rb @ np.array([5.0, -1.0, 2.5])
        np.testing.assert_allclose(pos[f, 0], pa, atol=1e-9)
        np.testing.assert_allclose(pos[f, 1], pb, atol=1e-9)
        np.testing.assert_allclose(pos[f, 2], pc, atol=1e-9)


def test_rotation_is_intrinsic_not_extrinsic(tmp_path):
    """Listed Z then X means Rz·Rx (applied to a vector: X first); the reverse product differs."""
    motion = np.array([[0, 0, 0, 90, 90, 0, 0, 0, 0, 0, 0, 0, 0]], dtype=float)
    clip = read_bvh(write(tmp_path, chain_bvh("ZXY", "XYZ", motion)))
    # B's offset with Yposition 0 is (0.5, 0, -2): Rx(90) -> (0.5, 2, 0), then Rz(90) -> (-2, 0.5, 0).
    # (Rx(90)·Rz(90) would give (0, 2, 0.5).)
    np.testing.assert_allclose(clip.positions()[0, 1], [-2.0, 0.5, 0.0], atol=1e-9)


# --------------------------------------------------------------------------- shape and size


def test_multiple_roots(tmp_path):
    text = (
        "HIERARCHY\n"
        "ROOT R1\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        " JOINT A1\n {\n  OFFSET 0 1 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\n"
        "ROOT R2\n{\n OFFSET 10 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n"
        " JOINT A2\n {\n  OFFSET 2 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.5\n"
        "1 2 3 0 0 0 0 0 0 0 0 0 0 0 0\n"
        "1 2 3 90 0 0 0 0 0 90 0 0 0 0 0\n"
    )
    clip = read_bvh(write(tmp_path, text.encode()))
    assert clip.skeleton.names == ["R1", "A1", "R2", "A2"]
    assert list(clip.skeleton.parents) == [-1, 0, -1, 2]
    pos = clip.positions()
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 3, 3], [10, 0, 0], [12, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [0, 2, 3], [10, 0, 0], [10, 2, 0]], atol=1e-12)


def test_root_inside_a_joint_is_an_error(tmp_path):
    text = b"HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n ROOT B\n {\n"
    expect_error(write(tmp_path, text), "ROOT inside", line=5)


def deep_bvh(depth: int, frames: int = 2) -> bytes:
    parts = ["HIERARCHY\n", "ROOT J0\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation\n"]
    for i in range(1, depth):
        parts.append(f"JOINT J{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n")
    parts.append("End Site\n{\nOFFSET 0 1 0\n}\n")
    parts.append("}\n" * depth)
    channels = 6 + 3 * (depth - 1)
    rows = ["0 " * channels, "5 0 0 90 " + "0 " * (channels - 4)][:frames]
    parts.append(f"MOTION\nFrames: {frames}\nFrame Time: 0.1\n" + "\n".join(rows) + "\n")
    return "".join(parts).encode()


def test_thousand_level_deep_hierarchy(tmp_path):
    depth = 1000
    assert depth >= sys.getrecursionlimit() - 100  # a recursive parser or writer would fail here
    path = write(tmp_path, deep_bvh(depth))
    clip = read_bvh(path)
    assert clip.skeleton.n_joints == depth
    np.testing.assert_array_equal(clip.skeleton.parents, np.arange(depth) - 1)
    assert clip.skeleton.n_channels == 6 + 3 * (depth - 1)
    tip = clip.positions(joints=[depth - 1])[:, 0]
    np.testing.assert_allclose(tip[0], [0, depth - 1, 0], atol=1e-9)
    # Frame 1: root at x=5, turned 90° about Z: the chain points along -x.
    np.testing.assert_allclose(tip[1], [5 - (depth - 1), 0, 0], atol=1e-6)
    # The writer handles the depth too.
    out = tmp_path / "deep_out.bvh"
    write_bvh(out, clip)
    assert_same_clip(read_bvh(out), clip, atol=1e-6)


def test_rig_with_300_joints(tmp_path):
    chains, length = 23, 13  # 1 + 23 * 13 = 300 joints
    parts = ["HIERARCHY\nROOT Root\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation\n"]
    for c in range(chains):
        angle = 2 * np.pi * c / chains
        d = (float(np.cos(angle)), 0.0, float(np.sin(angle)))
        for k in range(length):
            parts.append(f"JOINT C{c}_{k}\n{{\nOFFSET {d[0]!r} {d[1]!r} {d[2]!r}\n"
                         "CHANNELS 3 Zrotation Xrotation Yrotation\n")
        parts.append("End Site\n{\nOFFSET 0 0 0\n}\n" + "}\n" * length)
    parts.append("}\n")
    n_ch = 6 + 3 * chains * length
    rng = np.random.default_rng(7)
    motion = np.zeros((4, n_ch))
    motion[:, :3] = rng.uniform(-5, 5, (4, 3))
    parts.append("MOTION\nFrames: 4\nFrame Time: 0.01\n")
    parts.append("\n".join(" ".join(repr(float(v)) for v in row) for row in motion) + "\n")
    clip = read_bvh(write(tmp_path, "".join(parts).encode()))
    assert clip.skeleton.n_joints == 300
    assert clip.motion.shape == (4, n_ch)
    c, k = 5, 12
    j = clip.skeleton.index(f"C{c}_{k}")
    assert clip.skeleton.parents[j] == j - 1
    assert clip.skeleton.parents[clip.skeleton.index(f"C{c}_0")] == 0
    angle = 2 * np.pi * c / chains
    expected = motion[:, :3] + (k + 1) * np.array([np.cos(angle), 0.0, np.sin(angle)])
    np.testing.assert_allclose(clip.positions(joints=[j])[:, 0], expected, atol=1e-9)


def test_clip_of_300000_frames_is_one_loadtxt_call(tmp_path, monkeypatch):
    n = 300_000
    header = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n"
        " CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        " JOINT Spine\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "  End Site\n  {\n   OFFSET 0 5 0\n  }\n }\n}\n"
        f"MOTION\nFrames: {n}\nFrame Time: 0.008333\n"
    ).encode()
    # 1,000 distinct frames repeated: frame f has Xposition f % 1000 and Zrotation (f % 1000) / 10.
    block_rows = np.zeros((1000, 9))
    block_rows[:, 0] = np.arange(1000)
    block_rows[:, 1] = 90.5
    block_rows[:, 3] = np.arange(1000) / 10
    block = "".join(" ".join(f"{v:g}" for v in row) + "\n" for row in block_rows).encode()
    path = write(tmp_path, header + block * (n // 1000))

    calls = []
    real_loadtxt = np.loadtxt

    def counting_loadtxt(*args, **kwargs):
        calls.append(1)
        return real_loadtxt(*args, **kwargs)

    def no_diagnosis(*args, **kwargs):  # the happy path never walks the lines
        raise AssertionError("the motion block was walked line by line")

    monkeypatch.setattr(bvh_module.np, "loadtxt", counting_loadtxt)
    monkeypatch.setattr(bvh_module, "_diagnose_motion", no_diagnosis)
    t0 = time.perf_counter()
    clip = read_bvh(path)
    elapsed = time.perf_counter() - t0
    assert len(calls) == 1
    assert clip.motion.shape == (n, 9)
    assert clip.motion[123_456, 0] == 456.0
    assert clip.motion[123_456, 3] == pytest.approx(45.6)
    assert clip.motion[-1, 0] == 999.0
    assert clip.motion[:, 1].min() == clip.motion[:, 1].max() == 90.5
    assert elapsed < 30, f"reading {n} frames took {elapsed:.1f} s"


def test_error_on_the_last_of_300000_frames_names_its_line(tmp_path):
    n = 300_000
    header = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\n"
        f"MOTION\nFrames: {n}\nFrame Time: 0.01\n"
    ).encode()
    header_lines = header.count(b"\n")
    path = write(tmp_path, header + b"1 2 3\n" * (n - 1) + b"1 2 x\n")
    expect_error(path, "'x' is not a number", line=header_lines + n)


# --------------------------------------------------------------------------- round trip


def test_round_trip_of_a_real_file(tmp_path, real_clip):
    out = tmp_path / "copy.bvh"
    write_bvh(out, real_clip)
    back = read_bvh(out)
    assert back.skeleton.names == real_clip.skeleton.names
    np.testing.assert_array_equal(back.skeleton.parents, real_clip.skeleton.parents)
    np.testing.assert_allclose(back.skeleton.offsets, real_clip.skeleton.offsets, atol=1e-6, rtol=0)
    np.testing.assert_allclose(back.motion, real_clip.motion, atol=1e-6, rtol=0)
    assert_same_clip(back, real_clip, atol=1e-6)
    np.testing.assert_allclose(back.positions(frames=slice(0, 5)), real_clip.positions(frames=slice(0, 5)),
                               atol=1e-3)


@pytest.mark.parametrize("name", ["wave_right_cmu", "raise_both_bandai", "walk_zup_mixamo"])
def test_round_trip_of_spec_clips(tmp_path, name):
    clip = read_bvh(SPEC_CLIPS / f"{name}.bvh")
    out = tmp_path / f"{name}.bvh"
    write_bvh(out, clip, precision=9)
    assert_same_clip(read_bvh(out), clip, atol=1e-8)


# --------------------------------------------------------------------------- the hierarchy cache


@pytest.mark.parametrize("cold", [True, False])
def test_a_hierarchy_seen_before_gives_the_same_errors_and_lines(tmp_path, layout, cold):
    """A file whose HIERARCHY was parsed before skips it (parse_header's cache); its MOTION
    header and motion lines are still checked, with the same line numbers."""
    lines = lines_of(layout)
    m = layout["motion"]
    bad = list(lines)
    bad[m + 1] = b"Frames: -3"
    short = list(lines)
    short[layout["data"][5]] = b"1 2 3"
    if cold:
        bvh_module._HIERARCHIES.clear()
    else:
        read_bvh(REAL)  # the hierarchy is cached now
        assert bvh_module._HIERARCHIES
    expect_error(write(tmp_path, join(bad), "a.bvh"), "frames", line=m + 2)
    expect_error(write(tmp_path, join(short), "b.bvh"), "frame 6 has 3 values", line=layout["data"][5] + 1)


def test_clips_of_one_hierarchy_share_a_read_only_skeleton(real_bytes):
    bvh_module._HIERARCHIES.clear()
    a = parse_bvh(real_bytes, "a.bvh")
    b = parse_bvh(real_bytes.replace(b"Frames:", b"frames:", 1), "b.bvh")  # another header text below MOTION
    assert a.skeleton is b.skeleton and b.n_frames == a.n_frames
    with pytest.raises(ValueError):
        a.skeleton.offsets[0, 0] = 1.0  # a change would reach every clip that shares it
    # Another hierarchy is parsed on its own.
    c = parse_bvh(real_bytes.replace(b"Hips", b"Pelvis"), "c.bvh")
    assert c.skeleton is not a.skeleton and c.skeleton.names[1] == "Pelvis"
