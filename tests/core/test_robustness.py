"""Nothing lost, nothing crashes (issue 5): bad files, interrupted work and hostile input.

- A library holding every kind of bad file (built in ``tmp_path`` from the real clips) is
  indexed: every good file is indexed and every bad one is listed with its reason.
- An indexer killed with SIGKILL at random moments leaves an index that opens and holds only
  complete, correct entries; the next run finishes the job.
- A damaged index file is detected (never a crash) and rebuilt without touching the clips.
- A read-only library's index goes to the user's cache folder, and the user is told.
- An export that runs out of space or hits a read-only folder leaves nothing behind; names with
  spaces and non-ASCII characters round-trip.
- Huge inputs (``MOCAPSEARCH_SLOW=1``): a clip of a million frames is indexed within a stated
  memory bound.

Single-file cases with exact line numbers are in test_bvh_errors.py and test_asf.py; this file
builds the library-level corpus.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mocapsearch.core import bvh as bvh_module
from mocapsearch.core.asf import write_asf_amc
from mocapsearch.core.bvh import read_bvh
from mocapsearch.core.errors import IndexFileError, MotionFileError, RoleMappingError
from mocapsearch.core.index import ALL_COLUMNS, index_library, read_index
from mocapsearch.core.loading import load_clip

from ..conftest import BN2, SPEC, need

REAL_NAME = "dataset-2_walk_normal_001.bvh"
SLOW = os.environ.get("MOCAPSEARCH_SLOW") == "1"
slow = [pytest.mark.slow, pytest.mark.skipif(not SLOW, reason="huge input: set MOCAPSEARCH_SLOW=1")]


def real_path() -> Path:
    return need(BN2 / "data" / REAL_NAME)


# --------------------------------------------------------------------------- the corpus


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _motion_line(lines: list[bytes]) -> int:
    return next(i for i, ln in enumerate(lines) if ln.strip() == b"MOTION")


def _data_lines(lines: list[bytes]) -> list[int]:
    m = _motion_line(lines)
    return [i for i in range(m + 3, len(lines)) if lines[i].strip()]


def _replace_token(line: bytes, k: int, token: bytes) -> bytes:
    parts = line.split()
    parts[k] = token
    return b" ".join(parts)


def _rename_joint(data: bytes, old: bytes, new: bytes) -> bytes:
    out, n = re.subn(rb"(JOINT\s+)" + re.escape(old) + rb"(\s*\n)", rb"\g<1>" + new + rb"\g<2>", data)
    assert n == 1
    return out


def deep_bvh(depth: int) -> bytes:
    parts = ["HIERARCHY\nROOT J0\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation\n"]
    parts += [f"JOINT J{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(1, depth)]
    parts.append("End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * depth)
    channels = 6 + 3 * (depth - 1)
    parts.append("MOTION\nFrames: 2\nFrame Time: 0.1\n" + ("0 " * channels + "\n") * 2)
    return "".join(parts).encode()


def bvh_truncation_points(data: bytes, n: int, seed: int) -> list[int]:
    """``n`` seeded cut points that always leave a detectably broken file: anywhere before the
    last frame line (a cut inside the last line's last number keeps its value count, and no
    reader can tell; a cut at the very end only drops the final newline)."""
    last_line_start = data.rstrip(b"\n").rfind(b"\n") + 1
    rng = np.random.default_rng(seed)
    return sorted(int(c) for c in rng.choice(last_line_start, size=n, replace=False))


def amc_truncation_points(amc: bytes, n: int, seed: int) -> list[int]:
    """Seeded cut points of an AMC that a reader can see (its files have no frame count):
    inside a frame number, or from the start to the end of any bone line but a frame's last,
    of frames 2 and on. (A cut at a frame's end, or inside the last number of its last line,
    leaves a valid shorter file.)"""
    offsets, pos = [], 0
    lines = amc.split(b"\n")
    for ln in lines:
        offsets.append(pos)
        pos += len(ln) + 1
    frame_starts = [i for i, ln in enumerate(lines) if ln.strip().isdigit()]
    choices = []
    for k, i in enumerate(frame_starts[1:], 1):
        end = frame_starts[k + 1] if k + 1 < len(frame_starts) else len(lines)
        bones = [j for j in range(i + 1, end) if lines[j].strip()]
        choices += range(offsets[i] + 1, offsets[i] + len(lines[i]) + 1)
        for j in bones[:-1]:
            choices += range(offsets[j], offsets[j] + len(lines[j]) + 1)
    rng = np.random.default_rng(seed)
    return sorted(int(c) for c in rng.choice(choices, size=n, replace=False))


def asf_truncation_points(asf: bytes, n: int, seed: int) -> list[int]:
    """Seeded cut points of an ASF: anywhere before the end of its final ``end``."""
    last = asf.rstrip().rfind(b"end")
    assert asf[last:].strip() == b"end"
    rng = np.random.default_rng(seed)
    return sorted(int(c) for c in rng.choice(last + 3, size=n, replace=False))


class Corpus:
    """A library folder of good and bad motion files, and what indexing it must give."""

    def __init__(self, root: Path):
        self.root = root
        self.good: set[str] = set()
        self.bad: dict[str, str] = {}  # relpath -> phrase its reason must hold (lower case; a|b: either)
        self.unreadable: set[str] = set()  # files the tests make unreadable by patching open
        self.unscannable: set[str] = set()  # not even a file: a folder, a loop, a pipe

    def add(self, rel: str, data: bytes, phrase: str | None) -> Path:
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
        if phrase is None:
            self.good.add(rel)
        else:
            self.bad[rel] = phrase.lower()
        return p


def build_corpus(root: Path, truncations: int = 30) -> Corpus:
    """Every kind of bad input of issue 5, made from real clips, plus good files beside them."""
    real = real_path().read_bytes()
    wave = (need(SPEC) / "clips" / "wave_right_cmu.bvh").read_bytes()
    c = Corpus(root)
    lines = _lines(real)
    m = _motion_line(lines)
    data = _data_lines(lines)
    n_channels = read_bvh(real_path()).skeleton.n_channels

    def edited(fn) -> bytes:
        ls = list(lines)
        fn(ls)
        return b"\n".join(ls)

    # Good files, some of them unusual.
    c.add("good/walk.bvh", real, None)
    c.add("good/wave cmu.bvh", wave, None)
    c.add("good/Grüße 日本語.bvh", real, None)
    c.add(os.fsdecode(b"good/caf\xe9 latin-1 name.bvh"), wave, None)  # a file name that is not UTF-8
    c.add("good/utf16 names.bvh", _rename_joint(real, b"Spine", "脊椎".encode()).decode().encode("utf-16"), None)
    c.add("good/latin1 names.bvh", _rename_joint(real, b"Spine", "Hüfte".encode("latin-1")), None)

    # Truncated at seeded random points.
    for k, cut in enumerate(bvh_truncation_points(real, truncations, seed=5)):
        c.add(f"bvh/truncated/cut_{k:02d}_at_{cut}.bvh", real[:cut], "truncated")
    # Broken frame lines and headers.
    c.add("bvh/one value too many.bvh", edited(lambda ls: ls.__setitem__(data[9], ls[data[9]].rstrip() + b" 1.0")),
          f"has {n_channels + 1} values")
    c.add("bvh/nan.bvh", edited(lambda ls: ls.__setitem__(data[20], _replace_token(ls[data[20]], 4, b"nan"))),
          "not finite")
    c.add("bvh/inf.bvh", edited(lambda ls: ls.__setitem__(data[21], _replace_token(ls[data[21]], 5, b"-inf"))),
          "not finite")
    c.add("bvh/no MOTION.bvh", edited(lambda ls: ls.__delitem__(m)), "expected MOTION")
    c.add("bvh/MOTION twice.bvh", edited(lambda ls: ls.insert(m, b"MOTION")), "expected 'Frames")
    c.add("bvh/motion block twice.bvh", real + b"\n".join(lines[m:]), "more data lines")
    c.add("bvh/zero frames.bvh", edited(lambda ls: ls.__setitem__(m + 1, b"Frames: 0")), "no frames")
    c.add("bvh/negative frame time.bvh", edited(lambda ls: ls.__setitem__(m + 2, b"Frame Time: -0.0333")),
          "must be a positive number")
    c.add("bvh/zero frame time.bvh", edited(lambda ls: ls.__setitem__(m + 2, b"Frame Time: 0")),
          "must be a positive number")
    ch = next(i for i, ln in enumerate(lines) if ln.strip().startswith(b"CHANNELS"))
    c.add("bvh/unknown channel.bvh", edited(lambda ls: ls.__setitem__(ch, ls[ch].replace(b"Xrotation", b"Wrotation"))),
          "unknown channel 'Wrotation'")
    joints = [i for i, ln in enumerate(lines) if ln.strip().startswith(b"JOINT")]
    first = lines[joints[0]].split(None, 1)[1].strip()
    c.add("bvh/duplicate joint.bvh",
          edited(lambda ls: ls.__setitem__(joints[4], ls[joints[4]].split(b"JOINT")[0] + b"JOINT " + first)),
          "duplicate joint name")
    c.add("bvh/deep 1000 levels.bvh", deep_bvh(1000), "cannot find the joint(s)")
    c.add("bvh/10 MB frame line.bvh",
          edited(lambda ls: ls.__setitem__(data[0], b" ".join([b"1.5"] * 2_600_000))), "frame 1 has 2600000 values")
    c.add("bvh/10 MB single line.bvh", bytes(np.random.default_rng(3).integers(33, 127, 10_000_000, dtype=np.uint8)),
          "not a BVH file")
    garbage = bytearray(np.random.default_rng(4).integers(0, 256, 65536, dtype=np.uint8).tobytes())
    garbage[:2] = b"\x89P"
    c.add("bvh/binary garbage.bvh", bytes(garbage), "binary")
    c.add("bvh/utf-16 without BOM.bvh", real.decode().encode("utf-16-le"), "binary")
    c.add("bvh/empty.bvh", b"", "empty")
    c.add("bvh/only whitespace.bvh", b"\n  \t\r\n", "empty")
    c.add("bvh/UPPER CASE.BVH", b"not a clip\n", "not a BVH file")
    c.add("bvh/unreadable.bvh", real, "permission denied")
    c.unreadable.add("bvh/unreadable.bvh")
    (root / "bvh" / "folder.bvh").mkdir()
    (root / "bvh" / "folder.bvh" / "inside.bvh").write_bytes(wave)
    c.good.add("bvh/folder.bvh/inside.bvh")  # the folder's own files are scanned
    c.bad["bvh/folder.bvh"] = "is a directory"
    c.unscannable.add("bvh/folder.bvh")
    os.symlink("self loop.bvh", root / "bvh" / "self loop.bvh")
    c.bad["bvh/self loop.bvh"] = "too many levels of symbolic links"
    c.unscannable.add("bvh/self loop.bvh")
    os.symlink("nowhere/gone.bvh", root / "bvh" / "dangling.bvh")
    c.bad["bvh/dangling.bvh"] = "does not exist|no such file"
    c.unscannable.add("bvh/dangling.bvh")
    os.symlink("..", root / "bvh" / "cycle")  # a folder loop: not followed
    os.symlink("..", root / "bvh" / "cycle.bvh")  # a folder loop named like a clip
    c.bad["bvh/cycle.bvh"] = "is a directory"
    c.unscannable.add("bvh/cycle.bvh")
    os.mkfifo(root / "bvh" / "pipe.bvh")  # reading it would wait forever
    c.bad["bvh/pipe.bvh"] = "not a regular file"
    c.unscannable.add("bvh/pipe.bvh")

    # ASF/AMC: a good pair written from the real clip, and its bad variants.
    pair = root / "asf" / "good"
    pair.mkdir(parents=True)
    write_asf_amc(read_bvh(real_path()), pair / "walk.asf", pair / "walk.amc", precision=8)
    asf, amc = (pair / "walk.asf").read_bytes(), (pair / "walk.amc").read_bytes()
    c.good.add("asf/good/walk.amc")

    def add_pair(rel_amc: str, asf_data: bytes | None, amc_data: bytes, phrase: str | None):
        p = c.add(rel_amc, amc_data, phrase)
        if asf_data is not None:
            p.with_suffix(".asf").write_bytes(asf_data)

    c.add("asf/utf16/walk.amc", amc, None)
    (root / "asf" / "utf16" / "walk.asf").write_bytes(asf.decode().encode("utf-16"))
    for k, cut in enumerate(amc_truncation_points(amc, 10, seed=6)):
        add_pair(f"asf/amc truncated/cut_{k:02d}_at_{cut}.amc", asf, amc[:cut], "truncated|sequence is broken")
    for k, cut in enumerate(asf_truncation_points(asf, 10, seed=7)):
        add_pair(f"asf/asf truncated/cut_{k:02d}_at_{cut}.amc", asf[:cut], amc, "")
    amc_lines = amc.split(b"\n")
    root_line = next(i for i, ln in enumerate(amc_lines) if ln.startswith(b"root "))
    bone_line = root_line + 1
    bone = amc_lines[bone_line].split()[0]

    def amc_edit(fn) -> bytes:
        ls = list(amc_lines)
        fn(ls)
        return b"\n".join(ls)

    add_pair("asf/bad/one value too many.amc", asf,
             amc_edit(lambda ls: ls.__setitem__(root_line, ls[root_line] + b" 1")), "has 7 values")
    add_pair("asf/bad/nan.amc", asf, amc_edit(lambda ls: ls.__setitem__(bone_line, _replace_token(ls[bone_line], 1, b"nan"))),
             "not finite")
    add_pair("asf/bad/unknown bone.amc", asf,
             amc_edit(lambda ls: ls.__setitem__(bone_line, ls[bone_line].replace(bone, b"tail", 1))), "unknown bone 'tail'")
    add_pair("asf/bad/frames out of order.amc", asf, amc.replace(b"\n3\n", b"\n4\n", 1), "sequence is broken")
    add_pair("asf/bad/empty amc.amc", asf, b"", "empty")
    add_pair("asf/bad/empty asf.amc", b"", amc, "empty")
    add_pair("asf/bad/binary.amc", asf, bytes(garbage), "binary")
    add_pair("asf/bad/huge frame number.amc", asf, amc.replace(b"\n1\n", b"\n" + b"9" * 5000 + b"\n", 1), "too large")
    asf_text = asf.decode()
    names = re.findall(r"name (\S+)", asf_text)
    add_pair("asf/bad/duplicate bone.amc", asf_text.replace(f"name {names[2]}\n", f"name {names[1]}\n", 1).encode(),
             amc, "defined twice")
    add_pair("asf/bad/hierarchy without end.amc", re.sub(r"\n\s*end\s*$", "\n", asf_text).encode(), amc,
             "not closed with 'end'")
    add_pair("asf/bad/deep 1000 bones.amc", deep_asf(1000), b":FULLY-SPECIFIED\n1\nroot 0 0 0 0 0 0\n",
             "cannot find the joint(s)")
    (root / "asf" / "no skeleton").mkdir(parents=True)
    c.add("asf/no skeleton/alone.amc", amc, "cannot find the skeleton")
    (root / "asf" / "bad" / "folder.amc").mkdir()
    c.bad["asf/bad/folder.amc"] = "is a directory"
    c.unscannable.add("asf/bad/folder.amc")
    return c


def deep_asf(depth: int) -> bytes:
    out = [":version 1.10", ":units", "  angle deg", ":root", "  order TX TY TZ RX RY RZ", "  axis XYZ",
           "  position 0 0 0", "  orientation 0 0 0", ":bonedata"]
    for i in range(1, depth):
        out += ["  begin", f"    name b{i}", "    direction 0 1 0", "    length 1", "    axis 0 0 0 XYZ",
                "    dof rx", "  end"]
    out += [":hierarchy", "  begin", "    root b1"] + [f"    b{i} b{i + 1}" for i in range(1, depth - 1)] + ["  end", ""]
    return "\n".join(out).encode()


def says(reason: str, phrase: str) -> bool:
    return any(p in reason.lower() for p in phrase.split("|"))


@contextlib.contextmanager
def unreadable(paths):
    """``open`` of these files raises PermissionError, as for a file we may not read (we run
    as root here, and root reads a file whatever its mode)."""
    real_open = open
    wanted = {os.path.abspath(p) for p in paths}

    def fake_open(file, *args, **kwargs):
        if isinstance(file, (str, bytes, os.PathLike)) and os.path.abspath(os.fsdecode(file)) in wanted:
            raise PermissionError(errno.EACCES, "Permission denied", os.fsdecode(file))
        return real_open(file, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(bvh_module, "open", fake_open, raising=False)  # read_bytes' open
    try:
        yield
    finally:
        mp.undo()


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Corpus:
    return build_corpus(tmp_path_factory.mktemp("corpus") / "library")


@pytest.mark.realdata
def test_every_bad_file_gives_a_motion_file_error(corpus):
    """Each bad file alone: exactly MotionFileError (or its RoleMappingError), naming the file."""
    root = corpus.root
    with unreadable([root / p for p in corpus.unreadable]):
        for rel, phrase in sorted(corpus.bad.items()):
            path = root / rel
            with pytest.raises(MotionFileError) as info:
                load_clip(path)
                from mocapsearch.core.features import compute_features

                compute_features(load_clip(path))
            err = info.value
            assert type(err) in (MotionFileError, RoleMappingError), rel
            assert str(err).startswith(str(path)) or rel.endswith(".amc"), f"{rel}: {err}"
            assert says(err.reason, phrase), f"{rel}: {phrase!r} not in {err.reason!r}"
    for rel in corpus.good:
        if rel.endswith(".bvh") or rel.endswith(".amc"):
            load_clip(root / rel)


@pytest.mark.realdata
def test_indexing_the_corpus_lists_every_bad_file_and_indexes_every_good_one(corpus, tmp_path):
    root = corpus.root
    with unreadable([root / p for p in corpus.unreadable]):
        t0 = time.perf_counter()
        rep = index_library(root, index_path=tmp_path / "index.h5", jobs=1)
        elapsed = time.perf_counter() - t0
    # Files that failed are rows of the index; what is not even a file is a scan error.
    failed = dict(rep.failures)
    assert set(failed) == set(corpus.bad) - corpus.unscannable, set(failed) ^ (set(corpus.bad) - corpus.unscannable)
    assert {p for p, _ in rep.scan_errors} == corpus.unscannable
    table, _ = read_index(rep.index_path)
    indexed = {p for p, e in zip(table["path"], table["error"]) if not e}
    assert indexed == corpus.good
    assert rep.clips == len(corpus.good) + len(corpus.bad) - len(corpus.unscannable)
    for rel, why in rep.scan_errors:
        assert says(why, corpus.bad[rel]), f"{rel}: {corpus.bad[rel]!r} not in {why!r}"
    for rel, why in failed.items():
        # The file first (an AMC's ASF when the fault is there), then its line and the reason.
        assert why.startswith((rel + ":", rel[:-4] + ".asf:")), why
        assert says(why, corpus.bad[rel]), f"{rel}: {corpus.bad[rel]!r} not in {why!r}"
        assert "unexpected error" not in why and len(why) < 700, why
    # The features of good files are finite; failed rows carry none.
    valid = table.valid
    assert np.isfinite(table["ap"][valid]).all() and np.isfinite(table["gsd"][valid]).all()
    assert not table["ap"][~valid].any()
    assert elapsed < 60
    # The next run reads only the file that could not be read (readable now: it is indexed);
    # the rest is reused, and the same failures are listed.
    again = index_library(root, index_path=tmp_path / "index.h5", jobs=1)
    assert again.indexed == len(corpus.unreadable)
    assert again.reused == rep.clips - len(corpus.unreadable)
    assert {p for p, _ in again.failures} == set(corpus.bad) - corpus.unreadable - corpus.unscannable
    assert again.removed == 0


def test_the_cli_lists_the_bad_files_of_a_library(tmp_path, capsys):
    from mocapsearch.core.cli import main

    wave = need(SPEC) / "clips" / "wave_right_cmu.bvh"
    lib = tmp_path / "lib"
    lib.mkdir()
    shutil.copy(wave, lib / "good.bvh")
    (lib / "empty.bvh").write_bytes(b"")
    (lib / "dir.bvh").mkdir()
    os.symlink("loop.bvh", lib / "loop.bvh")
    assert main(["index", str(lib), "--jobs", "1", "-q"]) == 3  # some files failed
    out = capsys.readouterr().out
    assert "4 files: 1 indexed, 3 failed;" in out  # a folder and a link loop are listed too
    listed = out.split("3 file(s) could not be indexed:\n", 1)[1].strip().splitlines()
    assert sorted(x.strip() for x in listed) == [
        "dir.bvh: is a directory, not a motion file",
        "empty.bvh: the file is empty",
        "loop.bvh: cannot be read: Too many levels of symbolic links",
    ]


# --------------------------------------------------------------------------- interrupted indexing


def assert_rows_equal(table, ref) -> None:
    """Every row of ``table`` is complete and equal, in every column, to ``ref``'s row of its path."""
    pos = {p: i for i, p in enumerate(ref["path"])}
    assert set(table["path"]) <= set(pos), set(table["path"]) - set(pos)
    rows = [pos[p] for p in table["path"]]
    for c in ALL_COLUMNS:
        a, b = table[c], ref[c][rows]
        if a.dtype == object:
            assert list(a) == list(b), c
        else:
            np.testing.assert_array_equal(a, b, err_msg=c)


