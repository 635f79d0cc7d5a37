"""Every number of ../shared/spec/vectors.json, reproduced to 1e-4 (METHOD.md §7)."""

import numpy as np
import pytest

from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.features import compute_features
from mocapsearch.core.similarity import score_library

from ..conftest import SPEC

TOL = 1e-4


def _clip_cases(vectors):
    return [(name, cv) for name, cv in vectors["clips"].items()]


@pytest.fixture(scope="module")
def features(vectors):
    out = {}
    for group in ("clips", "real"):
        for name, cv in vectors[group].items():
            path = SPEC / cv["file"]
            if not path.exists():
                pytest.skip(f"{path} missing")
            clip = read_bvh(path)
            out[name] = (clip, compute_features(clip))
    return out


def test_synthetic_clips_structure_and_positions(vectors, features):
    for name, cv in vectors["clips"].items():
        clip, feats = features[name]
        assert clip.skeleton.names == cv["joints"], name
        assert clip.skeleton.parents.tolist() == cv["parents"], name
        assert clip.n_frames == cv["frames"]
        assert clip.frame_time == pytest.approx(cv["frame_time"], abs=1e-9)
        for frame, expected in cv["positions"].items():
            got = clip.positions(frames=[int(frame)])[0]
            np.testing.assert_allclose(got, expected, atol=TOL, err_msg=f"{name} frame {frame}")


def test_synthetic_clips_features(vectors, features):
    for name, cv in vectors["clips"].items():
        _, f = features[name]
        assert f.roles.names == cv["roles"], name
        assert f.up == cv["up"], name
        np.testing.assert_allclose(f.radii, cv["radii"], atol=TOL, err_msg=name)
        assert f.scale == pytest.approx(cv["scale"], abs=TOL)
        for frame, expected in cv["local_positions"].items():
            np.testing.assert_allclose(f.local_positions[int(frame)], expected, atol=TOL, err_msg=name)
        np.testing.assert_allclose(f.ap, cv["AP"], atol=TOL, err_msg=name)
        np.testing.assert_allclose(f.sd, cv["SD"], atol=TOL, err_msg=name)
        np.testing.assert_allclose(f.gsd, cv["GSD"], atol=TOL, err_msg=name)


def _pair_scores(features, a, b, mirror=True):
    A, B = features[a][1], features[b][1]
    return score_library(A.ap, A.sd, A.gsd, B.ap[None], B.sd[None], B.gsd[None], [0], [True], mirror=mirror)


def test_synthetic_pairs(vectors, features):
    assert len(vectors["pairs"]) == 16
    for p in vectors["pairs"]:
        q = _pair_scores(features, p["a"], p["b"])
        where = f"{p['a']} vs {p['b']}"
        np.testing.assert_allclose(q.ls[0], p["level_sums"], atol=TOL, err_msg=where)
        assert q.cs[0] == pytest.approx(p["csim"], abs=TOL), where
        for key, value in p["sim"].items():
            t, level = key.split(",")
            got = q.scores(float(t[2:]), int(level[2:]))[0][0]
            assert got == pytest.approx(value, abs=TOL), f"{where} {key}"
        np.testing.assert_allclose(q.ls_mirror[0], p["mirror_level_sums"], atol=TOL, err_msg=where)
        assert q.scores(0.5, 4, mirror=True)[0][0] == pytest.approx(p["mirror_sim_t=0.5,L=4"], abs=TOL), where


def test_mirror_pair_is_exact(features):
    q = _pair_scores(features, "wave_right_cmu", "wave_left_cmu")
    assert q.scores(0.5, 4)[0][0] < 0.7  # the plain method tells left from right
    assert q.scores(0.5, 4, mirror=True)[0][0] == pytest.approx(1.0, abs=1e-9)


def test_real_clips(vectors, features):
    for name, cv in vectors["real"].items():
        clip, f = features[name]
        assert clip.n_frames == cv["frames"]
        assert f.roles.names == cv["roles"]
        np.testing.assert_allclose(f.radii, cv["radii"], atol=TOL)
        assert f.scale == pytest.approx(cv["scale"], abs=TOL)
        hand = clip.positions([clip.skeleton.index("Hand_R")], frames=[0])[0, 0]
        np.testing.assert_allclose(hand, cv["position_frame0_Hand_R"], atol=TOL)
        np.testing.assert_allclose(f.ap[:, :15], cv["AP_levels_0_to_3"], atol=TOL)
        np.testing.assert_allclose(f.gsd, cv["GSD"], atol=TOL)


def test_real_pairs(vectors, features):
    for p in vectors["real_pairs"]:
        q = _pair_scores(features, p["a"], p["b"])
        np.testing.assert_allclose(q.ls[0], p["level_sums"], atol=TOL)
        assert q.cs[0] == pytest.approx(p["csim"], abs=TOL)
        assert q.scores(0.5, 4)[0][0] == pytest.approx(p["sim_t=0.5,L=4"], abs=TOL)
        assert q.scores(0.5, 4, mirror=True)[0][0] == pytest.approx(p["mirror_sim_t=0.5,L=4"], abs=TOL)


def test_self_similarity_is_one_everywhere(features):
    for name, (_, f) in features.items():
        q = score_library(f.ap, f.sd, f.gsd, f.ap[None], f.sd[None], f.gsd[None], [0], [True])
        for t in (0, 0.3, 1):
            for level in range(7):
                assert q.scores(t, level)[0][0] == pytest.approx(1.0, abs=1e-12), name
