"""Exporting chosen result clips: copies under their own names, never overwriting, plus a manifest.

:func:`plan_export` decides every destination name first (so the window can show it);
:func:`run_export` carries the plan out. Each file is copied to a hidden temporary file in
the destination and then linked to its final name, which fails instead of replacing a
file that appeared meanwhile; on any error everything this export wrote is removed.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import stat
import time
import uuid
from dataclasses import dataclass, field

from .errors import MocapSearchError

__all__ = ["ExportItem", "ExportPlan", "ExportError", "ExportCancelled", "plan_export", "run_export",
           "export_summary"]


class ExportError(MocapSearchError):
    """An export could not be completed; nothing it began is left behind."""


class ExportCancelled(ExportError):
    """The user stopped an export; nothing it began is left behind."""


@dataclass
class ExportItem:
    source: str  # absolute path
    name: str  # file name in the destination
    scores: dict = field(default_factory=dict)  # rank, sim, lsim, csim, label, relpath


@dataclass
class ExportPlan:
    destination: str
    items: list[ExportItem]
    manifest_name: str
    query: str
    t: float
    level: int
    mirror: bool
    method: str | None = None  # the similarity method that ranked the clips (None: not said)
    notes: list[str] = field(default_factory=list)  # what the export changes for the AMCs there
    alone: list[str] = field(default_factory=list)  # the AMCs copied without their skeleton (the library lacks it)
    _skeletons: dict = field(default_factory=dict, repr=False)  # exported AMC name -> its skeleton's source
    _copied: dict = field(default_factory=dict, repr=False)  # skeleton name -> its source, of those copied


class _Taken:
    """File names of a folder, compared without case: on macOS' and Windows' file systems
    ``Walk.bvh`` is ``walk.bvh``, and an AMC's reader finds ``S01.ASF`` as ``s01.asf``."""

    def __init__(self, names=()):
        self._folded = {n.casefold() for n in names}

    def __contains__(self, name: str) -> bool:
        return name.casefold() in self._folded

    def add(self, name: str) -> None:
        self._folded.add(name.casefold())


def _free_name(name: str, taken: _Taken) -> str:
    """``name``, or ``stem (2).ext``, ``stem (3).ext``... the first not in ``taken``."""
    if name not in taken:
        return name
    stem, ext = os.path.splitext(name)
    k = 2
    while f"{stem} ({k}){ext}" in taken:
        k += 1
    return f"{stem} ({k}){ext}"


def _free_pair(name: str, taken: _Taken, claimed: _Taken) -> tuple[str, str]:
    """An AMC's name and its skeleton's (``stem.amc``, ``stem.asf``), both free and the ASF
    not one an AMC already there is named after: ``name`` or ``stem (k).amc`` with
    ``stem (k).asf``."""
    stem, ext = os.path.splitext(name)
    k = 1
    while True:
        s = stem if k == 1 else f"{stem} ({k})"
        if s + ext not in taken and s + ".asf" not in taken and s not in claimed:
            return s + ext, s + ".asf"
        k += 1


def _claimed_stems(names) -> "_Taken":
    """The ASF stems the AMCs among ``names`` are named after (find_asf_for's first two rules):
    a skeleton copied in under one of them would be theirs to the reader."""
    out = _Taken()
    for n in names:
        stem, ext = os.path.splitext(n)
        if ext.lower() == ".amc":
            out.add(stem)
            out.add(stem.split("_")[0])
    return out


