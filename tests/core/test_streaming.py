"""Huge BVH files are indexed chunk by chunk: same features as the whole-clip path, same errors."""

import numpy as np
import pytest

import mocapsearch.core.index as index_mod
from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.errors import MotionFileError
from mocapsearch.core.features import compute_features
from mocapsearch.core.index import index_library, read_index
from mocapsearch.core.streaming import stream_bvh_features

from ..conftest import BN1, BN2, SPEC, need

CLIPS = ["clips/wave_right_cmu.bvh", "clips/raise_both_bandai.bvh", "clips/walk_zup_mixamo.bvh"]


def real_clips():
    return sorted((need(BN2) / "data").glob("*.bvh"))[::48] + sorted((need(BN1) / "data").glob("*.bvh"))[::58]


@pytest.mark.parametrize("chunk", [700, 5000, 1 << 22])
def test_streamed_features_equal_the_whole_clip_ones(chunk):
    for path in [SPEC / c for c in CLIPS] + real_clips():
        ref = compute_features(read_bvh(path))
        got = stream_bvh_features(path, chunk_bytes=chunk)
        assert got is not None, path
        f, n_frames, frame_time, n_joints, _ = got
        assert n_frames == ref.local_positions.shape[0]
        assert f.up == ref.up and f.roles.joints == ref.roles.joints
        np.testing.assert_array_equal(f.ap, ref.ap)
        np.testing.assert_allclose(f.sd, ref.sd, atol=1e-12)
        np.testing.assert_allclose(f.gsd, ref.gsd, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(f.radii, ref.radii)


def test_degenerate_frames_across_chunk_boundaries(tmp_path):
    # Upper arms on one point (the upper body frame is degenerate) in frames 10..29 of a clip
    # cut into chunks of a few frames: those frames borrow frame 9's body frame across chunks.
    from mocapsearch.core.bvh import write_bvh

    clip = read_bvh(need(SPEC / "clips" / "raise_both_bandai.bvh"))  # 6 channels on every joint
    sk = clip.skeleton
    for name in ("Shoulder_L", "Shoulder_R", "UpperArm_L", "UpperArm_R"):
        start = sk.channel_slice(sk.index(name)).start
        clip.motion[10:30, start:start + 3] = 0.0  # position channels: both arms at the chest
    la, ra = sk.index("UpperArm_L"), sk.index("UpperArm_R")
    pos = clip.positions([la, ra])
    assert np.allclose(pos[10:30, 0], pos[10:30, 1]) and not np.allclose(pos[:10, 0], pos[:10, 1])
    path = tmp_path / "degenerate.bvh"
    write_bvh(path, clip)
    ref = compute_features(read_bvh(path))
    for chunk in (400, 1500):
        got = stream_bvh_features(path, chunk_bytes=chunk)[0]
        np.testing.assert_array_equal(got.ap, ref.ap)
        np.testing.assert_allclose(got.sd, ref.sd, atol=1e-12)
        np.testing.assert_allclose(got.gsd, ref.gsd, rtol=1e-9)


@pytest.mark.parametrize("damage", ["extra value", "truncated", "nan", "too many frames"])
def test_errors_in_a_later_chunk_name_the_same_line(tmp_path, damage):
    lines = (need(SPEC) / "clips" / "wave_right_cmu.bvh").read_text().splitlines()
    first = next(k for k, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1
    k = first + 40  # well past the first chunks of 700 bytes
    if damage == "extra value":
        lines[k] += " 1.0"
    elif damage == "nan":
        lines[k] = lines[k].replace("0.000000", "nan", 1)
    elif damage == "truncated":
        lines = lines[:k] + [lines[k][: len(lines[k]) // 2]]
    else:
        lines += lines[-2:]
    path = tmp_path / "bad.bvh"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionFileError) as whole:
        read_bvh(path)
    with pytest.raises(MotionFileError) as streamed:
        stream_bvh_features(path, chunk_bytes=700)
    assert str(streamed.value) == str(whole.value)


def test_the_index_streams_big_files_and_stores_the_same_row(tmp_path, monkeypatch, small_library):
    whole = index_library(small_library, index_path=tmp_path / "whole.h5", jobs=1)
    monkeypatch.setattr(index_mod, "STREAM_BYTES", 1000)  # every file counts as huge
    calls = []
    real = index_mod.stream_bvh_features
    monkeypatch.setattr(index_mod, "stream_bvh_features", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    streamed = index_library(small_library, index_path=tmp_path / "streamed.h5", jobs=1)
    assert len(calls) == whole.clips == streamed.clips
    a, b = read_index(tmp_path / "whole.h5")[0], read_index(tmp_path / "streamed.h5")[0]
    for col in ("path", "hash", "frames", "frame_time", "joints", "up", "roles", "label"):
        assert list(a[col]) == list(b[col]), col
    np.testing.assert_array_equal(a["ap"], b["ap"])
    np.testing.assert_allclose(a["sd"], b["sd"], atol=1e-6)
    np.testing.assert_allclose(a["gsd"], b["gsd"], rtol=1e-9)
