"""Rewiring: the follower graph with some nodes removed, reconnected so every active follower still
reaches the leader; and the eigenvalue-coverage helpers. Pure Python over edge sets (O(n + e)).

The applied graph is a pure function ``rewire(base, removed, rule)`` of the configured base graph
and the set of removed followers: it does not depend on the order of the losses, two losses in one
tick give the same graph as two losses a minute apart, and a rejoin simply recomputes it from the
base with one node fewer removed.

Rules (node indices; the leader is node 0, not listed):

* ``"bridge"``: every cluster of removed nodes (removed nodes connected to each other in the base)
  is replaced by a chain through its surviving neighbours in ascending order (a path, not a clique:
  the graph stays sparse). For each pinned node of the cluster, the lowest-index neighbour that is
  not already pinned becomes pinned. Line 1-2-3-4: losing 3 gives 1-2-4; losing 1 gives
  leader-2-3-4 (2 pinned); losing 2 and 3 gives 1-4. Valid whenever the base is: a base path from a
  follower to the leader that crossed a cluster now crosses the chain, and one that ended at a
  pinned node of the cluster now ends at the pinned neighbour.
* ``"nearest"``: the removed nodes' edges and pins are dropped; then each active follower i, in
  ascending order, that does not reach the leader is linked to its nearest live predecessor (the
  largest j < i that reaches the leader), or pinned if there is none; its whole component then
  reaches the leader. Valid by construction, for any base.

Either way the result is checked; should a follower still be cut off (impossible from a valid base),
the lowest-index node of each cut-off component is pinned and :attr:`Rewired.orphans_pinned` says so.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from gcs.control.topology import Topology

__all__ = [
    "RULES",
    "Rewired",
    "covered",
    "covering_interval",
    "rewire",
    "same_graph",
    "sparser",
]

RULES: tuple[str, ...] = ("bridge", "nearest")

Edge = tuple[int, int]


@dataclass(frozen=True)
class Rewired:
    """A rewiring result: the topology and what was added to the base's surviving edges/pins."""

    topology: Topology
    added_edges: tuple[Edge, ...] = ()
    added_pins: tuple[int, ...] = ()
    orphans_pinned: tuple[int, ...] = ()

    def describe(self) -> str:
        """Human summary, e.g. ``"added edges 2-4; pinned 2"``."""
        parts = []
        if self.added_edges:
            parts.append("added edges " + ", ".join(f"{a}-{b}" for a, b in self.added_edges))
        if self.added_pins:
            parts.append("pinned " + ", ".join(map(str, self.added_pins)))
        if self.orphans_pinned:
            parts.append(
                "rule left followers " + ", ".join(map(str, self.orphans_pinned))
                + " cut off: pinned them to the leader"
            )
        return "; ".join(parts) if parts else "no edge added"