def plan_export(library_root: str, rows, destination: str, query: str, t: float, level: int,
                mirror: bool = False, manifest_name: str = "mocapsearch-export.json",
                method: str | None = None) -> ExportPlan:
    """Destination names for result ``rows`` (ResultRow-like: path, rank, sim, lsim, csim, label).
    ``method`` names the similarity method in the manifest: t, L and the scores are its.

    Names are kept; one that collides with a file already there, or with another clip of
    the same export, gets a `` (2)`` suffix. An AMC clip brings its ASF skeleton along,
    under a name that the AMC reader (:func:`~.loading.find_asf_for`) finds from the AMC's:
    CMU's ``<subject>.asf`` for ``<subject>_<trial>.amc`` when that name is free, else the
    AMC's own stem (the AMC renamed too when that is taken); none is copied when the name the
    AMC is read by already holds the same skeleton (this export's copy, or the same bytes
    there from an earlier export). So an exported AMC never pairs with another skeleton that
    was there (one whose skeleton the library lacks is copied alone).

    A skeleton added can take away the one that AMCs already there, not named after theirs,
    read as the folder's only skeleton (or its only one no AMC is named after). Then the plan
    that leaves the fewest of them without theirs is taken: also one that copies no skeleton
    for an exported AMC that reads one of the same bytes that way. What still changes for
    them is said in ``plan.notes``. Names are compared without case, as macOS' and Windows'
    file systems do.
    """
    destination = os.path.abspath(destination)
    try:
        entries = list(os.scandir(destination)) if os.path.isdir(destination) else []
    except OSError:
        entries = []
    there = [e.name for e in entries]
    files = [e.name for e in entries if not _is_dir(e)]
    sources = _sources(library_root, rows)
    same = _SameSkeleton(destination)
    args = (sources, destination, query, t, level, mirror, manifest_name, method, there, files, same)
    plan = _plan(*args, "named")
    changes = _changes(destination, files, plan)
    if any(changes[:3]):  # AMCs there read another skeleton, or none: try the other plans
        for mode in ("unnamed", "none"):
            other = _plan(*args, mode)
            if mode == "unnamed" and not _reads_their_own(destination, files, other, same):
                continue
            theirs = _changes(destination, files, other)
            if sum(map(len, theirs[:3])) < sum(map(len, changes[:3])):
                plan, changes = other, theirs
    plan.notes = _notes(*changes)
    return plan


def _is_dir(entry) -> bool:
    try:
        return entry.is_dir()
    except OSError:
        return False


def _sources(library_root: str, rows) -> list:
    """(source path, manifest scores, its ASF skeleton or None) of each distinct clip of
    ``rows``; a folder of the library is listed once for all its AMCs."""
    from .loading import FolderSkeletons

    out, seen, folders = [], set(), {}
    for r in rows:
        src = os.path.join(library_root, r.path)
        if src in seen:
            continue
        seen.add(src)
        scores = {"rank": r.rank, "path": r.path, "sim": r.sim, "lsim": r.lsim, "csim": r.csim,
                  "label": getattr(r, "label", "")}
        if getattr(r, "mirrored", False):  # the query's mirror image matched it: flip it to compare
            scores["mirrored"] = True
        if getattr(r, "start", None) is not None:  # a long take matched in part: the seconds that matched
            scores["start"], scores["end"] = r.start, r.end
        asf = None
        if src.lower().endswith(".amc"):
            folder, name = os.path.split(src)
            if folder not in folders:
                folders[folder] = FolderSkeletons(folder)
            try:
                asf = folders[folder].asf_for(name)
            except MocapSearchError:
                asf = None  # the clip is copied alone, as it lies in the library
        out.append((src, scores, asf))
    return out


def _plan(sources, destination, query, t, level, mirror, manifest_name, method, there, files, same,
          mode: str) -> ExportPlan:
    """The plan of one way of reusing skeletons already in the destination: ``named``, one
    of the same bytes under the name the AMC is read by; ``unnamed``, also one it reads as
    the folder's only (unclaimed) skeleton; ``none``, only this export's own copies."""
    taken = _Taken(there)
    claimed = _claimed_stems(there)  # (the AMCs already there keep their skeletons)
    there = set(there)
    unnamed = _Unnamed(files) if mode == "unnamed" else None
    items, alone = [], []
    skeletons: dict[str, str | None] = {}  # exported AMC name -> its skeleton's source
    copied_asf: dict[str, str] = {}  # destination name -> source of the skeletons copied (reused only
    # under the very name the reader looks for: on Linux S01_02.amc finds S01.asf, never s01.asf)
    for src, scores, asf in sources:
        name = _free_name(os.path.basename(src), taken)
        aname = None
        if asf is not None:
            stem = os.path.splitext(name)[0]
            cmu = stem.split("_")[0] + ".asf"
            read = _read_by_name(stem, taken, copied_asf, there)  # what the reader takes for it there
            if read not in (None, _UNKNOWN) and (read in copied_asf or mode != "none") and same(read, asf, copied_asf):
                pass  # the same skeleton: this export's copy, or one there already
            elif read is None and unnamed is not None and unnamed.read() is not None \
                    and same(unnamed.read(), asf, copied_asf):
                pass  # the same skeleton, which it reads as the folder's only (unclaimed) one
            elif read is None and cmu != stem + ".asf" and cmu not in taken and cmu[:-4] not in claimed \
                    and os.path.basename(asf).lower() == cmu.lower():
                aname = cmu
            else:
                name, aname = _free_pair(name, taken, claimed)
        taken.add(name)
        items.append(ExportItem(src, name, scores))
        if src.lower().endswith(".amc"):
            skeletons[name] = asf
            if asf is None:
                alone.append(name)
            if unnamed is not None:
                unnamed.add_amc(name)
        if aname is not None:
            taken.add(aname)
            copied_asf[aname] = asf
            items.append(ExportItem(asf, aname, {"skeleton_of": name}))
            if unnamed is not None:
                unnamed.add_asf(aname)
    manifest = _free_name(manifest_name, taken)
    plan = ExportPlan(destination, items, manifest, query, t, level, mirror, method, alone=alone)
    plan._skeletons, plan._copied = skeletons, copied_asf
    return plan


