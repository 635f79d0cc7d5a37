"""The enhanced similarity: the same action in any style, with the paper's two controls.

The paper's method (METHOD.md) compares *where* effectors go and how far the pelvis
wanders. It finds takes of one style well and ranks the same action in another style
far down. This method compares a clip's **motion descriptor** (:mod:`.motion`: speeds,
oscillation, coupling of the limbs, turning and sidestepping, besides the positions)
together with the paper's **occupancy** ``AP`` at level ``L``, in a metric *learned* on
labelled clips so that takes of one action lie close whatever their style:

* every input is standardised (the training mean and standard deviation);
* a **discriminant part**: Fisher's linear discriminant (LDA), fitted per level ``L``
  on ``[descriptor, AP at level L]``: the directions that separate actions relative to
  how much one action varies across takes and styles;
* a **Mahalanobis part** on the descriptor alone, ``alpha · Σ_w^{-1/2}`` (the within-action
  covariance): it keeps every direction of the descriptor, weighed by how stable it is
  within an action, so that actions the training set never showed still separate.

**The controls.** Each part projects the local inputs (effector statistics and AP) and the
global ones (pelvis and heading) separately, ``y = y_local + y_global``. For a query ``A``
and a clip ``B``, with ``Δ = y(A) − y(B)``::

    d(t, L) = ‖2t · Δ_local + 2(1 − t) · Δ_global‖²   (Mahalanobis part + LDA part of level L)
    Sim(t, L) = 1 / (1 + d(t, L) / τ_L)

so ``t`` weighs local against global (t = 0.5 is the fitted metric as learned, t = 1 uses
the effectors only, t = 0 the whole-body path only) and ``L`` sets the spatial resolution
of the occupancy part. ``Sim(A, A) = 1``, ``0 < Sim ≤ 1``. ``τ_L`` is the median distance
of two takes of one action among the training clips: Sim reads 0.5 for a typical other take
of the query's action, alike at every level. A query keeps, per clip and per
part, ``‖Δ_local‖²``, ``‖Δ_global‖²`` and ``Δ_local·Δ_global`` (8 parts × 3 numbers):
any t or L re-ranks from those, O(N), with no feature recomputed.

**Mirror.** The training set is augmented by the mirror image of every clip (as a class of
its own), so every fitted statistic is mirror-invariant and ``Sim(A', B') = Sim(A, B)``;
a mirror query takes the better of the query and its mirror image, as in the paper's method.

The fitted parameters ship in ``resources/enhanced-params.npz`` (written by
``tools/fit_enhanced.py``); :func:`fit_params` is also what ``mocapsearch evaluate
--method enhanced`` runs per fold of the leave-one-style-out protocol.
"""

from __future__ import annotations

import functools
import json
import math
import os
import zipfile
from dataclasses import dataclass, field

import numpy as np

from .errors import MocapSearchError
from .features import HEAD_MIRROR_REGIONS, LEVEL_START, MIRROR_EFFECTORS, N_LEVELS
from .motion import DESCRIPTOR_DIM, LOCAL_DIM, mirror_descriptor
from .similarity import Best, RankedScores, block_reader, combine_windows, window_groups

__all__ = [
    "EnhancedParams", "EnhancedScores", "Embedding", "fit_params", "choose_params", "load_params",
    "default_params", "embed", "score_embedding", "PARAMS_RESOURCE",
]

PARAMS_RESOURCE = "enhanced-params.npz"
_N_PARTS = 1 + N_LEVELS  # the Mahalanobis part, then the LDA part of each level


def _level_ap(ap: np.ndarray, level: int) -> np.ndarray:
    """AP of one level, (N, 5 · 2^level)."""
    a = np.asarray(ap)[..., LEVEL_START[level]:LEVEL_START[level + 1]]
    return a.reshape(a.shape[:-2] + (-1,))


def _mirror_ap(ap: np.ndarray) -> np.ndarray:
    ap = np.asarray(ap)[..., MIRROR_EFFECTORS, :].copy()
    ap[..., 0, :] = ap[..., 0, HEAD_MIRROR_REGIONS]
    return ap