_KILL_SCRIPT = """
import sys
from mocapsearch.core.index import index_library
index_library(sys.argv[1], index_path=sys.argv[2], jobs=1, checkpoint_seconds=float(sys.argv[3]))
print("finished")
"""


def _start_indexer(lib, cache, checkpoint=0.05):
    return subprocess.Popen([sys.executable, "-c", _KILL_SCRIPT, str(lib), str(cache), str(checkpoint)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob("*.tmp")) if folder.is_dir() else []


@pytest.mark.realdata
def test_twenty_sigkills_of_a_real_run_lose_nothing(tmp_path):
    """SIGKILL at 20 random moments of indexing bandai-namco-2 (240 clips, one process, a
    checkpoint every 0.05 s): after each, the index opens and holds only complete entries equal
    to a reference index, the next run goes on from them, and a last run finishes the job."""
    lib = need(BN2)
    ref_path = tmp_path / "reference.h5"
    index_library(lib, index_path=ref_path, jobs=2)
    ref, _ = read_index(ref_path)
    assert len(ref) == 240

    cache = tmp_path / "cache" / "index.h5"
    t0 = time.perf_counter()
    proc = _start_indexer(lib, cache)
    out, err = proc.communicate(timeout=300)
    full_run = time.perf_counter() - t0
    assert proc.returncode == 0 and b"finished" in out, err.decode()
    cache.unlink()

    rng = np.random.default_rng(2024)
    kills = resets = 0
    held: set[str] = set()
    history = []
    while kills < 20:
        assert resets < 20, f"only {kills} kills landed in {resets} runs that finished first"
        # A random moment of this run: its start-up (about a third of a full run), scanning,
        # reading, checkpoints; a resumed run has only the rest of the work to do.
        delay = float(rng.uniform(0.05, full_run * (0.3 + 0.7 * (240 - len(held)) / 240)))
        proc = _start_indexer(lib, cache)
        time.sleep(delay)
        killed = proc.poll() is None
        if killed:
            proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=300)
        if not killed:
            assert proc.returncode == 0 and b"finished" in out, err.decode()
        if cache.exists():
            table, _ = read_index(cache)  # opens (never a damaged file)
            assert_rows_equal(table, ref)  # only complete, correct entries
            assert held <= set(table["path"]), "a kill lost rows an earlier run had written"
            held = set(table["path"])
        # At most the killed writer's own temporary is left; the next write removes it.
        assert len(_temporaries(cache.parent)) <= 1, _temporaries(cache.parent)
        history.append((round(delay, 2), killed, len(held)))
        if killed:
            kills += 1
        else:  # this run finished the job: start again from nothing for more kills
            assert len(held) == 240
            cache.unlink()
            held = set()
            resets += 1
    assert any(0 < n < 240 for _, k, n in history if k), history  # kills landed mid-run too
    print(f"{kills} kills, {resets} runs finished first; (delay, killed, rows held): {history}")
    rep = index_library(lib, index_path=cache, jobs=1)
    assert rep.reused == len(held) and rep.indexed == 240 - len(held)
    final, _ = read_index(cache)
    assert_rows_equal(final, ref)
    assert list(final["path"]) == list(ref["path"])
    assert _temporaries(cache.parent) == []