class _Unnamed:
    """The skeleton an AMC not named after one reads in a folder as a plan fills it
    (:func:`~.loading.unclaimed_choice`), kept up to date as AMCs and ASFs are added."""

    def __init__(self, files):
        self.asfs = [n for n in files if n.lower().endswith(".asf") and not n.startswith(".")]
        self._by_stem: dict[str, list[str]] = {}
        for n in self.asfs:
            self._by_stem.setdefault(os.path.splitext(n)[0].casefold(), []).append(n)
        self.free = set(self.asfs)  # (less each one an AMC is named after)
        for n in files:
            if n.lower().endswith(".amc"):
                self.add_amc(n)

    def add_amc(self, name: str) -> None:
        from .loading import claimed_stem

        self.free.difference_update(self._by_stem.get(claimed_stem(name, self._by_stem), ()))

    def add_asf(self, name: str) -> None:  # (the exported AMC named after it claims it)
        self.asfs.append(name)
        self._by_stem.setdefault(os.path.splitext(name)[0].casefold(), []).append(name)

    def read(self) -> str | None:
        from .loading import unclaimed_choice

        return unclaimed_choice(self.asfs, self.free)


def _read_by_name(stem: str, taken: "_Taken", copied: dict, there) -> str | None:
    """The name of the skeleton an AMC of ``stem`` is named after (its own stem's, else CMU's
    subject's) among the destination's files and this export's, or None; :data:`_UNKNOWN` when
    the first of them the reader could take is there only under another case (S01.ASF for
    s01_02.amc: the reader takes it where the disk ignores case, not on Linux)."""
    for c in (stem, stem.split("_")[0]):
        for n in (c + ".asf", c + ".ASF"):
            if n in copied or n in there:
                return n
        if c + ".asf" in taken:
            return _UNKNOWN
    return None


_UNKNOWN = "\0"  # (no file name)
_MAX_SKELETON = 4 << 20  # bytes: a bigger file is never taken for a skeleton the export would copy


class _SameSkeleton:
    """Whether a file of the destination (or this export's copy) holds the bytes of a skeleton
    of the library (ASF files are small: compared whole, each read once; only regular files
    are opened, as a pipe would block)."""

    def __init__(self, destination: str):
        self.destination = destination
        self._bytes: dict[str, bytes | None] = {}

    def _read(self, path):
        if path not in self._bytes:
            self._bytes[path] = None
            try:
                st = os.stat(path)
                if stat.S_ISREG(st.st_mode) and st.st_size <= _MAX_SKELETON:
                    with open(path, "rb") as fh:
                        data = fh.read(_MAX_SKELETON + 1)
                    self._bytes[path] = data if len(data) <= _MAX_SKELETON else None
            except OSError:
                pass
        return self._bytes[path]

    def __call__(self, name: str, asf: str, copied: dict) -> bool:
        src = copied.get(name)
        if src == asf:
            return True
        a = self._read(src if src is not None else os.path.join(self.destination, name))
        return a is not None and a == self._read(asf)


def _folds_case(folder: str, names) -> bool:
    """Whether ``folder``'s disk ignores case (macOS', Windows'): a name there found under
    its other case. False for a folder with no name of letters in it (nothing to tell)."""
    have = set(names)
    for n in names:
        other = n.swapcase()
        if other != n and other not in have:
            return os.path.exists(os.path.join(folder, other))
    return False


def _views(destination: str, files, plan: ExportPlan):
    """The AMC reader's view of the destination before the plan and after it."""
    from .loading import FolderSkeletons

    folds = _folds_case(destination, files)
    new = [it.name for it in plan.items]
    return (FolderSkeletons(destination, files, listed=True, folds_case=folds),
            FolderSkeletons(destination, list(files) + new, listed=True, folds_case=folds))


def _read(view, name: str) -> str | None:
    try:
        return os.path.basename(view.asf_for(name))
    except MocapSearchError:
        return None


