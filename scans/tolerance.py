"""Pass/fail of a measured model against tolerances: every edge, star and node (§6.2).

The paper measures how close a built model is to a C-mesh by two spreads
(§6.2): edge lengths (``std / l``) and the sphericity of the vertex stars
(their diameter in the direction of the normal, ``std / l``). A tolerance turns
them into a verdict per item:

* an **edge** fails when ``|l_e - l| / l > edge_rel`` (``l``: the as-built mean edge
  length, the report's ``edge_length.mean``; ``l_e`` the length between its two
  recovered nodes). Every design edge whose two nodes were found (with certainty:
  an ``uncertain`` node is not checked, as it is left out of the statistics) is checked
  (``found = 1`` in ``edges.csv``): the as-built mesh's edges and those whose
  faces were dropped for a missing node farther along;
* a **star** fails when ``|d_v - mean d| / l > sphericity_rel`` (``d_v`` the
  star's diameter in the normal direction, the per-star values of the report's
  ``sphericity``; every star whose node and neighbours were found is checked);
* a **node** fails when its star or one of its checked edges fails.

A missing node, an edge with a missing end and a star that cannot be measured
(a missing neighbour, a boundary node) are neither passed nor failed: they are
counted as ``unchecked``. The status is ``"fail"`` when any item fails.

Default tolerances, :data:`DEFAULT_TOLERANCE`: five standard deviations of the
paper's quad model (§6.2: edge length std 0.009 l, sphericity std 0.006 l),
``edge_rel = 0.045`` and ``sphericity_rel = 0.03``. A model built as well as the
paper's quad model (normally distributed deviations of that size) then passes
with probability 99.4 % even with 10 000 items, while an item off by five of the
paper's standard deviations is named. The paper's hex model (edge std 0.035 l,
§4.2.3 gluing makes edges unequal) does not meet them, as the paper says
("to a lesser extent"); give its own tolerance with ``--tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh

from .asbuilt import AsBuiltMetrics, measurable_stars
from .errors import ScanError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: §6.2, the paper's quad model: edge length std / l and sphericity std / l.
PAPER_QUAD_STD = (0.009, 0.006)
#: The default tolerance is this many of the paper's quad standard deviations.
SIGMAS = 5
#: ``(edge_rel, sphericity_rel)`` by default: ``SIGMAS * PAPER_QUAD_STD``.
DEFAULT_TOLERANCE = (0.045, 0.03)
#: ``tolerance.source`` of the report for the defaults.
DEFAULT_SOURCE = (
    "default: 5 standard deviations of the paper's quad model (§6.2: edge length std "
    "0.009 l, sphericity std 0.006 l)"
)
#: How many of the worst items the report lists.
WORST = 20


def check_tolerance(tolerance: Any) -> tuple[float, float]:
    """``(edge_rel, sphericity_rel)`` as floats; ScanError unless two positive finite numbers."""
    try:
        e, s = (float(x) for x in tolerance)
    except (TypeError, ValueError):
        raise ScanError(
            f"`tolerance` must be two numbers (edge_rel, sphericity_rel), got {tolerance!r}"
        ) from None
    for name, v in (("edge_rel", e), ("sphericity_rel", s)):
        if not (math.isfinite(v) and v > 0):
            raise ScanError(
                f"tolerance `{name}` must be a positive number (relative to l), got {v}"
            )
    return e, s


def parse_tolerance(text: str) -> tuple[float, float]:
    """``"EDGE_REL,SPHERICITY_REL"`` (``--tolerance``) as two positive floats (ScanError)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise ScanError(
            f"--tolerance must be EDGE_REL,SPHERICITY_REL (two numbers relative to l), got {text!r}"
        )
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ScanError(
            f"--tolerance must be EDGE_REL,SPHERICITY_REL (two numbers relative to l), got {text!r}"
        ) from None
    try:
        return check_tolerance(vals)
    except ScanError as exc:
        raise ScanError(f"--tolerance {text!r}: {exc}") from None


def _num(x: float) -> float | None:
    """``x`` as a float, None when not a number (nothing of that kind was checked)."""
    return float(x) if math.isfinite(x) else None


def _ids(x: IntArray) -> list[int]:
    return [int(i) for i in x]


