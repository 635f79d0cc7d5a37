"""The library index: one HDF5 file of features and metadata, built incrementally.

Layout (columns: a few large datasets, one row per clip, rows sorted by path)::

    /                 attrs: format, format_version, feature_version, options, updated
    /clips/path       utf-8 str        library-relative path, '/'-separated (a group, below)
    /clips/size       (N,) int64       bytes
    /clips/mtime_ns   (N,) int64
    /clips/hash       (N,) S32         first 128 bits of the SHA-256 of the file's bytes, hex
    /clips/frames     (N,) int64
    /clips/frame_time (N,) float64     seconds
    /clips/duration   (N,) float64     seconds (frames × frame time)
    /clips/joints     (N,) int32
    /clips/up         (N,) S2          up axis used ('+y', ...)
    /clips/roles      utf-8 str        JSON {role: [joint, how]}
    /clips/label      utf-8 str        sidecar label, '' when none
    /clips/error      utf-8 str        why the clip could not be indexed, '' when fine
    /features/ap      (N, 5, 127) float32
    /features/sd      (N, 5, 127, 3) float32
    /features/gsd     (N, 3) float64
    /features/radii   (N, 5) float64
    /features/scale   (N,) float64
    /features/motion  (N, 104) float32 the enhanced method's motion descriptor (core/motion.py)
    /windows/parent   (W,) int64       the clip row a window is part of (ascending)
    /windows/start    (W,) int64       its first frame in that clip
    /windows/stop     (W,) int64       one past its last frame
    /windows/<column> (W, ...)         every motion column of a clip row (frames, frame_time,
                                       duration, joints, ap, sd, gsd, radii, scale, and any
                                       column added to clip rows): the window's own values

A string column ``/clips/<c>`` is a group of its U distinct values: ``bytes`` (B,) uint8, their
UTF-8 bytes each followed by a NUL byte, ``offsets`` (U + 1,) int64, where each starts (value u
is ``bytes[offsets[u]:offsets[u + 1] - 1]``), and ``codes`` (N,) int32, each row's value: read
in three calls, decoded in one (roles, labels and errors repeat: a value is decoded once).
The attribute ``checksums`` holds a checksum of each column as stored (a string column's: of
its offsets, then its bytes), checked at every read: the CRC-32 of the 64-bit sums of its
4 KiB pages (see :func:`_page_sums`), which is much cheaper to compute than a CRC-32 of the
bytes and still finds a changed, lost or misplaced page.

Window rows are the features of frame ranges of long takes (see :mod:`.subsequence`), made by
the same code as a clip row; they are kept with their clip row (an unchanged file keeps its
windows, a changed one gets new ones, a deleted one loses them). The attribute
``window_scheme`` records the window lengths and hop; an index of another scheme is rebuilt.

A library opened for searching reads the index with ``on_disk=("sd", "ap")``: the clips' SDs
and APs, nineteen twentieths of the bytes, stay in the file as :class:`DiskColumn` (checked
against their checksum when the index is opened, then read by rows or blocks), since the
paper's queries read a compact store made from them (core/similarity.py's PaperStore) and the
enhanced method its projection.

An index is only ever replaced whole: written to a temporary file beside it, flushed to
disk and renamed over the old one, so a run that is interrupted at any moment leaves the
previous index (or the last checkpoint) intact. Long runs write such a checkpoint every
``checkpoint_seconds``, so the next run resumes instead of starting again.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import multiprocessing as mp
import os
import stat
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import IndexFileError, IndexVersionError, MocapSearchError, MotionFileError
from .features import FEATURE_VERSION, N_REGIONS, compute_features, compute_features_many, window_features
from .roles import map_roles
from .motion import DESCRIPTOR_DIM
from .subsequence import TakeFrames, is_long_take, window_ranges, window_rows, window_scheme
from .labels import ContentLabels, label_from_name
from .streaming import STREAM_BYTES, stream_bvh_features
from .loading import FolderSkeletons, find_asf_for, is_motion_file, load_clip_bytes
from .bvh import read_bytes

__all__ = [
    "INDEX_FORMAT", "INDEX_FORMAT_VERSION", "IndexTable", "DiskColumn", "options_index_path", "WindowTable", "WINDOW_COLUMNS",
    "IndexReport", "Progress",
    "index_library", "scan_library", "read_index", "write_index", "default_index_path", "own_index_path",
    "read_only_own_index", "with_scan_errors",
]

INDEX_FORMAT = "mocapsearch-index"
#: 3: window rows of long takes (/windows). 4: string columns as distinct values in one blob of
#: bytes + codes; checksums of page sums.
INDEX_FORMAT_VERSION = 4
INDEX_DIRNAME = ".mocapsearch"

_STR_COLUMNS = ("path", "roles", "label", "error")
_NUM_COLUMNS = {
    "size": np.int64, "mtime_ns": np.int64, "frames": np.int64, "frame_time": np.float64,
    "duration": np.float64, "joints": np.int32,
}
_BYTES_COLUMNS = {"hash": "S32", "up": "S2"}
_FEATURE_COLUMNS = {
    "ap": ((5, N_REGIONS), np.float32), "sd": ((5, N_REGIONS, 3), np.float32),
    "gsd": ((3,), np.float64), "radii": ((5,), np.float64), "scale": ((), np.float64),
    "motion": ((DESCRIPTOR_DIM,), np.float32),
}
ALL_COLUMNS = _STR_COLUMNS + tuple(_NUM_COLUMNS) + tuple(_BYTES_COLUMNS) + tuple(_FEATURE_COLUMNS)

#: Columns about the file rather than its motion; a window row has none of them.
_FILE_COLUMNS = ("path", "size", "mtime_ns", "hash", "label", "error")
#: The columns of a window row: every numeric and feature column of a clip row that is not about
#: the file, so a column added to clip rows is a window column too. (``up`` and ``roles`` are the
#: take's: a window is computed with them.)
WINDOW_COLUMNS = tuple(c for c in (*_NUM_COLUMNS, *_FEATURE_COLUMNS) if c not in _FILE_COLUMNS)
#: Where a window is: its clip row, and its frames ``[start, stop)`` in that clip.
_WINDOW_KEYS = ("parent", "start", "stop")


def _column_spec(name: str) -> tuple[tuple, object]:
    """(shape of one row, dtype) of a numeric, feature or window-key column."""
    if name in _FEATURE_COLUMNS:
        return _FEATURE_COLUMNS[name]
    if name in _WINDOW_KEYS:
        return (), np.int64
    return (), _NUM_COLUMNS[name]


class WindowTable:
    """Window rows in memory: (W,) ``parent``, ``start``, ``stop`` and each of
    :data:`WINDOW_COLUMNS`, sorted by parent, then start, then stop."""

    def __init__(self, columns: dict[str, np.ndarray] | None = None):
        if columns is None:
            columns = {}
            for c in _WINDOW_KEYS + WINDOW_COLUMNS:
                shape, dt = _column_spec(c)
                columns[c] = np.empty((0,) + shape, dtype=dt)
        self.columns = columns

    def __len__(self) -> int:
        return len(self.columns["parent"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def take(self, rows) -> "WindowTable":
        rows = np.asarray(rows, dtype=np.int64)
        return WindowTable({k: v[rows] for k, v in self.columns.items()})

    def in_order(self) -> "WindowTable":
        c = self.columns
        order = np.lexsort((c["stop"], c["start"], c["parent"]))
        if len(order) and np.all(order[1:] > order[:-1]):
            return self
        return self.take(order)

    def for_rows(self, rows: np.ndarray, n: int) -> "WindowTable":
        """The windows of clip rows ``rows`` (of a table of ``n`` rows), renumbered as
        ``table.take(rows)`` renumbers those rows (a row taken twice has its windows twice)."""
        rows = np.asarray(rows, dtype=np.int64)
        if not len(self) or not len(rows):
            return WindowTable()
        which, parent = self.select(rows)
        out = self.take(which)
        out.columns["parent"] = parent
        return out.in_order()

    def select(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`for_rows` without the copy: (which windows, their renumbered parents)."""
        rows = np.asarray(rows, dtype=np.int64)
        order = np.argsort(rows, kind="stable")
        ranked = rows[order]
        parent = self.columns["parent"]
        lo = np.searchsorted(ranked, parent, "left")
        counts = np.searchsorted(ranked, parent, "right") - lo
        which = np.repeat(np.arange(len(parent)), counts)  # each window once per copy of its row
        nth = np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts)
        return which, order[np.repeat(lo, counts) + nth]

    @staticmethod
    def concat(tables: list["WindowTable"], offsets) -> "WindowTable":
        """Windows of tables placed one after the other: table k's parents move by ``offsets[k]``."""
        parts = []
        for t, off in zip(tables, offsets):
            if len(t):
                moved = WindowTable(dict(t.columns))
                moved.columns["parent"] = t.columns["parent"] + int(off)
                parts.append(moved)
        if not parts:
            return WindowTable()
        if len(parts) == 1:
            return parts[0]
        return WindowTable({k: np.concatenate([p.columns[k] for p in parts]) for k in parts[0].columns})


def _stack_windows(rows: list[dict]) -> dict[str, np.ndarray] | None:
    """The window rows of one take (dicts with start, stop and the window columns) as columns."""
    if not rows:
        return None
    out = {}
    for c in ("start", "stop") + WINDOW_COLUMNS:
        shape, dt = _column_spec(c)
        out[c] = np.array([r[c] for r in rows], dtype=dt).reshape((len(rows),) + shape)
    return out


