"""The ``mocapsearch`` command line: index, query, evaluate and inspect over the engine."""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import sys
import time

from .errors import MocapSearchError, RoleMappingError
from .methods import DEFAULT_METHOD, METHODS

__all__ = ["main", "build_parser"]

PROG = "mocapsearch"


def _version() -> str:
    try:
        from mocapsearch import __version__

        return __version__
    except ImportError:  # pragma: no cover - running from a bare checkout
        return "unknown"


def _t_value(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"t must lie in [0, 1], not {v}")
    return v


def _level_value(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v <= 6:
        raise argparse.ArgumentTypeError(f"the level must be 0..6, not {v}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {v}")
    return v


def _regex(text: str) -> re.Pattern:
    try:
        pattern = re.compile(text)
    except re.error as exc:
        raise argparse.ArgumentTypeError(f"invalid regular expression {text!r}: {exc}") from None
    if pattern.groups < 1:
        raise argparse.ArgumentTypeError(f"the regular expression {text!r} needs a group: its first group is the label")
    return pattern


_UP_CHOICES = ["+x", "-x", "+y", "-y", "+z", "-z"]


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line (the usage is one --help away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_args(self, args=None, namespace=None):
        # An unknown option is the command's to name, with the one it may be a typo of
        # (argparse leaves it to the top parser: "see mocapsearch --help", which lists none).
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            import difflib

            sub = getattr(self, "commands", {}).get(getattr(ns, "command", None))
            options = [o for a in sub._actions for o in a.option_strings if o.startswith("--")] if sub else []
            close = difflib.get_close_matches(extras[0].split("=")[0], options, n=1) if extras[0].startswith("-") else []
            (sub or self).error(f"unrecognized arguments: {' '.join(extras)}"
                                + (f"; did you mean {close[0]}?" if close else ""))
        return ns


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Find similar motions in a motion-capture library (BVH, ASF/AMC).",
        epilog="Run 'mocapsearch COMMAND --help' for the options of a command.")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    p.commands = sub.choices  # (name -> its parser: an unknown option is the command's to name)

    def method_opts(sp, with_dtw=False):
        choices = METHODS + (("dtw",) if with_dtw else ())
        sp.add_argument("--method", "-m", choices=choices, default=DEFAULT_METHOD,
                        help="enhanced (default): the motion descriptor in a metric learned across "
                             "styles; paper: the reference method of Takebayashi et al. (Similarity Retrieval for "
                             "Motion Capture Data)"
                             + ("; dtw: the dynamic-time-warping baseline" if with_dtw else ""))

    def library_opts(sp):
        sp.add_argument("--cache", metavar="FILE",
                        help="index file to use (default: DIR/.mocapsearch/index.h5, or the user cache "
                             "folder when DIR is read-only)")
        sp.add_argument("--jobs", type=_positive_int, metavar="N", help="worker processes (default: all cores)")
        sp.add_argument("--roles", metavar="FILE",
                        help="JSON or TOML file mapping roles to joint names, for rigs whose names are not recognised")
        sp.add_argument("--up", choices=_UP_CHOICES, help="the world's up axis (default: detected per clip)")
        sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")

    s = sub.add_parser("index", help="index a library folder (only new or changed files are read)",
                       description="Index every BVH and AMC file under DIR into one HDF5 file.")
    s.add_argument("dir", metavar="DIR", help="library folder")
    library_opts(s)

    s = sub.add_parser("query", help="rank a library's clips by similarity to a clip",
                       description="Rank every clip of the library by similarity to CLIP "
                                   "(the library is indexed first where needed).")
    s.add_argument("clip", metavar="CLIP", help="the query clip (.bvh or .amc)")
    s.add_argument("--library", "-l", required=True, metavar="DIR", help="library folder")
    method_opts(s)
    s.add_argument("--t", type=_t_value, help="weight of the local similarity, 0..1 (default: the method's, "
                                              "0.5 for both)")
    s.add_argument("--level", "-L", type=_level_value,
                   help="spatial level 0..6 (default: the method's: enhanced 2, paper 4)")
    s.add_argument("--top", type=_positive_int, default=10, help="results to show (default 10)")
    s.add_argument("--params", metavar="FILE",
                   help="enhanced method: parameter file from tools/fit_enhanced.py (default: the shipped one)")
    s.add_argument("--mirror", action="store_true", help="also match the left-right mirror image of the query")
    s.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    s.add_argument("--export", metavar="DEST",
                   help="copy the listed results (the --top N) into folder DEST, under their own names "
                        "(never overwriting: a taken name gets ' (2)'), with a manifest of their scores "
                        "(mocapsearch-export.json)")
    library_opts(s)

    s = sub.add_parser("evaluate", help="retrieval quality on a labelled library (mAP, P@10, R-precision)",
                       description="Every clip queries all others; relevant = the same label. Labels come "
                                   "from .json sidecars (Bandai-Namco layout) or, with --label-regex, from "
                                   "the file name. It says first how many clips it evaluates, which files "
                                   "could not be indexed, and why any clip is no query.")
    s.add_argument("dir", metavar="DIR", help="labelled library folder")
    s.add_argument("--label-regex", type=_regex, metavar="RE",
                   help="regular expression on the file name; its first group is the label")
    method_opts(s, with_dtw=True)
    s.add_argument("--protocol", choices=("loso", "fitted"),
                   help="enhanced method: 'loso' = leave-one-style-out (the queries of each style scored "
                        "with every parameter chosen on the other styles; needs sidecar styles), "
                        "'fitted' = the shipped "
                        "parameters (default: loso where clips have styles, else fitted)")
    s.add_argument("--params", metavar="FILE", help="enhanced method: parameter file (default: the shipped one)")
    s.add_argument("--t", type=_t_value, help="weight of the local similarity, 0..1 (default: the method's, "
                                              "0.5 for both)")
    s.add_argument("--level", "-L", type=_level_value,
                   help="spatial level 0..6 (default: the method's: enhanced 2, paper 4)")
    s.add_argument("--grid", action="store_true", help="also print mAP over t in {0,.25,.5,.75,1} x L in 0..6")
    s.add_argument("--mirror", action="store_true", help="score each pair by the better of a clip and its mirror image")
    library_opts(s)

    s = sub.add_parser("gui", help="open the window (the default with no command)",
                       description="Open the MocapSearch window. With no library: the last one used, "
                                   "else the bundled demo library.")
    s.add_argument("--library", "-l", metavar="DIR", help="library folder to open")
    s.add_argument("--query", metavar="CLIP", help="clip to search for once the library is open")
    s.add_argument("--screenshot", metavar="FILE",
                   help="open, load, run the query, let the player draw, save a PNG of the window and exit")
    s.add_argument("--roles", metavar="FILE", help="role mapping file (JSON or TOML) for every library and query "
                                                   "of the window (a rig whose joints are not found by name)")
    s.add_argument("--up", choices=_UP_CHOICES, help="the world's up axis (default: detected)")

    s = sub.add_parser("info", help="frames, rate, joints, up axis and role mapping of a clip",
                       description="Read a clip and show what the search sees of it.")
    s.add_argument("clip", metavar="CLIP", help=".bvh or .amc file")
    s.add_argument("--roles", metavar="FILE", help="role mapping file (JSON or TOML)")
    s.add_argument("--up", choices=_UP_CHOICES, help="the world's up axis (default: detected)")
    s.add_argument("--json", action="store_true", help="print JSON")
    return p


class _ProgressBar:
    """A one-line progress bar on stderr when it is a terminal; elsewhere (a log, a pipe) a
    plain line every :attr:`PLAIN_EVERY` seconds of long work, so a long run is not silent."""

    PLAIN_EVERY = 15.0

    def __init__(self, enabled: bool):
        tty = sys.stderr.isatty()
        self.enabled = enabled and tty
        self.plain = enabled and not tty
        self.last = 0.0
        self.started = time.monotonic()

    def _plain(self, msg: str) -> None:
        now = time.monotonic()
        if now - self.started >= self.PLAIN_EVERY and now - self.last >= self.PLAIN_EVERY:
            self.last = now
            sys.stderr.write(msg + "\n")
            sys.stderr.flush()

    def _plain_end(self, what: str) -> None:
        # A log whose last line is "DTW 227/240 queries: 95 %" looks stopped: it says the end.
        if self.last:
            sys.stderr.write(f"{what}: done\n")
            sys.stderr.flush()
            self.last = 0.0

    def __call__(self, ev):
        if self.plain:
            if ev.phase == "index" and ev.total:
                self._plain(f"indexing: {ev.done}/{ev.total} files")
            elif ev.phase == "done":
                self._plain_end(f"indexing: {ev.done}/{ev.total} files")
            return
        if not self.enabled:
            return
        now = time.monotonic()
        if ev.phase == "index" and now - self.last < 0.1 and ev.done < ev.total:
            return
        self.last = now
        if ev.phase == "scan":
            msg = "scanning the library..."
        elif ev.phase == "index":
            width = 30
            frac = ev.done / ev.total if ev.total else 1.0
            fill = int(frac * width)
            msg = f"indexing [{'#' * fill}{'.' * (width - fill)}] {ev.done}/{ev.total}"
        elif ev.phase == "write":
            msg = "writing the index..."
        else:
            msg = ""
        sys.stderr.write("\r\x1b[2K" + msg)
        if ev.phase == "done":
            sys.stderr.write("\r\x1b[2K")
        sys.stderr.flush()

    def show(self, text: str, frac: float) -> None:
        """A free-form step of long work (fitting, DTW)."""
        frac = max(0.0, min(1.0, frac))
        if self.plain:
            self._text = text
            self._plain(f"{text}: {100 * frac:.0f} %")
            return
        if not self.enabled:
            return
        width = 30
        fill = int(frac * width)
        sys.stderr.write(f"\r\x1b[2K{text} [{'#' * fill}{'.' * (width - fill)}]")
        sys.stderr.flush()

    def done(self) -> None:
        if self.plain:
            self._plain_end(getattr(self, "_text", "the work"))
        if self.enabled:
            sys.stderr.write("\r\x1b[2K")
            sys.stderr.flush()


def _override(args):
    if getattr(args, "roles", None):
        from .roles import load_role_override

        return load_role_override(args.roles)
    return None


def _open_library(args, quiet=False, searching=True):
    """The library of ``args``, indexed. ``searching``: an index that cannot be written does
    not stop the search (the updated rows are kept in memory for this run, with a note);
    ``index`` itself fails then."""
    from .library import Library

    d = args_dir(args)
    if not os.path.isdir(d):
        raise MocapSearchError(f"{d}: not a folder (a library is a folder of motion files)"
                               if os.path.exists(d) else f"{d}: no such library folder")
    bar = _ProgressBar(not (quiet or args.quiet))
    override = _override(args)
    index_path = args.cache  # (None: the library's own; with --roles or --up, that option set's own)
    lib, report = Library.open(args_dir(args), index_path=index_path, jobs=args.jobs, progress=bar,
                               role_override=override, up=args.up, unwritable_ok=searching)
    if report.note:
        print(f"note: {report.note}", file=sys.stderr)
    if report.rebuilt:
        print(f"note: index rebuilt: {report.rebuilt}", file=sys.stderr)
    return lib, report


def args_dir(args) -> str:
    return getattr(args, "dir", None) or args.library


def _failed_files(lib, report) -> list[tuple[str, str]]:
    """(path, why) of each file of the library that could not be indexed, as ``index`` lists
    them: the failed rows and what the scan could not use."""
    return lib.failures() + list(report.scan_errors if report is not None else [])


def _problem_line(path: str, why: str) -> str:
    return why if why.startswith(path) else f"{path}: {why}"


def _index_command(args) -> str:
    """The ``mocapsearch index`` command that lists this library's failures and why (with the
    options that pick this index)."""
    same = "".join(f" {flag} {shlex.quote(str(v))}" for flag, v in (
        ("--cache", args.cache), ("--roles", args.roles), ("--up", args.up)) if v)
    return f"{PROG} index {shlex.quote(args_dir(args))}{same}"


def _cmd_index(args) -> int:
    lib, r = _open_library(args, searching=False)
    ok = r.clips - len(r.failures)
    problems = r.failures + r.scan_errors
    if not problems and ok == 0 and not r.cancelled:  # (nothing to report but that; no index is written)
        print(f"{PROG}: error: {args.dir}: the library holds no .bvh or .amc file", file=sys.stderr)
        return 2
    motion = float(lib.table["duration"].sum())
    print(f"{r.clips + len(r.scan_errors)} files: {ok} indexed, {len(problems)} failed; {r.frames} frames, "
          f"{motion:.1f} s of motion; {r.indexed} read, {r.reused} unchanged, {r.removed} removed, "
          f"in {r.seconds:.2f} s")
    if len(lib.windows):
        takes = len(set(lib.windows["parent"].tolist()))
        print(f"{takes} long take(s) also indexed in {len(lib.windows)} overlapping windows, "
              "so a query finds the matching stretch inside them")
    print(f"index: {r.index_path}")
    if problems:
        print(f"{len(problems)} file(s) could not be indexed:")
        for path, why in problems:
            print(f"  {_problem_line(path, why)}")
    if problems and ok == 0:
        print(f"{PROG}: error: no file of {args.dir} could be indexed", file=sys.stderr)
        return 2
    # 3: the index is written and searchable, but some files are not in it (a script can tell;
    # 1 is Python's own for a crash).
    return 3 if problems else 0


def _controls(args) -> tuple[float, int]:
    from .methods import default_controls

    t0, l0 = default_controls(args.method) if args.method in METHODS else (0.5, 4)
    return (t0 if args.t is None else args.t), (l0 if args.level is None else args.level)


def _cmd_query(args) -> int:
    from .features import compute_features
    from .library import top_results
    from .loading import load_clip
    from .subsequence import format_range

    if not os.path.exists(args.clip):
        raise MocapSearchError(f"{args.clip}: no such file")
    clip = load_clip(args.clip)
    feats = compute_features(clip, role_override=_override(args), up=args.up)
    t, level = _controls(args)
    if args.params and args.method != "enhanced":
        raise MocapSearchError("--params goes with --method enhanced")
    lib, report = _open_library(args, quiet=args.json)
    lib.check_searchable()
    if args.params:
        from .enhanced import load_params

        lib.params = load_params(args.params)
        if args.t is None or args.level is None:
            t = lib.params.t if args.t is None else args.t
            level = lib.params.level if args.level is None else args.level
    scores = lib.score(feats, mirror=args.mirror, duration=clip.duration, method=args.method)
    self_row = lib.row_of(lib.relpath_of(args.clip) or "")
    rows = top_results(lib, scores, t, level, args.mirror, args.top, exclude=self_row)
    failed = len(_failed_files(lib, report))  # (as index counts them)
    if failed:
        print(f"note: {failed} file(s) of the library could not be indexed and are not ranked "
              f"({_index_command(args)} lists them and why)", file=sys.stderr)
    def export():
        """Copy the results listed; (written paths, None) or (None, the error). Done after the
        ranking is printed, so a failed export does not hide it."""
        from .export import ExportError, export_summary, plan_export, run_export

        plan = plan_export(lib.root, rows, args.export, os.path.abspath(args.clip), t, level, args.mirror,
                           method=args.method)
        try:
            written = run_export(plan)
        except ExportError as exc:
            return None, exc
        print(export_summary(plan, lib.root), file=sys.stderr)
        return written, None

    if args.json:
        out = {
            "query": args.clip, "method": args.method, "t": t, "level": level, "mirror": args.mirror,
            "results": [{"rank": r.rank, "path": r.path, "sim": r.sim, "lsim": r.lsim, "csim": r.csim,
                         "mirrored": r.mirrored, "start": r.start, "end": r.end} for r in rows],
        }
        failed_export = None
        if args.export:
            written, failed_export = export()
            out["exported"] = written or []  # the written paths, the manifest last
            if failed_export is not None:
                out["export_error"] = str(failed_export)
        print(json.dumps(out, indent=1))
        if failed_export is not None:
            raise failed_export
        return 0
    width = max([len(r.path) for r in rows] + [4])
    ranges = [format_range(r.start, r.end) for r in rows]
    rwidth = max(len(x) for x in ranges + [""])
    print(f"query {args.clip}  {args.method}  t={t:g}  L={level}{'  mirror' if args.mirror else ''}  "
          f"({int(lib.valid.sum()) - int(self_row is not None and bool(lib.valid[self_row]))} clips ranked)")
    head = f"{'rank':>4}  {'clip':<{width}}  "
    if rwidth:  # a long take matched in part: which stretch of it
        head += f"{'range':<{rwidth}}  "
    # Local and Global: LSim and CSim for the paper's method, Sim at t = 1 and t = 0 for the enhanced.
    print(head + f"{'Sim':>6}  {'Local':>6}  {'Global':>6}")
    for r, span in zip(rows, ranges):
        mark = "  (mirror image)" if r.mirrored else ""
        line = f"{r.rank:>4}  {r.path:<{width}}  "
        if rwidth:
            line += f"{span:<{rwidth}}  "
        print(line + f"{r.sim:6.3f}  {r.lsim:6.3f}  {r.csim:6.3f}{mark}")
    if self_row is not None:
        print("(the query itself, a clip of this library, is left out)")
    if args.method == "enhanced" and rows and 0 < t < 1:
        # (Sim is not t·Local + (1 − t)·Global here, as it is for the paper's method.)
        print("(Local is Sim at t = 1, Global Sim at t = 0; Sim mixes the two parts' distances, not these scores)")
    if args.export:
        sys.stdout.flush()
        _, failed_export = export()
        if failed_export is not None:
            raise failed_export
    return 0


#: evaluate names at most this many of the files that could not be indexed (index lists all).
_EVAL_FAILED_SHOWN = 5
#: ... and at most this many examples of the clips dropped for one reason.
_EVAL_EXAMPLES = 3


def _cmd_evaluate(args) -> int:
    from .evaluate import GRID_LEVELS, GRID_T, library_labels, plan_queries

    given = [f for f, v in (("--protocol", args.protocol), ("--params", args.params)) if v]
    if args.method != "enhanced" and given:  # (said before any indexing, not ignored after it)
        raise MocapSearchError(f"{' and '.join(given)} {'go' if len(given) > 1 else 'goes'} with the enhanced "
                               f"method (the default); "
                               f"--method {args.method} fits nothing")
    lib, report = _open_library(args)
    labels = library_labels(lib, args.label_regex)
    labelled = sum(1 for lab in labels if lab)
    if labelled < 2:
        lib.check_searchable()  # (an empty library says so, not that its labels are missing)
        regex = getattr(args.label_regex, "pattern", args.label_regex)
        why = (f"--label-regex {regex!r} gives a label to {labelled} of {int(lib.valid.sum())} clips"
               if args.label_regex else "fewer than two clips have a label (a sidecar's, or the file "
               "name's up to its first _); give --label-regex")
        raise MocapSearchError(f"{args.dir}: {why}; evaluating needs two or more clips of one label")
    styles = protocol = None
    if args.method == "enhanced":
        from .labels import style_labels

        styles = style_labels(lib.root, lib.paths)
        n_styles = len({s for s, lab in zip(styles, labels) if s and lab})
        protocol = args.protocol or ("loso" if n_styles >= 3 else "fitted")
    # Which clips query, and why the others do not, worked out once: what is said is what is run.
    plan = plan_queries(labels, lib.valid, styles if protocol == "loso" else None)
    print(f"{plan.clips} clips, {plan.labelled} labelled, {plan.labels} labels, {len(plan.queries)} queries"
          f"{', mirror' if args.mirror else ''}, method {args.method}")
    _print_left_out(args, lib, report, labels, plan)
    if args.method == "paper":
        return _evaluate_paper(args, lib, labels, plan, GRID_T, GRID_LEVELS)
    if args.method == "dtw":
        from .evaluate import evaluate_dtw

        if args.mirror or args.grid or args.t is not None or args.level is not None:
            raise MocapSearchError("--method dtw has no t, level, grid or mirror")
        bar = _ProgressBar(not args.quiet)
        n = len(plan.queries)
        done = [0]

        def tick():
            done[0] += 1
            bar.show(f"DTW {done[0]}/{n} queries", done[0] / n)

        m = evaluate_dtw(lib, labels, progress=tick, queries=plan.queries)
        bar.done()
        print("DTW over body-frame effector trajectories + yaw rate + pelvis vertical speed "
              "(15 fps, band 25%)")
        print(m.line())
        return 0
    return _evaluate_enhanced(args, lib, labels, styles, protocol, plan, GRID_T, GRID_LEVELS)


def _print_left_out(args, lib, report, labels, plan) -> None:
    """What an evaluation leaves out, on stdout with its figures: the files that could not be
    indexed (the first few with why, and the command that lists them all), and how many clips
    are no query for each reason."""
    from .evaluate import ALONE, NO_LABEL, NO_STYLE

    failed = _failed_files(lib, report)
    if failed:
        print(f"{len(failed)} file(s) could not be indexed and are not evaluated "
              f"({_index_command(args)} lists them all and why):")
        for path, why in failed[:_EVAL_FAILED_SHOWN]:
            print(f"  {_problem_line(path, why)}")
        if len(failed) > _EVAL_FAILED_SHOWN:
            print(f"  ... and {len(failed) - _EVAL_FAILED_SHOWN} more")

    def examples(names):
        names = list(names)
        more = f", ... {len(names) - _EVAL_EXAMPLES} more" if len(names) > _EVAL_EXAMPLES else ""
        return f" ({', '.join(names[:_EVAL_EXAMPLES])}{more})"

    parts = []  # (of the clips counted: the files that failed are not among them, and said above)
    rows = plan.dropped.get(NO_LABEL, ())
    if len(rows):
        how = (f"none from --label-regex {args.label_regex.pattern!r}" if args.label_regex
               else "neither a sidecar's nor the file name's")
        parts.append(f"{len(rows)} with no label, {how}{examples(lib.paths[i] for i in rows)}")
    rows = plan.dropped.get(NO_STYLE, ())
    if len(rows):
        parts.append(f"{len(rows)} with no sidecar style, which leave-one-style-out needs of a query"
                     f"{examples(lib.paths[i] for i in rows)}")
    rows = plan.dropped.get(ALONE, ())
    if len(rows):
        alone = sorted({labels[i] for i in rows})
        parts.append(f"{len(rows)} the only clip of its label, with nothing relevant to find{examples(alone)}")
    if parts:
        print(f"queries dropped: {'; '.join(parts)}")


def _evaluate_paper(args, lib, labels, plan, grid_t, grid_levels) -> int:
    from .evaluate import all_pairs, evaluate_scores

    t, level = _controls(args)
    ls, cs, lsm = all_pairs(lib, mirror=args.mirror)
    m = evaluate_scores(ls, cs, labels, lib.valid, t, level, lsm, queries=plan.queries)
    if args.grid:
        print("mAP over t (rows) x L (columns)")
        print("t     " + "".join(f"{L:>7}" for L in grid_levels))
        for tt in grid_t:
            vals = [evaluate_scores(ls, cs, labels, lib.valid, tt, L, lsm, queries=plan.queries).map
                    for L in grid_levels]
            print(f"{tt:<6g}" + "".join(f"{v:7.3f}" for v in vals))
    print(f"t={t:g} L={level}")
    print(m.line())
    return 0


def _evaluate_enhanced(args, lib, labels, styles, protocol, plan, grid_t, grid_levels) -> int:
    import numpy as np

    from .enhanced import load_params, trained_on
    from .evaluate import evaluate_enhanced, evaluate_enhanced_loso

    if protocol == "loso":
        if args.params or args.t is not None or args.level is not None:
            raise MocapSearchError("--protocol loso chooses t, L and every parameter per fold; "
                                   "--params, --t and --level go with --protocol fitted")
        n_styles = len({s for s, lab in zip(styles, labels) if s and lab})
        bar = _ProgressBar(not args.quiet)
        steps = n_styles * (n_styles - 1) * 3
        done = [0]

        def tick():
            done[0] += 1
            bar.show(f"fitting {done[0]}/{steps}", min(done[0] / steps, 1.0))

        folds = evaluate_enhanced_loso(lib, labels, styles, mirror=args.mirror, progress=tick)
        bar.done()
        print(f"leave-one-style-out over {len(folds)} styles: each fold chooses every parameter on "
              "the other styles, then scores its style's queries against the whole library")
        width = max(len(f.style) for f in folds)
        for f in folds:
            p = f.params
            print(f"  {f.style:<{width}}  {f.metrics.line()}  ({f.metrics.queries} queries; "
                  f"chose t={p.t:g} L={p.level} reg={p.meta['reg']:g} alpha={p.meta['alpha']:g})")
        ms = [f.metrics for f in folds]
        print(f"mean: mAP {np.mean([m.map for m in ms]):.3f}  P@10 {np.mean([m.p_at_10 for m in ms]):.3f}  "
              f"R-precision {np.mean([m.r_precision for m in ms]):.3f}")
        return 0
    params = load_params(args.params)
    t, level = (params.t if args.t is None else args.t), (params.level if args.level is None else args.level)
    where = args.params or f"shipped, fitted on {params.meta.get('fitted_on', '?')}"
    m = evaluate_enhanced(lib, labels, params, t, level, mirror=args.mirror, queries=plan.queries)
    print(f"parameters {where}")
    fitted_on = trained_on(params, lib.root, lib.paths)
    if not args.params and fitted_on:
        print(f"note: the shipped parameters were fitted on {fitted_on}: these are training figures, "
              "not held-out ones (use --protocol loso)")
    if args.grid:
        print("mAP over t (rows) x L (columns)")
        print("t     " + "".join(f"{L:>7}" for L in grid_levels))
        for tt in grid_t:
            vals = [evaluate_enhanced(lib, labels, params, tt, L, mirror=args.mirror, queries=plan.queries).map
                    for L in grid_levels]
            print(f"{tt:<6g}" + "".join(f"{v:7.3f}" for v in vals))
    print(f"t={t:g} L={level}")
    print(m.line())
    return 0


def _cmd_info(args) -> int:
    from .features import compute_features
    from .loading import load_clip

    if not os.path.exists(args.clip):
        raise MocapSearchError(f"{args.clip}: no such file")
    clip = load_clip(args.clip)
    try:
        feats = compute_features(clip, role_override=_override(args), up=args.up)
    except RoleMappingError as exc:
        # What a role mapping file needs: the skeleton's joint names, where they hang.
        _print_skeleton(args, clip)
        raise RoleMappingError(exc.path, exc.reason.replace("mocapsearch info CLIP lists the joints",
                                                            "its joints are listed above"), exc.line) from None
    roles = feats.roles
    info = {
        **_clip_head(args, clip),
        "frame_rate": round(clip.frame_rate, 4), "duration_s": round(clip.duration, 4),
        "joints": clip.skeleton.n_joints, "channels": clip.skeleton.n_channels, "up": feats.up,
        "roles": {r: {"joint": roles.names[r], "how": roles.how[r]} for r in roles.names},
        "part_radii": dict(zip(("head", "left_hand", "right_hand", "left_foot", "right_foot"),
                               [round(float(x), 6) for x in feats.radii])),
    }
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    _print_clip_head(args, clip)
    print(f"joints     {clip.skeleton.n_joints} ({clip.skeleton.n_channels} channels)")
    print(f"up axis    {feats.up}{' (set)' if args.up else ' (detected)'}")
    print("roles:")
    for line in roles.describe():
        print(f"  {line}")
    return 0


def _clip_head(args, clip) -> dict:
    return {"file": args.clip, "format": clip.source_format, "frames": clip.n_frames}


def _print_clip_head(args, clip) -> None:
    print(f"file       {args.clip}")
    print(f"format     {clip.source_format.upper()}")
    note = ""
    if clip.source_format == "asf":
        from .loading import amc_frame_time

        with open(args.clip, "rb") as fh:
            if amc_frame_time(fh.read(200)) is None:
                note = " (CMU's rate: an AMC file does not state its own)"
    print(f"frames     {clip.n_frames} at {clip.frame_rate:.4g} fps ({clip.duration:.2f} s){note}")


def _print_skeleton(args, clip) -> None:
    """``info`` of a clip whose roles cannot be found: its joints as a tree (or, with --json,
    a list of {name, parent}), on stdout; the error follows on stderr."""
    sk = clip.skeleton
    if args.json:
        print(json.dumps({**_clip_head(args, clip),
                          "joints": [{"name": n, "parent": sk.names[p] if p >= 0 else None}
                                     for n, p in zip(sk.names, sk.parents.tolist())]}, indent=1))
        return
    _print_clip_head(args, clip)
    print(f"joints     {sk.n_joints} (a role mapping file names some of these):")
    depth = []
    for j, (name, p) in enumerate(zip(sk.names, sk.parents.tolist())):
        depth.append(0 if p < 0 else depth[p] + 1)
        if j < _TREE_LINES:
            # Deeper than a body's chains: the depth in numbers (a 20,000-joint chain wrote 400 MB).
            ind = "  " * depth[j] if depth[j] <= _TREE_DEPTH else "  " * _TREE_DEPTH + f"[depth {depth[j]}] "
            print(f"  {ind}{name}")
    if sk.n_joints > _TREE_LINES:
        print(f"  … and {sk.n_joints - _TREE_LINES} more joints (--json lists them all)")


#: ``info``'s listing of an unmappable skeleton: at most this many joints, indented this deep.
_TREE_LINES = 500
_TREE_DEPTH = 30


def _no_display(env=None) -> str | None:
    """Why Qt could not open a window here (it aborts the process then), or None. Only on
    Linux and the BSDs, where a window needs an X or Wayland display; QT_QPA_PLATFORM set
    means the user chose a platform themselves."""
    env = os.environ if env is None else env
    if not sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")) or env.get("QT_QPA_PLATFORM"):
        return None
    if env.get("WAYLAND_DISPLAY"):
        return None
    display = env.get("DISPLAY", "")
    if not display:
        return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    local = re.fullmatch(r"(?:unix)?:(\d+)(?:\.\d+)?", display)
    if local and not _x_socket_answers(int(local.group(1))):
        return (f"no X server runs on display {display} (nothing answers at /tmp/.X11-unix/X{local.group(1)}; "
                "QT_QPA_PLATFORM=xcb skips this check)")
    return None


def _x_socket_answers(n: int) -> bool:
    """Whether an X server listens on local display ``n``: its socket file, or (as libxcb
    tries first, e.g. in a container sharing the host's network) the abstract socket."""
    if os.path.exists(f"/tmp/.X11-unix/X{n}"):
        return True
    import socket

    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(1.0)
            s.connect(f"\0/tmp/.X11-unix/X{n}")
        return True
    except OSError:
        return False


def _cmd_gui(args) -> int:
    for p, what in ((args.library, "library folder"), (args.query, "query clip")):
        if p and not os.path.exists(p):
            raise MocapSearchError(f"{p}: no such {what}")
    override = _override(args)  # (a bad file is said here, before any window)
    why = _no_display()
    if why:
        raise MocapSearchError(f"cannot open the window: {why}. Run it on a desktop, or on a virtual "
                               "screen: xvfb-run -a mocapsearch gui (--screenshot FILE saves a picture)")
    try:
        from mocapsearch.app.main import run_gui
    except ImportError as exc:
        raise MocapSearchError(
            f"the window needs PySide6, vispy and pyqtgraph ({exc}); install them with "
            "pip install 'mocapsearch[gui]'") from None
    return run_gui(library=args.library, query=args.query, screenshot=args.screenshot, role_override=override,
                   up=args.up)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["gui"])
    handler = {"index": _cmd_index, "query": _cmd_query, "evaluate": _cmd_evaluate, "info": _cmd_info,
               "gui": _cmd_gui}[args.command]
    try:
        return handler(args)
    except MocapSearchError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; the index keeps what was finished", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. piped into head
        return 0
    except OSError as exc:
        print(f"{PROG}: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
