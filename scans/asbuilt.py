"""The as-built model: recovered nodes on the design's topology, and its metrics (§6.2).

:func:`found_submesh` is the as-built central mesh (faces whose nodes were all
found), :func:`star_sphericity` the sphericity of every measurable star, and
:func:`measure` (the analysis' *measure* stage) compares recovered nodes with the
design, whatever measured them. The edge and star statistics do not need the
as-built mesh: when the certain nodes close no measurable face, they are reported
without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

import solver
from solver import CMesh, MeshError
from solver.geometry import edge_lengths, sphericity

from .model import StripModel, mesh_normals, signed_distances
from .nodes import NodeFit

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def _fans(F: IntArray, v: int, faces: IntArray) -> list[list[int]]:
    """Groups of ``faces`` (indices into F) around vertex v that share an edge at v."""
    parent = {int(f): int(f) for f in faces}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    spokes: dict[int, int] = {}
    for f in faces:
        row = F[f].tolist()
        k = row.index(v)
        for w in (row[k - 1], row[(k + 1) % len(row)]):
            if w in spokes:
                parent[find(int(f))] = find(spokes[w])
            else:
                spokes[w] = int(f)
    groups: dict[int, list[int]] = {}
    for f in faces:
        groups.setdefault(find(int(f)), []).append(int(f))
    return list(groups.values())


def manifold_faces(F: IntArray) -> NDArray[np.bool_]:
    """Mask of faces to keep so that every vertex's faces form one fan.

    Dropping the faces of missing nodes can leave a vertex with two fans (a
    bow tie), which is not a mesh ``solver.check`` can measure; the smaller
    fans are dropped (their faces are not measured).
    """
    keep = np.ones(len(F), dtype=bool)
    changed = True
    while changed:
        changed = False
        idx = np.flatnonzero(keep)
        order = np.argsort(F[idx].reshape(-1), kind="stable")
        flat = F[idx].reshape(-1)[order]
        face_of = np.repeat(idx, F.shape[1])[order]
        cuts = np.flatnonzero(np.diff(flat)) + 1
        for vs, fs in zip(np.split(flat, cuts), np.split(face_of, cuts), strict=True):
            if len(fs) < 2:
                continue
            fans = _fans(F, int(vs[0]), fs)
            if len(fans) > 1:
                fans.sort(key=len, reverse=True)
                for g in fans[1:]:
                    keep[g] = False
                changed = True
    return keep


def found_submesh(
    design: CMesh,
    positions: NDArray[np.float64],
    directions: NDArray[np.float64],
    found: NDArray[np.bool_],
    metadata: dict[str, Any] | None = None,
) -> CMesh:
    """The faces of ``design`` whose nodes were all found, with the recovered geometry.

    Missing nodes are dropped with every face that uses them (never
    invented); so are faces that would leave a vertex with two separate fans.
    ``metadata["vertex_map"]`` gives the design index of each vertex.
    """
    keep_f = found[design.faces].all(axis=1)
    if not keep_f.any():
        raise MeshError("no face of the design has all its nodes found")
    F = design.faces[keep_f]
    F = F[manifold_faces(F)]
    used = np.unique(F)
    remap = np.full(design.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    meta = dict(metadata or {})
    meta["vertex_map"] = used.tolist()
    return CMesh(
        positions[used],
        remap[F],
        directions[used],
        units=design.units,
        kind=design.kind,
        metadata=meta,
    )


def measurable_stars(design: CMesh, found: NDArray[np.bool_]) -> IntArray:
    """Interior vertices of ``design`` whose node and star neighbours were all found.

    The sphericity of a star (§6.2) needs only v and its neighbours, so it is
    measurable even when a face around v is dropped for a missing node farther
    along that face (on the hex brick wall, a boundary node whose two walls are
    collinear removes its hexagon and, with it, the closed stars of its interior
    vertices, although their own nodes are all seen).
    """
    iv = design.interior_vertices
    nb = design.stars[iv]
    ok = found[iv] & np.where(nb >= 0, found[np.maximum(nb, 0)], True).all(axis=1)
    return np.asarray(iv[ok], dtype=np.int64)


def star_sphericity(
    design: CMesh,
    positions: FloatArray,
    directions: FloatArray,
    found: NDArray[np.bool_],
    lbar: float,
) -> tuple[IntArray, FloatArray, dict[str, float]]:
    """Sphericity of every measurable star, with the definition of ``solver.check``.

    Parameters
    ----------
    design : the design (its star topology).
    positions, directions : (n, 3) float64 recovered nodes and hinge directions
        (rows of missing nodes are not read).
    found : (n,) bool
    lbar : mean edge length the diameters are divided by (the as-built mesh's).

    Returns
    -------
    verts : (k,) int64 design vertices measured.
    sph : (k,) float64 star diameters / ``lbar``.
    summary : ``mean_rel``, ``std_rel``, ``max_rel``, ``max_dev_rel`` as in
        ``solver.check(...).sphericity``, plus ``stars`` (= k).
    """
    verts = measurable_stars(design, found)
    if len(verts) == 0:
        raise MeshError("no star of the design has its node and all its neighbours found")
    V = np.where(found[:, None], positions, 0.0)
    diam, _ = sphericity(V, design.stars, verts, orient=directions[verts])
    sph = diam / lbar
    mean = float(np.mean(sph))
    summary = {
        "mean_rel": mean,
        "std_rel": float(np.std(sph)),
        "max_rel": float(np.max(sph)),
        "max_dev_rel": float(np.max(np.abs(sph - mean))),
        "stars": int(len(verts)),
    }
    return verts, sph, summary


@dataclass(frozen=True)
class AsBuiltMetrics:
    """Stage 4, :func:`measure`: the as-built model against its design (§6.2).

    Attributes
    ----------
    positions : (n, 3) float64 the as-built nodes compared with the design: the central
        nodes (``walls``) or the top nodes ``v + δ n(v)`` (``top``); NaN when missing.
    directions : (n, 3) float64 unit hinge directions (NaN when missing).
    found : (n,) bool
    certain : (n,) bool found nodes that are not ``uncertain`` (the statistics' nodes;
        :attr:`used`).
    as_built : CMesh, the faces whose nodes were all found with certainty
        (:func:`found_submesh`), or None when they leave no mesh ``solver.check`` can
        measure (no such face, or no interior vertex left): ``as_built_problem`` says
        why, and only the edge and star statistics are measured.
    metrics : ``solver.check`` of ``as_built`` (the definitions of ``fabkit check``), or
        None without ``as_built``.
    sphericity : summary of every measurable star (:func:`star_sphericity`).
    sphericity_rel : (k,) float64 those stars' diameters / l.
    design_ref : CMesh, what the as-built mesh is compared with (the design, or its
        offset by δ for ``top``), and ``design_metrics`` its ``solver.check``.
    displacement, displacement_normal : (n,) float64 |node - design node| and its
        component along the design's hinge direction, mm (NaN when missing).
    design_lengths, lengths : (e,) float64 edge lengths of ``design_ref`` and of the
        as-built nodes (NaN when an end is missing), mm; ``measured`` (e,) bool.
    distances : (k,) float64 signed scan-to-design distances, mm (empty without a scan).
    edge_length : the report's ``edge_length``: ``mean``, ``std``, ``std_rel``,
        ``max_dev_rel``, ``min``, ``max`` over the ``measured`` edges (the definitions
        of ``fabkit check``), and with node covariances ``std_rel`` noise-corrected,
        ``std_rel_raw``, ``std_rel_ci95``, ``noise_rel`` (:func:`spread_sections`).
    as_built_problem : None, or one line saying why there is no ``as_built`` mesh (with
        the count of certain nodes and what was measured instead).
    """

    positions: FloatArray
    directions: FloatArray
    found: NDArray[np.bool_]
    as_built: CMesh | None
    metrics: solver.Metrics | None
    sphericity: dict[str, float]
    sphericity_rel: FloatArray
    design_ref: CMesh
    design_metrics: solver.Metrics
    displacement: FloatArray
    displacement_normal: FloatArray
    design_lengths: FloatArray
    lengths: FloatArray
    measured: NDArray[np.bool_]
    distances: FloatArray = field(repr=False)
    edge_length: dict[str, Any] = field(default_factory=dict)
    certain: NDArray[np.bool_] | None = None
    as_built_problem: str | None = None

    @property
    def length(self) -> float:
        """l, mm: the mean edge length of the as-built mesh (``metrics``), or without one
        the mean over the ``measured`` edges (``edge_length["mean"]``)."""
        if self.metrics is not None:
            return float(self.metrics.edge_length.mean)
        return float(self.edge_length["mean"])

    @property
    def used(self) -> NDArray[np.bool_]:
        """(n,) bool the nodes the statistics use: found and not uncertain (``certain``;
        ``found`` when the measurement gives no uncertainty)."""
        return self.found if self.certain is None else self.certain

    @property
    def edge_dev_rel(self) -> FloatArray:
        """(e,) float64 (l_built - l_design) / l_design (NaN where not measured)."""
        return np.asarray((self.lengths - self.design_lengths) / self.design_lengths)


def edge_statistics(L: FloatArray) -> dict[str, Any]:
    """``mean``, ``std``, ``std_rel``, ``max_dev_rel``, ``min``, ``max`` of edge lengths ``L``
    (the definitions of ``solver.check``)."""
    mean = float(np.mean(L))
    std = float(np.std(L))
    return {
        "mean": mean,
        "std": std,
        "std_rel": std / mean,
        "max_dev_rel": float(np.max(np.abs(L - mean)) / mean),
        "min": float(np.min(L)),
        "max": float(np.max(L)),
    }


def spread_sections(
    design: CMesh,
    built: FloatArray,
    dirs: FloatArray,
    cov: FloatArray | None,
    edges: NDArray[np.bool_],
    stars: IntArray,
    sph_rel: FloatArray,
    *,
    seed: int = 0,
    height_cov: Any = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``edge_length`` and the noise keys of ``sphericity`` (:mod:`scans.uncertainty`).

    ``std_rel`` is the noise-corrected spread when node covariances ``cov`` are
    given (``std_rel_raw`` the raw one, ``noise_rel`` the propagated noise,
    ``std_rel_ci95`` a bootstrap interval over nodes); without them ``std_rel``
    is the raw spread and the other keys are null. ``height_cov`` (sparse (n, n), along
    the hinges ``dirs``) adds the correlations of the joint height fit to the noise.
    """
    from .uncertainty import edge_noise_variance, noise_corrected, star_noise_variance

    E = design.edges[edges]
    L = edge_lengths(built, E)
    el = edge_statistics(L)
    lbar = el["mean"]
    sph: dict[str, Any] = {}
    if cov is None:
        none = {"std_rel_raw": el["std_rel"], "std_rel_ci95": None, "noise_rel": None}
        el.update(none)
        sph = {"std_rel_raw": float(np.std(sph_rel)), "std_rel_ci95": None, "noise_rel": None}
        return el, sph
    n = design.n_vertices
    ev = edge_noise_variance(built, cov, E, dirs, height_cov)
    ec = noise_corrected(L, ev, E, n, lbar, seed=seed)
    el.update(ec.to_dict())
    sv = star_noise_variance(
        built, cov, design.stars, stars, dirs[stars], dirs=dirs, hcov=height_cov
    )
    sc = noise_corrected(sph_rel * lbar, sv, stars[:, None], n, lbar, seed=seed + 1)
    sph = sc.to_dict()
    return el, sph


def measure(
    model: StripModel,
    fit: NodeFit,
    *,
    points: FloatArray | None = None,
    metadata: dict[str, Any] | None = None,
    seed: int = 0,
) -> AsBuiltMetrics:
    """Stage 4: metrics of the as-built mesh and its deviations from the design (§6.2).

    Parameters
    ----------
    model : the design's strip model.
    fit : recovered nodes in the design frame (central nodes; NaN rows when missing).
        Any measurement that yields them (a scan, photos) can be measured here. Only
        the certain nodes (found, not ``uncertain``) enter the statistics; with
        covariances the spreads are corrected for the measurement noise.
    points : (k, 3) float64 the measured points in the design frame, mm: their
        signed distances to the strip model are measured too.
    metadata : ``metadata`` of the as-built mesh.
    seed : seeds the bootstrap intervals.

    The edge and star statistics need only the edges and stars of certain nodes, not
    closed faces: when the certain nodes leave no as-built mesh ``solver.check`` can
    measure (no face with all its nodes certain, no interior vertex), they are measured
    without it (``as_built`` and ``metrics`` None, ``as_built_problem`` says so).

    Raises
    ------
    MeshError : no edge of the design has both its nodes certain, or no star has its
        node and neighbours certain: nothing to measure (one line with the counts).
    """
    mesh, N, delta = model.mesh, model.normals, model.delta
    found, dirs = fit.found, fit.directions
    use = fit.certain
    counts = f"the {int(use.sum())} of {len(use)} nodes found with certainty"
    # the as-built mesh: central nodes (walls) or top nodes (top, as the paper measured)
    built = fit.positions if model.surface == "walls" else fit.positions + delta * dirs
    as_built, metrics, problem = _as_built_mesh(mesh, built, dirs, N, found, use, metadata)
    E = mesh.edges
    # the statistics use every edge between two certain nodes (edges.measured counts them)
    ef: NDArray[np.bool_] = np.asarray(use[E].all(axis=1), dtype=bool)
    if not ef.any():  # nothing to measure at all
        no_edge = "no edge of the design has both its nodes found with certainty"
        raise MeshError(_nothing(counts, problem, no_edge))
    lbar = float(np.mean(edge_lengths(np.nan_to_num(built), E[ef])))
    try:
        # every star whose nodes were all found, not only those left closed in the as-built
        # mesh: a missing node drops whole faces, and with them stars it is not part of
        stars, sph_rel, sph_summary = star_sphericity(mesh, built, dirs, use, lbar)
    except MeshError as exc:  # no star: the sphericity cannot be measured
        raise MeshError(_nothing(counts, problem, str(exc))) from None
    edge_section, sph_noise = spread_sections(
        mesh, np.nan_to_num(built), np.nan_to_num(dirs), fit.covariance, ef, stars, sph_rel,
        seed=seed, height_cov=fit.height_cov,
    )  # fmt: skip
    sph_summary = {**sph_summary, **sph_noise}
    if sph_noise.get("noise_rel") is not None:
        sph_summary["std_rel"] = sph_noise["std_rel"]
    design_ref = mesh if model.surface == "walls" else solver.offset(mesh.with_normals(N), delta)
    design_metrics = solver.check(design_ref)
    dist = (
        np.zeros(0) if points is None else signed_distances(mesh, N, delta, model.surface, points)
    )
    ref = design_ref.vertices
    disp = built - ref
    Lb = np.full(len(E), np.nan)
    Lb[ef] = edge_lengths(np.nan_to_num(built), E[ef])
    return AsBuiltMetrics(
        positions=built,
        directions=dirs,
        found=found,
        as_built=as_built,
        metrics=metrics,
        sphericity=sph_summary,
        sphericity_rel=sph_rel,
        design_ref=design_ref,
        design_metrics=design_metrics,
        displacement=np.linalg.norm(disp, axis=1),
        displacement_normal=np.einsum("ij,ij->i", disp, mesh_normals(design_ref)),
        design_lengths=edge_lengths(ref, E),
        lengths=Lb,
        measured=ef,
        distances=dist,
        edge_length=edge_section,
        certain=np.asarray(use, dtype=bool),
        as_built_problem=None
        if problem is None
        else (
            f"{counts} leave no as-built mesh to check ({problem}): edge length and "
            f"sphericity are over the {int(ef.sum())} edges and {len(stars)} stars of "
            "certain nodes; angle, radius and metrics are null and as_built.cmesh.json is "
            "not written"
        ),
    )


def _nothing(counts: str, problem: str | None, why: str) -> str:
    """The one-line refusal of :func:`measure` (``counts``: the certain nodes)."""
    why = why if problem is None else f"{problem}; {why}"
    return (
        f"{counts} leave no mesh to measure ({why}): the scan covers too little of the model "
        "or is too sparse"
    )


def _as_built_mesh(
    mesh: CMesh,
    built: FloatArray,
    dirs: FloatArray,
    N: FloatArray,
    found: NDArray[np.bool_],
    use: NDArray[np.bool_],
    metadata: dict[str, Any] | None,
) -> tuple[CMesh | None, solver.Metrics | None, str | None]:
    """The as-built mesh of the certain nodes and its ``solver.check``, or ``(None, None,
    why)`` when they leave no mesh it can measure (no face with every node certain, no
    interior vertex, ...)."""
    try:
        as_built = found_submesh(
            mesh, np.nan_to_num(built), np.where(found[:, None], dirs, N), use, metadata=metadata
        )
        return as_built, solver.check(as_built), None
    except MeshError as exc:
        return None, None, str(exc)