class IndexTable:
    """Columns of an index in memory: each a numpy array of N rows (strings as object arrays),
    and the window rows of its long takes (``windows``)."""

    def __init__(self, columns: dict[str, np.ndarray] | None = None, windows: WindowTable | None = None):
        if columns is None:
            columns = {}
            for c in _STR_COLUMNS:
                columns[c] = np.empty(0, dtype=object)
            for c, dt in _NUM_COLUMNS.items():
                columns[c] = np.empty(0, dtype=dt)
            for c, dt in _BYTES_COLUMNS.items():
                columns[c] = np.empty(0, dtype=dt)
            for c, (shape, dt) in _FEATURE_COLUMNS.items():
                columns[c] = np.empty((0,) + shape, dtype=dt)
        self.columns = columns
        self.windows = windows if windows is not None else WindowTable()

    def __len__(self) -> int:
        return len(self.columns["path"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: rows that have features."""
        return np.array([not e for e in self.columns["error"]], dtype=bool)

    def take(self, rows) -> "IndexTable":
        rows = np.asarray(rows, dtype=np.int64)
        return IndexTable({k: v[rows] for k, v in self.columns.items()}, self.windows.for_rows(rows, len(self)))

    @staticmethod
    def from_rows(rows: list[dict], consume: bool = False) -> "IndexTable":
        """A table of row dicts (in their order). ``consume``: each row's arrays are taken out
        of it as they are copied, so that the rows and the table are never both held whole
        (3,312 clips with 16,288 windows: 268 MB of rows)."""
        t = IndexTable()
        if not rows:
            return t
        get = dict.pop if consume else dict.get
        cols = {}
        for c in _STR_COLUMNS:
            cols[c] = np.array([r[c] for r in rows], dtype=object)
        for c, dt in _NUM_COLUMNS.items():
            cols[c] = np.array([r[c] for r in rows], dtype=dt)
        for c, dt in _BYTES_COLUMNS.items():
            cols[c] = np.array([r[c] for r in rows], dtype=dt)
        # A failed file's row carries no features (None): zeros, allocated once for all rows.
        good = [k for k, r in enumerate(rows) if r.get("ap") is not None]
        for c, (shape, dt) in _FEATURE_COLUMNS.items():
            col = np.zeros((len(rows),) + shape, dtype=dt)
            for k in good:  # (row by row: no second copy of the column)
                col[k] = np.reshape(get(rows[k], c), shape)
            cols[c] = col
            if consume:
                _give_back_freed_memory()
        with_windows = [k for k, r in enumerate(rows) if r.get("windows") is not None]
        if not with_windows:
            return IndexTable(cols)
        counts = np.array([len(rows[k]["windows"]["start"]) for k in with_windows], dtype=np.int64)
        wcols = {"parent": np.repeat(np.array(with_windows, dtype=np.int64), counts)}
        for c in list(rows[with_windows[0]]["windows"]):
            wcols[c] = np.concatenate([rows[k]["windows"][c] for k in with_windows])
            if consume:
                for k in with_windows:
                    del rows[k]["windows"][c]
                _give_back_freed_memory()
        return IndexTable(cols, WindowTable(wcols).in_order())

    @staticmethod
    def concat(tables: list["IndexTable"]) -> "IndexTable":
        tables = [t for t in tables if len(t)]
        if not tables:
            return IndexTable()
        if len(tables) == 1:
            return tables[0]
        offsets = np.cumsum([0] + [len(t) for t in tables[:-1]])
        return IndexTable({k: np.concatenate([t.columns[k] for t in tables]) for k in tables[0].columns},
                          WindowTable.concat([t.windows for t in tables], offsets))

    @staticmethod
    def merged(old: "IndexTable", rows, new: "IndexTable") -> "IndexTable":
        """Rows ``rows`` of ``old`` and all of ``new`` as one table sorted by path (what
        ``concat([old.take(rows), new]).sorted()`` gives), each column made once: ``old``'s
        columns may be left in their file (DiskColumn), which is read in row order, a block
        at a time. An update of 3,312 clips had held the kept rows three times over."""
        rows = np.asarray(rows, dtype=np.int64)
        n_a, n_b = len(rows), len(new)
        if not n_a:
            return new.sorted()
        paths = list(old.columns["path"][rows]) + list(new.columns["path"])
        order = sorted(range(n_a + n_b), key=paths.__getitem__)
        pos = np.empty(n_a + n_b, dtype=np.int64)
        pos[order] = np.arange(n_a + n_b)  # each source row's place in the result
        pos_a, pos_b = pos[:n_a], pos[n_a:]
        by_row = np.argsort(rows, kind="stable")  # old's rows read in file order
        cols = {}
        for c, src in old.columns.items():
            first = src[rows[:1]]
            out = np.empty((n_a + n_b,) + first.shape[1:], dtype=first.dtype)
            for a in range(0, n_a, _CHUNK_ROWS):
                k = by_row[a:a + _CHUNK_ROWS]
                out[pos_a[k]] = src[rows[k]]
            if n_b:
                out[pos_b] = new.columns[c]
            cols[c] = out
        # Windows: old's of the rows kept and new's, by their parents' new places; each column
        # gathered a block at a time into its result (no copy of the kept windows first).
        wa, wb = old.windows, new.windows
        which, par_a = wa.select(rows) if len(wa) else (np.zeros(0, np.int64), np.zeros(0, np.int64))
        parent = np.concatenate([pos_a[par_a], pos_b[wb.columns["parent"]]])
        start = np.concatenate([wa.columns["start"][which], wb.columns["start"]])
        stop = np.concatenate([wa.columns["stop"][which], wb.columns["stop"]])
        w_order = np.lexsort((stop, start, parent))
        src = np.concatenate([which, -1 - np.arange(len(wb))])[w_order]  # >= 0: old's window, < 0: new's
        wcols = {"parent": parent[w_order], "start": start[w_order], "stop": stop[w_order]}
        for c in WINDOW_COLUMNS:
            x, y = wa.columns[c], wb.columns[c]
            out = np.empty((len(src),) + x.shape[1:], dtype=x.dtype)
            for a in range(0, len(src), _CHUNK_ROWS):
                k = src[a:a + _CHUNK_ROWS]
                mine = k >= 0
                block = out[a:a + _CHUNK_ROWS]
                block[mine] = x[k[mine]]
                block[~mine] = y[-1 - k[~mine]]
            wcols[c] = out
        return IndexTable(cols, WindowTable(wcols))

    def sorted(self) -> "IndexTable":
        paths = self.columns["path"]
        order = sorted(range(len(self)), key=paths.__getitem__)
        if all(i == k for k, i in enumerate(order)):
            return self
        return self.take(order)


def _give_back_freed_memory() -> None:
    """Return the C heap's free pages to the system (glibc's malloc_trim), so that the rows a
    table was made of count no more once freed: a row's arrays, of a few kB each, come from the
    heap, which otherwise keeps their pages. Nothing elsewhere."""
    global _malloc_trim
    if _malloc_trim is None:
        _malloc_trim = False
        if sys.platform.startswith("linux"):
            try:
                import ctypes

                _malloc_trim = ctypes.CDLL("libc.so.6").malloc_trim
            except (OSError, AttributeError):
                pass
    if _malloc_trim:
        _malloc_trim(0)


_malloc_trim = None


def _now() -> float:
    return time.time()


#: Rows of a feature dataset per HDF5 chunk (and per read or write call). A multiple of
#: ``_PAGE``: the checksum of a column written or read a chunk at a time is that of the whole.
_CHUNK_ROWS = 4096
#: Temporary files of a write are ``<index name>.<pid>.<random>.tmp``.
_TMP_SUFFIX = ".tmp"


#: The parts of a stored string column, in the order its checksum covers them.
_STR_PARTS = ("offsets", "bytes", "codes")


def _encode_strings(values) -> tuple[np.ndarray, bytes, np.ndarray]:
    """A string column as stored: its distinct values, as (U + 1,) int64 offsets into one blob of
    their UTF-8 bytes, each followed by a NUL byte (distinct value u is
    ``blob[offsets[u]:offsets[u + 1] - 1]``), and (N,) int32 codes, row k's distinct value.
    A file name that is not UTF-8 (a Latin-1 name on Linux arrives as lone surrogates) keeps
    its bytes (surrogateescape), as the OS has them."""
    first: dict[bytes, int] = {}
    codes = np.array([first.setdefault(str(v).encode("utf-8", "surrogateescape"), len(first)) for v in values],
                     dtype=np.int32)
    offsets = np.zeros(len(first) + 1, dtype=np.int64)
    np.cumsum([len(u) + 1 for u in first], out=offsets[1:])
    return offsets, b"".join(u + b"\x00" for u in first), codes


def _decode_strings(offsets: np.ndarray, blob: bytes | bytearray, codes: np.ndarray) -> np.ndarray | None:
    """The values of a stored string column (object array of str, a distinct value one object);
    None if its parts disagree."""
    u = len(offsets) - 1
    if (u < 0 or offsets[0] != 0 or offsets[-1] != len(blob) or not np.all(np.diff(offsets) >= 1)
            or (u and np.frombuffer(blob, dtype=np.uint8)[offsets[1:] - 1].any())
            or (len(codes) and (codes.min() < 0 or codes.max() >= u))):
        return None
    # One decode and one split for the whole column, unless a value holds a NUL itself.
    distinct = blob.decode("utf-8", "surrogateescape").split("\x00")[:-1]
    if len(distinct) != u:
        bounds = offsets.tolist()
        distinct = [blob[a:b - 1].decode("utf-8", "surrogateescape") for a, b in zip(bounds, bounds[1:])]
    out = np.empty(u, dtype=object)
    out[:] = distinct
    return out[codes]


def _stored(name: str, values) -> np.ndarray:
    """A numeric, bytes or feature column with the dtype it is stored with."""
    dt = _BYTES_COLUMNS[name] if name in _BYTES_COLUMNS else _column_spec(name)[1]
    return np.ascontiguousarray(values, dtype=dt)


#: The checksum of a column is the CRC-32 of the 64-bit sums of each page of its stored bytes:
#: the sums cost a fraction of a CRC-32 of the bytes, the CRC keeps where each page is.
_PAGE = 4096


def _page_sums(data) -> np.ndarray:
    """(P,) little-endian uint64: the wrapping sum of the 64-bit little-endian words of each
    ``_PAGE`` bytes of ``data`` (the last page padded with zeros)."""
    b = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    full = len(b) - len(b) % _PAGE
    sums = b[:full].view("<u8").reshape(-1, _PAGE // 8).sum(axis=1, dtype="<u8")
    if full < len(b):
        last = np.zeros(_PAGE, dtype=np.uint8)
        last[:len(b) - full] = b[full:]
        sums = np.append(sums, last.view("<u8").sum(dtype="<u8"))
    return sums.astype("<u8", copy=False)


def _crc_of_pages(data, crc: int = 0) -> int:
    """The checksum of ``data`` (continuing ``crc`` over a column stored in blocks of whole pages)."""
    return zlib.crc32(_page_sums(data), crc)


def _strings_crc(parts, crc: int = 0) -> int:
    for part in parts:
        crc = _crc_of_pages(part, crc)
    return crc


def _checksum(name: str, values, crc: int = 0) -> int:
    """Checksum of a column as stored (continuing ``crc``), to detect a damaged file on reading.
    A string column's covers its offsets, then its blob."""
    if name in _STR_COLUMNS:
        return _strings_crc(_encode_strings(values), crc)
    return _crc_of_pages(_stored(name, values), crc)


def _remove_stale_temporaries(folder: str, base: str) -> None:
    """Delete temporaries of writes whose process is gone (killed while writing)."""
    if os.name != "posix":
        return
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        if not (name.startswith(base + ".") and name.endswith(_TMP_SUFFIX)):
            continue
        pid = name[len(base) + 1:].split(".", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # that writer still runs
        except ProcessLookupError:
            pass
        except OSError:  # another user's process: alive
            continue
        try:
            os.unlink(os.path.join(folder, name))
        except OSError:
            pass


def _write_rows(group, name: str, data: np.ndarray, valid: np.ndarray) -> int:
    """Write a numeric column chunk by chunk; returns its checksum.

    Chunked + no compression: a query reads these whole, at disk speed. Chunks of failed files
    only are never written (they read as the fill value, zero), and each call moves one chunk,
    so a large index does not hold the GIL for long.
    """
    shape, dt = _column_spec(name)
    n = len(data)
    rows = max(1, min(n, _CHUNK_ROWS))
    ds = group.create_dataset(name, shape=(n,) + shape, dtype=dt, fillvalue=0,
                              chunks=(rows,) + shape if n else None)
    crc = 0
    for start in range(0, n, rows):
        block = _stored(name, data[start:start + rows])
        if valid[start:start + rows].any():
            ds[start:start + rows] = block
        else:
            block = np.zeros_like(block)
        crc = _checksum(name, block, crc)
    return crc


def write_index(path: str, table: IndexTable, options: dict | None = None, root: str | None = None) -> None:
    """Write ``table`` to ``path`` atomically (temporary file, fsync, rename). ``root``: the
    library folder it indexes (kept, so that another library's indexing can tell)."""
    import h5py

    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    base = os.path.basename(path)
    try:
        os.makedirs(folder, exist_ok=True)
        _remove_stale_temporaries(folder, base)
        fd, tmp = tempfile.mkstemp(prefix=f"{base}.{os.getpid()}.", suffix=_TMP_SUFFIX, dir=folder)
    except OSError as exc:
        raise IndexFileError(path, f"cannot write the index here: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        n = len(table)
        valid = table.valid
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = INDEX_FORMAT
            f.attrs["format_version"] = INDEX_FORMAT_VERSION
            f.attrs["feature_version"] = FEATURE_VERSION
            f.attrs["options"] = json.dumps(options or {}, sort_keys=True)
            if root is not None:
                f.attrs["library"] = _root_attr(root)
            f.attrs["updated"] = _now()
            f.attrs["rows"] = n
            sums = {}
            g = f.create_group("clips")
            for c in _STR_COLUMNS:
                parts = _encode_strings(table[c])
                sg = g.create_group(c)
                for part, data in zip(_STR_PARTS, parts):
                    sg.create_dataset(part, data=np.frombuffer(data, dtype=np.uint8) if part == "bytes" else data)
                sums[c] = _strings_crc(parts)
            for c in list(_NUM_COLUMNS) + list(_BYTES_COLUMNS):
                g.create_dataset(c, data=_stored(c, table[c]))
                sums[c] = _checksum(c, table[c])
            h = f.create_group("features")
            for c in _FEATURE_COLUMNS:
                sums[c] = _write_rows(h, c, table[c], valid)
            win = table.windows
            f.attrs["window_rows"] = len(win)
            f.attrs["window_scheme"] = json.dumps(window_scheme(), sort_keys=True)
            g = f.create_group("windows")
            for c in _WINDOW_KEYS + WINDOW_COLUMNS:
                sums[f"windows/{c}"] = _write_rows(g, c, win[c], np.ones(len(win), dtype=bool))
            f.attrs["checksums"] = json.dumps(sums, sort_keys=True)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp makes the file private (0600); an index is as readable as a file the user
        # would create (the umask), or keeps the mode of the index it replaces.
        try:
            mode = os.stat(path).st_mode & 0o777
        except OSError:
            mask = os.umask(0)
            os.umask(mask)
            mode = 0o666 & ~mask
        os.chmod(tmp, mode)
        os.replace(tmp, path)
        try:  # make the rename itself durable
            dfd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise IndexFileError(path, f"cannot write the index: {exc.strerror or exc}") from None
        raise


def _read_column(ds, shape, dt, pool, keep: bool = True) -> tuple[np.ndarray | None, list]:
    """Read a numeric column a block of ``_CHUNK_ROWS`` rows (a chunk) a call, straight into place
    (the GIL is free in between); the page sums of each block (whole pages) start on ``pool`` as
    soon as it is read. Returns the column and the futures of those sums, in order.

    ``keep=False`` (a column left in the file, :class:`DiskColumn`): the blocks go through a
    ring of three buffers, each refilled once its sums are done, and only the sums are returned
    (the column is None): checking it never holds more than three blocks."""
    n = ds.shape[0]
    parts = []
    empty = False
    try:
        empty = ds.chunks is not None and ds.id.get_num_chunks() == 0  # only failed files: none written
    except (AttributeError, RuntimeError):  # HDF5 without chunk queries
        pass
    row = shape if empty else ds.shape[1:]
    out = (np.zeros if empty else np.empty)((n,) + row, dtype=dt) if keep else None
    ring = [np.zeros((min(n, _CHUNK_ROWS),) + row, dtype=dt) for _ in range(0 if keep else 3)]
    for k, start in enumerate(range(0, n, _CHUNK_ROWS)):
        stop = min(start + _CHUNK_ROWS, n)
        sel = np.s_[start:stop]
        if keep:
            dest, dest_sel = out, sel
        else:
            if k >= len(ring):
                parts[k - len(ring)].result()  # that buffer's sums are done: it can be refilled
            dest, dest_sel = ring[k % len(ring)], np.s_[0:stop - start]
        if not empty:
            ds.read_direct(dest, sel, dest_sel)
        parts.append(pool.submit(_page_sums, dest[dest_sel]))
    return out, parts


def _combined_crc(parts: list) -> int:
    """The checksum of a column from the page sums of its blocks."""
    crc = 0
    for fut in parts:
        crc = zlib.crc32(fut.result(), crc)
    return crc


class DiskColumn:
    """A feature column left in the index file: rows are read when asked for.

    ``column[i]``, ``column[a:b]`` and ``column[rows]`` (any order, repeats) give numpy arrays;
    ``numpy.asarray(column)`` reads it whole. The file stays open, so a newer index written
    over it (a re-index replaces the file) does not change what this one reads. Used for
    ``sd`` and ``ap``, most of an index's bytes, by a library opened for searching: its queries
    read the PaperStore and the projection built from them once, and explaining or grouping a
    result reads a few rows.
    """

    def __init__(self, f, name: str, shape: tuple, dtype):
        self._file = f
        self._name = name
        self.shape = tuple(int(x) for x in shape)
        self.dtype = np.dtype(dtype)
        self.ndim = len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def _read(self, sel) -> np.ndarray:
        try:
            return np.asarray(self._file[self._name][sel], dtype=self.dtype)
        except Exception as exc:  # noqa: BLE001 - the file went away under us (unmounted, truncated)
            raise IndexFileError(self._file.filename, f"cannot read {self._name} ({type(exc).__name__}: {exc})") from None

    def __getitem__(self, key):
        n = self.shape[0]
        if isinstance(key, (int, np.integer)):
            k = int(key) + (n if key < 0 else 0)
            if not 0 <= k < n:
                raise IndexError(f"row {key} out of range for {n} rows")
            return self._read(np.s_[k])
        if isinstance(key, slice):
            a, b, step = key.indices(n)
            return self._read(np.s_[a:max(a, b)]) if step == 1 else self[np.arange(a, b, step)]
        rows = np.asarray(key)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        rows = rows.astype(np.int64).reshape(-1)
        rows = np.where(rows < 0, rows + n, rows)
        if rows.size and (rows.min() < 0 or rows.max() >= n):
            raise IndexError(f"rows out of range for {n} rows")
        if not rows.size:
            return np.empty((0,) + self.shape[1:], dtype=self.dtype)
        uniq, inverse = np.unique(rows, return_inverse=True)  # h5py reads increasing rows only
        lo, hi = int(uniq[0]), int(uniq[-1]) + 1
        if hi - lo <= 4 * uniq.size:  # close together: one range read, then pick
            got = self._read(np.s_[lo:hi])[uniq - lo]
        else:
            got = self._read(uniq)
        return got[inverse.reshape(-1)]

    def read_into(self, start: int, stop: int, out: np.ndarray) -> np.ndarray:
        """Rows ``[start, stop)`` read into the first rows of ``out`` (of this column's row shape
        and dtype); returns that view of ``out``. A reader of blocks reuses one buffer: a new
        array per block costs the kernel its fresh pages, more than the read itself."""
        k = max(0, int(stop) - int(start))
        try:
            self._file[self._name].read_direct(out, np.s_[int(start):int(start) + k], np.s_[0:k])
        except Exception as exc:  # noqa: BLE001 - as _read
            raise IndexFileError(self._file.filename, f"cannot read {self._name} ({type(exc).__name__}: {exc})") from None
        return out[:k]

    def __array__(self, dtype=None, copy=None):
        out = self[0:self.shape[0]]
        return out if dtype is None else out.astype(dtype)

    def close(self) -> None:
        try:
            self._file.close()
        except Exception:  # noqa: BLE001
            pass


def read_index(path: str, on_disk=()) -> tuple[IndexTable, dict]:
    """Read a whole index. Returns the table and the file's attributes.

    ``on_disk``: feature columns (e.g. ``("sd",)``) left in the file as :class:`DiskColumn`
    (clip rows; windows are read whole). They are checked against their checksums all the
    same, a block at a time, so a damaged file is refused now, not at a later read.

    Raises
    ------
    IndexFileError
        If the file is missing, unreadable, truncated, garbled or of another format
        (each column is checked against the checksum written with it).
    """
    import h5py

    path = os.fspath(path)
    if not os.path.exists(path):
        raise IndexFileError(path, "no index file here")
    # Page sums run on other threads, a chunk at a time, while the next chunks are read
    # (numpy releases the GIL): the check costs little of the opening time.
    pool = cf.ThreadPoolExecutor(max_workers=2, thread_name_prefix="index-crc")
    pending: dict[str, list] = {}
    try:
        return _read_index(path, h5py, pool, pending, tuple(on_disk))
    finally:
        for parts in pending.values():
            for fut in parts:
                fut.cancel()
        pool.shutdown(wait=True)


def _read_index(path, h5py, pool, pending, on_disk=()):
    unknown = [c for c in on_disk if c not in _FEATURE_COLUMNS]
    if unknown:
        raise ValueError(f"only feature columns can stay on disk, not {unknown}")
    kept = None  # the file, left open for the on-disk columns
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            if attrs.get("format") != INDEX_FORMAT:
                raise IndexFileError(path, "not a MocapSearch index (no format mark)")
            if int(attrs.get("format_version", -1)) != INDEX_FORMAT_VERSION:
                raise IndexVersionError(path, attrs.get("format_version"), INDEX_FORMAT_VERSION)
            cols = {}
            strings = {}
            for c in _STR_COLUMNS:
                # The stored bytes are what the checksum covers: checked as read, decoded once checked.
                g = f["clips"][c]
                offsets = g["offsets"][...].astype(np.int64, copy=False)
                codes = g["codes"][...].astype(np.int32, copy=False)
                ds = g["bytes"]
                if ds.ndim != 1 or offsets.ndim != 1 or codes.ndim != 1 or ds.dtype != np.uint8:
                    raise IndexFileError(path, f"the index file is inconsistent (clips/{c} is not a string column)")
                blob = bytearray(ds.shape[0])
                if len(blob):
                    ds.read_direct(np.frombuffer(blob, dtype=np.uint8))
                strings[c] = offsets, blob, codes
                pending[c] = [pool.submit(_page_sums, part) for part in strings[c]]
            for c in list(_NUM_COLUMNS) + list(_BYTES_COLUMNS):
                cols[c] = f["clips"][c][...]
                pending[c] = [pool.submit(_page_sums, _stored(c, cols[c]))]
            for c, (shape, dt) in _FEATURE_COLUMNS.items():
                if c in on_disk:
                    _, pending[c] = _read_column(f["features"][c], shape, dt, pool, keep=False)
                    if kept is None:
                        kept = h5py.File(path, "r")
                    cols[c] = DiskColumn(kept, f"features/{c}", f["features"][c].shape, dt)
                else:
                    cols[c], pending[c] = _read_column(f["features"][c], shape, dt, pool)
            wcols = {}
            for c in _WINDOW_KEYS + WINDOW_COLUMNS:
                wcols[c], pending[f"windows/{c}"] = _read_column(f["windows"][c], *_column_spec(c), pool)
            if "checksums" not in attrs:
                raise IndexFileError(path, "the index file is damaged (it has no checksums)")
        sums = json.loads(attrs["checksums"])
    except BaseException as exc:
        if kept is not None:
            kept.close()
        if isinstance(exc, IndexFileError):
            raise
        if isinstance(exc, MemoryError):
            raise IndexFileError(path, "the index file is damaged (it declares more data than fits in memory)") from None
        if isinstance(exc, Exception):  # whatever a garbled file makes h5py raise
            # (h5py's words, "Unable to synchronously open file (truncated file: eof = ...)",
            # tell a user nothing more)
            raise IndexFileError(path, "the index file is damaged or truncated") from None
        raise
    try:
        return _check_read(path, attrs, sums, cols, strings, wcols, pending)
    except BaseException:
        if kept is not None:
            kept.close()
        raise


def _check_read(path, attrs, sums, cols, strings, wcols, pending):
    if not isinstance(sums, dict):
        raise IndexFileError(path, "the index file is damaged (its checksums cannot be read)")

    def check(key):
        if sums.get(key) != _combined_crc(pending.pop(key)):
            raise IndexFileError(path, f"the index file is damaged: column {key} does not match its checksum")

    # The string columns' checks were started first: decode them while the features' run.
    for c in _STR_COLUMNS:
        check(c)
        cols[c] = _decode_strings(*strings.pop(c))
        if cols[c] is None:
            raise IndexFileError(path, f"the index file is inconsistent (clips/{c}: its offsets, bytes and codes disagree)")
    n = len(cols["path"])
    bad = [c for c in ALL_COLUMNS if len(cols[c]) != n]
    if bad or int(attrs.get("rows", n)) != n:
        raise IndexFileError(path, f"the index file is inconsistent (columns {', '.join(bad) or 'rows'} disagree)")
    for c, (shape, _) in _FEATURE_COLUMNS.items():
        if cols[c].shape[1:] != shape:
            raise IndexFileError(path, f"features/{c} has shape {cols[c].shape}, expected (N, {shape})")
    for c in ALL_COLUMNS:
        if c not in _STR_COLUMNS:
            check(c)
    for c in _WINDOW_KEYS + WINDOW_COLUMNS:
        check(f"windows/{c}")
    windows = WindowTable(wcols)
    _check_windows(path, windows, cols, int(attrs.get("window_rows", -1)))
    return IndexTable(cols, windows), attrs


def _check_windows(path: str, w: WindowTable, cols: dict, declared: int) -> None:
    """Window rows that do not fit their clips are a damaged index, not a crash later."""
    m = len(w)
    bad = [c for c, v in w.columns.items() if len(v) != m]
    if bad or declared != m:
        raise IndexFileError(path, f"the index file is inconsistent (window columns {', '.join(bad) or 'rows'} disagree)")
    for c in WINDOW_COLUMNS:
        shape = _column_spec(c)[0]
        if w[c].shape[1:] != shape:
            raise IndexFileError(path, f"windows/{c} has shape {w[c].shape}, expected (W, {shape})")
    if not m:
        return
    parent, start, stop = w["parent"], w["start"], w["stop"]
    n = len(cols["path"])
    ok = (parent >= 0) & (parent < n)
    if ok.all():
        frames = cols["frames"][parent]
        ok &= (start >= 0) & (start < stop) & (stop <= frames) & (cols["error"][parent] == "")
        ok[1:] &= parent[1:] >= parent[:-1]
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        raise IndexFileError(path, f"the index file is inconsistent (window row {k} does not lie in its clip)")


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _looks_like_our_index(path: str) -> bool:
    """Whether a damaged file at ``path`` may be replaced: it is HDF5 with our mark, or
    garbled beyond that but where only MocapSearch keeps its index."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return False
    if not head:
        return True  # an empty file (a write cut short at its start) holds nothing to lose
    if head == _HDF5_SIGNATURE:
        mark = _our_mark(path)
        if mark is not None:
            return mark
    # Garbled, or HDF5 whose mark cannot be read (truncated: another program's file may be
    # cut short too, and a --cache path can name any file): replaced only where only
    # MocapSearch keeps its index.
    parent = os.path.basename(os.path.dirname(os.path.abspath(path)))
    return parent == INDEX_DIRNAME or os.path.abspath(path).startswith(os.path.join(_user_cache_dir(), ""))


def _set_aside(path: str) -> str:
    """Give the file at ``path`` a free name ``<path>.damaged`` (``.damaged-2``, ...) beside it,
    never replacing a file; returns it. IndexFileError if the folder cannot be written."""
    for k in range(1, 1000):
        aside = f"{path}.damaged" + ("" if k == 1 else f"-{k}")
        try:
            try:
                os.link(path, aside)  # fails instead of replacing a file of that name
                linked = True
            except FileExistsError:
                raise
            except OSError:  # no hard links here (FAT, some network mounts): claim the name, then move
                os.close(os.open(aside, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                linked = False
            if linked:
                os.unlink(path)
            else:
                os.replace(path, aside)
        except FileExistsError:
            continue
        except OSError as exc:
            raise IndexFileError(path, f"this HDF5 file cannot be read and cannot be set aside ({exc.strerror}); "
                                 "it is left alone: remove it, or choose another --cache path") from None
        return aside
    raise IndexFileError(path, "this HDF5 file cannot be read; it is left alone: remove it, or choose another "
                         "--cache path")


def _is_hdf5(path: str) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == _HDF5_SIGNATURE
    except OSError:
        return False


def _user_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    if sys.platform == "darwin":
        base = os.path.join(os.path.expanduser("~"), "Library", "Caches")
    elif os.name == "nt":
        base = os.environ.get("LOCALAPPDATA", base)
    return os.path.join(base, "mocapsearch")


def options_index_path(root: str, role_override: dict | None = None, up: str | None = None) -> str | None:
    """The index of ``root`` made with a role mapping or an up axis of the user's: its own file
    beside the default one (:func:`default_index_path`), so that trying ``--roles`` or ``--up``
    never throws away (and rebuilds) the library's main index. None for the defaults.
    :func:`index_library` given no index path and such options uses it."""
    if not role_override and not up:
        return None
    key = json.dumps({"roles": role_override or {}, "up": up or ""}, sort_keys=True)
    base = default_index_path(root)[0]
    return base[:-3] + "-" + hashlib.sha256(key.encode()).hexdigest()[:10] + ".h5"


def own_index_path(root: str) -> str:
    """The index beside a library: ``<root>/.mocapsearch/index.h5``."""
    return os.path.join(os.path.abspath(root), INDEX_DIRNAME, "index.h5")


def default_index_path(root: str) -> tuple[str, str | None]:
    """Where the index of ``root`` lives, and a note for the user if it is not beside it.

    The index goes to ``<root>/.mocapsearch/index.h5``; if the library cannot be written
    (mounted media, another user's folder) it goes to the user's cache folder instead.
    """
    root = os.path.abspath(root)
    folder = os.path.dirname(own_index_path(root))
    if _writable(folder if os.path.isdir(folder) else root):
        return own_index_path(root), None
    return _cache_index_path(root), (f"the library folder {root} is read-only; its index is kept in "
                                     f"{os.path.dirname(_cache_index_path(root))}")


#: Feature columns the indexer leaves in the old index file while it works (POSIX: the file
#: it replaces stays readable through the open handle; elsewhere it is read whole).
_KEEP_ON_DISK = ("sd", "ap") if os.name == "posix" else ()


def _close_disk_columns(table: "IndexTable") -> None:
    for v in table.columns.values():
        if isinstance(v, DiskColumn):
            v.close()


def _our_mark(path: str) -> bool | None:
    """Whether the HDF5 file at ``path`` carries MocapSearch's format mark; None if it cannot
    be opened as HDF5 (a cheap look: the checksums are checked when it is read)."""
    try:
        import h5py

        with h5py.File(path, "r") as f:
            return f.attrs.get("format") in (INDEX_FORMAT, INDEX_FORMAT.encode())
    except Exception:  # noqa: BLE001 - whatever a garbled file makes h5py raise
        return None


def read_only_own_index(root: str, index_path: str) -> str | None:
    """A read-only library's own index (``<root>/.mocapsearch/index.h5``), to be read while
    the user's cache (``index_path``, :func:`default_index_path`) has none of its own."""
    beside = own_index_path(root)
    if index_path != beside and os.path.isfile(beside) and not (os.path.isfile(index_path) and _our_mark(index_path)):
        return beside
    return None


def _root_attr(root: str):
    return np.void(os.fsencode(root))  # (bytes: any file name)


def _stored_root(attrs) -> str | None:
    """The library folder an index says it indexes (indexes written before 0.9: None)."""
    if "library" not in attrs:
        return None
    return os.fsdecode(bytes(np.asarray(attrs["library"]).tobytes()))


def _set_stored_root(path: str, root: str) -> None:
    """Note in an index which library it indexes, in place (an attribute: the rows are not
    written again). Not possible on read-only media; nothing else depends on it."""
    try:
        import h5py

        with h5py.File(path, "r+") as f:
            f.attrs["library"] = _root_attr(root)
    except Exception:  # noqa: BLE001 - read-only, locked: the index works without it
        pass


def _same_folder(a: str, b: str) -> bool:
    def norm(p):
        return os.path.normcase(os.path.realpath(p))
    return norm(a) == norm(b)


def _refuse_another_librarys(index_path: str, old_root: str, old_paths, root: str) -> None:
    """Raise if the index at ``index_path``, of the library ``old_root``, is not this library's
    (``root``) moved or renamed: fewer than half of its clips are in ``root``. Indexing would
    drop their rows."""
    old_paths = list(old_paths)
    if os.path.isdir(old_root):
        # The other library is still there: it is another library, whatever the names.
        common = 0
    else:
        common = sum(os.path.lexists(os.path.join(root, p)) for p in old_paths)
    if common * 2 < len(old_paths):
        raise IndexFileError(index_path, f"this is the index of another library ({old_root}, {len(old_paths)} "
                             "clips); it is left alone: choose another --cache path")


def _cache_index_path(root: str) -> str:
    key = hashlib.blake2b(root.encode("utf-8", "surrogateescape"), digest_size=8).hexdigest()
    return os.path.join(_user_cache_dir(), "libraries", f"{os.path.basename(root) or 'library'}-{key}", "index.h5")


def _writable(folder: str) -> bool:
    """Whether MocapSearch may write into ``folder``. A folder whose mode gives nobody write
    permission counts as read-only for root too (``os.access`` says yes to root): someone
    made it read-only on purpose (shared data, an archive)."""
    if not os.access(folder, os.W_OK):
        return False
    if os.name != "posix" or os.geteuid() != 0:
        return True  # (Windows' read-only attribute on a folder does not stop writing into it)
    try:
        return bool(os.stat(folder).st_mode & 0o222)
    except OSError:
        return False


@dataclass
class ScanEntry:
    relpath: str
    size: int
    mtime_ns: int
    #: An AMC's skeleton as the scan found it (None: not an AMC, or none found).
    asf: str | None = None


@dataclass
class Progress:
    """What an indexing run reports to its callback."""

    phase: str  # "scan", "index", "write", "done"
    done: int
    total: int
    path: str = ""
    error: str = ""


@dataclass
class IndexReport:
    """Summary of an indexing run."""

    index_path: str
    clips: int = 0
    indexed: int = 0
    reused: int = 0
    removed: int = 0
    frames: int = 0
    seconds: float = 0.0
    failures: list[tuple[str, str]] = field(default_factory=list)
    cancelled: bool = False
    rebuilt: str = ""
    note: str | None = None
    scan_errors: list[tuple[str, str]] = field(default_factory=list)
    #: The updated table when it could not be written (``unwritable_ok``), else None.
    table: "IndexTable | None" = field(default=None, repr=False)


def scan_library(root: str) -> tuple[list[ScanEntry], list[tuple[str, str]]]:
    """Motion files under ``root`` (hidden folders and symlinked folders skipped).

    Returns the entries sorted by relative path, and (path, reason) of what could not be scanned.
    """
    root = os.path.abspath(root)
    if not os.path.isdir(root):
        raise MocapSearchError(f"{root}: not a folder")
    entries: list[ScanEntry] = []
    problems: list[tuple[str, str]] = []

    def onerror(exc: OSError):
        rel = os.path.relpath(exc.filename or root, root).replace(os.sep, "/")
        problems.append((rel, f"the folder cannot be listed: {exc.strerror or exc}"))

    for folder, dirs, files in os.walk(root, onerror=onerror, followlinks=False):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        names = set(files)
        skeletons = None  # the folder's FolderSkeletons, made for its first AMC
        for name in files:
            if not is_motion_file(name) or name.startswith("."):
                continue
            full = os.path.join(folder, name)
            rel = os.path.relpath(full, root).replace(os.sep, "/")
            try:
                st = os.stat(full)
            except OSError as exc:
                if isinstance(exc, FileNotFoundError) and os.path.islink(full):
                    why = "a symbolic link to a file that does not exist"
                else:
                    why = f"cannot be read: {exc.strerror or exc}"
                problems.append((rel, why))
                continue
            if not stat.S_ISREG(st.st_mode):  # a pipe or a device would block or never end
                problems.append((rel, "not a regular file (a pipe, socket or device)"))
                continue
            size, mtime = st.st_size, st.st_mtime_ns
            asf = None
            if name.lower().endswith(".amc"):
                # An AMC's features depend on its ASF skeleton too: a changed ASF re-indexes it.
                skeletons = skeletons or FolderSkeletons(folder, files)
                try:
                    asf = skeletons.asf_for(name)
                    ast = os.stat(asf)
                    size, mtime = size + ast.st_size, max(mtime, ast.st_mtime_ns)
                except (MotionFileError, OSError):
                    asf = None  # indexing it will say what is wrong
            side = os.path.splitext(name)[0] + ".json"
            if side in names:
                # A label sidecar edited since: the clip is looked at again (its content is
                # unchanged, so it keeps its row) and takes the sidecar's new label.
                try:
                    mtime = max(mtime, os.stat(os.path.join(folder, side)).st_mtime_ns)
                except OSError:
                    pass
            entries.append(ScanEntry(rel, size, mtime, asf))
        for d in list(dirs):
            if is_motion_file(d):
                problems.append((os.path.relpath(os.path.join(folder, d), root).replace(os.sep, "/"),
                                 "is a directory, not a motion file"))
    entries.sort(key=lambda e: e.relpath)
    return entries, problems


def with_scan_errors(table: IndexTable, scan_errors: list[tuple[str, str]]) -> IndexTable:
    """``table`` with a failed row for each path the scan could not use (a folder named like a
    clip, a symlink loop, a folder that cannot be listed), for showing a library whole. These
    rows are not stored in the index: every scan finds them again."""
    if not scan_errors:
        return table
    known = set(table["path"])
    rows = [_empty_row(rel, 0, 0, b"", f"{rel}: {why}") for rel, why in scan_errors if rel not in known]
    return IndexTable.concat([table, IndexTable.from_rows(rows)]).sorted()


def _empty_row(relpath, size, mtime_ns, digest, error) -> dict:
    return {
        "path": relpath, "size": size, "mtime_ns": mtime_ns, "hash": digest, "frames": 0,
        "frame_time": 0.0, "duration": 0.0, "joints": 0, "up": "", "roles": "", "label": "", "error": error,
        # No features: the table stores zeros (sent between processes, 10 kB a row would add up).
        "ap": None, "sd": None, "gsd": None, "radii": None, "scale": None, "motion": None,
    }


def _motion_row(feats, n_frames: int, frame_time: float, n_joints: int) -> dict:
    """The columns of a row that come from the motion: of a whole clip, and of a window."""
    return {
        "frames": n_frames, "frame_time": frame_time, "duration": n_frames * frame_time,
        "joints": n_joints, "up": feats.up, "roles": feats.roles.to_json(),
        "ap": feats.ap.astype(np.float32), "sd": feats.sd.astype(np.float32), "gsd": feats.gsd,
        "radii": feats.radii, "scale": feats.scale, "motion": feats.motion.astype(np.float32),
    }


def _finite(row: dict) -> bool:
    """Whether every feature of a row is finite (a NaN would make every similarity with it NaN)."""
    return all(np.isfinite(row[c]).all() for c in _FEATURE_COLUMNS)


def _clip_motion_row(clip, feats) -> dict | None:
    row = _motion_row(feats, clip.n_frames, clip.frame_time, clip.skeleton.n_joints)
    return row if _finite(row) else None


def _features(clip, options: dict, roles=None, up=None):
    """The features of a clip with the index's options (or the given roles and up axis)."""
    return compute_features(clip, roles=roles, role_override=options.get("roles"),
                            up=up or options.get("up"))


def _take_windows(take, feats, options: dict) -> dict[str, np.ndarray] | None:
    """The window columns of a long take (:func:`_stack_windows`' layout), or None if it has none.

    All windows at once (:func:`~.features.window_features`); a take whose windows cannot be
    computed from its frames as they are falls back to one :func:`_features` run per window,
    which is what the fast path reproduces (tests/core/test_subsequence.py compares them).
    """
    ranges = window_ranges(take.n_frames, take.frame_time)
    if not len(ranges):
        return None
    got = window_features(take, feats, ranges)
    if got is None:
        return _stack_windows(window_rows(
            take, feats, _clip_motion_row, lambda c, roles, up: _features(c, options, roles, up)))
    n = ranges[:, 1] - ranges[:, 0]
    cols = {"start": ranges[:, 0], "stop": ranges[:, 1], "frames": n, "frame_time": np.full(len(n), take.frame_time),
            "duration": n * take.frame_time, "joints": np.full(len(n), take.skeleton.n_joints),
            **{c: got[c] for c in _FEATURE_COLUMNS}}
    keep = got["finite"].copy()
    out = {}
    for c in ("start", "stop") + WINDOW_COLUMNS:
        shape, dt = _column_spec(c)
        out[c] = np.asarray(cols[c]).astype(dt, copy=False).reshape((len(n),) + shape)
        if c in _FEATURE_COLUMNS:  # as _clip_motion_row: a window with a non-finite feature is left out
            keep &= np.isfinite(out[c].reshape(len(n), -1)).all(axis=1)
    if not keep.any():
        return None
    return out if keep.all() else {c: v[keep] for c, v in out.items()}


def index_file(root: str, entry: ScanEntry, options: dict, old_hash: bytes | None = None):
    """Index one file. Returns ("same", relpath) if its content hash is ``old_hash``, else ("row", row).

    A long take (:func:`~.subsequence.is_long_take`) gets its window rows too (``row["windows"]``),
    from the same reading and forward kinematics as the whole clip.
    """
    return _index_batch(root, [entry], options, [old_hash])[0]


#: Clips up to this many frames are held until their batch is read, and their features are
#: computed together (:func:`~.features.compute_features_many`); longer ones one at a time.
_JOIN_MAX_FRAMES = 5_000


#: The least bytes of files a pool's batch holds (unless a file alone is bigger): about ten
#: typical clips, whose features are computed together.
_MIN_BATCH_BYTES = 2 << 20

#: Files indexed together by one process between cancel checks.
_SERIAL_BATCH = 8


def _index_batch(root, entries, options, old_hashes, emit=None, should_cancel=None):
    """:func:`index_file` of each of ``entries``; short clips' features are computed together.

    Returns the results (a file indexed alone first, the joined ones at the end), or with
    ``emit`` passes each to it as soon as it is ready and returns how many entries were done.
    ``should_cancel`` is polled before each file after the first: when it is true no more
    files are read (the short clips already read are still finished, which costs little).
    """
    results = []
    put = results.append if emit is None else emit
    done = 0
    joined = []  # (k, file row, clip, roles)
    for k, (entry, old_hash) in enumerate(zip(entries, old_hashes)):
        if k and should_cancel is not None and should_cancel():
            break
        done += 1
        got = _read_entry(root, entry, options, old_hash)
        if got[0] != "clip":
            put(got)
            continue
        _, file_row, clip = got
        if clip.n_frames > _JOIN_MAX_FRAMES or is_long_take(clip.n_frames, clip.frame_time):
            put(_clip_row(root, entry, file_row, clip, options))
            continue
        try:
            roles = map_roles(clip, options.get("roles"))
        except Exception as exc:  # noqa: BLE001 - reported as the file's error
            put(_error_row(root, entry, file_row["hash"], exc))
            continue
        joined.append((k, file_row, clip, roles))
    if joined:
        feats = compute_features_many([j[2] for j in joined], [j[3] for j in joined], options.get("up"))
        for (k, file_row, clip, _), f in zip(joined, feats):
            put(_clip_row(root, entries[k], file_row, clip, options, f))
    return results if emit is None else done


def _read_entry(root: str, entry: ScanEntry, options: dict, old_hash: bytes | None):
    """Read, hash and parse one file: ("same", relpath), ("row", row) for a file that gives no
    clip (unreadable, damaged, or streamed: its row is complete), or ("clip", file row, clip)."""
    full = os.path.join(root, entry.relpath)
    if entry.size > STREAM_BYTES and full.lower().endswith(".bvh"):
        row = _index_streamed(root, entry, full, options, old_hash)
        if row is not None:
            return row
    try:
        data = read_bytes(full)
    except MotionFileError as exc:
        return "row", _empty_row(entry.relpath, entry.size, entry.mtime_ns, b"", _short(exc, root))
    # SHA-256 has hardware support on current CPUs: faster here than blake2b (bench_core).
    h = hashlib.sha256(data)
    if full.lower().endswith(".amc"):
        try:  # the skeleton is part of the content of an AMC clip
            with open(entry.asf or find_asf_for(full), "rb") as fh:
                h.update(fh.read())
        except (MotionFileError, OSError):
            pass
    digest = h.hexdigest()[:32].encode()
    if old_hash is not None and digest == old_hash:
        return "same", entry.relpath
    file_row = {"path": entry.relpath, "size": entry.size, "mtime_ns": entry.mtime_ns, "hash": digest,
                "label": "", "error": ""}
    try:
        clip = load_clip_bytes(full, data, asf=entry.asf)
    except Exception as exc:  # noqa: BLE001 - one odd file must not end a library's indexing
        return _error_row(root, entry, digest, exc)
    return "clip", file_row, clip


def _clip_row(root, entry, file_row, clip, options, feats=None):
    """The row of a parsed clip (``feats``: its features, or the exception computing them raised,
    if already computed)."""
    digest = file_row["hash"]
    if isinstance(feats, Exception):
        return _error_row(root, entry, digest, feats)
    try:
        long_take = is_long_take(clip.n_frames, clip.frame_time)
        if long_take:
            clip = TakeFrames(clip)  # one forward-kinematics pass for the take and its windows
        if feats is None:
            feats = _features(clip, options)
        row = _clip_motion_row(clip, feats)
        if row is None:
            return "row", _empty_row(entry.relpath, entry.size, entry.mtime_ns, digest,
                                     f"{entry.relpath}: its features are not finite (positions too large "
                                     "for the skeleton's size?)")
        if long_take:
            row["windows"] = _take_windows(clip, feats, options)
    except Exception as exc:  # noqa: BLE001 - one odd file must not end a library's indexing
        return _error_row(root, entry, digest, exc)
    return "row", {**file_row, **row}


def _error_row(root, entry, digest, exc):
    """The row of a file whose clip or features raised ``exc``: its message, no features."""
    if isinstance(exc, MotionFileError):
        msg = _short(exc, root)
    else:
        msg = f"{entry.relpath}: unexpected error: {type(exc).__name__}: {exc}"[:_MAX_MESSAGE]
    return "row", _empty_row(entry.relpath, entry.size, entry.mtime_ns, digest, msg)


_MAX_MESSAGE = 500


def _index_streamed(root, entry, full, options, old_hash):
    """Index a huge BVH file chunk by chunk (bounded memory); None: use the whole-file path.

    Such a file gets no window rows: they would need the positions of the whole take at once.
    """
    try:
        got = stream_bvh_features(full, options.get("roles"), options.get("up"))
    except MotionFileError as exc:
        return "row", _empty_row(entry.relpath, entry.size, entry.mtime_ns, b"", _short(exc, root))
    if got is None:
        return None
    feats, n_frames, frame_time, n_joints, hexdigest = got
    digest = hexdigest[:32].encode()
    if old_hash is not None and digest == old_hash:
        return "same", entry.relpath
    return "row", {
        "path": entry.relpath, "size": entry.size, "mtime_ns": entry.mtime_ns, "hash": digest,
        "label": "", "error": "", **_motion_row(feats, n_frames, frame_time, n_joints),
    }


def _short(exc: MotionFileError, root: str) -> str:
    """The error message with the file named relative to the library."""
    msg = str(exc)
    prefix = os.path.join(root, "")
    msg = msg[len(prefix):] if msg.startswith(prefix) else msg
    # A message quoting a huge line of the file is cut, for the index and the window.
    return msg if len(msg) <= _MAX_MESSAGE else msg[:_MAX_MESSAGE] + "… (cut)"


#: Below this many bytes to read, starting worker processes costs more than they save: about
#: 20 ms by fork, 0.3 s by forkserver or spawn (a fresh interpreter importing numpy and h5py),
#: against about 55 MB/s of indexing per process. Measured break-even on this project's
#: machine: 4-6 MB by fork, about 40 MB by forkserver (the window indexes on a thread).
_POOL_MIN_BYTES = {"fork": 4 << 20, "forkserver": 40 << 20, "spawn": 40 << 20}


def _pool_min_bytes() -> int:
    return _POOL_MIN_BYTES.get(_pool_context().get_start_method(), 0)


def _pool_context():
    """Fork when it is safe (one thread, no GUI loaded): fastest, and works from any script.

    A process with other threads (the GUI runs indexing on a worker thread) must not fork:
    the child could inherit a lock held by another thread. Then forkserver, else spawn.
    """
    import threading

    methods = mp.get_all_start_methods()
    gui = any(m in sys.modules for m in ("PySide6", "PyQt5", "PyQt6"))
    if "fork" in methods and threading.active_count() == 1 and not gui:
        return mp.get_context("fork")
    return mp.get_context("forkserver" if "forkserver" in methods else "spawn")


def _plan_batches(sizes, jobs: int) -> tuple[np.ndarray, list[int]]:
    """The order in which a pool indexes files of ``sizes`` (bytes), and its batches: the
    ``[bounds[i], bounds[i + 1])`` of that order.

    Files over twice the median size first, largest first (long takes, with their windows,
    cost the most), so that the last batches are short ones. Batches are guided by bytes:
    about a quarter of a worker's share of what is left (no worker is left with a long batch
    at the end while the other waits), at most 16 files, and at least ``_MIN_BATCH_BYTES`` of
    them (a batch's short clips are featured together: smaller batches cost more per file);
    a file bigger than that is a batch of its own.
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    total = len(sizes)
    if not total:
        return np.zeros(0, dtype=np.int64), [0]
    big = sizes > 2 * np.median(sizes)
    order = np.concatenate([np.flatnonzero(big)[np.argsort(-sizes[big], kind="stable")], np.flatnonzero(~big)])
    s = sizes[order].tolist()
    left = np.cumsum(sizes[order][::-1])[::-1].tolist()
    bounds, pos = [0], 0
    while pos < total:
        target = max(left[pos] / (jobs * 4), _MIN_BATCH_BYTES)
        k, got = pos, 0
        while k < total and k - pos < 16 and (k == pos or got + s[k] <= target):
            got += s[k]
            k += 1
        bounds.append(k)
        pos = k
    return order, bounds


def _worker_watches_its_parent(period: float = 0.5) -> None:
    """A pool worker ends when the process that started it is gone (its parent changes; POSIX:
    on Windows getppid does not change and this does nothing).

    Killed with SIGKILL, the indexer cannot stop its workers: they were left running forever,
    blocked writing results nobody reads (about 100 MB each). (By forkserver the parent is the
    server, which ends with the program.)"""
    import threading

    parent = os.getppid()

    def watch():
        while True:
            time.sleep(period)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="mocapsearch-parent-watch", daemon=True).start()


def _index_in_pool(root, todo, todo_hash, options, jobs, handle, should_cancel, maybe_checkpoint, report) -> bool:
    """Index ``todo`` on a process pool. False if the pool broke before any result came back."""
    total = len(todo)
    received = 0
    order, bounds = _plan_batches([e.size for e in todo], jobs)
    todo = [todo[i] for i in order]
    todo_hash = [todo_hash[i] for i in order]
    batches = iter(zip(bounds[:-1], bounds[1:]))
    try:
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=_pool_context(),
                                    initializer=_worker_watches_its_parent) as pool:
            futures = set()
            pos = 0

            def submit_more():
                nonlocal pos
                while pos < total and len(futures) < jobs * 4:
                    a, b = next(batches)
                    futures.add(pool.submit(_index_batch, root, todo[a:b], options, todo_hash[a:b]))
                    pos = b

            submit_more()
            while futures:
                done, _ = cf.wait(futures, timeout=0.2, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    futures.discard(fut)
                    results = fut.result()
                    received += 1
                    for result in results:
                        handle(result)
                if should_cancel():
                    report.cancelled = True
                    for fut in futures:
                        fut.cancel()
                    break
                submit_more()
                maybe_checkpoint()
    except RuntimeError as exc:  # BrokenProcessPool is one; so is a submit to a broken pool
        if not isinstance(exc, cf.process.BrokenProcessPool) and "after shutdown" not in str(exc):
            raise
        if received == 0:
            return False
        raise MocapSearchError(
            "an indexing worker process died (out of memory, or killed); "
            "the index keeps what was done so far: run again to continue") from None
    return True


def index_library(root, index_path: str | None = None, jobs: int | None = None,
                  progress: Callable[[Progress], None] | None = None,
                  cancel: Callable[[], bool] | None = None,
                  role_override: dict | None = None, up: str | None = None,
                  checkpoint_seconds: float = 30.0, unwritable_ok: bool = False) -> IndexReport:
    """Bring the index of the library at ``root`` up to date.

    Only new or changed files are read (same size and mtime, or same content hash, reuse
    the stored row); deleted files drop out; an index of another feature version or of
    other options is rebuilt. Work is spread over ``jobs`` processes (default: all cores),
    unless there is too little of it to gain from them (``_POOL_MIN_BYTES``).

    Parameters
    ----------
    progress : callable, optional
        Called with a :class:`Progress` after each file (short clips, whose features a batch
        computes together, are reported together when their batch is done).
    cancel : callable, optional
        Polled between files (on a process pool: between batches); when it returns True the
        run stops, keeps what it has done (written as a complete index; short clips already
        read are finished first) and returns with ``cancelled=True``.
    unwritable_ok : bool
        If the index cannot be written (a read-only or full disk, no permission), keep the
        updated table in memory, in ``report.table``, with a note, instead of failing: a
        query can still search the library (the old index is left as it was).
    """
    t0 = time.perf_counter()
    root = os.path.abspath(os.fspath(root))
    note = None
    seed = None  # an index to start from that is not the one written (a read-only library's own)
    chosen = index_path is not None  # a --cache path: it may be another library's by mistake
    if index_path is None:
        index_path, note = default_index_path(root)
        other = options_index_path(root, role_override, up)
        if other is not None:
            index_path = other  # (ours as the default one is: a copied library keeps it)
        else:
            seed = read_only_own_index(root, index_path)  # (the cache's own, when it reads, is newer)
    index_path = os.path.abspath(index_path)
    options = {}
    if role_override:
        options["roles"] = dict(sorted(role_override.items()))
    if up:
        options["up"] = up.lower()
    report = IndexReport(index_path=index_path, note=note)
    report_progress = progress or (lambda p: None)
    should_cancel = cancel or (lambda: False)

    old = IndexTable()
    source = seed or index_path
    loaded = False  # the old index was read and is of these options: nothing to write if nothing changed
    old_root = None  # the library folder the old index says it indexes (older indexes: None)
    another = None  # (root, paths) of the index given, if it says it is another folder's
    if os.path.exists(source):
        try:
            # The SDs and APs (most of it) stay in the file: an index that is up to date
            # needs none of them, and an update reads the rows it keeps when it writes.
            old, attrs = read_index(source, on_disk=_KEEP_ON_DISK)
            loaded = True
            old_root = _stored_root(attrs)
            if chosen and old_root is not None and not _same_folder(old_root, root) and len(old):
                # Before any rebuild for other options: those would drop its rows too.
                another = (old_root, list(old["path"]))
            if int(attrs.get("feature_version", -1)) != FEATURE_VERSION:
                report.rebuilt = f"feature version {attrs.get('feature_version')} -> {FEATURE_VERSION}"
                old, loaded = IndexTable(), False
            elif json.loads(attrs.get("options", "{}")) != options:
                report.rebuilt = "indexing options changed"
                old, loaded = IndexTable(), False
            elif json.loads(attrs.get("window_scheme", "{}")) != window_scheme():
                report.rebuilt = "the windows of long takes changed"
                old, loaded = IndexTable(), False
        except IndexVersionError as exc:
            # Written by another version of MocapSearch (another layout): made anew.
            report.rebuilt = f"index format version {exc.version} -> {exc.supported}"
            old = IndexTable()
        except IndexFileError as exc:
            if seed is not None:
                # The read-only folder's own index is of no use: made anew (in the cache).
                old, loaded = IndexTable(), False
                report.rebuilt = f"the library's own index cannot be used ({exc.reason})"
            elif os.path.isdir(index_path):
                raise IndexFileError(index_path, "a folder, not an index file: give --cache a file "
                                     "path (e.g. index.h5 in that folder)") from None
            elif not _looks_like_our_index(index_path):
                if not (_our_mark(index_path) is None and _is_hdf5(index_path)):
                    raise IndexFileError(index_path, "this file is not a MocapSearch index; "
                                         "it is left alone: choose another --cache path") from None
                # HDF5 cut short or damaged: a MocapSearch index, or another program's file.
                # Either way kept, under another name, and the index made anew.
                aside = _set_aside(index_path)
                report.rebuilt = (f"the old index is damaged or truncated; as it may be another program's "
                                  f"file, it is kept as {os.path.basename(aside)}")
                old = IndexTable()
            else:
                reason = exc.reason
                report.rebuilt = (reason.replace("the index file", "the old index", 1)
                                  if reason.startswith("the index file") else f"the old index is damaged ({reason})")
                old = IndexTable()

    if another is not None:
        _refuse_another_librarys(index_path, *another, root)
    report_progress(Progress("scan", 0, 0))
    entries, report.scan_errors = scan_library(root)
    old_pos = {p: i for i, p in enumerate(old["path"])}
    keep_rows: list[int] = []
    todo: list[ScanEntry] = []
    todo_hash: list[bytes | None] = []
    for e in entries:
        i = old_pos.get(e.relpath)
        # A file whose bytes could not be read (no hash: permissions, I/O) is tried again.
        if (i is not None and int(old["size"][i]) == e.size and int(old["mtime_ns"][i]) == e.mtime_ns
                and old["hash"][i]):
            keep_rows.append(i)
        else:
            todo.append(e)
            todo_hash.append(bytes(old["hash"][i]) if i is not None and old["hash"][i] else None)
    report.removed = len(set(old_pos) - {e.relpath for e in entries})
    report.reused = len(keep_rows)
    total = len(todo)

    new_rows: list[dict] = []
    same: list[str] = []
    entry_of = {e.relpath: e for e in todo}
    last_checkpoint = time.monotonic()

    def assemble(final: bool = False) -> IndexTable:
        # Unchanged content under a new mtime keeps its row with the new mtime.
        if final:
            new_rows.sort(key=lambda r: r["path"])  # (then a fresh index needs no sorting copy)
        table = IndexTable.merged(old, keep_rows + [old_pos[rel] for rel in same],
                                  IndexTable.from_rows(new_rows, consume=final))
        where = {p: i for i, p in enumerate(table["path"])} if same else {}
        for rel in same:
            e = entry_of[rel]
            table.columns["mtime_ns"][where[rel]] = e.mtime_ns
            table.columns["size"][where[rel]] = e.size
            table.columns["label"][where[rel]] = ""  # (read again below: its sidecar may have changed)
        # Labels: a sidecar's, else the file name's (the same rule ``evaluate`` uses).
        labels = ContentLabels(root)
        table.columns["label"] = np.array(
            [lab or labels.label(os.path.join(root, p)) or label_from_name(p)
             for p, lab in zip(table["path"], table["label"])], dtype=object)
        return table

    def handle(result):
        kind, value = result
        if kind == "same":
            same.append(value)
            rel = value
        else:
            new_rows.append(value)
            rel = value["path"]
        report.indexed += 1
        err = value["error"] if kind == "row" else ""
        report_progress(Progress("index", report.indexed, total, rel, err))

    unwritable = None  # why the index could not be written (with unwritable_ok), once it could not

    def save(table) -> None:
        """Write ``table``; with ``unwritable_ok`` a failure is remembered (no later write is
        tried) instead of raised."""
        nonlocal unwritable
        if unwritable is not None:
            return
        try:
            write_index(index_path, table, options, root)
        except IndexFileError as exc:
            if not unwritable_ok:
                raise
            unwritable = exc.reason.split(": ", 1)[-1]  # (after "cannot write the index: ")

    def maybe_checkpoint():
        nonlocal last_checkpoint
        if checkpoint_seconds is not None and time.monotonic() - last_checkpoint > checkpoint_seconds:
            save(assemble())
            last_checkpoint = time.monotonic()

    jobs = jobs or os.cpu_count() or 1
    try:
        if jobs <= 1 or total < 8 or sum(e.size for e in todo) < _pool_min_bytes():
            for pos in range(0, total, _SERIAL_BATCH):
                if should_cancel():
                    report.cancelled = True
                    break
                batch = todo[pos:pos + _SERIAL_BATCH]
                done = _index_batch(root, batch, options, todo_hash[pos:pos + _SERIAL_BATCH],
                                    emit=handle, should_cancel=should_cancel)
                maybe_checkpoint()
                if done < len(batch):  # the cancel was seen within the batch
                    report.cancelled = True
                    break
        else:
            if not _index_in_pool(root, todo, todo_hash, options, jobs, handle, should_cancel,
                                  maybe_checkpoint, report):
                # The pool could not start (e.g. a script without a main guard under
                # forkserver): do the work here instead of failing.
                done_paths = {r["path"] for r in new_rows} | set(same)
                for e, h in zip(todo, todo_hash):
                    if e.relpath in done_paths:
                        continue
                    if should_cancel():
                        report.cancelled = True
                        break
                    handle(index_file(root, e, options, h))
                    maybe_checkpoint()
    except (KeyboardInterrupt, MocapSearchError):
        # Keep the work done so far; the next run continues from it.
        report_progress(Progress("write", report.indexed, total))
        save(assemble())
        raise

    unchanged = loaded and not total and not report.removed and not report.cancelled
    if unchanged:
        # Kept rows keep their labels; one without a label would get a sidecar's or its name's.
        unlabelled = [p for p, lab in zip(old["path"], old["label"]) if not lab]
        if unlabelled:
            labels = ContentLabels(root)
            unchanged = not any(labels.label(os.path.join(root, p)) or label_from_name(p) for p in unlabelled)
    # (An index that is up to date is taken as read: copying its rows costs more than reading it.)
    table = old.sorted() if unchanged else assemble(final=True)
    _close_disk_columns(old)  # (the rows kept are read; the file may be written in place below)
    if unchanged and seed is not None:
        # A read-only library's own index, up to date: used where it is.
        report.index_path = index_path = seed
        report.note = f"the library folder {root} is read-only; its index is used as it is"
    elif unchanged and (old_root is None or not _same_folder(old_root, root)):
        _set_stored_root(index_path, root)  # (an index from before, or of the library moved here)
    # An index that is up to date is not written again (it may be on read-only media); nor is
    # a first one of a folder holding nothing to index (it would leave .mocapsearch/ in it).
    if not unchanged and (len(table) or os.path.exists(index_path)):
        report_progress(Progress("write", report.indexed, total))
        save(table)
        if unwritable is not None:
            report.table = table
            files = "file is" if report.indexed == 1 else "files are"
            report.note = (f"{report.note}; " if report.note else "") + (
                f"the index {index_path} cannot be updated ({unwritable}): the {report.indexed} new or "
                f"changed {files} indexed for this run only, and will be read again next time")
    report.clips = len(table)
    report.frames = int(table["frames"].sum())
    report.failures = [(p, e) for p, e in zip(table["path"], table["error"]) if e]
    report.seconds = time.perf_counter() - t0
    report_progress(Progress("done", report.indexed, total))
    return report