# --------------------------------------------------------------------------- damaged index files


def _motion_files_state(root: Path) -> dict:
    return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(root.rglob("*.bvh"))}


@pytest.mark.realdata
def test_byte_flips_in_the_index_are_detected_or_harmless(small_library, tmp_path):
    """A byte changed at 10 seeded offsets of the index file: reading either raises
    IndexFileError or gives exactly the written table (every column is checksummed), and the
    next indexing run rebuilds an index equal to the reference, never touching a clip."""
    path = tmp_path / "index.h5"
    index_library(small_library, index_path=path, jobs=1)
    ref, _ = read_index(path)
    data = path.read_bytes()
    clips = _motion_files_state(small_library)
    rng = np.random.default_rng(10)
    outcomes = []
    for off in sorted(rng.choice(len(data), size=10, replace=False)):
        damaged = bytearray(data)
        damaged[off] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(damaged))
        try:
            table, _ = read_index(path)
        except IndexFileError as exc:
            assert str(path) in str(exc)
            outcomes.append("detected")
        else:
            assert_rows_equal(table, ref)
            assert len(table) == len(ref)
            outcomes.append("harmless")
        rep = index_library(small_library, index_path=path, jobs=1)
        assert (rep.rebuilt.startswith("the old index is")) == (outcomes[-1] == "detected"), (off, rep.rebuilt)
        final, _ = read_index(path)
        assert_rows_equal(final, ref)
        assert len(final) == len(ref)
    assert "detected" in outcomes, outcomes
    assert _motion_files_state(small_library) == clips