def _adjacency(n: int, edges: Iterable[Edge]) -> list[set[int]]:
    adj: list[set[int]] = [set() for _ in range(n + 1)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    return adj


def _spread(adj: Sequence[set[int]], seeds: Iterable[int], seen: set[int]) -> None:
    """Add to ``seen`` every node reachable from ``seeds`` (BFS, in place)."""
    queue = deque(s for s in seeds if s not in seen)
    seen.update(queue)
    while queue:
        u = queue.popleft()
        for w in adj[u]:
            if w not in seen:
                seen.add(w)
                queue.append(w)


def _edge(a: int, b: int) -> Edge:
    return (a, b) if a < b else (b, a)


def _bridge(base: Topology, removed: frozenset[int], adj: list[set[int]],
            edges: set[Edge], pins: set[int]) -> tuple[list[Edge], list[int]]:
    added_e: list[Edge] = []
    added_p: list[int] = []
    base_pins = set(base.pinned)
    done: set[int] = set()
    for r in sorted(removed):
        if r in done:
            continue
        cluster: set[int] = set()
        queue = deque([r])
        cluster.add(r)
        while queue:  # the removed nodes connected to r through removed nodes
            u = queue.popleft()
            for w in adj[u]:
                if w in removed and w not in cluster:
                    cluster.add(w)
                    queue.append(w)
        done |= cluster
        nbrs = sorted({w for u in cluster for w in adj[u] if w not in removed})
        for a, b in itertools.pairwise(nbrs):
            e = _edge(a, b)
            if e not in edges:
                edges.add(e)
                added_e.append(e)
        k = sum(1 for u in cluster if u in base_pins)
        for w in nbrs:
            if k == 0:
                break
            if w not in pins:
                pins.add(w)
                added_p.append(w)
                k -= 1
    return added_e, added_p


def _nearest(n: int, removed: frozenset[int], edges: set[Edge],
             pins: set[int]) -> tuple[list[Edge], list[int]]:
    added_e: list[Edge] = []
    added_p: list[int] = []
    adj = _adjacency(n, edges)
    reach: set[int] = set()
    _spread(adj, pins, reach)
    for i in range(1, n + 1):
        if i in removed or i in reach:
            continue
        j = next((k for k in range(i - 1, 0, -1) if k in reach), None)
        if j is None:
            pins.add(i)
            added_p.append(i)
        else:
            e = _edge(j, i)
            edges.add(e)
            adj[i].add(j)
            adj[j].add(i)
            added_e.append(e)
        _spread(adj, [i], reach)
    return added_e, added_p


def rewire(base: Topology, removed: Iterable[int], rule: str = "bridge", name: str | None = None) -> Rewired:
    """``base`` with the followers in ``removed`` taken out (as :meth:`Topology.without`) and the
    rest reconnected by ``rule`` (see the module doc). Nodes already isolated in ``base`` count as
    removed. The result always passes :meth:`Topology.validate`."""
    if rule not in RULES:
        raise ValueError(f"rewire_rule: expected one of {RULES}, got {rule!r}")
    n = base.n
    gone = frozenset(int(i) for i in removed) | base.isolated
    for i in gone:
        if not 1 <= i <= n:
            raise ValueError(f"removed: follower {i} out of range 1..{n}")
    edges = {e for e in base.edges if e[0] not in gone and e[1] not in gone}
    pins = {p for p in base.pinned if p not in gone}
    if not gone:
        added_e: list[Edge] = []
        added_p: list[int] = []
    elif rule == "bridge":
        added_e, added_p = _bridge(base, gone, _adjacency(n, base.edges), edges, pins)
    else:
        added_e, added_p = _nearest(n, gone, edges, pins)
    # safety net: never hand out a graph with a follower cut off from the leader
    reach: set[int] = set()
    adj = _adjacency(n, edges)
    _spread(adj, pins, reach)
    orphans: list[int] = []
    for i in range(1, n + 1):
        if i not in gone and i not in reach:
            pins.add(i)
            orphans.append(i)
            _spread(adj, [i], reach)
    if name is None:
        name = base.name if not gone else f"{base.name}-without{','.join(map(str, sorted(gone)))}-{rule}"
    topo = Topology(n=n, edges=tuple(sorted(edges)), pinned=tuple(sorted(pins)), name=name, isolated=gone)
    return Rewired(topo, tuple(added_e), tuple(added_p), tuple(orphans))


# ---------------------------------------------------------------------------------------- spectrum

#: Absolute tolerance of the coverage check (as ``FrftcDesign.covers``): full(n)'s eigenvalue 1
#: computed as 0.9999999999999998 is inside an interval that starts at 1.
COVER_TOL = 1e-9


def covered(eigs: Sequence[float] | np.ndarray, interval: tuple[float, float],
            tol: float = COVER_TOL) -> bool:
    """True when every eigenvalue lies in ``[lo, hi]`` (``tol`` absolute); an empty spectrum (no
    active follower) is covered."""
    lo, hi = interval
    return all(lo - tol <= e <= hi + tol for e in eigs)


def covering_interval(eigs: Sequence[float] | np.ndarray, interval: tuple[float, float],
                      margin: float = 0.05) -> tuple[float, float]:
    """The interval to re-synthesize on: it contains the old ``interval`` (so every graph the current
    gain certifies stays certified, switching included) and the new spectrum, the end the spectrum
    pushes out moved ``margin`` (relative) further: ``lo' = min(lo, (1 - margin) min(eigs))``,
    ``hi' = max(hi, (1 + margin) max(eigs))``. With a valid graph min(eigs) > 0, so lo' > 0."""
    lo, hi = interval
    if len(eigs) == 0:
        return (lo, hi)
    return (min(lo, (1.0 - margin) * float(min(eigs))), max(hi, (1.0 + margin) * float(max(eigs))))


def sparser(a: Topology, b: Topology) -> bool:
    """True when ``a`` has fewer edges or fewer pinned followers than ``b``."""
    return len(a.edges) < len(b.edges) or len(a.pinned) < len(b.pinned)


def same_graph(a: Topology, b: Topology) -> bool:
    """Same follower count, edges, pinning and removed set (the name is not compared)."""
    return (a.n, a.edges, a.pinned, a.isolated) == (b.n, b.edges, b.pinned, b.isolated)
