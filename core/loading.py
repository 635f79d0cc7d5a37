"""Opening any supported motion file by its name."""

from __future__ import annotations

import glob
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


def find_asf_for(amc_path: str) -> str:
    """The ASF skeleton of an AMC motion: same stem, CMU's ``<subject>.asf`` for
    ``<subject>_<trial>.amc``, or else the only ASF in the folder that no other AMC there is
    named after (so a skeleton copied in beside an AMC for another AMC, as an export does,
    does not take away the one it used)."""
    folder, name = os.path.split(amc_path)
    stem = os.path.splitext(name)[0]
    named = _named_asf(folder, stem)
    if named is not None:
        return named
    listed = glob.glob(os.path.join(glob.escape(folder or "."), "*"))
    others = [p for p in listed if p.lower().endswith(".asf")]
    if len(others) > 1:
        # The ASFs the folder's other AMCs are named after, from this one listing (a file
        # lookup per AMC made a folder of 1,000 AMCs take 20 s to scan). Names are compared
        # case-folded: on a case-insensitive disk S02_01.amc is named after s02.asf.
        stems = {os.path.splitext(os.path.basename(p))[0].casefold() for p in others}
        claimed = set()
        for a in listed:
            if a.lower().endswith(".amc"):
                st = os.path.splitext(os.path.basename(a))[0].casefold()
                claimed.add(st if st in stems else st.split("_")[0])
        free = [p for p in others if os.path.splitext(os.path.basename(p))[0].casefold() not in claimed]
        if len(free) == 1:
            return free[0]
    if len(others) == 1:
        return others[0]
    why = "no .asf file beside it" if not others else f"{len(others)} .asf files beside it and none named after it"
    raise MotionFileError(amc_path, f"cannot find the skeleton (.asf) of this AMC motion: {why}")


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


def load_clip_bytes(path: str, data: bytes | None, frame_time: float | None = None) -> Clip:
    """Like :func:`load_clip` for a file whose bytes are already read (they are hashed too)."""
    low = path.lower()
    if data is None:
        _check_regular(path)
    if low.endswith(".amc"):
        from .asf import CMU_FRAME_TIME, read_asf_amc

        if data is None:
            data = read_bytes(path)  # what is wrong with the AMC itself is said first
        asf = find_asf_for(path)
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