@pytest.mark.realdata
@pytest.mark.parametrize("keep", [0, 8, 0.5, 0.9])
def test_a_truncated_index_is_detected_and_rebuilt(small_library, tmp_path, keep):
    path = tmp_path / "index.h5"
    index_library(small_library, index_path=path, jobs=1)
    ref, _ = read_index(path)
    data = path.read_bytes()
    path.write_bytes(data[: int(keep * len(data)) if isinstance(keep, float) else keep])
    with pytest.raises(IndexFileError):
        read_index(path)
    clips = _motion_files_state(small_library)
    rep = index_library(small_library, index_path=path, jobs=1)
    assert rep.rebuilt.startswith("the old index is") and rep.indexed == len(ref)
    assert_rows_equal(read_index(path)[0], ref)
    assert _motion_files_state(small_library) == clips


def test_an_index_whose_arrays_claim_to_be_huge_is_an_index_file_error(tmp_path):
    """A garbled shape must not run the reader out of memory or crash it."""
    import h5py

    path = tmp_path / "index.h5"
    from mocapsearch.core.index import IndexTable, write_index

    write_index(path, IndexTable(), {})
    with h5py.File(path, "a") as f:
        del f["features/ap"]
        f.create_dataset("features/ap", shape=(2 ** 40, 5, 127), dtype="f4", chunks=(1, 5, 127))
    with pytest.raises(IndexFileError):
        read_index(path)


