"""Opening any supported motion file by its name."""

from __future__ import annotations

import os
import re
import stat

from .bvh import parse_bvh, read_bytes
from .errors import MotionFileError
from .skeleton import Clip

__all__ = ["MOTION_EXTENSIONS", "is_motion_file", "load_clip", "load_clip_bytes", "find_asf_for", "amc_frame_time"]

#: Extensions a library scan picks up (lower case). An ``.asf`` alone is a skeleton, not a clip.
MOTION_EXTENSIONS = (".bvh", ".amc")


def is_motion_file(name: str) -> bool:
    return name.lower().endswith(MOTION_EXTENSIONS)


def _named_asf(folder: str, stem: str) -> str | None:
    """The ASF an AMC of ``stem`` is named after: the same stem, else CMU's ``<subject>.asf``
    for ``<subject>_<trial>.amc``."""
    for c in (stem, stem.split("_")[0]):
        for ext in (".asf", ".ASF"):
            p = os.path.join(folder, c + ext)
            if os.path.isfile(p):
                return p
    return None


def claimed_stem(amc_name: str, asf_stems) -> str:
    """The (case-folded) stem of the ASF that an AMC named ``amc_name`` is named after, among
    a folder's ASFs of ``asf_stems`` (case-folded): its own stem where an ASF has it, else
    CMU's subject (``s02_01`` -> ``s02``)."""
    st = os.path.splitext(amc_name)[0].casefold()
    return st if st in asf_stems else st.split("_")[0]


def unclaimed_choice(asfs, free) -> str | None:
    """The skeleton an AMC named after none reads among a folder's ``asfs``: with several,
    the only one of them no AMC is named after (``free``), else the folder's only one."""
    if len(asfs) > 1:
        return next(iter(free)) if len(free) == 1 else None
    return next(iter(asfs)) if asfs else None


class FolderSkeletons:
    """The ASF skeletons of the AMCs of one folder, from one listing of it (``names``: the
    folder's entries; a library scan has them), so that a folder of many AMCs is not listed
    again for each (a folder of 1,000 took 20 s to scan)."""

    def __init__(self, folder: str, names=None, listed: bool = False, folds_case: bool = False):
        self.folder = folder
        # ``listed``: the rule naming an AMC's skeleton reads ``names`` too, not the disk: the
        # folder as it would be (an export's plan); ``folds_case``: its disk ignores case.
        self._listed = {(n.casefold() if folds_case else n): n for n in names} if listed else None
        self._folds = folds_case
        if names is None:  # (its files, as os.walk gives a scan: a folder named x.asf is no skeleton)
            try:
                with os.scandir(folder or ".") as it:
                    names = [e.name for e in it if not e.is_dir()]
            except OSError:
                names = []
        self.names = names
        # (Hidden files are not skeletons: macOS's ._walk.asf beside walk.asf.)
        self.asfs = sorted(n for n in names if n.lower().endswith(".asf") and not n.startswith("."))
        self._free = None

    def free(self) -> list[str]:
        """The ASFs no AMC of the folder is named after (names compared case-folded: on a
        case-insensitive disk S02_01.amc is named after s02.asf)."""
        if self._free is None:
            stems = {os.path.splitext(n)[0].casefold() for n in self.asfs}
            claimed = {claimed_stem(n, stems) for n in self.names if n.lower().endswith(".amc")}
            self._free = [n for n in self.asfs if os.path.splitext(n)[0].casefold() not in claimed]
        return self._free

    def _named(self, stem: str) -> str | None:
        if self._listed is None:
            return _named_asf(self.folder, stem)
        for c in (stem, stem.split("_")[0]):  # (as _named_asf does on the disk)
            for ext in (".asf", ".ASF"):
                n = self._listed.get((c + ext).casefold() if self._folds else c + ext)
                if n is not None:
                    return os.path.join(self.folder, n)
        return None

    def asf_for(self, amc_name: str) -> str:
        """The skeleton of the AMC ``amc_name`` of this folder: see :func:`find_asf_for`."""
        named = self._named(os.path.splitext(amc_name)[0])
        if named is not None:
            return named
        got = unclaimed_choice(self.asfs, self.free() if len(self.asfs) > 1 else ())
        if got is not None:
            return os.path.join(self.folder, got)
        n = len(self.asfs)
        why = "no .asf file beside it" if not n else f"{n} .asf files beside it and none named after it"
        raise MotionFileError(os.path.join(self.folder, amc_name),
                              f"cannot find the skeleton (.asf) of this AMC motion: {why}")


def find_asf_for(amc_path: str) -> str:
    """The ASF skeleton of an AMC motion: same stem, CMU's ``<subject>.asf`` for
    ``<subject>_<trial>.amc``, or else the only ASF in the folder that no other AMC there is
    named after (so a skeleton copied in beside an AMC for another AMC, as an export does,
    does not take away the one it used), or else the only ASF in the folder."""
    folder, name = os.path.split(amc_path)
    named = _named_asf(folder, os.path.splitext(name)[0])
    if named is not None:  # (the usual case, CMU's: no listing)
        return named
    return FolderSkeletons(folder).asf_for(name)


#: The comment line :func:`~.asf.write_asf_amc` puts first in an AMC file: its frame time.
_OUR_AMC_RATE = re.compile(rb"\A(?:\xef\xbb\xbf)?# AMC written by mocapsearch; frame time ([0-9.eE+-]+) s\r?\n")


def amc_frame_time(data: bytes) -> float | None:
    """The frame time an AMC file states, or None: CMU's files state none (they are 120 fps).
    Only this program's own AMC files state theirs, in their first line."""
    m = _OUR_AMC_RATE.match(data[:200])
    if not m:
        return None
    try:
        ft = float(m.group(1))
    except ValueError:
        return None
    from .bvh import MAX_FRAME_TIME, MIN_FRAME_TIME

    return ft if MIN_FRAME_TIME <= ft <= MAX_FRAME_TIME else None


def load_clip(path, frame_time: float | None = None) -> Clip:
    """Read a BVH file or an AMC motion (with its ASF skeleton)."""
    path = os.fspath(path)
    return load_clip_bytes(path, None, frame_time)


def load_clip_bytes(path: str, data: bytes | None, frame_time: float | None = None,
                    asf: str | None = None) -> Clip:
    """Like :func:`load_clip` for a file whose bytes are already read (they are hashed too).
    ``asf``: an AMC's skeleton, if already found (a library scan finds it)."""
    low = path.lower()
    if data is None:
        _check_regular(path)
    if low.endswith(".amc"):
        from .asf import CMU_FRAME_TIME, read_asf_amc

        if data is None:
            data = read_bytes(path)  # what is wrong with the AMC itself is said first
        asf = asf or find_asf_for(path)
        if frame_time is None:
            frame_time = amc_frame_time(data)
        return read_asf_amc(asf, path, CMU_FRAME_TIME if frame_time is None else frame_time, amc_data=data)
    if low.endswith(".asf"):
        raise MotionFileError(path, "an .asf file holds a skeleton only; open its .amc motion instead")
    if data is None:
        data = read_bytes(path)
    return parse_bvh(data, path)


def _check_regular(path: str) -> None:
    """A pipe or a device named like a clip would block the reader or never end."""
    try:
        st = os.stat(path)
    except OSError:
        return  # read_bytes says what is wrong
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        raise MotionFileError(path, "not a regular file (a pipe, socket or device)")
