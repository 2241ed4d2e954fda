"""Communication topologies of the formation: undirected follower graph plus leader pinning (eq. 12).

Followers are numbered 1..n, the leader is node 0. ``H = L + Delta`` where ``L`` is the Laplacian
of the follower-follower graph (unit weights) and ``Delta = diag(a_i0)`` marks the followers that
hear the leader directly. H is positive definite exactly when every (active) follower has a path
to the leader, which :meth:`Topology.validate` checks. Pure numpy.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["PRESETS", "Topology", "TopologyError", "custom", "full", "line", "preset"]


class TopologyError(ValueError):
    """Malformed topology, or a follower that cannot reach the leader."""


def _as_id(x: Any, n: int, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer):
        raise TopologyError(f"{what}: follower ids must be integers, got {x!r}")
    i = int(x)
    if not 1 <= i <= n:
        raise TopologyError(f"{what}: follower id {i} out of range 1..{n} (the leader is node 0, not listed)")
    return i


@dataclass(frozen=True)
class Topology:
    """Leader-follower graph. The constructor normalizes and checks structure (ids, self loops,
    edges touching isolated followers); leader reachability is :meth:`validate`'s job, so a
    topology produced by :meth:`without` may legitimately be disconnected until it is rewired.
    """

    n: int
    edges: tuple[tuple[int, int], ...]
    pinned: tuple[int, ...]
    name: str = "custom"
    isolated: frozenset[int] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int | np.integer) or int(self.n) < 1:
            raise TopologyError(f"n: expected a positive number of followers, got {self.n!r}")
        n = int(self.n)
        object.__setattr__(self, "n", n)
        iso = frozenset(_as_id(i, n, "isolated") for i in self.isolated)
        norm: set[tuple[int, int]] = set()
        for e in self.edges:
            try:
                a, b = e
            except (TypeError, ValueError) as exc:
                raise TopologyError(f"edges: expected pairs (i, j), got {e!r}") from exc
            i, j = _as_id(a, n, "edges"), _as_id(b, n, "edges")
            if i == j:
                raise TopologyError(f"edges: self loop on follower {i}")
            if i in iso or j in iso:
                raise TopologyError(
                    f"edges: edge ({i}, {j}) touches isolated follower {i if i in iso else j}"
                )
            norm.add((min(i, j), max(i, j)))
        pins = sorted({_as_id(i, n, "pinned") for i in self.pinned})
        for i in pins:
            if i in iso:
                raise TopologyError(f"pinned: follower {i} is isolated and cannot hear the leader")
        object.__setattr__(self, "edges", tuple(sorted(norm)))
        object.__setattr__(self, "pinned", tuple(pins))
        object.__setattr__(self, "isolated", iso)
        object.__setattr__(self, "name", str(self.name))

    # --- matrices (full n x n; isolated followers appear as zero rows/columns) -------------------
    def adjacency(self) -> np.ndarray:
        """Follower-follower adjacency ``A_G`` (n x n, symmetric, unit weights)."""
        Adj = np.zeros((self.n, self.n))
        if self.edges:
            idx = np.asarray(self.edges, dtype=int) - 1
            Adj[idx[:, 0], idx[:, 1]] = 1.0
            Adj[idx[:, 1], idx[:, 0]] = 1.0
        return Adj

    def laplacian(self) -> np.ndarray:
        """``L = D_G - A_G``."""
        Adj = self.adjacency()
        return np.diag(Adj.sum(axis=1)) - Adj

    def pinning(self) -> np.ndarray:
        """``Delta = diag(a_i0)``."""
        d = np.zeros(self.n)
        if self.pinned:
            d[np.asarray(self.pinned, dtype=int) - 1] = 1.0
        return np.diag(d)

    def H(self) -> np.ndarray:
        """``H = L + Delta`` (eq. 12)."""
        return self.laplacian() + self.pinning()

    def active(self) -> tuple[int, ...]:
        """Followers that still have links (not isolated), ascending."""
        return tuple(i for i in range(1, self.n + 1) if i not in self.isolated)

    def H_active(self) -> np.ndarray:
        """H restricted to the active followers (rows/columns in :meth:`active` order)."""
        idx = np.asarray(self.active(), dtype=int) - 1
        return self.H()[np.ix_(idx, idx)]

    def eigenvalues(self) -> np.ndarray:
        """Ascending eigenvalues of H on the active followers (all > 0 iff :meth:`validate` passes)."""
        Ha = self.H_active()
        if Ha.size == 0:
            return np.zeros(0)
        return np.linalg.eigvalsh(Ha)

    def neighbours(self, i: int) -> tuple[int, ...]:
        """Followers linked to follower ``i`` (the leader is not listed; see :attr:`pinned`)."""
        i = _as_id(i, self.n, "neighbours")
        return tuple(sorted({b for a, b in self.edges if a == i} | {a for a, b in self.edges if b == i}))

    # --- checks and edits -------------------------------------------------------------------------
    def unreachable(self) -> tuple[int, ...]:
        """Active followers with no path to the leader (BFS from the pinned followers)."""
        adj: dict[int, list[int]] = {i: [] for i in range(1, self.n + 1)}
        for a, b in self.edges:
            adj[a].append(b)
            adj[b].append(a)
        seen = set(self.pinned)
        queue = deque(self.pinned)
        while queue:
            u = queue.popleft()
            for w in adj[u]:
                if w not in seen:
                    seen.add(w)
                    queue.append(w)
        return tuple(i for i in self.active() if i not in seen)

    def validate(self) -> None:
        """Raise :class:`TopologyError` naming the first active follower that cannot reach the leader.

        (Structure — ids, self loops, edges on isolated nodes — is checked by the constructor.)
        """
        cut = self.unreachable()
        if cut:
            more = f" (also unreachable: {', '.join(map(str, cut[1:]))})" if len(cut) > 1 else ""
            raise TopologyError(
                f"topology {self.name!r}: follower {cut[0]} cannot reach the leader{more}; "
                "H = L + Delta is singular"
            )

    def is_valid(self) -> bool:
        """True when every active follower reaches the leader."""
        return not self.unreachable()

    def without(self, i: int) -> Topology:
        """Follower ``i`` loses all links: its edges and pinning go, it joins :attr:`isolated`.

        Not validated: the remaining graph may be cut (e.g. the middle of a line) and must then be
        rewired before use.
        """
        i = _as_id(i, self.n, "without")
        return Topology(
            n=self.n,
            edges=tuple(e for e in self.edges if i not in e),
            pinned=tuple(p for p in self.pinned if p != i),
            name=f"{self.name}-without{i}",
            isolated=self.isolated | {i},
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able form (lists, sorted)."""
        return {
            "n": self.n,
            "edges": [list(e) for e in self.edges],
            "pinned": list(self.pinned),
            "name": self.name,
            "isolated": sorted(self.isolated),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Topology:
        """Inverse of :meth:`to_dict` (structure checked, reachability not)."""
        try:
            return cls(
                n=d["n"],
                edges=tuple(tuple(e) for e in d.get("edges", ())),
                pinned=tuple(d.get("pinned", ())),
                name=d.get("name", "custom"),
                isolated=frozenset(d.get("isolated", ())),
            )
        except KeyError as exc:
            raise TopologyError(f"topology dict misses key {exc}") from exc


def full(n: int = 4) -> Topology:
    """Fig. 5 read as the complete graph on leader + followers: every follower pair linked and every
    follower pinned, so ``H = L_Kn + I`` with eigenvalues ``1`` and ``n + 1`` (n - 1 times)."""
    edges = tuple((i, j) for i in range(1, n + 1) for j in range(i + 1, n + 1))
    t = Topology(n=n, edges=edges, pinned=tuple(range(1, n + 1)), name="full")
    t.validate()
    return t


def line(n: int = 4) -> Topology:
    """Fig. 6: the path leader-1-2-...-n (only follower 1 pinned); eigenvalues
    ``2 - 2 cos((2k - 1) pi / (2n + 1))``, k = 1..n."""
    t = Topology(n=n, edges=tuple((i, i + 1) for i in range(1, n)), pinned=(1,), name="line")
    t.validate()
    return t


def custom(n: int, edges: Iterable[tuple[int, int]], pinned: Iterable[int], name: str = "custom") -> Topology:
    """A validated topology from explicit edges and pinned followers."""
    t = Topology(n=n, edges=tuple(edges), pinned=tuple(pinned), name=name)
    t.validate()
    return t


PRESETS = ("full", "line")


def preset(name: str, n: int = 4) -> Topology:
    """``"full"`` or ``"line"`` with ``n`` followers."""
    if name == "full":
        return full(n)
    if name == "line":
        return line(n)
    raise TopologyError(f"unknown topology preset {name!r}; valid names: {', '.join(PRESETS)}")