# --------------------------------------------------------------------------- mounts (root only)


def _run(*cmd) -> bool:
    return subprocess.run(cmd, capture_output=True).returncode == 0


@contextlib.contextmanager
def mounted(kind: str, target: Path, source: Path | None = None, size: str = "64k"):
    """A real tiny tmpfs (``kind="tmpfs"``) or a read-only bind mount of ``source``
    (``kind="ro"``) at ``target``; the test is skipped where mounting is not allowed."""
    target.mkdir(parents=True, exist_ok=True)
    if sys.platform != "linux" or os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("mounting a file system needs root on Linux")
    if kind == "tmpfs":
        ok = _run("mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(target))
    else:
        ok = _run("mount", "--bind", str(source), str(target))
        if ok and not _run("mount", "-o", "remount,ro,bind", str(target)):
            _run("umount", str(target))
            ok = False
    if not ok:
        pytest.skip(f"cannot mount a {kind} here")
    try:
        yield target
    finally:
        if not _run("umount", str(target)):
            _run("umount", "-l", str(target))


# --------------------------------------------------------------------------- read-only libraries


def _spec_library(dest: Path, names=("wave_right_cmu", "wave_left_cmu", "walk_zup_mixamo")) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copy(need(SPEC) / "clips" / f"{n}.bvh", dest / f"{n}.bvh")
    return dest


def _pretend_read_only(monkeypatch, folder: Path) -> None:
    """os.access says "not writable" under ``folder`` (root may write anywhere)."""
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, *a, **k: False if str(p).startswith(str(folder))
                        and m == os.W_OK else real(p, m, *a, **k))