@dataclass(frozen=True)
class ToleranceResult:
    """Pass/fail of every checked edge, star and node (:func:`evaluate`).

    Attributes
    ----------
    edge_rel, sphericity_rel : the tolerances, relative to ``l``.
    length : l, the as-built mean edge length, mm.
    edges : (a,) int64 design edge ids checked (both nodes found).
    edge_ends : (a, 2) int64 their nodes.
    edge_lengths : (a,) float64 their as-built lengths, mm.
    edge_dev_rel : (a,) float64 ``(l_e - l) / l``.
    stars : (b,) int64 design nodes whose star was checked.
    star_rel : (b,) float64 the stars' diameters / l.
    star_dev_rel : (b,) float64 ``(d_v - mean d) / l``.
    nodes : (c,) int64 design nodes checked (found).
    node_ratio : (c,) float64 the node's worst deviation over its tolerance (its star's
        and its checked edges'); the node fails when it exceeds 1.
    node_edge_dev_rel, node_star_dev_rel : (c,) float64 the largest |deviation| / l of
        the node's checked edges and its star's (NaN when none was checked).
    node_fail : (c,) bool its star or one of its checked edges fails.
    totals : number of design edges, stars (interior nodes) and nodes.
    source : where the tolerances come from (the defaults or the caller).
    """

    edge_rel: float
    sphericity_rel: float
    length: float
    edges: IntArray
    edge_ends: IntArray
    edge_lengths: FloatArray
    edge_dev_rel: FloatArray
    stars: IntArray
    star_rel: FloatArray
    star_dev_rel: FloatArray
    nodes: IntArray
    node_ratio: FloatArray
    node_edge_dev_rel: FloatArray
    node_star_dev_rel: FloatArray
    node_fail: NDArray[np.bool_]
    totals: dict[str, int] = field(default_factory=dict)
    source: str = DEFAULT_SOURCE

    @property
    def failing_edges(self) -> IntArray:
        """(k,) int64 design edge ids out of tolerance, ascending."""
        return np.sort(self.edges[np.abs(self.edge_dev_rel) > self.edge_rel])

    @property
    def failing_stars(self) -> IntArray:
        """(k,) int64 nodes whose star is out of tolerance, ascending."""
        return np.sort(self.stars[np.abs(self.star_dev_rel) > self.sphericity_rel])

    @property
    def failing_nodes(self) -> IntArray:
        """(k,) int64 nodes that fail (their star or one of their edges), ascending."""
        return np.sort(self.nodes[self.node_fail])

    @property
    def status(self) -> str:
        """``"pass"`` or ``"fail"`` (an edge, star or node out of tolerance)."""
        bad = len(self.failing_edges) + len(self.failing_stars) + len(self.failing_nodes)
        return "fail" if bad else "pass"

    def worst_edges(self, k: int = WORST) -> list[dict[str, Any]]:
        """The ``k`` edges of largest |deviation|, worst first (ties by id)."""
        order = np.lexsort((self.edges, -np.abs(self.edge_dev_rel)))[:k]
        l = self.length
        return [
            {
                "edge": int(self.edges[i]),
                "v0": int(self.edge_ends[i, 0]),
                "v1": int(self.edge_ends[i, 1]),
                "length": float(self.edge_lengths[i]),
                "dev": float(self.edge_dev_rel[i] * l),
                "dev_rel": float(self.edge_dev_rel[i]),
                "pass": bool(abs(self.edge_dev_rel[i]) <= self.edge_rel),
            }
            for i in order
        ]

    def worst_stars(self, k: int = WORST) -> list[dict[str, Any]]:
        """The ``k`` stars of largest |sphericity deviation|, worst first (ties by node)."""
        order = np.lexsort((self.stars, -np.abs(self.star_dev_rel)))[:k]
        l = self.length
        return [
            {
                "node": int(self.stars[i]),
                "sphericity": float(self.star_rel[i] * l),
                "sphericity_rel": float(self.star_rel[i]),
                "dev": float(self.star_dev_rel[i] * l),
                "dev_rel": float(self.star_dev_rel[i]),
                "pass": bool(abs(self.star_dev_rel[i]) <= self.sphericity_rel),
            }
            for i in order
        ]

    def node_order(self) -> IntArray:
        """Indices into :attr:`nodes`, worst first (largest ratio; ties by node id)."""
        return np.asarray(np.lexsort((self.nodes, -self.node_ratio)), dtype=np.int64)

    def node_rows(self) -> dict[int, dict[str, Any]]:
        """Per checked node: ``ratio``, ``edge_dev_rel``, ``star_dev_rel`` (None when it has
        no checked edge / star), ``pass``."""
        return {
            int(v): {
                "ratio": float(self.node_ratio[i]),
                "edge_dev_rel": _num(self.node_edge_dev_rel[i]),
                "star_dev_rel": _num(self.node_star_dev_rel[i]),
                "pass": not bool(self.node_fail[i]),
            }
            for i, v in enumerate(self.nodes)
        }

    def worst_nodes(self, k: int = WORST) -> list[dict[str, Any]]:
        """The ``k`` nodes of largest ratio to their tolerance, worst first."""
        rows = self.node_rows()
        return [{"node": int(self.nodes[i]), **rows[int(self.nodes[i])]}
                for i in self.node_order()[:k]]  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """``report.json``'s ``tolerance``: limits, status, failing ids, counts, worst items."""
        fe, fs, fn = self.failing_edges, self.failing_stars, self.failing_nodes
        t = self.totals
        return {
            "edge_rel": self.edge_rel,
            "sphericity_rel": self.sphericity_rel,
            "status": self.status,
            "failing": {"edges": _ids(fe), "nodes": _ids(fn), "stars": _ids(fs)},
            "source": self.source,
            "length": self.length,
            "edge_mm": self.edge_rel * self.length,
            "sphericity_mm": self.sphericity_rel * self.length,
            "checked": {
                "edges": int(len(self.edges)),
                "nodes": int(len(self.nodes)),
                "stars": int(len(self.stars)),
            },
            "unchecked": {
                "edges": int(t.get("edges", len(self.edges)) - len(self.edges)),
                "nodes": int(t.get("nodes", len(self.nodes)) - len(self.nodes)),
                "stars": int(t.get("stars", len(self.stars)) - len(self.stars)),
            },
            "worst": {
                "edges": self.worst_edges(),
                "nodes": self.worst_nodes(),
                "stars": self.worst_stars(),
            },
            "doc": (
                "edge: |l_e - l| / l > edge_rel fails; star: |d_v - mean d| / l > "
                "sphericity_rel fails (d_v its diameter along the normal, §6.2); node: fails "
                "when its star or one of its edges fails; l is the as-built mean edge length "
                "(mm); missing nodes, edges with a missing end and unmeasurable stars are "
                "neither passed nor failed (unchecked)"
            ),
        }