def _reads_their_own(destination: str, files, plan: ExportPlan, same) -> bool:
    """Whether every exported AMC with a skeleton reads one of its bytes once the plan is done."""
    _, after = _views(destination, files, plan)
    for name, asf in plan._skeletons.items():
        if asf is not None:
            got = _read(after, name)
            if got is None or not same(got, asf, plan._copied):
                return False
    return True


def _changes(destination: str, files, plan: ExportPlan):
    """What the plan changes for the AMCs of the destination: those already there that lose
    their skeleton, gain one or read another ((name, before, after) each, by name), and each
    exported AMC copied alone with what it reads there."""
    amcs = sorted(n for n in files if n.lower().endswith(".amc") and not n.startswith("."))
    if not amcs and not plan.alone:
        return [], [], [], []
    before, after = _views(destination, files, plan)
    lost, gained, moved = [], [], []
    if any(it.name.lower().endswith((".asf", ".amc")) for it in plan.items):
        for n in amcs:
            a, b = _read(before, n), _read(after, n)
            if a != b:
                (lost if b is None else gained if a is None else moved).append((n, a, b))
    return lost, gained, moved, [(n, _read(after, n)) for n in plan.alone]


def _notes(lost, gained, moved, alone) -> list[str]:
    """:func:`_changes` as sentences for the export's message (it is shown once it is done)."""
    def some(xs, k=3):
        shown = [x if isinstance(x, str) else x[0] for x in xs[:k]]
        more = f" and {len(xs) - k} more" if len(xs) > k else ""
        return (", ".join(shown[:-1]) + " and " + shown[-1] if len(shown) > 1 and not more
                else ", ".join(shown)) + more

    notes = []
    by_skeleton: dict[str, list] = {}
    for x in lost:
        by_skeleton.setdefault(x[1], []).append(x)
    for was, xs in by_skeleton.items():
        one = len(xs) == 1
        copies = some([os.path.splitext(x[0])[0] + ".asf" for x in xs])
        notes.append(f"{some(xs)}, already in that folder, no longer {'finds its' if one else 'find their'} "
                     f"skeleton {was}: an AMC not named after a skeleton reads the folder's only one, or its "
                     f"only one that no AMC is named after, and now there is none such; a copy of {was} under "
                     f"{'its' if one else 'each one’s'} name ({copies}) makes {'it' if one else 'them'} "
                     f"readable again")
    for n, _, b in gained:
        notes.append(f"{n}, already in that folder with no skeleton, now opens with {b}, which may not be its own")
    for n, a, b in moved:
        notes.append(f"{n}, already in that folder, now opens with {b}, not {a}")
    for n, b in alone:
        notes.append(f"{n} is copied without its skeleton (it is no longer found in the library); "
                     + (f"there it opens with {b}, a skeleton that was there already and may not be its own"
                        if b else "it does not open there"))
    return notes


def export_summary(plan: ExportPlan, library_root: str | None = None, names: int = 5) -> str:
    """What an export did, in a sentence: the clips (and skeletons) copied, the names changed
    to avoid overwriting (the first ``names`` of them; the manifest lists every file)."""
    clips = [it for it in plan.items if "skeleton_of" not in it.scores]
    skeletons = len(plan.items) - len(clips)
    renamed = [it.name for it in clips if it.name != os.path.basename(it.source)]
    msg = f"Exported {len(clips)} clip(s)"
    if skeletons:
        msg += f", {skeletons} skeleton file(s)"
    msg += f" and {plan.manifest_name} to {plan.destination}"
    if renamed:
        shown = ", ".join(renamed[:names])
        more = f" and {len(renamed) - names} more (the manifest lists each file)" if len(renamed) > names else ""
        msg += f"; {len(renamed)} renamed to avoid overwriting: {shown}{more}"
    for note in plan.notes:
        msg += f"; note: {note}"
    if library_root is not None and _inside(plan.destination, library_root):
        msg += "; note: that folder is in the library, so the copies will be indexed as clips of it"
    return msg


def _inside(path: str, root: str) -> bool:
    path, root = os.path.realpath(path), os.path.realpath(root)
    return path == root or path.startswith(os.path.join(root, ""))


def _manifest(plan: ExportPlan) -> bytes:
    """The manifest as UTF-8 JSON. A file name that is not UTF-8 (its bytes arrive as lone
    surrogates) is written as its JSON ``\\udcXX`` escapes, which read back to the same name."""
    head = {"query": plan.query}
    if plan.method is not None:
        head["method"] = plan.method
    return json.dumps({
        **head, "t": plan.t, "level": plan.level, "mirror": plan.mirror,
        "exported": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "clips": [dict(it.scores, file=it.name, source=it.source) for it in plan.items],
    }, indent=1, ensure_ascii=False).encode("utf-8", "backslashreplace")