def test_cli_tells_where_the_index_of_a_read_only_library_goes(tmp_path, monkeypatch, capsys):
    from mocapsearch.core.cli import main

    lib = _spec_library(tmp_path / "lib")
    _pretend_read_only(monkeypatch, lib)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert main(["index", str(lib), "--jobs", "1", "-q"]) == 0
    out, err = capsys.readouterr()
    cache = tmp_path / "cache" / "mocapsearch" / "libraries"
    notes = [ln for ln in err.splitlines() if ln.startswith("note: ")]
    assert len(notes) == 1 and "read-only" in notes[0] and str(lib) in notes[0], err
    folder = notes[0].rsplit("kept in ", 1)[1].strip()
    assert folder.startswith(str(cache)) and (Path(folder) / "index.h5").is_file()
    assert f"index: {folder}/index.h5" in out
    assert not (lib / ".mocapsearch").exists()
    # A query indexes nothing new, says the same, and ranks.
    assert main(["query", str(lib / "wave_left_cmu.bvh"), "-l", str(lib), "-q"]) == 0
    out, err = capsys.readouterr()
    assert "read-only" in err and "wave_right_cmu.bvh" in out


def test_cli_on_a_really_read_only_mount(tmp_path):
    lib = _spec_library(tmp_path / "src")
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    with mounted("ro", tmp_path / "ro", lib) as ro:
        p = subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", "index", str(ro), "--jobs", "1"],
                           capture_output=True, text=True, env=env, timeout=120)
        assert p.returncode == 0, p.stderr
        assert f"note: the library folder {ro} is read-only; its index is kept in {tmp_path / 'cache'}" in p.stderr
        assert "3 files: 3 indexed, 0 failed;" in p.stdout
        assert sorted(os.listdir(ro)) == sorted(os.listdir(lib))