@dataclass
class EnhancedParams:
    """The fitted metric. Arrays of the inputs ``[descriptor (104), AP of level L (5·2^L)]``.

    ``white`` (104, 104) projects the standardised descriptor (the Mahalanobis part);
    ``lda[L]`` (104 + 5·2^L, k) projects ``[descriptor, AP_L]`` standardised.
    """

    mu: np.ndarray
    sd: np.ndarray
    white: np.ndarray
    ap_mu: list
    ap_sd: list
    lda: list
    tau: np.ndarray
    t: float = 0.5
    level: int = 2
    meta: dict = field(default_factory=dict)

    def save(self, path: str) -> None:
        arrays = {"mu": self.mu, "sd": self.sd, "white": self.white, "tau": self.tau}
        for L in range(N_LEVELS):
            arrays[f"ap_mu_{L}"] = self.ap_mu[L]
            arrays[f"ap_sd_{L}"] = self.ap_sd[L]
            arrays[f"lda_{L}"] = self.lda[L]
        meta = dict(self.meta, t=self.t, level=self.level, descriptor_dim=DESCRIPTOR_DIM)
        arrays = {k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()}
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, source) -> "EnhancedParams":
        try:
            with np.load(source, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                get = lambda k: np.asarray(z[k], dtype=np.float64)  # noqa: E731
                p = cls(get("mu"), get("sd"), get("white"),
                        [get(f"ap_mu_{L}") for L in range(N_LEVELS)],
                        [get(f"ap_sd_{L}") for L in range(N_LEVELS)],
                        [get(f"lda_{L}") for L in range(N_LEVELS)],
                        get("tau"), float(meta.pop("t")), int(meta.pop("level")), meta)
        except FileNotFoundError:
            raise MocapSearchError(f"{source}: no such file") from None
        except IsADirectoryError:
            raise MocapSearchError(f"{source}: a folder, not a parameter file") from None
        except OSError as exc:
            raise MocapSearchError(f"{source}: cannot read it ({exc.strerror or exc})") from None
        except (KeyError, ValueError, EOFError, zipfile.BadZipFile):
            # (numpy's own words for a file that is not .npz, e.g. "contains pickled data",
            # would mislead: nothing here loads pickles.)
            raise MocapSearchError(f"{source}: not a parameter file of the enhanced method (an .npz "
                                   "written by tools/fit_enhanced.py)") from None
        if meta.get("descriptor_dim") != DESCRIPTOR_DIM or p.mu.shape != (DESCRIPTOR_DIM,):
            raise MocapSearchError(f"{source}: fitted for another motion descriptor; run tools/fit_enhanced.py")
        return p


def load_params(path: str | None = None) -> EnhancedParams:
    """The parameters in ``path``, or those that ship with the application."""
    if path is not None:
        return EnhancedParams.load(path)
    return default_params()


def trained_on(params: "EnhancedParams", root: str, paths=()) -> str | None:
    """The name of the data ``params`` were fitted on if the library at ``root`` is (or links
    to) it, else None: its mAP there is a training figure, not a held-out one. Told by the
    folder's name, on the library's path or on the real path of its first clip."""
    name = params.meta.get("fitted_on")
    if not name:
        return None
    candidates = [os.path.abspath(root), os.path.realpath(root)]
    if len(paths):
        candidates.append(os.path.realpath(os.path.join(root, str(paths[0]))))
    return name if any(name in c.split(os.sep) for c in candidates) else None


_DEFAULT: EnhancedParams | None = None


def default_params() -> EnhancedParams:
    global _DEFAULT
    if _DEFAULT is None:
        from importlib.resources import as_file, files

        res = files("mocapsearch.resources") / PARAMS_RESOURCE
        if not res.is_file():
            raise MocapSearchError(f"the enhanced method's parameters ({PARAMS_RESOURCE}) are missing "
                                   "from this installation; reinstall, or use --method paper")
        with as_file(res) as p:
            _DEFAULT = EnhancedParams.load(str(p))
    return _DEFAULT


# -- embedding --------------------------------------------------------------------------------

@dataclass
class Embedding:
    """Projections of many clips: ``local``/``glob`` (N, P) with the parts' columns in
    ``bounds`` (part p is columns bounds[p]:bounds[p+1]; part 0 Mahalanobis, 1 + L the LDA of L).

    ``sq`` (3, 8, N), of the projection's dtype: per clip and part, ``‖y_local‖²``, ``‖y_global‖²`` and
    ``y_local·y_global`` (the projection is centred on the training mean, :func:`embed`),
    which a query's pass combines with its products (:func:`part_terms_many`); :func:`embed`
    computes them, and :func:`squared_norms` on first use for an Embedding made otherwise."""

    local: np.ndarray
    glob: np.ndarray
    bounds: np.ndarray
    sq: np.ndarray | None = None

    def take(self, rows) -> "Embedding":
        local, glob = self.local[rows], self.glob[rows]
        if local.ndim == 2:  # column-major, as embed() writes them (see part_terms_many)
            local, glob = np.asfortranarray(local), np.asfortranarray(glob)
        sq = None if self.sq is None else np.ascontiguousarray(self.sq[:, :, rows])
        return Embedding(local, glob, self.bounds, sq)


_EMBED_CHUNK = 16384


def _fused(params: EnhancedParams):
    """Projection matrices of all parts side by side (cached on ``params``): local inputs
    (89 descriptor numbers) -> (89, P), global (15) -> (15, P), and the AP of each level ->
    its own columns, with the training means of AP (the descriptor's are subtracted from it
    first). Standardisation is folded in: the scales divide the rows, and the training mean
    projects to 0, so that the projection is centred (only differences of projections
    count; centring keeps the squared norms of :func:`part_terms_many` small)."""
    f = params.__dict__.get("_fused")
    if f is None:
        mats = [params.white] + list(params.lda)
        W = np.hstack([m[:DESCRIPTOR_DIM] for m in mats]) / params.sd[:, None]
        bounds = np.concatenate([[0], np.cumsum([m.shape[1] for m in mats])])
        ap_w = [(params.lda[L][DESCRIPTOR_DIM:] / params.ap_sd[L][:, None]) for L in range(N_LEVELS)]
        f = (W[:LOCAL_DIM].astype(np.float32), W[LOCAL_DIM:].astype(np.float32),
             [w.astype(np.float32) for w in ap_w], [np.asarray(m, np.float32) for m in params.ap_mu], bounds)
        params.__dict__["_fused"] = f
    return f


def embed(params: EnhancedParams, motion: np.ndarray, ap: np.ndarray, dtype=np.float32) -> Embedding:
    """Project descriptors (N, 104) and occupancies (N, 5, 127) (or one clip's, unbatched).

    float32 in chunks of rows: a library of 100k clips projects in about a second. The
    arrays are column-major (Fortran order): a column of all clips is contiguous, which is
    what a query's pass reads (:func:`part_terms_many`), with each clip's squared norms
    (:attr:`Embedding.sq`)."""
    motion = np.asarray(motion)
    single = motion.ndim == 1
    motion = np.atleast_2d(motion)
    n = len(motion)
    if single:
        ap = np.asarray(ap)[None]
    Wl, Wg, ap_w, ap_mu, bounds = _fused(params)
    P = int(bounds[-1])
    local = np.empty((n, P), dtype=dtype, order="F")
    glob = np.empty((n, P), dtype=dtype, order="F")
    mu = params.mu.astype(np.float32)
    read_ap = block_reader(ap, _EMBED_CHUNK)  # a column left in the index file: read in blocks
    for a in range(0, n, _EMBED_CHUNK):
        b = min(n, a + _EMBED_CHUNK)
        m = motion[a:b].astype(np.float32) - mu
        lc = m[:, :LOCAL_DIM] @ Wl
        ap_ab = np.asarray(read_ap(a, b)).reshape(b - a, 5, -1)
        for L in range(N_LEVELS):
            c0, c1 = bounds[1 + L], bounds[2 + L]
            lc[:, c0:c1] += (_level_ap(ap_ab, L).astype(np.float32) - ap_mu[L]) @ ap_w[L]
        local[a:b] = lc
        glob[a:b] = m[:, LOCAL_DIM:] @ Wg
    e = Embedding(local, glob, bounds)
    squared_norms(e)
    return e.take(0) if single else e


def _squared_norms(LT: np.ndarray, GT: np.ndarray, bounds) -> np.ndarray:
    """(3, 8, m) float64: ``‖l_p‖², ‖g_p‖², l_p·g_p`` per part of projections (P, m); the parts
    of one width (the LDA parts) summed by one call each."""
    out = np.empty((3, len(bounds) - 1, LT.shape[1]))
    L, G = LT.astype(np.float64), GT.astype(np.float64)
    for p0, p1, w in _part_groups(bounds):
        r0, r1 = bounds[p0], bounds[p1]
        lp, gp = L[r0:r1].reshape(p1 - p0, w, -1), G[r0:r1].reshape(p1 - p0, w, -1)
        np.einsum("pij,pij->pj", lp, lp, out=out[0, p0:p1])
        np.einsum("pij,pij->pj", gp, gp, out=out[1, p0:p1])
        np.einsum("pij,pij->pj", lp, gp, out=out[2, p0:p1])
    return out


def squared_norms(e: Embedding) -> np.ndarray:
    """:attr:`Embedding.sq` of ``e``, computed (and kept on it) on first use."""
    if e.sq is None:
        LT, GT = np.atleast_2d(e.local).T, np.atleast_2d(e.glob).T
        sq = np.empty((3, len(e.bounds) - 1, LT.shape[1]), dtype=LT.dtype)
        for a in range(0, LT.shape[1], _EMBED_CHUNK):
            sq[:, :, a:a + _EMBED_CHUNK] = _squared_norms(LT[:, a:a + _EMBED_CHUNK], GT[:, a:a + _EMBED_CHUNK], e.bounds)
        e.sq = sq if np.ndim(e.local) == 2 else sq[:, :, 0]
    return e.sq


def mirror_inputs(motion: np.ndarray, ap: np.ndarray):
    return mirror_descriptor(np.asarray(motion)), _mirror_ap(ap)


def embed_query(params: EnhancedParams, motion: np.ndarray, ap: np.ndarray) -> tuple[Embedding, Embedding]:
    """The projections of one query and of its mirror image: one call of two rows, which
    costs about what one row does (0.06 ms). The ranking and the explanation of a query both
    take its projections from here, so that their numbers agree to the last digit."""
    motion, ap = np.asarray(motion), np.asarray(ap).reshape(5, -1)  # (635,) or (5, 127)
    mm, am = mirror_inputs(motion, ap)
    two = embed(params, np.stack([motion, mm.astype(motion.dtype, copy=False)]),
                np.stack([ap, np.asarray(am).reshape(5, -1)]))
    return two.take(0), two.take(1)


#: The most clips in a block of a query's pass, for a query alone and for one with its mirror
#: image (every block one BLAS product shape). Multiples of 16: BLAS sums a remainder of
#: columns that its kernels do not cover in another order (measured: with blocks of 7 clips, a
#: query alone's terms of one clip differ in the last bit by position). With the mirror image
#: the products run along the clips, and longer runs of each column stream faster from memory
#: (1M clips: 360 ms with 16,384, 399 with 4,096); a query alone is fastest at 4,096.
_TERM_BLOCK = 4096
_TERM_BLOCK_MIRROR = 16384


def _block_size(n: int, most: int) -> int:
    """Clips per block for ``n`` clips, at most ``most``: the blocks as equal as multiples of 16
    allow, so that padding the last one wastes little (100k clips in blocks of 16,384 would
    pad the last 1,696 to 16,384; in seven of 14,288 the padding is 16 clips). The numbers do
    not depend on the block size (tests/core/test_enhanced.py)."""
    blocks = max(1, -(-n // most))
    return max(16, -(-n // (16 * blocks)) * 16)


def part_terms(q: Embedding, lib: Embedding) -> np.ndarray:
    """(N, 8, 3): per part, ‖Δ_local‖², ‖Δ_global‖², Δ_local·Δ_global of the query against each clip."""
    return part_terms_many([q], lib)[0]


def _part_groups(bounds) -> tuple:
    """Runs of consecutive parts of one width: (first part, last part + 1, width). The LDA
    parts (19 columns each) form one run, summed by one einsum call a block."""
    return _groups_of(tuple(int(b) for b in bounds))


@functools.lru_cache(maxsize=16)
def _groups_of(bounds: tuple) -> tuple:  # (a query's fixed costs count at 3k clips)
    widths = np.diff(bounds)
    groups, p = [], 0
    while p < len(widths):
        q = p
        while q + 1 < len(widths) and widths[q + 1] == widths[p]:
            q += 1
        groups.append((p, q + 1, int(widths[p])))
        p = q + 1
    return tuple(groups)


def _columns(lib: Embedding):
    """``lib``'s projections as (P, N) arrays whose rows (a column of every clip) are
    contiguous: views of the column-major arrays :func:`embed` writes, copies otherwise."""
    LT, GT = lib.local.T, lib.glob.T
    item = lib.local.dtype.itemsize
    if LT.strides[-1] != item or GT.strides[-1] != item:
        LT, GT = np.ascontiguousarray(LT), np.ascontiguousarray(GT)
    return LT, GT


def _exact_terms(queries: list, lib: Embedding) -> list:
    """:func:`part_terms` of several queries from the differences of the projections: the
    reference :func:`part_terms_many` meets, and what it computes near-duplicates with.

    The projection is column-major (:func:`embed`): a block of clips is, per column, a
    contiguous run, so the differences and the sums over each part's columns run along
    the clips (long vectors). Every query's differences from a block are taken by one call,
    and each part group's three sums of products by one einsum call each, with no product
    array written (a few clips near a query cost a dozen numpy calls). Each term is a sum of
    products of exact per-column differences (no expansion of the squares): a clip equal to
    the query has terms of exactly 0. The terms are of the projection's dtype; the
    (N, 8, 3) arrays returned are views of (3, 8, N) ones."""
    dtype = lib.local.dtype
    LT, GT = _columns(lib)  # (P, N)
    P, n = LT.shape
    k = len(queries)
    bounds = lib.bounds
    groups = _part_groups(bounds)
    terms = np.empty((k, 3, len(bounds) - 1, n), dtype=dtype)
    QL = np.stack([np.asarray(q.local, dtype=dtype).reshape(-1) for q in queries])[:, :, None]  # (k, P, 1)
    QG = np.stack([np.asarray(q.glob, dtype=dtype).reshape(-1) for q in queries])[:, :, None]
    size = k * P * max(2, min(n, _TERM_BLOCK))  # (a block of one clip is doubled)
    dl_buf, dg_buf = np.empty(size, dtype=dtype), np.empty(size, dtype=dtype)
    for a in range(0, n, _TERM_BLOCK):
        b = min(n, a + _TERM_BLOCK)
        m = b - a
        src_l, src_g = LT[:, a:b], GT[:, a:b]
        if m == 1:
            # A block of one clip: einsum would then sum along the columns in another order;
            # two copies keep the order (and the last bit) of every other block.
            src_l, src_g, m = np.repeat(src_l, 2, axis=1), np.repeat(src_g, 2, axis=1), 2
            o = np.empty((k, 3, len(bounds) - 1, 2), dtype=dtype)
        else:
            o = terms[:, :, :, a:b]
        dl = np.subtract(src_l, QL, out=dl_buf[:k * P * m].reshape(k, P, m))
        dg = np.subtract(src_g, QG, out=dg_buf[:k * P * m].reshape(k, P, m))
        for p0, p1, w in groups:
            r0, r1 = bounds[p0], bounds[p1]
            x = dl[:, r0:r1].reshape(k, p1 - p0, w, m)
            y = dg[:, r0:r1].reshape(k, p1 - p0, w, m)
            np.einsum("kpij,kpij->kpj", x, x, out=o[:, 0, p0:p1])
            np.einsum("kpij,kpij->kpj", y, y, out=o[:, 1, p0:p1])
            np.einsum("kpij,kpij->kpj", x, y, out=o[:, 2, p0:p1])
        if b - a != m:
            terms[:, :, :, a:b] = o[..., :1]
    return [t.transpose(2, 1, 0) for t in terms]


#: A clip whose local Mahalanobis-part distance to a query is below this share of the squared
#: norms that distance is the difference of (a near-duplicate of the query's effectors: float32
#: products would leave it a relative error of 1e-4 or more) has all its terms recomputed
#: from exact differences. (The global part's norms are small, 7 against 24 on the real
#: data: its products' error stays below 1e-6 of Sim at t = 0.)
REFINE_SHARE = 1e-3


def _padded_tail(lib: Embedding, LT, GT, a: int, B: int):
    """The last block of ``lib``'s projection (clips a..N) padded with zeros to ``B`` clips
    (kept on ``lib``): every block of a query's pass is then a product of one shape, so the
    BLAS kernel, and the order it sums in, is the same for every clip."""
    key = (a, B)
    got = lib.__dict__.get("_tail")
    if got is None or got[0] != key:
        # Rows B + 16 apart, not B: a power-of-two stride maps every row's start to the same
        # cache sets (the product of a 3k library, all in this block, took 0.96 against 0.80 ms).
        pad_l = np.zeros((LT.shape[0], B + 16), LT.dtype)[:, :B]
        pad_g = np.zeros((GT.shape[0], B + 16), GT.dtype)[:, :B]
        pad_l[:, :LT.shape[1] - a], pad_g[:, :GT.shape[1] - a] = LT[:, a:], GT[:, a:]
        got = lib.__dict__["_tail"] = (key, pad_l, pad_g)
    return got[1], got[2]


def part_terms_many(queries: list, lib: Embedding) -> list:
    """:func:`part_terms` of several queries (a query and its mirror image) in one pass over
    the library's projection.

    Each term is expanded: with ``y`` a clip's projection and ``q`` the query's (both
    centred, :func:`embed`), ``‖y − q‖² = ‖y‖² − 2 q·y + ‖q‖²`` and ``(y_l − q_l)·(y_g − q_g)
    = y_l·y_g − q_g·y_l − q_l·y_g + q_l·q_g``. The clips' squared norms are kept with the
    projection (:attr:`Embedding.sq`), so a query reads the projection once, for
    the products of each part's columns with the query's two vectors (one BLAS product per
    part group and block), and adds the norms. Sim then agrees with that of the exact
    differences to 1.4e-5 on bandai-namco-2 and 6e-6 on -1 (every t and L, with the mirror
    image; 2.4e-5 on the benchmark's synthetic rows; tests/core/test_enhanced.py checks 1e-4);
    a clip so near the query that the expansion would cancel most digits
    (:data:`REFINE_SHARE`) gets its terms from the differences (:func:`_exact_terms`), in
    the block's pass while it is in the cache, so a clip equal to the query still has terms
    of exactly 0. The last block is padded to the size of the others (:func:`_padded_tail`):
    BLAS sums in an order that depends on the product's shape, and one shape for every
    block keeps it the same for every clip.

    The terms are of the projection's dtype; the (N, 8, 3) arrays returned are views of
    (3, 8, N) ones."""
    dtype = lib.local.dtype
    LT, GT = _columns(lib)  # (P, N)
    n = LT.shape[1]
    bounds = lib.bounds
    sq = squared_norms(lib)
    groups = _part_groups(bounds)
    k = len(queries)
    terms = np.empty((k, 3, len(bounds) - 1, n), dtype=dtype)
    vecs = [(np.asarray(q.local, np.float64).reshape(-1), np.asarray(q.glob, np.float64).reshape(-1)) for q in queries]
    # Per part group, the rows each block's columns are multiplied with: the local columns
    # by -2 q_l and -q_g of every query (for ‖Δ_l‖² and Δ_l·Δ_g), the global ones by -2 q_g
    # and -q_l (scaling by 2 is exact).
    # With a mirror image (2k >= 4 products a column) BLAS is fastest with the clips as its
    # long dimension, (clips, columns) @ (columns, 2k): 396 against 478 ms at 1M clips;
    # for a query alone, (2, columns) @ (columns, clips) is (278 against 296 ms). Both give
    # the same numbers to the bit on this project's machine; the block-position test holds
    # for either.
    clips_long = k > 1
    mats = []
    for p0, p1, w in groups:
        r0, r1 = bounds[p0], bounds[p1]
        QL = np.empty((p1 - p0, w, k, 2), dtype=dtype)
        QG = np.empty((p1 - p0, w, k, 2), dtype=dtype)
        for i, (ql, qg) in enumerate(vecs):
            ql, qg = ql[r0:r1].reshape(p1 - p0, w), qg[r0:r1].reshape(p1 - p0, w)
            QL[:, :, i, 0], QL[:, :, i, 1] = -2.0 * ql, -qg
            QG[:, :, i, 0], QG[:, :, i, 1] = -2.0 * qg, -ql
        QL, QG = QL.reshape(p1 - p0, w, 2 * k), QG.reshape(p1 - p0, w, 2 * k)
        if not clips_long:
            QL, QG = np.ascontiguousarray(QL.transpose(0, 2, 1)), np.ascontiguousarray(QG.transpose(0, 2, 1))
        mats.append((QL, QG))
    # The queries' own squared norms (one number per query, term and part).
    q_sq = np.array([np.reshape(squared_norms(q), (3, -1)) for q in queries], dtype=dtype)
    # Blocks of about equal size (a 3k library is one block of 3008 clips, not 4096).
    B = _block_size(n, _TERM_BLOCK_MIRROR if clips_long else _TERM_BLOCK)
    size = max(p1 - p0 for p0, p1, _ in groups) * k * 2 * B
    xl_buf, xg_buf = np.empty(size, dtype=dtype), np.empty(size, dtype=dtype)
    for a in range(0, n, B):
        b = min(n, a + B)
        src_l, src_g = LT[:, a:b], GT[:, a:b]
        if b - a < B:
            src_l, src_g = _padded_tail(lib, LT, GT, a, B)
        for (p0, p1, w), (QL, QG) in zip(groups, mats):
            r0, r1 = bounds[p0], bounds[p1]
            YL, YG = src_l[r0:r1].reshape(p1 - p0, w, B), src_g[r0:r1].reshape(p1 - p0, w, B)
            if clips_long:
                shape = (p1 - p0, B, 2 * k)
                XL = np.matmul(YL.transpose(0, 2, 1), QL, out=xl_buf[:math.prod(shape)].reshape(shape))
                XG = np.matmul(YG.transpose(0, 2, 1), QG, out=xg_buf[:math.prod(shape)].reshape(shape))
                XL = XL[:, :b - a].reshape(p1 - p0, b - a, k, 2).transpose(2, 3, 0, 1)
                XG = XG[:, :b - a].reshape(p1 - p0, b - a, k, 2).transpose(2, 3, 0, 1)
            else:
                shape = (p1 - p0, 2 * k, B)
                XL = np.matmul(QL, YL, out=xl_buf[:math.prod(shape)].reshape(shape))
                XG = np.matmul(QG, YG, out=xg_buf[:math.prod(shape)].reshape(shape))
                XL = XL.reshape(p1 - p0, k, 2, B)[..., :b - a].transpose(1, 2, 0, 3)
                XG = XG.reshape(p1 - p0, k, 2, B)[..., :b - a].transpose(1, 2, 0, 3)
            o = terms[:, :, p0:p1, a:b]     # (k, 3, parts, clips), XL and XG (k, 2, parts, clips)
            s_ = sq[:, p0:p1, a:b]
            np.add(XL[:, 0], s_[0], out=o[:, 0])
            np.add(XG[:, 0], s_[1], out=o[:, 1])
            np.add(XL[:, 1], XG[:, 1], out=o[:, 2])
            o[:, 2] += s_[2]
        o = terms[:, :, :, a:b]
        o += q_sq[..., None]
        # ‖Δ_l‖² and ‖Δ_g‖² are not negative; the expanded products can leave them a rounding
        # below 0, which would put a local- or global-only Sim above 1.
        np.maximum(o[:, :2], 0.0, out=o[:, :2])
        # Near clips of the block, while it is in the cache: their terms from the differences.
        near = np.zeros(b - a, dtype=bool)
        for i in range(k):
            near |= o[i, 0, 0] < REFINE_SHARE * (sq[0, 0, a:b] + q_sq[i, 0, 0])
        rows = np.flatnonzero(near)
        if rows.size:
            sub = Embedding(np.asfortranarray(src_l[:, rows].T), np.asfortranarray(src_g[:, rows].T), bounds)
            for i, exact in enumerate(_exact_terms(queries, sub)):
                o[i][:, :, rows] = exact.transpose(2, 1, 0)
    return [out.transpose(2, 1, 0) for out in terms]


def distance(terms: np.ndarray, t, level: int) -> np.ndarray:
    """``d(t, L)`` from :func:`part_terms` (..., 8, 3), with the re-rank's arithmetic
    (:func:`_level_terms`, :func:`_distance_of`): an explanation's numbers are the ranking's
    to the last digit."""
    terms = np.asarray(terms)
    one = terms.ndim == 2
    d = _distance_of(_level_terms(terms[None] if one else terms, level), _weights(t))
    np.maximum(d, 0.0, out=d)
    return d[0] if one else d


def _weights(t) -> np.ndarray:
    """``d = a · w``: the weights of ‖Δ_local‖², ‖Δ_global‖², Δ_local·Δ_global at ``t``."""
    return np.array([4 * t * t, 4 * (1 - t) ** 2, 8 * t * (1 - t)])


def similarity(terms: np.ndarray, tau: np.ndarray, t, level: int) -> np.ndarray:
    return 1.0 / (1.0 + distance(terms, t, level) / tau[level])


# -- scores of one query ----------------------------------------------------------------------

@dataclass
class EnhancedWindowScores:
    """The terms of the window rows a query is compared with (``parent`` ascending, ``index``
    their rows in the library's windows); see :class:`~.similarity.WindowScores`."""

    terms: np.ndarray
    terms_mirror: np.ndarray | None
    parent: np.ndarray
    index: np.ndarray

    def __post_init__(self):
        self._starts, self._counts = window_groups(self.parent)


def _level_terms(terms, level: int):
    """The three terms of d(t, L) at level L, (3, ...) float64 from terms (..., 8, 3): the
    Mahalanobis part's plus level L's."""
    if terms is None:
        return None
    # Rows of one term contiguous, whatever the terms' dtype and layout (part_terms_many
    # gives float32 views of (3, 8, N) arrays, whose rows are then read in order): a
    # re-rank's passes run along the clips.
    terms = np.asarray(terms)
    T = terms.transpose((terms.ndim - 1,) + tuple(range(terms.ndim - 1)))  # (3, ..., 8)
    out = np.empty(T.shape[:-1])
    np.add(T[..., 0], T[..., 1 + level], out=out, dtype=np.float64)
    return out


def _distance_of(a, w) -> np.ndarray:
    """``d = a · w`` of summed terms (3, N): a new array."""
    d = np.multiply(a[0], w[0])
    tmp = np.multiply(a[1], w[1])
    d += tmp
    np.multiply(a[2], w[2], out=tmp)
    d += tmp
    return d


def _sim_of(x, scale: float, tau_l: float) -> np.ndarray:
    """``1 / (1 + scale · x / τ)``, x >= 0, in a new array; ``scale`` a power of two (1 or 4),
    so that ``x / (τ / scale)`` is ``(scale · x) / τ`` to the last bit with one pass fewer."""
    out = np.divide(x, tau_l / scale)
    out += 1.0
    return np.reciprocal(out, out=out)


def _rows_at(summed, tau, t, level, mirror):
    """(Sim, parts) of rows at (t, L), from ``summed``: ``(_level_terms(terms, L),
    _level_terms(terms_mirror, L))`` (a drag of t at one L then reads (3, N) numbers, not
    the (N, 8, 3) terms). ``parts(rows)`` gives the local-only Sim, the global-only Sim and
    whether the mirror image won, at ``rows`` (None: all): a ranking needs only Sim, and the
    results list those of its top rows (:class:`~.similarity.Best`), from the two distances,
    which ``parts`` keeps. Every pass runs along the clips."""
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"t must lie in [0, 1], not {t}")
    level = int(level)
    w = _weights(t)
    a, am = summed
    d = _distance_of(a, w)
    dm = None
    if mirror:
        if am is None:
            raise ValueError("these scores were computed without the mirror image")
        dm = _distance_of(am, w)
        s = np.minimum(d, dm)  # the smaller distance is the greater Sim
    else:
        s = d
    tau_l = float(tau[level])
    np.maximum(s, 0.0, out=s)

    def parts(rows):
        sel = slice(None) if rows is None else rows
        local, glob = a[0][sel], a[1][sel]
        if dm is None:
            won = np.zeros(len(local), dtype=bool)
        else:
            won = dm[sel] < d[sel]
            local, glob = np.where(won, am[0][sel], local), np.where(won, am[1][sel], glob)
        return _sim_of(local, 4.0, tau_l), _sim_of(glob, 4.0, tau_l), won

    return _sim_of(s, 1.0, tau_l), parts


@dataclass
class EnhancedScores(RankedScores):
    """What a query leaves per clip (and window; see the module docstring); ranks at any t and L.

    Same interface as :class:`~.similarity.QueryScores`: ``best``/``scores`` give Sim, the
    local-only (t = 1) and the global-only (t = 0) Sim per clip, ``rank`` the ranked clips.
    """

    terms: np.ndarray           # (N, 8, 3)
    terms_mirror: np.ndarray | None
    tau: np.ndarray
    tiebreak: np.ndarray
    valid: np.ndarray
    windows: EnhancedWindowScores | None = None
    method: str = "enhanced"

    def _summed(self, terms, terms_mirror, level: int):
        """:func:`_level_terms` of the clips' (or windows') terms at ``level``, kept for the
        last two levels asked for (a drag of t re-ranks from them)."""
        cache = self.__dict__.setdefault("_summed_cache", {})
        key = (id(terms), int(level))
        got = cache.get(key)
        if got is None:
            if len(cache) >= 4:  # two levels of clips and windows
                cache.pop(next(iter(cache)))
            got = cache[key] = (_level_terms(terms, int(level)), _level_terms(terms_mirror, int(level)))
        return got

    def best(self, t: float = 0.5, level: int = 2, mirror: bool = False) -> Best:
        s, parts = _rows_at(self._summed(self.terms, self.terms_mirror, level), self.tau, t, level, mirror)
        w = self.windows
        if w is None or not len(w.parent):
            return Best.lazy(s, parts)
        ws, wparts = _rows_at(self._summed(w.terms, w.terms_mirror, level), self.tau, t, level, mirror)
        return combine_windows(s, *parts(None), w.parent, w.index, w._starts, w._counts, ws, *wparts(None))


def score_embedding(q: Embedding, q_mirror: Embedding | None, lib: Embedding, tau, tiebreak, valid,
                    windows=None) -> EnhancedScores:
    """``windows``: (Embedding of the window rows, parent, index) to compare with, or None."""
    qs = [q] if q_mirror is None else [q, q_mirror]
    terms, terms_m = (part_terms_many(qs, lib) + [None])[:2]
    ws = None
    if windows is not None:
        w_e, parent, index = windows
        wt, wt_m = (part_terms_many(qs, w_e) + [None])[:2]
        ws = EnhancedWindowScores(wt, wt_m, np.asarray(parent, dtype=np.int64), np.asarray(index, dtype=np.int64))
    return EnhancedScores(terms, terms_m, np.asarray(tau), np.asarray(tiebreak), np.asarray(valid, bool), ws)


# -- fitting ----------------------------------------------------------------------------------

def _lda(Z: np.ndarray, y: np.ndarray, reg: float, k: int | None = None,
         want_inv_sqrt: bool = False):
    """Fisher's discriminant directions (D, k) of standardised inputs ``Z`` (n, D) with
    labels ``y``; with ``want_inv_sqrt`` also the inverse square root (D, D) of the
    regularised within-class covariance (the Mahalanobis part)."""
    classes, inv = np.unique(y, return_inverse=True)
    n, D = Z.shape
    counts = np.bincount(inv, minlength=len(classes)).astype(float)
    means = np.zeros((len(classes), D))
    np.add.at(means, inv, Z)
    means /= counts[:, None]
    within = Z - means[inv]
    Sw = within.T @ within / n
    Sw = (1 - reg) * Sw + reg * np.eye(D) * (np.trace(Sw) / D)
    w, V = np.linalg.eigh(Sw)
    w = np.maximum(w, 1e-12 * w.max())
    inv_sqrt = (V / np.sqrt(w)) @ V.T
    # The between-class scatter has rank < number of classes: its whitened eigenvectors are
    # the right singular vectors of the whitened, weighted class means (an SVD of C x D).
    B = (means - Z.mean(axis=0)) * np.sqrt(counts / n)[:, None]
    _, sv, Vt = np.linalg.svd(B @ inv_sqrt, full_matrices=False)
    k = min(k or len(classes) - 1, len(sv))
    W = inv_sqrt @ Vt[:k].T
    return (W, inv_sqrt) if want_inv_sqrt else W


def _augment(motion, ap, labels):
    mm, am = mirror_inputs(motion, ap)
    labels = np.asarray(labels, dtype=object)
    return (np.concatenate([motion, mm]), np.concatenate([ap, am]),
            np.concatenate([labels, np.array([f"{lab} (mirror image)" for lab in labels], dtype=object)]))


def fit_params(motion: np.ndarray, ap: np.ndarray, labels, reg: float = 0.1, alpha: float = 1.0,
               t: float = 0.5, level: int = 2, meta: dict | None = None, lda: bool = True) -> EnhancedParams:
    """Fit the metric on labelled clips (descriptors (N, 104), AP (N, 5, 127), labels (N,)).
    ``lda=False`` leaves the discriminant part out (for the ablation study)."""
    base = _fit_metric(motion, ap, labels, reg, lda)
    return with_alpha(base, motion, ap, alpha, t, level, meta, labels)


def _fit_metric(motion, ap, labels, reg, use_lda: bool = True) -> EnhancedParams:
    """The metric with the Mahalanobis part unscaled (alpha = 1) and no τ yet."""
    motion = np.asarray(motion, dtype=np.float64)
    ap = np.asarray(ap, dtype=np.float64)
    if len(set(labels)) < 2:
        raise MocapSearchError("fitting the enhanced method needs clips of at least two labels")
    X, A, y = _augment(motion, ap, labels)
    mu = X.mean(axis=0)
    sd = X.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    Z = (X - mu) / sd
    k = len(np.unique(y)) - 1
    white = _lda(Z, y, reg, want_inv_sqrt=True)[1] * np.sqrt(k / DESCRIPTOR_DIM)
    ap_mu, ap_sd, lda = [], [], []
    for L in range(N_LEVELS):
        a = _level_ap(A, L)
        am, asd = a.mean(axis=0), a.std(axis=0)
        asd = np.where(asd > 1e-6, asd, 1.0)
        W = _lda(np.hstack([Z, (a - am) / asd]), y, reg, k)
        lda.append(W if use_lda else np.zeros_like(W))
        ap_mu.append(am)
        ap_sd.append(asd)
    return EnhancedParams(mu, sd, white, ap_mu, ap_sd, lda, np.ones(N_LEVELS),
                          meta=dict(reg=reg, clips=len(motion), labels=sorted(set(map(str, labels)))))


def with_alpha(base: EnhancedParams, motion, ap, alpha: float, t: float = 0.5, level: int = 2,
               meta: dict | None = None, labels=None) -> EnhancedParams:
    """``base`` with its Mahalanobis part scaled by ``alpha`` and τ measured on the training
    clips ``motion``, ``ap``: per level, the median distance at t = 0.5 of pairs of takes of
    one action (of any two clips without ``labels``). So Sim reads 0.5 for a typical other
    take of the query's action, near 1 for a near-duplicate and near 0 for another action.
    τ only scales the numbers: no ranking depends on it."""
    p = EnhancedParams(base.mu, base.sd, base.white * alpha, base.ap_mu, base.ap_sd, base.lda,
                       np.ones(N_LEVELS), t, level, dict(base.meta, alpha=alpha, **(meta or {})))
    e = embed(p, motion, ap, dtype=np.float64)
    n = len(e.local)
    if labels is not None:
        lab = np.asarray(labels, dtype=object)
        i, j = np.nonzero((lab[:, None] == lab[None]) & ~np.eye(n, dtype=bool))
        if i.size > 20000:
            keep = np.random.default_rng(0).choice(i.size, 20000, replace=False)
            i, j = i[keep], j[keep]
    else:
        rng = np.random.default_rng(0)
        i = rng.integers(0, n, size=min(5000, n * n))
        j = rng.integers(0, n, size=i.size)
        i, j = i[i != j], j[i != j]
    if not i.size:
        return p
    dl = e.local[i] - e.local[j]
    dg = e.glob[i] - e.glob[j]
    terms = np.stack([np.add.reduceat(x, e.bounds[:-1], axis=1)
                      for x in (dl * dl, dg * dg, dl * dg)], axis=-1)
    p.tau = np.array([max(float(np.median(distance(terms, 0.5, L))), 1e-9) for L in range(N_LEVELS)])
    return p


def _fold_scores(params, motion, ap, queries, gallery=None):
    """Per-part terms (Q, N, 8, 3) of clips ``queries`` against all clips."""
    e = embed(params, motion, ap, dtype=np.float64)
    return np.stack([part_terms(e.take(q), e) for q in queries]), e


T_GRID = tuple(np.round(np.linspace(0, 1, 11), 2))


def choose_params(motion, ap, labels, groups, regs=(0.03, 0.1, 0.3), alphas=(0.5, 1.0, 2.0),
                  progress=None, lda: bool = True) -> tuple[EnhancedParams, dict]:
    """Choose ``reg``, ``alpha``, default ``t`` and ``L`` by leave-one-group-out over ``groups``
    (the styles), then fit on all clips. Returns the parameters and the search's table.

    Every choice uses only the clips given: in the leave-one-style-out evaluation the
    scored style is not among them.
    """
    labels = np.asarray(labels, dtype=object)
    groups = np.asarray(groups, dtype=object)
    names = sorted(set(groups))
    if len(names) < 2:
        raise MocapSearchError("choosing the enhanced method's parameters needs clips of two styles or more")
    from .tuning import _label_codes, average_precisions  # the §6 ranking, shared with the tuning view

    codes = _label_codes(labels)
    everyone = np.ones(len(labels), dtype=bool)
    table = {(reg, alpha): np.zeros((len(T_GRID), N_LEVELS)) for reg in regs for alpha in alphas}
    for g in names:
        tr = groups != g
        q = np.flatnonzero(~tr)
        for reg in regs:
            base = _fit_metric(motion[tr], ap[tr], labels[tr], reg, lda)
            for alpha in alphas:
                p = with_alpha(base, motion[tr], ap[tr], alpha, labels=labels[tr])
                terms, _ = _fold_scores(p, motion, ap, q)
                grid = table[(reg, alpha)]
                for a, t in enumerate(T_GRID):
                    for L in range(N_LEVELS):
                        s = similarity(terms, p.tau, t, L)
                        grid[a, L] += np.nanmean(average_precisions(s, q, codes, everyone)) / len(names)
            if progress:
                progress()
    (reg, alpha), grid = max(table.items(), key=lambda kv: kv[1].max())
    a, L = np.unravel_index(int(np.argmax(grid)), grid.shape)
    params = fit_params(motion, ap, labels, reg, alpha, float(T_GRID[a]), int(L), lda=lda,
                        meta={"chosen_by": f"leave-one-style-out over {len(names)} styles "
                                           f"({', '.join(map(str, names))}): mAP {grid.max():.3f}"})
    return params, table
