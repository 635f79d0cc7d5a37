"""Reading and writing Biovision BVH files.

The hierarchy is parsed line by line (it is small); the motion block, which is almost all
of a file, is converted in one call of ``numpy.loadtxt`` and checked as a whole. Only
when that fails is it walked line by line, to name the line that is wrong.
"""

from __future__ import annotations

import io
import os
import re

import numpy as np

from .errors import MotionFileError
from .skeleton import CHANNEL_NAMES, Clip, Skeleton

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "decode_text"]

_CHANNEL_LOOKUP = {c.lower(): c for c in CHANNEL_NAMES}
# The end of the header: the Frame Time line after MOTION (CR, LF or CRLF lines).
_HEADER_END = re.compile(rb"(?ims)^[ \t]*MOTION\b.*?^[ \t]*Frame[ \t]*Time[^\n]*")
_NON_SPACE = re.compile(rb"\S")
_COUNT = re.compile(r"[0-9]{1,6}")  # ASCII digits only: str.isdigit() takes '²' too
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_NON_FINITE = re.compile(r"(?i)^[+-]?(nan|inf|infinity)$")


def read_bvh(path) -> Clip:
    """Read a BVH file.

    Raises
    ------
    MotionFileError
        If the file cannot be read or is not a valid BVH file; the message names the
        file, the line where that applies, and what is wrong.
    """
    path = os.fspath(path)
    data = read_bytes(path)
    return parse_bvh(data, path)


def read_bytes(path: str) -> bytes:
    """The bytes of a file, or a MotionFileError saying why they cannot be had."""
    if os.path.isdir(path):
        raise MotionFileError(path, "is a directory, not a motion file")
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except FileNotFoundError:
        raise MotionFileError(path, "no such file") from None
    except PermissionError:
        raise MotionFileError(path, "permission denied: the file cannot be read") from None
    except OSError as exc:
        raise MotionFileError(path, f"cannot be read: {exc.strerror or exc}") from None


def decode_text(data: bytes, path: str) -> bytes:
    """Normalise a file's bytes to ASCII-compatible text bytes.

    UTF-16 files (with a byte-order mark) are re-encoded as UTF-8; a UTF-8 BOM is
    dropped; NUL bytes anywhere else mean the file is binary.
    """
    if not data:
        raise MotionFileError(path, "the file is empty")
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        try:
            data = data.decode("utf-16").encode("utf-8")
        except UnicodeDecodeError:
            raise MotionFileError(path, "invalid UTF-16 text") from None
    elif data[:3] == b"\xef\xbb\xbf":
        data = data[3:]
    if not data or data.isspace():  # (no copy: isspace stops at the first other byte)
        raise MotionFileError(path, "the file is empty (it holds only whitespace)" if data else "the file is empty")
    if b"\x00" in data[:65536]:
        raise MotionFileError(path, "binary data, not a text motion file")
    if b"\n" not in data and b"\r" in data:  # old Mac line ends (CR only)
        data = data.replace(b"\r", b"\n")
    return data


def _q(word: str, limit: int = 60) -> str:
    """A name quoted for a message, shortened: a corrupt file's 10 MB "name" is no message."""
    return repr(word if len(word) <= limit else word[:limit] + "…")