# --------------------------------------------------------------------------- export


def _rows(names):
    from mocapsearch.core.library import ResultRow

    return [ResultRow(k + 1, k, n, 0.9 - k / 10, 0.8, 0.7, "wave") for k, n in enumerate(names)]


def _export_library(tmp_path: Path) -> tuple[Path, list[str]]:
    lib = tmp_path / "lib"
    lib.mkdir()
    names = ["walk with spaces.bvh", "Grüße ü.bvh", "日本語 クリップ.bvh", os.fsdecode(b"caf\xe9 latin-1.bvh"),
             "x" * 240 + ".bvh"]
    spec = sorted((need(SPEC) / "clips").glob("*.bvh"))
    for k, n in enumerate(names):
        shutil.copy(spec[k % len(spec)], lib / n)
    return lib, names


def test_export_round_trips_names_with_spaces_and_non_ascii(tmp_path):
    from mocapsearch.core.export import plan_export, run_export

    lib, names = _export_library(tmp_path)
    dest = tmp_path / "exported ü 日本"
    written = run_export(plan_export(str(lib), _rows(names), str(dest), str(lib / names[0]), 0.5, 4))
    assert len(written) == len(names) + 1
    assert sorted(os.listdir(dest)) == sorted(names + ["mocapsearch-export.json"])
    for n in names:
        assert (dest / n).read_bytes() == (lib / n).read_bytes()
    raw = (dest / "mocapsearch-export.json").read_bytes()
    text = raw.decode("utf-8")  # valid UTF-8
    assert "Grüße ü.bvh" in text and "日本語 クリップ.bvh" in text  # as characters, not \\u escapes
    manifest = json.loads(text)
    assert [c["file"] for c in manifest["clips"]] == names
    assert [c["path"] for c in manifest["clips"]] == names
    # The Latin-1 name reads back to its bytes.
    assert os.fsencode(manifest["clips"][3]["file"]) == b"caf\xe9 latin-1.bvh"


def _assert_nothing_left(dest: Path, before: set[str]):
    assert set(os.listdir(dest)) == before, set(os.listdir(dest)) ^ before


@pytest.mark.parametrize("fail_at", [0, 2, 4])
def test_a_full_disk_midway_leaves_nothing_simulated(tmp_path, monkeypatch, fail_at):
    """ENOSPC in the middle of copying the ``fail_at``-th clip (half of it written)."""
    from mocapsearch.core import export as export_module
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    dest = tmp_path / "dest"
    dest.mkdir()
    (dest / names[0]).write_text("already here: never touched")
    before = set(os.listdir(dest))
    calls = []
    real_copy = shutil.copyfile

    def full_disk(src, dst, *a, **k):
        calls.append(dst)
        if len(calls) - 1 == fail_at:
            with open(src, "rb") as fi, open(dst, "wb") as fo:
                data = fi.read()
                fo.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), dst)
        return real_copy(src, dst, *a, **k)

    monkeypatch.setattr(export_module.shutil, "copyfile", full_disk)
    plan = plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4)
    with pytest.raises(ExportError) as info:
        run_export(plan)
    assert "No space left on device" in str(info.value) and "nothing was left behind" in str(info.value)
    _assert_nothing_left(dest, before)
    assert (dest / names[0]).read_text() == "already here: never touched"


def test_a_full_disk_while_writing_the_manifest_leaves_nothing(tmp_path, monkeypatch):
    from mocapsearch.core import export as export_module
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    dest = tmp_path / "dest"
    real_open = open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[:10])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    monkeypatch.setattr(export_module, "open", lambda f, mode="r", *a, **k: Full(real_open(f, mode, *a, **k)),
                        raising=False)
    with pytest.raises(ExportError, match="No space left on device"):
        run_export(plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4))
    assert not dest.exists()  # (it made the folder: that goes too)


def test_an_export_to_a_file_says_it_is_a_file(tmp_path):
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    target = tmp_path / "a-file"
    target.write_text("mine")
    with pytest.raises(ExportError) as info:
        run_export(plan_export(str(lib), _rows(names), str(target), "q.bvh", 0.5, 4))
    assert str(info.value) == f"{target}: export failed (it is a file, not a folder); nothing was written"
    assert target.read_text() == "mine"


