"""The ``mocapsearch`` command line, driven in-process through ``main(argv)`` and once as a
real subprocess, over a small Bandai-Namco library copied into ``tmp_path``."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mocapsearch.core.bvh import read_bvh
from mocapsearch.core import cli as cli_module
from mocapsearch.core.cli import main

from ..conftest import SHARED  # (MOCAPSEARCH_SHARED, else ../shared beside the checkout)

BANDAI = SHARED / "data/bandai-namco-2"

if not (BANDAI / "data").is_dir() or not (BANDAI / "cfg/content_label.txt").is_file():
    pytest.skip(f"the Bandai-Namco clips are not here ({BANDAI}): the CLI tests copy a library from them",
                allow_module_level=True)

pytestmark = pytest.mark.realdata

ACTIONS = ("walk", "run", "wave-both-hands")
STYLES = ("normal", "active")
TAKES = 2
N_CLIPS = len(ACTIONS) * len(STYLES) * TAKES  # 12

MAP_LINE = re.compile(r"^mAP \d\.\d{3}  P@10 \d\.\d{3}  R-precision \d\.\d{3}$")


def _chosen_clips() -> list[Path]:
    out = []
    for action in ACTIONS:
        for style in STYLES:
            takes = sorted((BANDAI / "data").glob(f"dataset-2_{action}_{style}_*.bvh"))[:TAKES]
            assert len(takes) == TAKES, (action, style)
            out += takes
    return out


def make_library(root: Path) -> Path:
    """<root>/cfg/content_label.txt and <root>/data/*.bvh + *.json."""
    (root / "data").mkdir(parents=True)
    shutil.copytree(BANDAI / "cfg", root / "cfg")
    for bvh in _chosen_clips():
        shutil.copy2(bvh, root / "data" / bvh.name)
        shutil.copy2(bvh.with_suffix(".json"), root / "data" / bvh.with_suffix(".json").name)
    return root


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> Path:
    """A library shared by the tests that only read it (indexed once, by the first user)."""
    return make_library(tmp_path_factory.mktemp("shared") / "lib")


@pytest.fixture
def fresh_lib(tmp_path) -> Path:
    return make_library(tmp_path / "lib")


@pytest.fixture(scope="module")
def outside_query(tmp_path_factory) -> Path:
    """A copy of one library clip outside the library (so it is not left out of its results)."""
    src = sorted((BANDAI / "data").glob("dataset-2_walk_normal_*.bvh"))[0]
    dst = tmp_path_factory.mktemp("query") / src.name
    shutil.copy2(src, dst)
    return dst


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_exit(capsys, *argv) -> tuple[int, str, str]:
    """For argparse errors and --help, which end in SystemExit."""
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return info.value.code, out, err


def assert_one_error_line(rc, out, err, *phrases):
    assert rc == 2
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mocapsearch: error:"), err
    for p in phrases:
        assert p in lines[0], (p, lines[0])


def query_json(capsys, clip, library, *extra) -> dict:
    rc, out, err = run(capsys, "query", clip, "--library", library, "--json", *extra)
    assert rc == 0, err
    assert "Traceback" not in err
    return json.loads(out)


# --------------------------------------------------------------------------- index


def test_index_prints_the_summary_and_writes_the_default_cache(capsys, fresh_lib):
    rc, out, err = run(capsys, "index", fresh_lib)
    assert rc == 0, err
    lines = out.splitlines()
    frames = sum(read_bvh(p).n_frames for p in (fresh_lib / "data").glob("*.bvh"))
    m = re.match(r"^(\d+) files: (\d+) indexed, (\d+) failed; (\d+) frames, .* in (\d+\.\d+) s$", lines[0])
    assert m, lines[0]
    assert (int(m[1]), int(m[2]), int(m[3]), int(m[4])) == (N_CLIPS, N_CLIPS, 0, frames)
    cache = fresh_lib / ".mocapsearch" / "index.h5"
    assert cache.is_file()
    assert lines[1] == f"index: {cache}"
    assert "could not be indexed" not in out
    # A second run reads nothing again.
    rc, out, err = run(capsys, "index", fresh_lib, "--jobs", "1")
    assert rc == 0
    assert f"0 read, {N_CLIPS} unchanged" in out


def test_index_cache_option_puts_the_index_there(capsys, fresh_lib, tmp_path):
    cache = tmp_path / "elsewhere" / "my.h5"
    rc, out, err = run(capsys, "index", fresh_lib, "--cache", cache, "--jobs", "1")
    assert rc == 0, err
    assert cache.is_file()
    assert f"index: {cache}" in out
    assert not (fresh_lib / ".mocapsearch").exists()
    # query and evaluate use it too, and still write nothing beside the library.
    q = next((fresh_lib / "data").glob("*.bvh"))
    rc, out, err = run(capsys, "query", q, "--library", fresh_lib, "--cache", cache, "--json")
    assert rc == 0, err
    assert len(json.loads(out)["results"]) == 10
    assert not (fresh_lib / ".mocapsearch").exists()


def test_index_lists_broken_files_and_indexes_the_good_ones(capsys, fresh_lib):
    good = sorted((fresh_lib / "data").glob("*.bvh"))[0]
    lines = good.read_bytes().split(b"\n")
    (fresh_lib / "data" / "broken_take.bvh").write_bytes(b"\n".join(lines[:200]) + b"\n1.0 2.0")
    (fresh_lib / "data" / "empty_take.bvh").write_bytes(b"")
    rc, out, err = run(capsys, "index", fresh_lib)
    assert rc == 3, err  # written and searchable, but not whole: a script can tell
    assert "Traceback" not in err
    assert out.splitlines()[0].startswith(f"{N_CLIPS + 2} files: {N_CLIPS} indexed, 2 failed;")
    assert "2 file(s) could not be indexed:" in out
    broken = [ln for ln in out.splitlines() if "broken_take.bvh" in ln]
    assert len(broken) == 1
    assert broken[0].strip().startswith("data/broken_take.bvh:201:")
    assert "truncated" in broken[0]
    empty = [ln for ln in out.splitlines() if "empty_take.bvh" in ln]
    assert len(empty) == 1 and "empty" in empty[0].split("empty_take.bvh")[1]
    # The good clips are searchable, the broken ones never appear in results.
    data = query_json(capsys, good, fresh_lib, "--top", "50")
    paths = [r["path"] for r in data["results"]]
    assert len(paths) == N_CLIPS - 1
    assert not any("broken" in p or "empty" in p for p in paths)
    # A query says that some of the library is not searched.
    rc, out, err = run(capsys, "query", good, "--library", fresh_lib)
    assert rc == 0 and err.startswith("note: 2 file(s) of the library could not be indexed and are not ranked")
    # A folder named like a clip counts as a failed file for both commands.
    (fresh_lib / "data" / "folder.bvh").mkdir()
    rc, out, err = run(capsys, "index", fresh_lib)
    assert "3 failed" in out.splitlines()[0]
    rc, out, err = run(capsys, "query", good, "--library", fresh_lib)
    assert err.startswith("note: 3 file(s) of the library could not be indexed")
    # ... and the command that lists them is the one of this index.
    cache = fresh_lib.parent / "my index.h5"
    rc, out, err = run(capsys, "query", good, "--library", fresh_lib, "--cache", cache)
    assert f"(mocapsearch index {fresh_lib} --cache '{cache}' lists them and why)" in err


def test_a_library_opened_through_a_symbolic_link_knows_its_own_clip(capsys, fresh_lib, tmp_path):
    link = tmp_path / "link"
    os.symlink(fresh_lib, link)
    clip = sorted((fresh_lib / "data").glob("*.bvh"))[0]
    for library in (link, fresh_lib):
        data = query_json(capsys, clip, library, "--top", "50")
        assert "data/" + clip.name not in [r["path"] for r in data["results"]]  # the query is left out
        assert len(data["results"]) == N_CLIPS - 1
    data = query_json(capsys, link / "data" / clip.name, fresh_lib, "--top", "50")
    assert "data/" + clip.name not in [r["path"] for r in data["results"]]


def test_index_lists_a_directory_named_like_a_clip(capsys, fresh_lib):
    (fresh_lib / "data" / "folder.bvh").mkdir()
    rc, out, err = run(capsys, "index", fresh_lib, "--jobs", "1")
    assert rc == 3, err
    assert "1 file(s) could not be indexed:" in out
    assert any("data/folder.bvh" in ln and "directory" in ln for ln in out.splitlines())
    assert out.splitlines()[0].startswith(f"{N_CLIPS + 1} files: {N_CLIPS} indexed, 1 failed;")


def test_index_of_a_missing_folder(capsys, tmp_path):
    rc, out, err = run(capsys, "index", tmp_path / "nowhere")
    assert_one_error_line(rc, out, err, "nowhere")


# --------------------------------------------------------------------------- query


def test_query_json(capsys, lib):
    q = sorted((lib / "data").glob("dataset-2_run_*.bvh"))[0]
    data = query_json(capsys, q, lib, "--method", "paper")
    assert {"query", "t", "level", "results"} <= set(data)
    assert data["query"] == str(q)
    assert data["method"] == "paper" and data["t"] == 0.5 and data["level"] == 4
    results = data["results"]
    assert len(results) == 10  # the default --top
    for r in results:
        assert {"path", "sim", "lsim", "csim"} <= set(r)
        assert not os.path.isabs(r["path"]) and "\\" not in r["path"]
        assert (lib / r["path"]).is_file()
        assert 0.0 <= r["sim"] <= 1.0 + 1e-12 and 0.0 <= r["lsim"] <= 1.0 + 1e-12 and 0.0 <= r["csim"] <= 1.0 + 1e-12
        assert r["sim"] == pytest.approx(0.5 * r["lsim"] + 0.5 * r["csim"], abs=1e-9)
    sims = [r["sim"] for r in results]
    assert sims == sorted(sims, reverse=True)
    assert [r.get("rank") for r in results] == list(range(1, 11))
    # The query, a clip of this library, is left out of its own results.
    assert q.relative_to(lib).as_posix() not in [r["path"] for r in results]
    # The nearest clip is another run.
    assert "_run_" in results[0]["path"]


def test_query_text_says_how_the_enhanced_sim_relates_to_its_local_and_global(capsys, lib):
    """Sim 0.198 beside Local 0.056 and Global 0.647 at t = 0.5 read as a wrong mix: the
    enhanced method's Sim mixes distances; the table says so (the paper's Sim is the mix)."""
    q = sorted((lib / "data").glob("dataset-2_run_*.bvh"))[0]
    rc, out, err = run(capsys, "query", q, "-l", lib, "--top", "3")
    assert rc == 0, err
    note = "(Local is Sim at t = 1, Global Sim at t = 0; Sim mixes the two parts' distances, not these scores)"
    assert out.rstrip().splitlines()[-1] == note
    # The clips ranked, as the window counts them: the query, a clip of this library, is not one.
    assert out.splitlines()[0].endswith(f"({N_CLIPS - 1} clips ranked)")
    for method in ("paper", "enhanced --t 1"):
        rc, out, err = run(capsys, "query", q, "-l", lib, "--top", "3", "--method", *method.split())
        assert rc == 0, err
        assert note not in out


def test_query_exports_the_listed_results(capsys, lib, tmp_path):
    q = sorted((lib / "data").glob("dataset-2_run_*.bvh"))[0]
    dest = tmp_path / "picked"
    rc, out, err = run(capsys, "query", q, "-l", lib, "--top", "3", "--json", "--export", dest)
    assert rc == 0, err
    data = json.loads(out)
    names = [os.path.basename(r["path"]) for r in data["results"]]
    assert data["exported"] == [str(dest / n) for n in names] + [str(dest / "mocapsearch-export.json")]
    for r, n in zip(data["results"], names):
        assert (dest / n).read_bytes() == (lib / r["path"]).read_bytes()
    manifest = json.loads((dest / "mocapsearch-export.json").read_text())
    assert [c["path"] for c in manifest["clips"]] == [r["path"] for r in data["results"]]
    assert manifest["method"] == "enhanced" and manifest["query"] == str(q.resolve())
    assert err.strip() == f"Exported 3 clip(s) and mocapsearch-export.json to {dest}"
    # Again into the same folder: nothing replaced, every name taken gets " (2)".
    rc, out, err = run(capsys, "query", q, "-l", lib, "--top", "3", "--export", dest)
    assert rc == 0 and "3 renamed to avoid overwriting" in err and (dest / "mocapsearch-export (2).json").is_file()
    assert "rank" in out  # the table is printed as ever
    # Into a file: one error, nothing written; the ranking is printed all the same.
    rc, out, err = run(capsys, "query", q, "-l", lib, "--export", dest / names[0])
    assert rc == 2 and "rank" in out
    assert err.strip().splitlines() == [f"mocapsearch: error: {dest / names[0]}: export failed (it is a file, "
                                        "not a folder); nothing was written"]
    rc, out, err = run(capsys, "query", q, "-l", lib, "--json", "--export", dest / names[0])
    assert rc == 2 and json.loads(out)["exported"] == [] and "it is a file" in json.loads(out)["export_error"]


def test_query_top_and_t_and_level(capsys, lib):
    q = sorted((lib / "data").glob("*.bvh"))[0]
    data = query_json(capsys, q, lib, "--top", "3", "--t", "1", "--level", "2")
    assert len(data["results"]) == 3
    assert data["t"] == 1.0 and data["level"] == 2
    for r in data["results"]:
        assert r["sim"] == pytest.approx(r["lsim"], abs=1e-12)
    data = query_json(capsys, q, lib, "--top", "100", "--t", "0")
    assert len(data["results"]) == N_CLIPS - 1
    for r in data["results"]:
        assert r["sim"] == pytest.approx(r["csim"], abs=1e-12)


def test_query_from_outside_the_library_finds_its_copy_first(capsys, lib, outside_query):
    data = query_json(capsys, outside_query, lib, "--top", "100")
    assert len(data["results"]) == N_CLIPS
    first = data["results"][0]
    assert first["path"] == f"data/{outside_query.name}"
    assert first["sim"] == pytest.approx(1.0, abs=1e-6)
    sims = [r["sim"] for r in data["results"]]
    assert sims == sorted(sims, reverse=True)


def test_query_ties_are_broken_by_path(capsys, lib, outside_query):
    results = query_json(capsys, outside_query, lib, "--top", "100")["results"]
    for a, b in zip(results, results[1:]):
        if round(a["sim"], 12) == round(b["sim"], 12):
            assert a["path"] < b["path"]


def test_query_table(capsys, lib):
    q = sorted((lib / "data").glob("*.bvh"))[0]
    rc, out, err = run(capsys, "query", q, "--library", lib, "--top", "3")
    assert rc == 0, err
    lines = out.splitlines()
    header = next(i for i, ln in enumerate(lines) if ln.split()[:2] == ["rank", "clip"])
    assert lines[header].split() == ["rank", "clip", "Sim", "Local", "Global"]
    rows = [ln.split() for ln in lines[header + 1:header + 4]]
    assert [r[0] for r in rows] == ["1", "2", "3"]
    for r in rows:
        assert r[1].startswith("data/") and r[1].endswith(".bvh")
        assert all(re.fullmatch(r"\d\.\d{3}", v) for v in r[2:5])
    data = query_json(capsys, q, lib, "--top", "3")
    assert [r[1] for r in rows] == [d["path"] for d in data["results"]]


def test_query_mirror_scores_at_least_the_plain_scores(capsys, lib):
    for q in sorted((lib / "data").glob("*.bvh"))[::4]:
        plain = {r["path"]: r["sim"] for r in query_json(capsys, q, lib, "--top", "100")["results"]}
        data = query_json(capsys, q, lib, "--top", "100", "--mirror")
        mirror = {r["path"]: r["sim"] for r in data["results"]}
        assert data.get("mirror") is True
        assert set(mirror) == set(plain)
        for path, s in plain.items():
            assert mirror[path] >= s - 1e-12, (q.name, path, mirror[path], s)
        sims = [r["sim"] for r in data["results"]]
        assert sims == sorted(sims, reverse=True)


@pytest.mark.parametrize("argv", [
    ["--t", "1.5"], ["--t", "-0.1"], ["--t", "half"], ["--level", "7"], ["--level", "-1"],
    ["--top", "0"],
])
def test_query_argument_errors(capsys, lib, argv):
    q = sorted((lib / "data").glob("*.bvh"))[0]
    code, out, err = run_exit(capsys, "query", q, "--library", lib, *argv)
    assert code == 2
    assert "Traceback" not in err
    # One line: what is wrong, and where the usage is.
    assert err.count("\n") == 1 and err.startswith("mocapsearch query: error: argument")
    assert err.rstrip().endswith("(see mocapsearch query --help)")


def test_query_missing_file(capsys, lib, tmp_path):
    missing = tmp_path / "no_such_clip.bvh"
    rc, out, err = run(capsys, "query", missing, "--library", lib)
    assert_one_error_line(rc, out, err, str(missing), "no such file")


def test_query_broken_file(capsys, lib, tmp_path):
    src = sorted((lib / "data").glob("*.bvh"))[0].read_bytes().split(b"\n")
    k = next(i for i, ln in enumerate(src) if ln.startswith(b"Frame Time")) + 10
    src[k] = src[k] + b" 42"
    broken = tmp_path / "broken.bvh"
    broken.write_bytes(b"\n".join(src))
    rc, out, err = run(capsys, "query", broken, "--library", lib)
    assert_one_error_line(rc, out, err, f"{broken}:{k + 1}:", "values")
    assert out == ""


def test_query_directory_as_clip(capsys, lib, tmp_path):
    rc, out, err = run(capsys, "query", tmp_path, "--library", lib)
    assert_one_error_line(rc, out, err, "directory")


def test_query_missing_library(capsys, outside_query, tmp_path):
    rc, out, err = run(capsys, "query", outside_query, "--library", tmp_path / "no_library")
    assert_one_error_line(rc, out, err, "no_library")


def test_query_requires_library(capsys, outside_query):
    code, out, err = run_exit(capsys, "query", outside_query)
    assert code == 2 and "--library" in err and "Traceback" not in err


# --------------------------------------------------------------------------- evaluate


def test_evaluate(capsys, lib):
    rc, out, err = run(capsys, "evaluate", lib, "--method", "paper")
    assert rc == 0, err
    lines = out.splitlines()
    assert MAP_LINE.match(lines[-1]), lines[-1]
    assert lines[0] == f"{N_CLIPS} clips, {N_CLIPS} labelled, {len(ACTIONS)} labels, {N_CLIPS} queries, method paper"


def test_evaluate_grid(capsys, lib):
    rc, out, err = run(capsys, "evaluate", lib, "--grid", "--method", "paper")
    assert rc == 0, err
    lines = out.splitlines()
    assert MAP_LINE.match(lines[-1]), lines[-1]
    h = next(i for i, ln in enumerate(lines) if ln.split()[:1] == ["t"])
    assert lines[h].split() == ["t"] + [str(L) for L in range(7)]
    rows = [ln.split() for ln in lines[h + 1:h + 6]]
    assert [float(r[0]) for r in rows] == [0.0, 0.25, 0.5, 0.75, 1.0]
    for r in rows:
        assert len(r) == 8
        assert all(re.fullmatch(r"\d\.\d{3}", v) for v in r[1:])
    # The grid's (t=0.5, L=4) cell is the headline mAP.
    assert rows[2][1 + 4] == lines[-1].split()[1]
    # t = 0 ignores L: one value across the row.
    assert len(set(rows[0][1:])) == 1


def test_evaluate_label_regex(capsys, lib):
    rc, out_sidecar, err = run(capsys, "evaluate", lib)
    assert rc == 0, err
    rc, out_regex, err = run(capsys, "evaluate", lib, "--label-regex", r"^dataset-\d+_([^_]+)_")
    assert rc == 0, err
    assert out_regex.splitlines()[-1] == out_sidecar.splitlines()[-1]
    # Labelling by style instead gives another figure, from two labels.
    rc, out_style, err = run(capsys, "evaluate", lib, "--label-regex", r"_(normal|active)_")
    assert rc == 0, err
    assert f"{len(STYLES)} labels" in out_style.splitlines()[0]
    assert MAP_LINE.match(out_style.splitlines()[-1])


@pytest.mark.parametrize("regex", ["walk", r"dataset-\d+", "(unclosed"])
def test_evaluate_label_regex_without_a_group_is_rejected(capsys, lib, regex):
    code, out, err = run_exit(capsys, "evaluate", lib, "--label-regex", regex)
    assert code == 2
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("mocapsearch evaluate: error: argument --label-regex")


def test_evaluate_regex_matching_nothing(capsys, lib):
    rc, out, err = run(capsys, "evaluate", lib, "--label-regex", "(zzz)")
    assert_one_error_line(rc, out, err, f"--label-regex '(zzz)' gives a label to 0 of {N_CLIPS} clips")


def test_evaluate_refuses_the_enhanced_methods_options_with_another_method(capsys, lib, tmp_path):
    """--protocol fitted with --method paper was ignored: the figures looked like the asked-for ones."""
    cache = tmp_path / "never.h5"
    rc, out, err = run(capsys, "evaluate", lib, "--method", "paper", "--protocol", "fitted", "--cache", cache)
    assert_one_error_line(rc, out, err, "--protocol goes with the enhanced method (the default); "
                                        "--method paper fits nothing")
    assert not cache.exists()  # (said before indexing)
    rc, out, err = run(capsys, "evaluate", lib, "--method", "dtw", "--protocol", "loso", "--params", cache)
    assert_one_error_line(rc, out, err, "--protocol and --params go with the enhanced method")


def test_evaluate_and_index_of_an_empty_folder_or_a_folder_as_cache(capsys, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, out, err = run(capsys, "evaluate", empty)
    assert_one_error_line(rc, out, err, f"{empty}: the library holds no .bvh or .amc file")
    rc, out, err = run(capsys, "index", empty, "--cache", tmp_path / "idx.h5")
    assert_one_error_line(rc, out, err, f"{empty}: the library holds no .bvh or .amc file")
    assert not (tmp_path / "idx.h5").exists()  # (nothing to index: no index is written)
    rc, out, err = run(capsys, "index", empty)
    assert_one_error_line(rc, out, err, f"{empty}: the library holds no .bvh or .amc file")
    assert os.listdir(empty) == []  # (and nothing is left in the folder)
    folder = tmp_path / "a-folder"
    folder.mkdir()
    rc, out, err = run(capsys, "index", empty, "--cache", folder)
    assert_one_error_line(rc, out, err, f"{folder}: a folder, not an index file")


def test_evaluate_with_a_broken_file_in_the_library(capsys, fresh_lib):
    good = sorted((fresh_lib / "data").glob("*.bvh"))[0]
    (fresh_lib / "data" / "dataset-2_walk_normal_999.bvh").write_bytes(good.read_bytes()[:3000])
    rc, out, err = run(capsys, "evaluate", fresh_lib, "--jobs", "1")
    assert rc == 0, err
    assert "Traceback" not in err
    assert MAP_LINE.match(out.splitlines()[-1])
    # The clips counted are the clips evaluated: the broken file is said apart, with why.
    assert out.splitlines()[0].startswith(f"{N_CLIPS} clips")
    assert f"{N_CLIPS} queries" in out.splitlines()[0]
    assert out.splitlines()[1].startswith("1 file(s) could not be indexed and are not evaluated")
    assert out.splitlines()[2].startswith("  data/dataset-2_walk_normal_999.bvh:")


def test_evaluate_counts_only_indexed_clips_as_labelled(capsys, fresh_lib):
    (fresh_lib / "data" / "zz_broken.bvh").write_bytes(b"HIERARCHY\n")
    rc, out, err = run(capsys, "evaluate", fresh_lib, "--jobs", "1")
    assert rc == 0, err
    assert out.splitlines()[0].startswith(
        f"{N_CLIPS} clips, {N_CLIPS} labelled, {len(ACTIONS)} labels, {N_CLIPS} queries")


def _library_with_what_evaluate_leaves_out(root: Path) -> Path:
    """The test library plus six files that cannot be indexed, one clip with no label and one
    the only clip of its label (``wave-right-hand``)."""
    lib = make_library(root)
    good = sorted((lib / "data").glob("*.bvh"))[0]
    (lib / "data" / "dataset-2_walk_normal_999.bvh").write_bytes(good.read_bytes()[:3000])  # cut short
    for k in range(5):
        (lib / "data" / f"zz_broken_{k}.bvh").write_bytes(b"HIERARCHY\n")
    shutil.copy2(good, lib / "data" / "unlabelled.bvh")  # no sidecar, no "<label>_" in its name
    alone = sorted((BANDAI / "data").glob("dataset-2_wave-right-hand_normal_*.bvh"))[0]
    shutil.copy2(alone, lib / "data" / alone.name)
    shutil.copy2(alone.with_suffix(".json"), lib / "data" / alone.with_suffix(".json").name)
    return lib


@pytest.mark.parametrize("method", ["paper", "enhanced", "dtw"])
def test_evaluate_says_what_it_evaluated_and_what_it_left_out(capsys, tmp_path, method):
    """The clips counted are those evaluated; the files that failed are counted, the first
    five named with why and the command that lists them all given; each reason a clip is no
    query is counted. (It said "20 clips, 13 labelled, 4 labels, 12 queries": six of the 20
    had failed, and nothing said why 8 clips were no query.)"""
    lib = _library_with_what_evaluate_leaves_out(tmp_path / "lib")
    cache = tmp_path / "idx.h5"
    rc, out, err = run(capsys, "evaluate", lib, "--cache", cache, "--jobs", "1", "--method", method, "-q")
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0] == (f"{N_CLIPS + 2} clips, {N_CLIPS + 1} labelled, {len(ACTIONS) + 1} labels, "
                        f"{N_CLIPS} queries, method {method}")
    assert lines[1] == (f"6 file(s) could not be indexed and are not evaluated "
                        f"(mocapsearch index {lib} --cache {cache} lists them all and why):")
    assert lines[2].startswith("  data/dataset-2_walk_normal_999.bvh:") and len(lines[2]) > 40
    for k, line in enumerate(lines[3:7]):
        assert line.startswith(f"  data/zz_broken_{k}.bvh:1: the file ends inside the HIERARCHY"), line
    assert lines[7] == "  ... and 1 more"
    # (Of the clips counted: the 6 failed files were none of them; "4 could not be indexed" added up to nothing.)
    assert lines[8] == ("queries dropped: "
                        "1 with no label, neither a sidecar's nor the file name's (data/unlabelled.bvh); "
                        "1 the only clip of its label, with nothing relevant to find (wave-right-hand)")
    assert MAP_LINE.match(lines[-1]), lines[-1]
    if method == "paper":  # A --label-regex that labels nothing: the clips counted are the indexed ones.
        rc, out, err = run(capsys, "evaluate", lib, "--cache", cache, "--label-regex", "(zzz)")
        assert_one_error_line(rc, out, err, f"--label-regex '(zzz)' gives a label to 0 of {N_CLIPS + 2} clips")
    if method == "paper":  # A --label-regex that labels only some clips: the others counted, named.
        rc, out, err = run(capsys, "evaluate", lib, "--cache", cache, "--method", method, "-q",
                           "--label-regex", r"^dataset-2_(walk|run)_")
        assert rc == 0, err
        dropped = [ln for ln in out.splitlines() if ln.startswith("queries dropped:")]
        # 6 unlabelled: the 4 wave-both-hands clips, the one wave-right-hand and unlabelled.bvh.
        assert len(dropped) == 1 and re.fullmatch(
            r"queries dropped: 6 with no label, none from --label-regex "
            r"'\^dataset-2_\(walk\|run\)_' \((data/dataset-2_wave-both-hands_\w+\.bvh, ){3}\.\.\. 3 more\)",
            dropped[0]), dropped


def test_evaluate_of_a_clean_library_says_nothing_left_out(capsys, lib):
    rc, out, err = run(capsys, "evaluate", lib, "--method", "paper")
    assert rc == 0, err
    assert not any(ln.startswith(("queries dropped", "  data/")) or "could not be indexed" in ln
                   for ln in out.splitlines())


def test_evaluate_argument_errors(capsys, lib):
    for argv in (["--t", "2"], ["--level", "7"]):
        code, out, err = run_exit(capsys, "evaluate", lib, *argv)
        assert code == 2 and "Traceback" not in err


# --------------------------------------------------------------------------- info


def test_info(capsys, lib):
    clip_path = sorted((lib / "data").glob("*.bvh"))[0]
    clip = read_bvh(clip_path)
    rc, out, err = run(capsys, "info", clip_path)
    assert rc == 0, err
    lines = out.splitlines()

    def field(name):
        line = next(ln for ln in lines if ln.startswith(name))
        return line[len(name):].strip()

    assert field("frames").startswith(f"{clip.n_frames} at 30 fps")
    assert field("joints").startswith(f"{clip.skeleton.n_joints} ({clip.skeleton.n_channels} channels)")
    assert field("up axis") == "+y (detected)"
    roles_at = lines.index("roles:")
    roles = {}
    for ln in lines[roles_at + 1:]:
        m = re.match(r"^\s+(\w+)\s+(.+?)\s+\((\w+)\)$", ln)
        assert m, ln
        roles[m[1]] = (m[2], m[3])
    assert set(roles) == {"pelvis", "neck", "head", "left_upper_arm", "right_upper_arm", "left_hand",
                          "right_hand", "left_upper_leg", "right_upper_leg", "left_foot", "right_foot"}
    assert roles["pelvis"] == ("Hips", "name")
    assert roles["left_hand"] == ("Hand_L", "name")
    assert roles["right_upper_leg"] == ("UpperLeg_R", "name")
    assert all(clip.skeleton.names.count(j) == 1 for j, _ in roles.values())


def test_info_json_and_up(capsys, lib):
    clip_path = sorted((lib / "data").glob("*.bvh"))[0]
    rc, out, err = run(capsys, "info", clip_path, "--json", "--up", "+y")
    assert rc == 0, err
    info = json.loads(out)
    assert info["frames"] == read_bvh(clip_path).n_frames
    assert info["up"] == "+y"
    assert info["roles"]["head"]["joint"] == "Head"


def test_info_errors(capsys, tmp_path):
    rc, out, err = run(capsys, "info", tmp_path / "none.bvh")
    assert_one_error_line(rc, out, err, "none.bvh")
    garbage = tmp_path / "garbage.bvh"
    garbage.write_bytes(b"\x00\x01binary\x00" * 50)
    rc, out, err = run(capsys, "info", garbage)
    assert_one_error_line(rc, out, err, str(garbage), "binary")


def test_info_when_the_roles_cannot_be_found(capsys, tmp_path):
    tiny = tmp_path / "tiny.bvh"
    tiny.write_bytes(b"HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                     b" JOINT B\n {\n  OFFSET 0 1 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n }\n}\n"
                     b"MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0 0 0 0\n0 0 0 0 0 0\n")
    rc, out, err = run(capsys, "info", tiny)
    assert_one_error_line(rc, out, err, str(tiny), "pelvis", "--roles", "its joints are listed above")
    # ... and it does: the joints a mapping file can name, as a tree, on stdout.
    assert out.splitlines()[1:] == ["format     BVH", "frames     2 at 10 fps (0.20 s)",
                                    "joints     2 (a role mapping file names some of these):", "  A", "    B"]
    rc, out, err = run(capsys, "info", tiny, "--json")
    assert rc == 2 and json.loads(out)["joints"] == [{"name": "A", "parent": None}, {"name": "B", "parent": "A"}]
    # With a mapping of those joints the roles are found (the eleven roles on two joints).
    mapping = tmp_path / "roles.json"
    mapping.write_text(json.dumps({r: ("A" if k % 2 else "B") for k, r in enumerate(
        ["pelvis", "neck", "head", "left_upper_arm", "left_hand", "right_upper_arm", "right_hand",
         "left_upper_leg", "left_foot", "right_upper_leg", "right_foot"])}))
    rc, out, err = run(capsys, "info", tiny, "--roles", mapping)
    assert "cannot find the joint" not in err


def test_info_lists_a_huge_skeleton_in_bounded_lines(capsys, tmp_path):
    """A chain of 2,000 joints: 500 listed, indented at most 30 levels (a 20,000-joint chain
    wrote 400 MB of indentation), then how many more; --json still lists all."""
    n = 2000
    head = "HIERARCHY\nROOT J0\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
    body = "".join(f"JOINT J{k}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n" for k in range(1, n))
    deep = tmp_path / "deep.bvh"
    deep.write_text(head + body + "}\n" * n + f"MOTION\nFrames: 1\nFrame Time: 0.1\n{' '.join(['0'] * (n + 2))}\n")
    rc, out, err = run(capsys, "info", deep)
    assert rc == 2 and "its joints are listed above" in err
    tree = out.splitlines()[4:]
    assert len(tree) == 501 and tree[-1] == f"  … and {n - 500} more joints (--json lists them all)"
    assert tree[30] == "  " + "  " * 30 + "J30" and tree[499] == "  " + "  " * 30 + "[depth 499] J499"
    assert max(len(x) for x in out.splitlines()) < 100
    rc, out, err = run(capsys, "info", deep, "--json")
    assert len(json.loads(out)["joints"]) == n


def test_info_says_an_amcs_rate_is_cmus_unless_the_file_states_it(capsys, tmp_path):
    from mocapsearch.core.asf import write_asf_amc
    from ..conftest import DEMO

    clip = read_bvh(sorted(DEMO.glob("*.bvh"))[0])  # 30 fps
    write_asf_amc(clip, tmp_path / "ours.asf", tmp_path / "ours.amc")
    rc, out, err = run(capsys, "info", tmp_path / "ours.amc")
    assert rc == 0, err
    assert f"frames     {clip.n_frames} at 30 fps ({clip.duration:.2f} s)\n" in out  # the file's own rate
    data = (tmp_path / "ours.amc").read_bytes()
    (tmp_path / "cmu.amc").write_bytes(data.split(b"\n", 1)[1])  # CMU's files state none
    (tmp_path / "cmu.asf").write_bytes((tmp_path / "ours.asf").read_bytes())
    rc, out, err = run(capsys, "info", tmp_path / "cmu.amc")
    assert f"at 120 fps ({clip.n_frames / 120:.2f} s) (CMU's rate: an AMC file does not state its own)" in out


def test_gui_says_a_bad_roles_file_before_opening_any_window(capsys, tmp_path):
    bad = tmp_path / "roles.json"
    bad.write_text("{not json")
    rc, out, err = run(capsys, "gui", "--roles", bad)
    assert_one_error_line(rc, out, err, str(bad), "JSON")


def test_info_with_a_bad_roles_file(capsys, lib, tmp_path):
    clip_path = sorted((lib / "data").glob("*.bvh"))[0]
    bad = tmp_path / "roles.json"
    bad.write_text("{not json")
    rc, out, err = run(capsys, "info", clip_path, "--roles", bad)
    assert_one_error_line(rc, out, err, str(bad), "JSON")


# --------------------------------------------------------------------------- help


@pytest.mark.parametrize("command", [None, "index", "query", "evaluate", "info", "gui"])
def test_help(capsys, command):
    argv = ["--help"] if command is None else [command, "--help"]
    code, out, err = run_exit(capsys, *argv)
    assert code == 0
    assert out.startswith("usage: mocapsearch")
    if command:
        assert out.startswith(f"usage: mocapsearch {command}")
    assert err == ""


def test_no_command_opens_the_window(capsys, monkeypatch):
    pytest.importorskip("PySide6")
    import mocapsearch.app.main as gui_main

    calls = []
    monkeypatch.setattr(gui_main, "run_gui", lambda **kw: calls.append(kw) or 0)
    monkeypatch.setattr(cli_module, "_no_display", lambda env=None: None)
    rc, out, err = run(capsys)
    assert rc == 0 and calls == [{"library": None, "query": None, "screenshot": None, "role_override": None,
                                  "up": None}]
    # A role mapping and an up axis go to the window, for its libraries and queries.
    roles = {"left_hand": "L_Wrist"}
    mapping = Path(os.environ.get("TMPDIR", "/tmp")) / f"roles-{os.getpid()}.json"
    mapping.write_text(json.dumps(roles))
    try:
        rc, out, err = run(capsys, "gui", "--roles", mapping, "--up", "+z")
    finally:
        mapping.unlink()
    assert rc == 0 and calls[-1]["role_override"] == roles and calls[-1]["up"] == "+z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X and Wayland displays: Linux")
def test_the_window_without_a_display_is_one_error_not_an_abort(capsys, monkeypatch, tmp_path):
    """Qt aborts the process (exit 134, five warnings) when it cannot open a display."""
    for env, why in (({}, "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"),
                     ({"DISPLAY": ":917"}, "no X server runs on display :917")):
        clean = {k: v for k, v in os.environ.items()
                 if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
        p = subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", "gui"], env={**clean, **env},
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        assert p.stderr.startswith(f"mocapsearch: error: cannot open the window: {why}")
        assert "xvfb-run -a mocapsearch gui" in p.stderr and "Traceback" not in p.stderr
    assert cli_module._no_display({"DISPLAY": ":0", "QT_QPA_PLATFORM": "offscreen"}) is None  # the user's choice
    assert cli_module._no_display({"WAYLAND_DISPLAY": "wayland-0"}) is None
    assert cli_module._no_display({"DISPLAY": "otherhost:0"}) is None  # a remote display: Qt tries it


def test_gui_rejects_a_missing_library(capsys):
    rc, out, err = run(capsys, "gui", "--library", "/nonexistent/lib")
    assert rc == 2 and err.startswith("mocapsearch: error: /nonexistent/lib: no such library folder")


def test_unknown_command(capsys):
    code, out, err = run_exit(capsys, "frobnicate")
    assert code == 2 and "Traceback" not in err


# --------------------------------------------------------------------------- a real process


def cli(*argv, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    return subprocess.run([sys.executable, "-m", "mocapsearch.core.cli", *map(str, argv)],
                          capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


def test_subprocess_query_json(lib, outside_query):
    p = cli("query", outside_query, "--library", lib, "--json", "--top", "3")
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    data = json.loads(p.stdout)
    assert len(data["results"]) == 3
    assert data["results"][0]["path"] == f"data/{outside_query.name}"


def test_subprocess_relative_paths(lib):
    q = sorted((lib / "data").glob("*.bvh"))[0]
    p = cli("query", q.relative_to(lib), "--library", ".", "--json", cwd=lib)
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    # The query is recognised as a library clip from its relative path, and left out.
    assert q.relative_to(lib).as_posix() not in [r["path"] for r in data["results"]]
    assert len(data["results"]) == 10


def test_subprocess_errors(lib, tmp_path):
    p = cli("query", tmp_path / "missing.bvh", "--library", lib)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("mocapsearch: error:")
    p = cli("query", tmp_path / "missing.bvh", "--library", lib, "--level", "7")
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr.count("\n") == 1


def test_subprocess_help():
    p = cli("--help")
    assert p.returncode == 0 and p.stdout.startswith("usage: mocapsearch")


def test_long_work_is_not_silent_in_a_log(capsys, lib, monkeypatch):
    """Not on a terminal (a log, CI), a plain progress line now and then instead of a bar:
    evaluate on 414 clips ran 5.5 minutes without a word."""
    monkeypatch.setattr(cli_module._ProgressBar, "PLAIN_EVERY", 0.0)
    rc, out, err = run(capsys, "evaluate", lib, "--method", "dtw")
    assert rc == 0
    lines = err.splitlines()
    assert lines and all("\r" not in ln and "\x1b" not in ln for ln in lines)
    assert any(re.fullmatch(r".+: \d+ %", ln) for ln in lines), lines[:5]
    # Its last line says the work ended (it stopped at "DTW 227/240 queries: 95 %": a log that looked stopped).
    assert re.fullmatch(r"DTW .+: done", lines[-1]), lines[-3:]
    rc, out, err = run(capsys, "evaluate", lib, "--method", "dtw", "-q")
    assert rc == 0 and err == ""


def _evaluate_process(lib, cache, stderr) -> subprocess.Popen:
    """``mocapsearch evaluate --method dtw`` in a real process, its progress shown at once (no
    15 s wait for a plain line), its stdout a pipe and its stderr ``stderr``."""
    code = ("import sys; from mocapsearch.core import cli; cli._ProgressBar.PLAIN_EVERY = 0.0; "
            "sys.exit(cli.main(sys.argv[1:]))")
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    return subprocess.Popen([sys.executable, "-c", code, "evaluate", str(lib), "--cache", str(cache),
                             "--method", "dtw", "--jobs", "1"],
                            stdout=subprocess.PIPE, stderr=stderr, env=env)


def test_evaluate_writes_no_carriage_returns_into_a_pipe(lib, tmp_path):
    """Into a pipe or a file (a log), evaluate's progress (indexing, then DTW) is plain lines,
    not a bar redrawn with carriage returns; on a terminal it is the bar, as index's is."""
    p = _evaluate_process(lib, tmp_path / "idx.h5", subprocess.PIPE)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    for stream in (out, err):
        assert b"\r" not in stream and b"\x1b" not in stream
    lines = err.decode().splitlines()
    assert any(re.fullmatch(r"indexing: \d+/\d+ files", ln) for ln in lines), lines[:5]
    assert any(re.fullmatch(r"DTW \d+/\d+ queries: \d+ %", ln) for ln in lines), lines[:5]
    assert MAP_LINE.match(out.decode().splitlines()[-1])

    import pty

    leader, follower = pty.openpty()
    p = _evaluate_process(lib, tmp_path / "idx2.h5", follower)
    os.close(follower)  # (the process holds its own; reading ends when it exits)
    shown = b""
    try:
        while chunk := os.read(leader, 65536):
            shown += chunk
    except OSError:  # EIO: the terminal's other end closed, the process is done
        pass
    finally:
        os.close(leader)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0
    assert b"\r\x1b[2KDTW " in shown and b"\r" not in out


def test_query_with_a_cache_that_cannot_be_written_still_searches(capsys, fresh_lib, outside_query, tmp_path):
    """A --cache where no index can be written (here under a regular file): the query ranks
    the library with a note; index says it cannot write, and exits 2."""
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    cache = blocker / "sub" / "index.h5"
    rc, out, err = run(capsys, "query", "-l", fresh_lib, "--cache", cache, outside_query, "--top", "3")
    assert rc == 0 and "Traceback" not in err
    notes = [ln for ln in err.splitlines() if ln.startswith("note:")]
    assert any(f"the index {cache} cannot be updated" in n and "indexed for this run only" in n for n in notes), err
    ranked = [ln for ln in out.splitlines() if re.match(r"\s+\d+\s", ln)]
    assert len(ranked) == 3 and "walk" in ranked[0]
    rc, out, err = run(capsys, "index", fresh_lib, "--cache", cache)
    assert_one_error_line(rc, out, err, str(cache), "cannot write the index here")


def test_an_unknown_option_is_named_by_its_command_with_the_one_it_may_be_a_typo_of(capsys, tmp_path):
    """--mirorr sent the user to 'mocapsearch --help', which lists no option of query."""
    code, out, err = run_exit(capsys, "query", tmp_path / "x.bvh", "-l", tmp_path, "--mirorr")
    assert code == 2 and err == ("mocapsearch query: error: unrecognized arguments: --mirorr; did you mean "
                                 "--mirror? (see mocapsearch query --help)\n")
    code, out, err = run_exit(capsys, "evaluate", tmp_path, "--protocl=loso")
    assert code == 2 and "did you mean --protocol?" in err and "(see mocapsearch evaluate --help)" in err
    code, out, err = run_exit(capsys, "index", tmp_path, "surplus")
    assert code == 2 and err == "mocapsearch index: error: unrecognized arguments: surplus (see mocapsearch index --help)\n"
    code, out, err = run_exit(capsys, "--bogus")
    assert code == 2 and err.startswith("mocapsearch: error: unrecognized arguments: --bogus")