def _text(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:  # old exporters write Latin-1 joint names
        return raw.decode("latin-1")


def parse_bvh(data: bytes, path: str = "<memory>") -> Clip:
    """Parse the bytes of a BVH file. See :func:`read_bvh`."""
    data = decode_text(data, path)
    skeleton, n_frames, frame_time, pos, lineno = parse_header(data, path)
    motion = _parse_motion(data, pos, lineno, n_frames, skeleton.n_channels, path)
    return Clip(skeleton, motion, frame_time, path=path, source_format="bvh")


#: Parsed hierarchies by their bytes (see :func:`parse_header`): (Skeleton, byte offset and
#: line number after the MOTION line). Their arrays are read-only: many clips share them.
_HIERARCHIES: dict[bytes, tuple] = {}
_MAX_HIERARCHIES = 64


def _line_reader(head: bytes, pos: int, lineno: int):
    """``next_line()``, the next non-blank line of ``head`` from byte ``pos`` (line ``lineno``),
    stripped, or None; and ``where()``: (byte offset after it, its line number, its start)."""
    lines = head[pos:].split(b"\n")
    if lines and not lines[-1]:
        lines.pop()  # the text after a final newline is not a line
    state = [pos, lineno, pos]
    k = 0

    def next_line():
        nonlocal k
        while k < len(lines):
            raw = lines[k]
            k += 1
            state[2] = state[0]
            state[0] += len(raw) + 1
            state[1] += 1
            text = _text(raw).strip()
            if text:
                return text
        return None

    return next_line, lambda: tuple(state)


def parse_header(data: bytes, path: str = "<memory>"):
    """The HIERARCHY and the MOTION header of (decoded) BVH bytes.

    Returns
    -------
    (Skeleton, n_frames, frame_time, pos, lineno)
        ``pos``: byte offset where the motion lines start; ``lineno``: lines before them.
    """
    # The header is split into lines once: up to the Frame Time line when it can be found
    # (the motion block after it is converted as a whole), else the whole file.
    m = _HEADER_END.search(data)
    head = data[: m.end()] if m else data
    # A library holds a few skeletons in thousands of files: a HIERARCHY seen before (the same
    # bytes up to the MOTION line) is not parsed again, and its clips share one Skeleton.
    key = data[: m.start()] if m else None
    hit = _HIERARCHIES.get(key) if key is not None else None
    if hit is not None:
        skeleton, pos, lineno = hit
        next_line, where = _line_reader(head, pos, lineno)
    else:
        next_line, where = _line_reader(head, 0, 0)
        skeleton, motion_start = _parse_hierarchy(next_line, where, path)
        pos, lineno, _ = where()
        if key is not None and motion_start == len(key):
            if len(_HIERARCHIES) >= _MAX_HIERARCHIES:
                _HIERARCHIES.clear()
            for a in (skeleton.parents, skeleton.offsets):
                a.flags.writeable = False
            _HIERARCHIES[key] = (skeleton, pos, lineno)
    n_frames, frame_time = _frame_lines(next_line, where, path)
    if skeleton.n_channels == 0:
        raise MotionFileError(path, "no joint has CHANNELS: the file holds no motion", where()[1])
    pos, lineno, _ = where()
    return skeleton, n_frames, frame_time, pos, lineno


def _parse_hierarchy(read_line, where, path):
    """The HIERARCHY, read up to and including the MOTION line: (Skeleton, byte offset of the
    MOTION line). ``read_line`` and ``where`` come from :func:`_line_reader`."""
    lineno = 0  # the line last read, for the messages

    def next_line():
        nonlocal lineno
        text = read_line()
        lineno = where()[1]
        return text

    first = next_line()
    if first is None or first.split()[0].upper() != "HIERARCHY":
        raise MotionFileError(path, "not a BVH file: it does not start with HIERARCHY", lineno or 1)

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[tuple[int, np.ndarray]] = []
    # Stack of open blocks: joint index, or -2 for an End Site.
    stack: list[int] = []
    pending: tuple[str, int] | None = None  # ("joint"|"end", index) awaiting "{"
    current: int | None = None  # block whose OFFSET/CHANNELS we read
    seen_names: dict[str, int] = {}
    has_offset: list[bool] = []

    while True:
        line = next_line()
        if line is None:
            if names and not stack and pending is None:
                raise MotionFileError(path, "the file has no MOTION section after the HIERARCHY", lineno)
            raise MotionFileError(
                path, f"the file ends inside the HIERARCHY (truncated?): {len(stack) + (pending is not None)} "
                      "joint block(s) not closed and no MOTION section", lineno)
        head, _, rest = line.partition(" ")
        if "\t" in head:
            head, _, more = head.partition("\t")
            rest = (more + " " + rest).strip()
        key = head.upper()
        rest = rest.strip()
        if pending is not None and line != "{":
            what = "End Site" if pending[0] == "end" else f"joint {_q(names[pending[1]])}"
            raise MotionFileError(path, f"expected '{{' to open the block of {what}, found {line[:60]!r}", lineno)
        if key in ("ROOT", "JOINT"):
            if key == "JOINT" and not stack:
                raise MotionFileError(path, "JOINT outside of any ROOT block", lineno)
            if key == "ROOT" and stack:
                raise MotionFileError(path, "ROOT inside another joint's block", lineno)
            name = rest
            if not name:
                raise MotionFileError(path, f"{key} without a name", lineno)
            if name in seen_names:
                raise MotionFileError(path, f"duplicate joint name {_q(name)} (first on line {seen_names[name]})", lineno)
            seen_names[name] = lineno
            parent = -1
            for s in reversed(stack):
                if s >= 0:
                    parent = s
                    break
            if key == "JOINT" and stack[-1] < 0:
                raise MotionFileError(path, "JOINT inside an End Site block", lineno)
            names.append(name)
            parents.append(parent)
            offsets.append([0.0, 0.0, 0.0])
            has_offset.append(False)
            channels.append(())
            pending = ("joint", len(names) - 1)
        elif key == "END":
            if not stack or stack[-1] < 0:
                raise MotionFileError(path, "End Site outside of a joint block", lineno)
            end_sites.append((stack[-1], np.zeros(3)))
            pending = ("end", len(end_sites) - 1)
        elif line == "{":
            if pending is None:
                raise MotionFileError(path, "unexpected '{'", lineno)
            kind, idx = pending
            stack.append(idx if kind == "joint" else -2)
            current = idx if kind == "joint" else -(idx + 10)
            pending = None
        elif line == "}":
            if not stack:
                raise MotionFileError(path, "unbalanced braces: this '}' closes no block", lineno)
            if stack[-1] >= 0 and not has_offset[stack[-1]]:
                j = stack[-1]  # (a zero OFFSET taken for it would change the skeleton unseen)
                raise MotionFileError(path, f"joint {_q(names[j])} has no OFFSET line in its block", seen_names[names[j]])
            stack.pop()
            current = None
            if not stack:
                pass
        elif key == "OFFSET":
            if current is None:
                raise MotionFileError(path, "OFFSET outside of a joint block", lineno)
            values = _floats(rest.split(), 3, "OFFSET", path, lineno)
            if current >= 0:
                if has_offset[current]:
                    raise MotionFileError(path, f"a second OFFSET line for joint {_q(names[current])}", lineno)
                offsets[current] = values
                has_offset[current] = True
            else:
                parent, _ = end_sites[-(current + 10)]
                end_sites[-(current + 10)] = (parent, np.array(values))
        elif key == "CHANNELS":
            if current is None or current < 0:
                raise MotionFileError(path, "CHANNELS outside of a joint block", lineno)
            parts = rest.split()
            if not parts or not _COUNT.fullmatch(parts[0]):
                raise MotionFileError(path, "CHANNELS must give a count, then the channel names", lineno)
            count = int(parts[0])
            listed = parts[1:]
            if channels[current]:
                raise MotionFileError(path, f"a second CHANNELS line for joint {_q(names[current])}", lineno)
            if len(listed) != count:
                raise MotionFileError(path, f"CHANNELS says {count} channels but names {len(listed)}", lineno)
            chans = []
            for c in listed:
                canon = _CHANNEL_LOOKUP.get(c.lower())
                if canon is None:
                    raise MotionFileError(
                        path, f"unknown channel {_q(c)} (expected one of {', '.join(CHANNEL_NAMES)})", lineno)
                if canon in chans:
                    raise MotionFileError(path, f"channel {canon} listed twice", lineno)
                chans.append(canon)
            channels[current] = tuple(chans)
        elif key == "MOTION":
            if stack:
                raise MotionFileError(
                    path, f"unbalanced braces: MOTION comes before every joint block was closed "
                          f"({len(stack)} '}}' missing)", lineno)
            motion_start = where()[2]
            break
        elif names and not stack:
            raise MotionFileError(path, f"expected MOTION after the HIERARCHY, found {line[:60]!r}", lineno)
        else:
            raise MotionFileError(path, f"unexpected line in HIERARCHY: {line[:60]!r}", lineno)

    if not names:
        raise MotionFileError(path, "the HIERARCHY holds no joints", lineno)
    return Skeleton(names, np.array(parents), np.array(offsets), channels, end_sites), motion_start


#: The frame times (seconds) a clip may have. Outside them a file is wrong, not a capture: a
#: frame time of 1e5 s made the motion descriptor resample 48 frames to 141 million samples
#: (the kernel killed the process), 1e300 made numpy raise in the middle of indexing.
MIN_FRAME_TIME = 1e-4
MAX_FRAME_TIME = 1.0


def _frame_lines(next_line, where, path):
    """The ``Frames:`` and ``Frame Time:`` lines after MOTION: (n_frames, frame_time)."""
    line = next_line()
    lineno = where()[1]
    m = re.match(r"(?i)^frames\s*:?\s*(\S+)\s*$", line or "")
    if not m:
        raise MotionFileError(path, "expected 'Frames: <count>' after MOTION", lineno)
    try:
        n_frames = int(m.group(1))
    except ValueError:
        raise MotionFileError(path, f"frame count {m.group(1)!r} is not a whole number", lineno) from None
    if n_frames <= 0:
        raise MotionFileError(path, "the clip has no frames: nothing to search" if n_frames == 0 else
                              f"the header declares {n_frames} frames: a frame count cannot be negative", lineno)
    line = next_line()
    lineno = where()[1]
    m = re.match(r"(?i)^frame\s*time\s*:?\s*(\S+)\s*$", line or "")
    if not m:
        raise MotionFileError(path, "expected 'Frame Time: <seconds>' after the frame count", lineno)
    frame_time = _to_float(m.group(1))
    if frame_time is None:
        raise MotionFileError(path, f"frame time {m.group(1)!r} is not a number", lineno)
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise MotionFileError(path, f"frame time {m.group(1)} must be a positive number of seconds"
                              if np.isfinite(frame_time) else f"frame time {m.group(1)} is not a number"
                              if np.isnan(frame_time) else
                              f"frame time {m.group(1)} is not a finite number of seconds", lineno)
    if not MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME:
        raise MotionFileError(
            path, f"frame time {m.group(1)} s is not that of a motion capture: it must lie between "
                  f"{MIN_FRAME_TIME:g} and {MAX_FRAME_TIME:g} s (10,000 to 1 frames a second)", lineno)

    return n_frames, frame_time


def _floats(tokens, count, what, path, lineno):
    if len(tokens) != count:
        raise MotionFileError(path, f"{what} needs {count} numbers, found {len(tokens)}", lineno)
    values = [_to_float(t) for t in tokens]
    if None in values:
        bad = tokens[values.index(None)]
        raise MotionFileError(path, f"{what} value {bad!r} is not a number", lineno)
    if not all(np.isfinite(values)):
        raise MotionFileError(path, f"{what} holds a value that is not finite", lineno)
    return values


def _to_float(token) -> float | None:
    """The value of a number token as BVH writes them (str or bytes), or None if it is not one.

    Stricter than ``float`` (which also takes ``1_000``), so that what ``numpy.loadtxt``
    rejects is named here too.
    """
    text = _text(token) if isinstance(token, bytes) else token
    if _NUMBER.match(text) or _NON_FINITE.match(text):
        return float(text)
    return None


def _parse_motion(data: bytes, pos: int, header_lines: int, n_frames: int, n_channels: int,
                  path: str) -> np.ndarray:
    """Convert and check the motion block, which starts at byte ``pos`` after ``header_lines``
    lines. The file's bytes are handed to loadtxt whole (it skips the header lines): slicing
    out the block would copy it, and the block is almost all of a large file."""
    first_line = header_lines + 1
    if n_channels == 0:
        raise MotionFileError(path, "no joint has CHANNELS: the file holds no motion", first_line - 1)
    if not _NON_SPACE.search(data, pos):
        raise MotionFileError(
            path, f"the file ends before the first of {n_frames} frames (truncated?)", first_line - 1)
    try:
        motion = np.loadtxt(io.BytesIO(data), dtype=np.float64, comments=None, ndmin=2,
                            skiprows=header_lines)
    except ValueError:
        motion = None
    if motion is not None and motion.shape == (n_frames, n_channels) and np.isfinite(motion).all():
        return motion
    del motion
    block = data[pos:]
    _diagnose_motion(block, n_frames, n_channels, path, first_line)
    raise MotionFileError(path, "the motion data could not be read", first_line)  # pragma: no cover


def _diagnose_motion(block: bytes, n_frames, n_channels, path, first_line, frame_offset: int = 0):
    """Walk the motion block line by line and raise for the first line that is wrong.

    ``frame_offset``: frames before this block (a chunk of a streamed file)."""
    frame = frame_offset
    lineno = first_line - 1
    last_data_line = lineno
    lines = block.split(b"\n")
    last = max((k for k, raw in enumerate(lines) if raw.strip()), default=-1)
    blank, blanks = None, 0  # empty lines between data lines (where frames may have been lost)
    for k, raw in enumerate(lines):
        lineno += 1
        tokens = raw.split()
        if not tokens:
            if frame > frame_offset and k < last:
                blank = lineno if blank is None else blank
                blanks += 1
            continue
        frame += 1
        last_data_line = lineno
        if frame > n_frames:
            raise MotionFileError(
                path, f"more data lines than the {n_frames} frames the header declares", lineno)
        if len(tokens) != n_channels:
            if k == last and len(tokens) < n_channels:
                raise MotionFileError(
                    path, f"the file ends in the middle of frame {frame} (truncated?): it has {len(tokens)} "
                          f"values, the HIERARCHY declares {n_channels} channels", lineno)
            raise MotionFileError(
                path, f"frame {frame} has {len(tokens)} values, the HIERARCHY declares {n_channels} channels",
                lineno)
        for t in tokens:
            v = _to_float(t)
            if v is None:
                raise MotionFileError(path, f"frame {frame}: {_text(t)[:40]!r} is not a number", lineno)
            if not np.isfinite(v):
                raise MotionFileError(path, f"frame {frame}: value {_text(t)} is not finite", lineno)
    if frame < n_frames and blank is not None and n_frames - frame <= blanks:  # (more missing: cut short)
        raise MotionFileError(
            path, f"the header declares {n_frames} frames but the file holds {frame}: this line between "
                  "frames is empty (a frame lost?)", blank)
    if frame < n_frames:
        raise MotionFileError(
            path, f"the header declares {n_frames} frames but the file ends after {frame} (truncated?)",
            last_data_line)


def write_bvh(path, clip: Clip, precision: int = 6) -> None:
    """Write a clip as a BVH file (channels and offsets as they are in ``clip``).

    Only skeletons without ``pre``/``post`` rotations (that is, from BVH) can be written.
    """
    sk = clip.skeleton
    if sk.pre is not None:
        raise ValueError("write_bvh needs a BVH skeleton (no fixed pre/post rotations)")
    out = io.StringIO()
    out.write("HIERARCHY\n")
    fmt = f"%.{precision}f"
    ends: dict[int, list[np.ndarray]] = {}
    for parent, off in sk.end_sites:
        ends.setdefault(parent, []).append(off)
    depth_stack: list[int] = []

    def close_until(parent):
        while depth_stack and depth_stack[-1] != parent:
            j = depth_stack.pop()
            ind = "  " * len(depth_stack)
            for off in ends.get(j, []):
                out.write(f"{ind}  End Site\n{ind}  {{\n{ind}    OFFSET "
                          + " ".join(fmt % v for v in off) + f"\n{ind}  }}\n")
            out.write(f"{ind}}}\n")

    for j, name in enumerate(sk.names):
        p = int(sk.parents[j])
        close_until(p)
        ind = "  " * len(depth_stack)
        out.write(f"{ind}{'ROOT' if p < 0 else 'JOINT'} {name}\n{ind}{{\n")
        out.write(f"{ind}  OFFSET " + " ".join(fmt % v for v in sk.offsets[j]) + "\n")
        if sk.channels[j]:
            out.write(f"{ind}  CHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}\n")
        depth_stack.append(j)
    close_until(-1)
    out.write(f"MOTION\nFrames: {clip.n_frames}\nFrame Time: {clip.frame_time:.7g}\n")
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(out.getvalue())
        np.savetxt(fh, clip.motion, fmt=fmt)