def test_an_interrupted_export_leaves_nothing(tmp_path, monkeypatch):
    from mocapsearch.core import export as export_module
    from mocapsearch.core.export import plan_export, run_export

    lib, names = _export_library(tmp_path)
    dest = tmp_path / "dest"
    real_copy = shutil.copyfile
    calls = []

    def interrupted(src, dst, *a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_copy(src, dst, *a, **k)

    monkeypatch.setattr(export_module.shutil, "copyfile", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_export(plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4))
    assert not dest.exists()  # (it made the folder: that goes too)


def test_a_read_only_target_gives_a_clear_error_simulated(tmp_path, monkeypatch):
    from mocapsearch.core import export as export_module
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    dest = tmp_path / "dest"
    dest.mkdir()

    def read_only(src, dst, *a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), dst)

    monkeypatch.setattr(export_module.shutil, "copyfile", read_only)
    with pytest.raises(ExportError, match="Read-only file system"):
        run_export(plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4))
    assert os.listdir(dest) == []


def test_a_really_full_tmpfs_leaves_nothing(tmp_path):
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    assert sum((lib / n).stat().st_size for n in names) > 128 * 1024
    with mounted("tmpfs", tmp_path / "small", size="128k") as dest:
        (dest / "keep.txt").write_text("mine")
        with pytest.raises(ExportError) as info:
            run_export(plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4))
        assert "No space left on device" in str(info.value)
        assert os.listdir(dest) == ["keep.txt"] and (dest / "keep.txt").read_text() == "mine"
        # What fits exports whole.
        written = run_export(plan_export(str(lib), _rows(names[1:2]), str(dest), "q.bvh", 0.5, 4))
        assert (dest / names[1]).read_bytes() == (lib / names[1]).read_bytes() and len(written) == 2


def test_a_really_read_only_target_leaves_nothing(tmp_path):
    from mocapsearch.core.export import ExportError, plan_export, run_export

    lib, names = _export_library(tmp_path)
    (tmp_path / "target").mkdir()
    with mounted("ro", tmp_path / "ro", tmp_path / "target") as dest:
        with pytest.raises(ExportError, match="Read-only file system"):
            run_export(plan_export(str(lib), _rows(names), str(dest), "q.bvh", 0.5, 4))
        assert os.listdir(dest) == []


# --------------------------------------------------------------------------- huge inputs

_PEAK_SCRIPT = """
import resource, sys, time
from mocapsearch.core.index import index_library
t0 = time.perf_counter()
rep = index_library(sys.argv[1], index_path=sys.argv[2], jobs=1)
print(rep.clips, rep.frames, len(rep.failures), time.perf_counter() - t0,
      resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


@pytest.mark.parametrize("frames", [1_000_000], ids=["1M frames"])
@pytest.mark.slow
@pytest.mark.skipif(not SLOW, reason="huge input: set MOCAPSEARCH_SLOW=1")
def test_a_clip_of_a_million_frames_indexes_within_bounded_memory(tmp_path, frames):
    """wave_right_cmu.bvh (31 joints, 60 channels) repeated to a million frames, 562 MB.

    Files over 64 MB are indexed by streaming (core/streaming.py): chunks of 8 MB of motion
    lines, FK and the features' statistics accumulated, nothing kept per frame. Peak RSS of
    the indexing process, measured here: 190 MB for this 562 MB clip (it was 3.3 GB when the
    whole clip was held). The bound asserted, 400 MB, does not depend on the clip's length.
    """
    src = (need(SPEC) / "clips" / "wave_right_cmu.bvh").read_bytes()
    lines = src.split(b"\n")
    m = _motion_line(lines)
    rows = [ln for ln in lines[m + 3:] if ln.strip()]
    lib = tmp_path / "huge"
    lib.mkdir()
    path = lib / "million.bvh"
    with open(path, "wb") as fh:
        fh.write(b"\n".join(lines[:m + 1] + [b"Frames: %d" % frames, lines[m + 2]]) + b"\n")
        block = b"\n".join(rows) + b"\n"
        for _ in range(frames // len(rows)):
            fh.write(block)
        fh.write(b"".join(r + b"\n" for r in rows[:frames % len(rows)]))
    size = path.stat().st_size
    p = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT, str(lib), str(tmp_path / "index.h5")],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    clips, n, failed, seconds, peak = p.stdout.split()
    assert (int(clips), int(n), int(failed)) == (1, frames, 0)
    peak = int(peak)
    print(f"{frames} frames, {size / 1e6:.0f} MB: indexed in {float(seconds):.1f} s, peak RSS "
          f"{peak / 1e6:.0f} MB = {peak / size:.1f} x the file")
    assert peak < 400e6, f"peak RSS {peak / 1e6:.0f} MB for a {size / 1e6:.0f} MB clip"
    table, _ = read_index(tmp_path / "index.h5")
    assert table["frames"][0] == frames and np.isfinite(table["ap"]).all()