def manifest_csv(plan: ExportPlan) -> str:
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(["file", "rank", "sim", "lsim", "csim", "label", "source"])
    for it in plan.items:
        s = it.scores
        w.writerow([it.name, s.get("rank", ""), s.get("sim", ""), s.get("lsim", ""), s.get("csim", ""),
                    s.get("label", ""), it.source])
    return out.getvalue()


def _place(tmp: str, final: str) -> None:
    """Give ``tmp`` the name ``final`` without ever replacing an existing file."""
    try:
        os.link(tmp, final)  # fails with FileExistsError instead of overwriting
        os.unlink(tmp)
    except (AttributeError, NotImplementedError, PermissionError, OSError) as exc:
        if isinstance(exc, FileExistsError):
            raise
        # File systems without hard links (FAT, some network mounts): exclusive create + rename.
        fd = os.open(final, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.close(fd)
        try:
            os.replace(tmp, final)
        except BaseException:
            os.unlink(final)  # the empty placeholder is ours
            raise


def run_export(plan: ExportPlan, progress=None, cancelled=None) -> list[str]:
    """Carry out ``plan``. Returns the written paths (manifest last). ``progress(done, total,
    name)`` is called after each file; ``cancelled()``, polled before each, stops the export
    (ExportCancelled) and takes back what it wrote.

    Raises
    ------
    ExportError
        If the destination cannot be written, is full, or a source is gone; what this
        export had written is removed again.
    """
    written: list[str] = []
    tmp_files: list[str] = []
    token = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"  # (two exports at once never share a temporary file)
    if os.path.exists(plan.destination) and not os.path.isdir(plan.destination):
        raise ExportError(f"{plan.destination}: export failed (it is a file, not a folder); nothing was written")
    missing = []  # the folders to create, deepest first
    d = plan.destination
    while not os.path.exists(d) and os.path.dirname(d) != d:
        missing.append(d)
        d = os.path.dirname(d)
    made = []  # the folders this export created (taken back with its files), deepest first
    try:
        for d in reversed(missing):
            try:
                os.mkdir(d)
            except FileExistsError:
                if not os.path.isdir(d):
                    raise
                continue  # (made meanwhile by another program: not ours to take back)
            made.insert(0, d)
        for k, it in enumerate(plan.items):
            if cancelled is not None and cancelled():
                raise ExportCancelled(f"{plan.destination}: export cancelled; nothing was left behind")
            final = os.path.join(plan.destination, it.name)
            # (Not named after the clip: a name near the 255-byte limit must still export.)
            tmp = os.path.join(plan.destination, f".mocapsearch-export-{token}-{k}.partial")
            tmp_files.append(tmp)
            shutil.copyfile(it.source, tmp)
            shutil.copystat(it.source, tmp)
            mode = os.stat(tmp).st_mode
            if not mode & stat.S_IWUSR:  # a copy from read-only media is the user's to edit
                os.chmod(tmp, mode | stat.S_IWUSR)
            _place(tmp, final)
            tmp_files.remove(tmp)
            written.append(final)
            if progress:
                progress(k + 1, len(plan.items), it.name)
        manifest = os.path.join(plan.destination, plan.manifest_name)
        tmp = os.path.join(plan.destination, f".mocapsearch-export-{token}-manifest.partial")
        tmp_files.append(tmp)
        with open(tmp, "wb") as fh:
            fh.write(_manifest(plan))
        _place(tmp, manifest)
        tmp_files.remove(tmp)
        written.append(manifest)
        return written
    except BaseException as exc:  # a full disk, a read-only folder, Ctrl-C: take back what was begun
        for p in tmp_files + written:
            try:
                os.unlink(p)
            except OSError:
                pass
        for d in made:  # deepest first; only if empty (rmdir refuses otherwise)
            try:
                os.rmdir(d)
            except OSError:
                break  # (not empty: what is above it is not empty either)
        if not isinstance(exc, OSError):
            raise
        where = exc.filename or plan.destination
        if where in tmp_files or os.path.basename(str(where)).startswith(".mocapsearch-export-"):
            where = plan.destination  # our hidden temporary file: the folder is what a user knows
        if isinstance(exc, FileExistsError):
            why = "a file of that name appeared meanwhile"
        else:
            why = exc.strerror or str(exc)
        raise ExportError(f"{where}: export failed ({why}); nothing was left behind") from None