def _node_worst(
    n: int, ends: IntArray, values: FloatArray, at: IntArray, star_values: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per design node, the largest edge value among its edges and its star's value (NaN: none)."""
    edge_max = np.full(n, -np.inf)
    np.maximum.at(edge_max, ends[:, 0], values)
    np.maximum.at(edge_max, ends[:, 1], values)
    edge_max[~np.isfinite(edge_max)] = np.nan
    star = np.full(n, np.nan)
    star[at] = star_values
    return edge_max, star


def evaluate(
    design: CMesh,
    measured: AsBuiltMetrics,
    tolerance: Any = DEFAULT_TOLERANCE,
    *,
    source: str | None = None,
) -> ToleranceResult:
    """Pass/fail of every edge, star and node of a measured model (module docstring).

    Parameters
    ----------
    design : the design (its topology: edges, stars), as measured.
    measured : the measure stage's result (:func:`scans.asbuilt.measure`): as-built
        edge lengths, found nodes, per-star sphericity and ``l``.
    tolerance : ``(edge_rel, sphericity_rel)``, relative to l.
    source : ``tolerance.source`` of the report (default: says whether the defaults
        were used).
    """
    e_tol, s_tol = check_tolerance(tolerance)
    if source is None:
        default = (e_tol, s_tol) == DEFAULT_TOLERANCE
        source = DEFAULT_SOURCE if default else "given (--tolerance / tolerance=)"
    l = measured.length
    E = design.edges
    ef = np.flatnonzero(measured.measured)
    lengths = measured.lengths[ef]
    edge_dev = (lengths - l) / l
    # the same stars, in the same order, as measure's sphericity_rel
    stars = measurable_stars(design, measured.used)
    sph = np.asarray(measured.sphericity_rel, dtype=np.float64)
    if len(sph) != len(stars):
        raise ScanError(
            f"the measured sphericity has {len(sph)} stars, the design {len(stars)} measurable"
        )
    star_dev = sph - float(np.mean(sph)) if len(sph) else sph
    n = design.n_vertices
    edge_max, star_abs = _node_worst(n, E[ef], np.abs(edge_dev), stars, np.abs(star_dev))
    # checked: found with certainty (an uncertain node is unchecked, as in the statistics),
    # with at least one checked edge or its star
    nodes = np.flatnonzero(measured.used & (np.isfinite(edge_max) | np.isfinite(star_abs)))
    ratio = np.fmax(edge_max[nodes] / e_tol, star_abs[nodes] / s_tol)
    # the verdict from the comparisons themselves (a ratio can round to 1.0)
    fail = np.zeros(n, dtype=bool)
    fail[E[ef][np.abs(edge_dev) > e_tol].ravel()] = True
    fail[stars[np.abs(star_dev) > s_tol]] = True
    return ToleranceResult(
        edge_rel=e_tol,
        sphericity_rel=s_tol,
        length=l,
        edges=ef.astype(np.int64),
        edge_ends=E[ef].astype(np.int64),
        edge_lengths=lengths,
        edge_dev_rel=edge_dev,
        stars=stars.astype(np.int64),
        star_rel=sph,
        star_dev_rel=star_dev,
        nodes=nodes.astype(np.int64),
        node_ratio=ratio,
        node_edge_dev_rel=edge_max[nodes],
        node_star_dev_rel=star_abs[nodes],
        node_fail=fail[nodes],
        totals={"edges": int(len(E)), "nodes": int(n), "stars": int(len(design.interior_vertices))},
        source=source,
    )
