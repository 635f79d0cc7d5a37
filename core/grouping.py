"""Near-duplicate groups among the shown results, so fifty near-identical walks take one row.

The Sim of every pair of *shown* results (METHOD.md §5, at the session's t and L, mirror off)
comes from their own feature arrays: the top of a ranking against itself, never a result
against the whole library. Groups are formed greedily in rank order: a result joins the
group of the first earlier leader whose Sim to it reaches the threshold, else it leads a
group of its own; the leader is thus the best-ranked member.

The mirror image plays no part: a left-hand wave is no near-duplicate of a right-hand one,
however well both match a mirror query (the ⇋ mark tells that relation).

Pair scores do not depend on t, L or the query, so :class:`ResultPairs` keeps them across
re-ranks: a slider move scores only the clips that entered the list.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .features import N_LEVELS
from .library import ResultRow
from .similarity import csim, level_sums, sim

__all__ = ["DEFAULT_GROUP_THRESHOLD", "GROUP_THRESHOLDS", "default_group_threshold", "MAX_GROUPED", "ResultGroup", "ResultPairs", "assign_leaders",
           "group_results"]

#: The threshold the window offers first. On bandai-namco-2 (t = 0.5, L = 4), two takes of one
#: action in one style have Sim 0.74 (median) and 0.87 (95th percentile), at most 0.91; so 0.9
#: folds only results about as alike as a clip's best retake, while 0.8 folds ordinary retakes.
DEFAULT_GROUP_THRESHOLD = 0.9
#: Per method: the two methods' Sim scales differ. On bandai-namco-2 two takes of one action and
#: style score 0.74 on average (at most 0.91) by the paper's method, 0.57 (95 % below 0.81) by
#: the enhanced one, whose other actions score about 0.02.
GROUP_THRESHOLDS = {"paper": 0.9, "enhanced": 0.8}


def default_group_threshold(method: str) -> float:
    return GROUP_THRESHOLDS.get(method, DEFAULT_GROUP_THRESHOLD)
#: Results considered for grouping (the pair scores are O(n²)); later ones stay single rows.
MAX_GROUPED = 500


@dataclass
class ResultGroup:
    """A leader (the best-ranked member) and the results folded under it, in rank order.

    Attributes
    ----------
    leader : ResultRow
    members : list of ResultRow, the others (empty for a result that resembles no earlier one).
    member_sims : (len(members),) ndarray, Sim of each member to the leader.
    """

    leader: ResultRow
    members: list[ResultRow] = field(default_factory=list)
    member_sims: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def rows(self) -> list[ResultRow]:
        """Every result of the group, leader first."""
        return [self.leader, *self.members]

    def __len__(self) -> int:
        return 1 + len(self.members)


class ResultPairs:
    """Level sums and CSim between library clips, for the few clips a results list shows.

    Kept between calls: asking for a set that overlaps the last one scores only the clips not
    seen before (against all kept ones). At most ``keep`` clips are kept; past that, it starts
    again from the set asked for.
    """

    def __init__(self, lib, method: str = "paper", keep: int = 2 * MAX_GROUPED):
        self.lib = lib
        self.keep = keep
        self.method = method
        self._clear()

    def _clear(self) -> None:
        self._rows = np.zeros(0, dtype=np.int64)
        self._where: dict[int, int] = {}
        self._ls = np.zeros((0, 0, N_LEVELS), dtype=np.float32)
        self._cs = np.zeros((0, 0), dtype=np.float32)
        self._terms = np.zeros((0, 0, 1 + N_LEVELS, 3), dtype=np.float64)  # the enhanced method's

    def __len__(self) -> int:
        return int(self._rows.size)

    def _add(self, new: np.ndarray) -> None:
        if self.method == "enhanced":
            return self._add_enhanced(new)
        t = self.lib.table
        ap, sd, gsd = t["ap"], t["sd"], t["gsd"]
        old = self._rows.size
        rows = np.concatenate([self._rows, new])
        m = rows.size
        ls = np.zeros((m, m, N_LEVELS), dtype=np.float32)
        cs = np.zeros((m, m), dtype=np.float32)
        ls[:old, :old], cs[:old, :old] = self._ls, self._cs
        sub_ap, sub_sd, sub_gsd = ap[rows], sd[rows], gsd[rows]
        for p in range(old, m):
            # Sim is symmetric (W, the ratios and S are), so one row fills a row and a column.
            ls[p] = ls[:, p] = level_sums(sub_ap[p], sub_sd[p], sub_ap, sub_sd)
            cs[p] = cs[:, p] = csim(sub_gsd[p], sub_gsd)
        self._rows, self._ls, self._cs = rows, ls, cs
        self._where = {int(r): k for k, r in enumerate(rows)}

    def _add_enhanced(self, new: np.ndarray) -> None:
        from .enhanced import part_terms

        old = self._rows.size
        rows = np.concatenate([self._rows, new])
        m = rows.size
        terms = np.zeros((m, m, 1 + N_LEVELS, 3))
        terms[:old, :old] = self._terms
        sub = self.lib.embedding().take(rows)
        for p in range(old, m):
            # d(t, L) is symmetric (‖Δ‖² and the cross term are), so one row fills a column too.
            terms[p] = terms[:, p] = part_terms(sub.take(p), sub)
        self._rows, self._terms = rows, terms
        self._where = {int(r): k for k, r in enumerate(rows)}

    def _positions(self, rows) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        new = np.array([r for r in dict.fromkeys(rows.tolist()) if r not in self._where], dtype=np.int64)
        if new.size:
            if self._rows.size + new.size > max(self.keep, rows.size):
                self._clear()  # forget: start from what is asked for
                new = np.array(list(dict.fromkeys(rows.tolist())), dtype=np.int64)
            self._add(new)
        return np.array([self._where[int(r)] for r in rows], dtype=np.int64)

    def components(self, rows) -> tuple[np.ndarray, np.ndarray]:
        """Level sums (K, K, 7) and CSim (K, K) among library clips ``rows`` (K,) (paper's method)."""
        pos = self._positions(rows)
        return self._ls[np.ix_(pos, pos)].astype(np.float64), self._cs[np.ix_(pos, pos)].astype(np.float64)

    def sim(self, rows, t: float, level: int) -> np.ndarray:
        """Sim(t, L) among library clips ``rows`` (K,): (K, K), 1 on the diagonal."""
        if self.method == "enhanced":
            from .enhanced import similarity

            pos = self._positions(rows)
            return similarity(self._terms[np.ix_(pos, pos)], self.lib.params.tau, t, level)
        ls, cs = self.components(rows)
        return sim(ls, cs, t, level)


def assign_leaders(sim_matrix: np.ndarray, threshold: float) -> np.ndarray:
    """Greedy leader grouping of results in rank order.

    Parameters
    ----------
    sim_matrix : (K, K) ndarray, Sim between the results, rows and columns in rank order.
    threshold : float, Sim at which a result joins an earlier leader.

    Returns
    -------
    (K,) int ndarray
        The position of each result's leader (its own position for a leader): the first
        earlier leader whose Sim to it is at least ``threshold``.
    """
    k = sim_matrix.shape[0]
    leader = np.full(k, -1, dtype=np.int64)
    for i in range(k):
        if leader[i] >= 0:
            continue
        leader[i] = i
        # Leaders are visited in rank order, so whatever is still free takes the first that fits.
        joins = (leader == -1) & (sim_matrix[i] >= threshold)
        joins[: i + 1] = False
        leader[joins] = i
    return leader


def group_results(rows: list[ResultRow], lib, t: float, level: int, threshold: float | None,
                  pairs: ResultPairs | None = None, method: str = "paper") -> list[ResultGroup]:
    """Fold near-duplicate results (Sim to an earlier leader ≥ ``threshold``) into groups.

    Parameters
    ----------
    rows : list of ResultRow, the ranked results shown.
    lib : Library, whose feature arrays they index.
    t, level : the Sim used between results (the session's controls).
    threshold : float, or None for no grouping (each result its own group).
    pairs : ResultPairs, optional; a kept one saves re-scoring the same clips.

    Returns
    -------
    list of ResultGroup in the order of their leaders' ranks. Only the first
    :data:`MAX_GROUPED` results are grouped; any after them are single groups.
    """
    if threshold is None or len(rows) < 2:
        return [ResultGroup(r) for r in rows]
    head = rows[:MAX_GROUPED]
    pairs = pairs if pairs is not None else ResultPairs(lib, method)
    s = pairs.sim([r.row for r in head], t, level)
    leader = assign_leaders(s, threshold)
    groups: dict[int, ResultGroup] = {}
    for k, r in enumerate(head):
        lead = int(leader[k])
        if lead == k:
            groups[k] = ResultGroup(r)
        else:
            groups[lead].members.append(r)
    for lead, g in groups.items():
        ks = np.flatnonzero(leader == lead)[1:]
        g.member_sims = s[lead, ks]
    return list(groups.values()) + [ResultGroup(r) for r in rows[MAX_GROUPED:]]
