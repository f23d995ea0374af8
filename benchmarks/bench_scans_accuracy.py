"""Accuracy of scan analysis on two independent simulators: the targets of issue #17, run by hand.

    .venv/bin/python benchmarks/bench_scans_accuracy.py [--sim simple|plates|both] [--quick]
        [--seeds 0-19] [--points 250000] [--targets accuracy,noise,...] [--json F]

Every scan is analysed with ``scans.analyze(..., seed=0)`` against its design and
set against the simulator's truth. Two simulators with different as-built physics:

* ``simple``: :func:`scans.simulate` (node displacements, walls sampled as two-sided
  bands, Gaussian noise, 3 holes of 0.4 l).
* ``plates``: :func:`scans.simulate_plates.simulate_plates` (thin plates of thickness
  0.01 l bent between their nodes, gaps at the hinges, self-occlusion from six
  viewpoints, range noise, 10 % of the model cut away).

Models: ``quad`` (the demo, l = 20 mm, edge std 0.009 l, sphericity std 0.006 l),
``hex`` (its brick wall at l = 14 mm, 0.035 l, 0.005 l; Fig. 22), and ``quad10``,
``hex10`` (:func:`scans.simulate_plates.crossing_design`: the same sizes with a
near-flattened region whose walls cross at 10-20°, same magnitudes). Units cycle
mm / m / in with the seed (detected); a random rigid motion; noise 0.0025 l; 1 %
outliers. Points per scan: 250 000 surface points (``--points``; ``--quick``
150 000), outliers on top. Outlier fractions are of all returned points on both
simulators (``simple`` is asked for f / (1 - f) extra points).

Targets (one table each, with the figure, the target and pass/fail):

* ``accuracy``: edge and sphericity ``std_rel`` within 15 % of the truth on >= 19 of
  20 seeds per model (goal: within 5 % on 18 of 20).
* ``noise``: at noise 0.005 l (quad, hex) within 15 %.
* ``perfect``: a perfect build (no deviation): ``std_rel`` <= 0.0005 l.
* ``confidence``: Spearman rho between node confidence and node error <= -0.5; the
  nodes flagged ``uncertain`` catch >= 80 % of the nodes off by more than 0.01 l
  (pooled over the accuracy runs; node error after the report's own transform).
* ``outliers``: 20 % and 30 % outliers (quad, hex): no correct scan refused.
* ``mismatch``: the cases of :func:`scans.simulate_plates.mismatch_cases` flagged
  (``status == "mismatch"`` or refused), and no correct scan flagged.
* ``large``: 40 x 30 nodes with 2 000 000 points <= 30 s and <= 3 GB; 25 x 12 nodes
  (300) with 1 000 000 points <= 20 s (each analysis alone in a subprocess, times
  include reading the PLY; ``--quick`` uses 500 000 / 250 000 points and says so;
  the memory is the analysis' peak RSS plus that of its largest node-fit worker).

Report keys are read with ``.get`` so the script runs on code before and after
issue #17 (``edge_length.std_rel_raw``, ``std_rel_ci95``, nodes.csv ``uncertain``,
``registration.mismatch``); a missing key shows as ``n/a``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import solver

MAGNITUDES = {"quad": (0.009, 0.006), "hex": (0.035, 0.005)}
UNITS = ("mm", "m", "in")
MODELS = ("quad", "hex", "quad10", "hex10")
TARGETS = ("accuracy", "noise", "perfect", "confidence", "outliers", "mismatch", "large")
#: nodes off by more than this (relative to l) should be flagged uncertain
BAD_NODE = 0.01
#: pass the strips' plate thickness to the analysis (``--no-thickness`` turns it off)
THICKNESS = True
#: ``--max-node-sigma`` for the analyses (None: the default)
MAX_SIGMA: float | None = None


def design(model: str) -> solver.CMesh:
    """The design of a model name (see the module docstring)."""
    from scans.simulate_plates import crossing_design

    if model == "quad10":
        return crossing_design("quad", 10.0)
    if model == "hex10":
        return crossing_design("hex", 10.0)
    q = solver.demo_mesh()
    if model == "quad":
        return q
    return solver.brickwall(q.with_vertices(q.vertices * (14.0 / 20.0)))


def magnitudes(model: str) -> tuple[float, float]:
    return MAGNITUDES["hex" if model.startswith("hex") else "quad"]


@dataclass(frozen=True)
class Scan:
    """A simulated scan and what the benchmark needs of its truth."""

    points: np.ndarray  # (k, 3) in the scan's units
    nodes: np.ndarray  # (n, 3) true as-built nodes, design frame, mm
    transform: np.ndarray  # design mm -> scan mm
    edge: float  # true edge std / l
    sph: float  # true sphericity std / l
    l: float
    mesh: solver.CMesh | None = None  # the true as-built mesh (for the found-subset truth)
    thickness: float = 0.0  # the plates' thickness, mm (what a user knows of the strips)


def make_scan(
    sim: str,
    mesh: solver.CMesh,
    *,
    seed: int,
    points: int,
    noise: float = 0.0025,
    outliers: float = 0.01,
    edge_std: float = 0.009,
    sphericity_std: float = 0.006,
    units: str = "mm",
) -> Scan:
    """One scan of ``mesh`` by simulator ``sim`` ("simple" or "plates")."""
    if sim == "simple":
        from scans import simulate

        s = simulate(mesh, seed=seed, points=points, noise=noise,
                     outliers=outliers / (1 - outliers), units=units, edge_std=edge_std,
                     sphericity_std=sphericity_std)  # fmt: skip
        t = s.truth["metrics"]
        l = float(solver.check(mesh).edge_length.mean)
        e, sp = t["edge_length"]["std_rel"], t["sphericity"]["std_rel"]
        return Scan(s.points, s.as_built.vertices, s.transform, e, sp, l, s.as_built)
    from scans.simulate_plates import simulate_plates

    p = simulate_plates(mesh, seed=seed, points=points, noise=noise, outliers=outliers,
                        units=units, edge_std=edge_std, sphericity_std=sphericity_std,
                        cut=0.1)  # fmt: skip
    t = p.truth
    return Scan(p.points, t.nodes, t.transform, t.edge_std_rel, t.sphericity_std_rel, t.l,
                t.as_built, float(p.truth.parameters["thickness"]) * t.l)  # fmt: skip


def _get(d: dict[str, Any], *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)  # type: ignore[assignment]
    return d


def subset_truth(scan: Scan, found: np.ndarray) -> list[float] | None:
    """The true edge and sphericity std/l over the nodes an analysis found, with the
    subsets of :func:`scans.asbuilt.measure` (faces with every node found; stars with
    the node and its neighbours found): separates "measured wrongly" from "measured a
    different subset" (near-flat nodes are often missing)."""
    from scans.asbuilt import found_submesh, star_sphericity

    if scan.mesh is None or not found.any():
        return None
    m = scan.mesh
    N = np.asarray(m.normals)
    try:
        sub = solver.check(found_submesh(m, m.vertices, N, found))
        _, _, sp = star_sphericity(m, m.vertices, N, found, sub.edge_length.mean)
    except solver.MeshError:
        return None
    return [sub.edge_length.std_rel, sp["std_rel"]]


def analyse(
    scan: Scan, mesh: solver.CMesh, joint_heights: bool = True, nodes: bool = True
) -> dict[str, Any]:
    """``scans.analyze`` of one scan: the report's figures and (``nodes``: the scan is of
    ``mesh`` itself) the node errors."""
    from scans import analyze
    from scans.errors import ScanError

    t0 = time.perf_counter()
    try:
        rep = analyze(scan.points, mesh, seed=0, units="auto", joint_heights=joint_heights,
                      thickness=scan.thickness if THICKNESS else 0.0,
                      **({"max_sigma_rel": MAX_SIGMA} if MAX_SIGMA else {}))  # fmt: skip
    except (ScanError, solver.MeshError) as e:
        # a MeshError out of analyze is a failure of the analysis, not a refusal: say so
        status = "refused" if isinstance(e, ScanError) else f"error ({type(e).__name__})"
        return {"refused": True, "status": status, "reason": str(e).splitlines()[0],
                "seconds": time.perf_counter() - t0, "truth": [scan.edge, scan.sph]}  # fmt: skip
    sec = time.perf_counter() - t0
    r = rep.to_dict()
    M = np.array(r["registration"]["transform"]) @ scan.transform
    here = scan.nodes @ M[:3, :3].T + M[:3, 3]
    nt = rep.node_table
    pos = np.array([[row["x"], row["y"], row["z"]] for row in nt], dtype=np.float64)
    f = np.array([bool(row["found"]) for row in nt])
    err = np.linalg.norm(pos - here, axis=1) / scan.l if nodes else np.full(len(nt), np.nan)
    unc = [row.get("uncertain") for row in nt]
    return {
        "refused": False,
        "status": r.get("status"),
        "seconds": sec,
        "units": _get(r, "scan_units", "name"),
        "found": int(f.sum()),
        "total": len(nt),
        "edge": _get(r, "edge_length", "std_rel"),
        "edge_raw": _get(r, "edge_length", "std_rel_raw"),
        "edge_ci": _get(r, "edge_length", "std_rel_ci95"),
        "sph": _get(r, "sphericity", "std_rel"),
        "sph_raw": _get(r, "sphericity", "std_rel_raw"),
        "sph_ci": _get(r, "sphericity", "std_rel_ci95"),
        "truth": [scan.edge, scan.sph],
        # the statistics use the certain nodes (found, not uncertain): the truth on those
        "truth_found": subset_truth(scan, f & ~np.array([bool(int(u or 0)) for u in unc]))
        if nodes
        else None,
        "uncertain_count": _get(r, "nodes", "uncertain"),
        "mismatch": _get(r, "registration", "mismatch"),
        "node_err": err[f].tolist(),
        "confidence": [float(row["confidence"]) for row, ok in zip(nt, f, strict=True) if ok],
        "uncertain": [u for u, ok in zip(unc, f, strict=True) if ok],
        "sigmas": [
            [_num(row.get(k)) / scan.l for k in ("sigma_along", "sigma_across", "sigma_hinge")]
            for row, ok in zip(nt, f, strict=True)
            if ok
        ],  # fmt: skip
    }


def _num(x: Any) -> float:
    return float("nan") if x is None or x == "" else float(x)


# ------------------------------------------------------------------ printing
def _table(title: str, header: list[str], rows: list[list[Any]]) -> None:
    print(f"\n### {title}\n", flush=True)
    print("| " + " | ".join(header) + " |")
    print("|" + " --- |" * len(header))
    for row in rows:
        print("| " + " | ".join(str(x) for x in row) + " |", flush=True)


def _pf(ok: bool | None) -> str:
    return "n/a" if ok is None else ("pass" if ok else "FAIL")


def _dev(m: float | None, t: float) -> float | None:
    return None if m is None or t == 0 else m / t - 1


def _fmt(x: Any, spec: str = ".4f") -> str:
    return "n/a" if x is None else format(x, spec)


def _pct(d: float | None) -> str:
    return "n/a" if d is None else f"{100 * d:+.1f} %"


def _flagged(r: dict[str, Any]) -> bool:
    return bool(r["refused"] or r.get("status") == "mismatch")


# ------------------------------------------------------------------ the targets
def run_sweep(args: argparse.Namespace, sims: list[str], models: list[str], seeds: list[int],
              **kw: Any) -> list[dict[str, Any]]:  # fmt: skip
    rows = []
    for sim in sims:
        for model in models:
            mesh = design(model)
            es, ss = magnitudes(model)
            opts = {"edge_std": es, "sphericity_std": ss, **kw}
            for seed in seeds:
                sc = make_scan(sim, mesh, seed=seed, points=args.points,
                               units=UNITS[seed % 3], **opts)  # fmt: skip
                r = analyse(sc, mesh, joint_heights=not args.local_heights)
                r.update(sim=sim, model=model, seed=seed, **kw)
                rows.append(r)
                print(f"  {sim} {model} seed {seed} {kw or ''}: {r['status']} "
                      f"{r.get('reason', '')} "
                      f"edge {_fmt(r.get('edge'))} ({r['truth'][0]:.4f}) "
                      f"sph {_fmt(r.get('sph'))} ({r['truth'][1]:.4f}) "
                      f"{r['seconds']:.0f} s", flush=True)  # fmt: skip
    return rows


def _groups(rows: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    g: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        g.setdefault((r["sim"], r["model"]), []).append(r)
    return g


def _subset(r: dict[str, Any]) -> str:
    tf = r.get("truth_found")
    if not tf:
        return "n/a"
    return (f"{tf[0]:.4f}, {tf[1]:.4f} ({_pct(_dev(r['edge'], tf[0]))}, "
            f"{_pct(_dev(r['sph'], tf[1]))})")  # fmt: skip


def runs_table(title: str, rows: list[dict[str, Any]]) -> None:
    """One row per run (the layout of the per-seed tables in docs/scans.md)."""
    out = []
    for r in rows:
        if r["refused"]:
            out.append([r["sim"], r["model"], r["seed"], r["status"], r["reason"][:60], "", "",
                         ""])  # fmt: skip
            continue
        (et, st), err = r["truth"], np.array(r["node_err"])
        out.append([r["sim"], r["model"], r["seed"], r["units"], f"{r['found']}/{r['total']}",
                    f"{_fmt(r['edge'])} ({et:.4f}, {_pct(_dev(r['edge'], et))})",
                    f"{_fmt(r['sph'])} ({st:.4f}, {_pct(_dev(r['sph'], st))})",
                    _subset(r),
                    _fmt(float(np.sqrt(np.mean(err**2))) if len(err) else None)])  # fmt: skip
    _table(title, ["sim", "model", "seed", "scan units", "nodes found",
                   "edge std/l measured (truth, dev)", "sphericity std/l measured (truth, dev)",
                   "truth on the certain nodes: edge, sph (dev)", "node RMS / l"], out)  # fmt: skip


def _devs(rs: list[dict[str, Any]], key: str, i: int) -> list[float]:
    """Signed relative deviations from the truth of the runs that were analysed."""
    out = []
    for r in rs:
        d = None if r["refused"] else _dev(r.get(key), r["truth"][i])
        if d is not None:
            out.append(d)
    return out


def accuracy_table(title: str, rows: list[dict[str, Any]], goal: bool = True) -> None:
    out = []
    for (sim, model), rs in _groups(rows).items():
        n = len(rs)
        for key, i in (("edge", 0), ("sph", 1)):
            sd = _devs(rs, key, i)
            d = [abs(x) for x in sd]
            w15, w5 = sum(x <= 0.15 for x in d), sum(x <= 0.05 for x in d)
            raw = _devs(rs, key + "_raw", i)
            ok15 = w15 >= math.ceil(0.95 * n)
            row = [sim, model, "edge" if key == "edge" else "sphericity", n,
                   f"{w15}/{n}", f"{w5}/{n}",
                   f"{100 * np.mean(sd):+.1f} %" if sd else "n/a",
                   f"{100 * max(d):.1f} %" if d else "n/a",
                   f"{100 * np.mean(raw):+.1f} %" if raw else "n/a",
                   ">= 95 % within 15 %", _pf(ok15)]  # fmt: skip
            if goal:
                row += [_pf(w5 >= math.ceil(0.9 * n))]
            out.append(row)
    head = ["sim", "model", "std", "runs", "within 15 %", "within 5 %", "mean dev",
            "worst abs dev", "raw mean dev", "target", "pass"]  # fmt: skip
    if goal:
        head.append("goal (90 % within 5 %)")
    _table(title, head, out)


def perfect_table(rows: list[dict[str, Any]]) -> None:
    out = []
    for (sim, model), rs in _groups(rows).items():
        e = [r.get("edge") for r in rs if not r["refused"]]
        s = [r.get("sph") for r in rs if not r["refused"]]
        e_max = max((x for x in e if x is not None), default=None)
        s_max = max((x for x in s if x is not None), default=None)
        er = max((r.get("edge_raw") or 0 for r in rs if not r["refused"]), default=None)
        out.append([sim, model, len(rs), _fmt(e_max), _fmt(s_max), _fmt(er or None),
                    "<= 0.0005", _pf(e_max is not None and s_max is not None
                                     and e_max <= 5e-4 and s_max <= 5e-4)])  # fmt: skip
    _table("A perfect build: reported std_rel (max over seeds)",
           ["sim", "model", "runs", "edge std/l", "sphericity std/l", "edge raw", "target",
            "pass"], out)  # fmt: skip


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    from scipy.stats import spearmanr

    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def _auc(score: np.ndarray, bad: np.ndarray) -> float | None:
    """P(score of a bad node > score of a good node) (ties count half)."""
    from scipy.stats import rankdata

    nb, ng = int(bad.sum()), int((~bad).sum())
    if nb == 0 or ng == 0:
        return None
    r = rankdata(score)
    return float((r[bad].sum() - nb * (nb + 1) / 2) / (nb * ng))


def confidence_table(rows: list[dict[str, Any]]) -> None:
    out = []
    for (sim, model), rs in _groups(rows).items():
        ok = [r for r in rs if not r["refused"]]
        err = np.concatenate([np.array(r["node_err"]) for r in ok]) if ok else np.zeros(0)
        conf = np.concatenate([np.array(r["confidence"]) for r in ok]) if ok else np.zeros(0)
        bad = err > BAD_NODE
        rho = _spearman(conf, err)
        auc = _auc(-conf, bad)
        unc_l = [u for r in ok for u in r["uncertain"]]
        caught = good_flagged = precision = None
        if unc_l and all(u is not None for u in unc_l):
            unc = np.array([bool(int(u)) for u in unc_l])
            caught = float(np.mean(unc[bad])) if bad.any() else None
            good_flagged = float(np.mean(unc[~bad])) if (~bad).any() else None
            precision = float(np.mean(bad[unc])) if unc.any() else None
        out.append([sim, model, len(err), int(bad.sum()),
                    f"{100 * bad.mean():.1f} %" if len(err) else "n/a",
                    _fmt(rho, "+.2f"), _fmt(_ceiling(ok, conf), "+.2f"), _fmt(auc, ".2f"),
                    "n/a" if caught is None else f"{100 * caught:.0f} %",
                    "n/a" if good_flagged is None else f"{100 * good_flagged:.1f} %",
                    "n/a" if precision is None else f"{100 * precision:.0f} %",
                    "rho <= -0.5, caught >= 80 %",
                    _pf(None if rho is None else rho <= -0.5),
                    _pf(None if caught is None else caught >= 0.8)])  # fmt: skip
    _table(f"Node confidence vs node error (found nodes; bad: error > {BAD_NODE} l)",
           ["sim", "model", "nodes", "bad", "bad share", "Spearman rho",
            "rho if errors followed the sigmas", "AUC (low conf = bad)", "bad flagged uncertain",
            "good flagged", "precision (bad among flagged)", "target", "rho",
            "caught"], out)  # fmt: skip


def _ceiling(ok: list[dict[str, Any]], conf: np.ndarray) -> float | None:
    """Spearman rho of the confidence with node errors drawn from the reported sigmas
    (mean of 20 draws): what a perfectly calibrated uncertainty would reach on these nodes.
    Where the sigmas hardly differ between nodes, no ranking can reach -0.5."""
    if not ok or any("sigmas" not in r for r in ok):
        return None
    S = np.concatenate([np.array(r["sigmas"], dtype=float).reshape(-1, 3) for r in ok])
    if len(S) != len(conf) or not np.isfinite(S).all():
        return None
    rng = np.random.default_rng(0)
    vals = [_spearman(conf, np.linalg.norm(S * rng.standard_normal(S.shape), axis=1))
            for _ in range(20)]  # fmt: skip
    good = [v for v in vals if v is not None]
    return float(np.mean(good)) if good else None


def outliers_table(rows: list[dict[str, Any]]) -> None:
    out = []
    keyed: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in rows:
        keyed.setdefault((r["sim"], r["model"], r["outliers"]), []).append(r)
    for (sim, model, f), rs in keyed.items():
        refused = [r for r in rs if r["refused"]]
        why = "; ".join(sorted({r["reason"][:60] for r in refused}))
        out.append([sim, model, f"{100 * f:.0f} %", len(rs), len(refused), why or "-", "0",
                    _pf(not refused)])  # fmt: skip
    _table("Outliers: correct scans refused", ["sim", "model", "outliers", "runs", "refused",
           "why", "target", "pass"], out)  # fmt: skip


def run_mismatch(
    args: argparse.Namespace, sims: list[str], seeds: list[int]
) -> list[dict[str, Any]]:
    from scans.simulate_plates import mismatch_cases

    rows = []
    for name, (built, analysed) in mismatch_cases().items():
        for sim in sims:
            for seed in seeds:
                sc = make_scan(sim, built, seed=seed, points=args.points, units=UNITS[seed % 3])
                r = analyse(sc, analysed, nodes=False)
                r.update(sim=sim, model=name, seed=seed)
                rows.append(r)
                print(f"  mismatch {name} {sim} seed {seed}: {r['status']} "
                      f"{r.get('mismatch')}", flush=True)  # fmt: skip
    return rows


def mismatch_table(rows: list[dict[str, Any]], correct: list[dict[str, Any]]) -> None:
    out = []
    for (sim, name), rs in _groups(rows).items():
        fl = sum(_flagged(r) for r in rs)
        mm: list[dict[str, float]] = [r["mismatch"] for r in rs if r.get("mismatch")]
        nan = float("nan")
        shown = "; ".join(
            f"{m.get('design_unsupported', nan):.2f}/{m.get('scan_off_design', nan):.2f}"
            for m in mm
        )
        st = ", ".join(sorted({str(r["status"]) for r in rs}))
        out.append([sim, name, len(rs), f"{fl}/{len(rs)}", st, shown or "n/a", "all flagged",
                    _pf(fl == len(rs))])  # fmt: skip
    for sim in sorted({r["sim"] for r in correct}):
        rs = [r for r in correct if r["sim"] == sim]
        fl = sum(r.get("status") == "mismatch" for r in rs)
        out.append([sim, "correct scans (all other runs)", len(rs), f"{fl}/{len(rs)}",
                    ", ".join(sorted({str(r["status"]) for r in rs})), "-", "none flagged",
                    _pf(fl == 0)])  # fmt: skip
    _table("Design mismatch (flagged: status mismatch or refused; mismatch = design walls "
           "unsupported / scan points off design)",
           ["sim", "case", "runs", "flagged", "status", "mismatch", "target", "pass"],
           out)  # fmt: skip


# ------------------------------------------------------------------ the large models
def _child(argv: list[str]) -> int:
    """Subprocess entry: ``--child simulate SIM ROWS COLS POINTS DIR`` or
    ``--child analyze SIM ROWS COLS POINTS DIR [thickness|none]`` (prints one JSON line; the
    plates' thickness is passed to the analysis unless ``none``)."""
    mode, sim, rows, cols, points, folder, *flag = argv
    use_thickness = not flag or flag[0] == "thickness"
    d = Path(folder)
    mesh = solver.demo_mesh(int(rows), int(cols))
    if mode == "simulate":
        from scans.simulate import write_ply_points

        sc = make_scan(sim, mesh, seed=1, points=int(points), units="m")
        write_ply_points(d / "scan.ply", sc.points)
        np.savez(d / "truth.npz", nodes=sc.nodes, transform=sc.transform, l=sc.l,
                 edge=sc.edge, sph=sc.sph, thickness=sc.thickness)  # fmt: skip
        return 0
    from scans import analyze
    from scans.errors import ScanError

    tr = np.load(d / "truth.npz")
    # the plates' thickness, as the accuracy runs pass it (what a builder knows)
    thickness = float(tr["thickness"]) if use_thickness else 0.0
    t0 = time.perf_counter()
    try:
        rep = analyze(d / "scan.ply", mesh, seed=0, thickness=thickness)
    except ScanError as e:
        print(json.dumps({"error": str(e).splitlines()[0], "seconds": time.perf_counter() - t0}))
        return 0
    sec = time.perf_counter() - t0
    r = rep.to_dict()
    M = np.array(r["registration"]["transform"]) @ tr["transform"]
    here = tr["nodes"] @ M[:3, :3].T + M[:3, 3]
    pos = np.array([[row["x"], row["y"], row["z"]] for row in rep.node_table], dtype=float)
    f = np.array([bool(row["found"]) for row in rep.node_table])
    err = np.linalg.norm(pos[f] - here[f], axis=1) / float(tr["l"])
    # GB (Linux: KiB); the node fits' forked workers (scans.workers) share most pages with
    # this process: the sum of both peaks is an upper bound of the memory used
    who = (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    rss = sum(resource.getrusage(w).ru_maxrss for w in who) / 1024**2
    print(json.dumps({"seconds": sec, "rss_gb": rss, "found": int(f.sum()), "total": len(f),
                      "edge": [_get(r, "edge_length", "std_rel"), float(tr["edge"])],
                      "sph": [_get(r, "sphericity", "std_rel"), float(tr["sph"])],
                      "node_rms": float(np.sqrt(np.mean(err**2))),
                      "warnings": r.get("warnings", []), "status": r.get("status")}))  # fmt: skip
    return 0


def run_large(args: argparse.Namespace, sims: list[str]) -> None:
    cases = [(40, 30, 2_000_000, 30.0), (25, 12, 1_000_000, 20.0)]
    if args.quick:
        cases = [(40, 30, 500_000, 30.0), (25, 12, 250_000, 20.0)]
    out = []
    me = str(Path(__file__).resolve())
    for sim in sims:
        for rows, cols, pts, limit in cases:
            with tempfile.TemporaryDirectory() as tmp:
                base = [sys.executable, me, "--child"]
                tail = [sim, str(rows), str(cols), str(pts), tmp,
                        "thickness" if THICKNESS else "none"]  # fmt: skip
                subprocess.run(base + ["simulate"] + tail, check=True)
                res = subprocess.run(base + ["analyze"] + tail, check=True, capture_output=True,
                                     text=True)  # fmt: skip
                r = json.loads(res.stdout.strip().splitlines()[-1])
            if "error" in r:
                out.append([sim, f"{rows} x {cols}", f"{pts:,}", f"{r['seconds']:.1f}", "n/a",
                            "refused", r["error"][:70], "", "", "", "", "FAIL"])  # fmt: skip
                continue
            (em, et), (sm, st) = r["edge"], r["sph"]
            full = not args.quick
            cov = [w for w in r["warnings"] if "cover" in w]
            out.append([sim, f"{rows} x {cols} ({rows * cols})", f"{pts:,}", f"{r['seconds']:.1f}",
                        f"{r['rss_gb']:.2f}", f"{r['found']}/{r['total']}",
                        _pct(_dev(em, et)), _pct(_dev(sm, st)),
                        f"{r['node_rms']:.4f}", "; ".join(cov)[:70] or "-",
                        f"<= {limit:.0f} s" + (", <= 3 GB" if rows == 40 else ""),
                        _pf(r["seconds"] <= limit and r["rss_gb"] <= 3.0) if full
                        else "n/a (quick size)"])  # fmt: skip
            print(f"  large {sim} {rows}x{cols} {pts}: {r['seconds']:.1f} s", flush=True)
    _table("Large models (analysis alone in a subprocess, reading the PLY included)",
           ["sim", "nodes", "points", "seconds", "peak RSS GB", "found", "edge dev", "sph dev",
            "node RMS / l", "coverage warning", "target", "pass"], out)  # fmt: skip


# ------------------------------------------------------------------ main
def _seeds(s: str) -> list[int]:
    if "-" in s:
        a, b = s.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in s.split(",")]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--sim", choices=["simple", "plates", "both"], default="both")
    ap.add_argument("--quick", action="store_true",
                    help="2 seeds (1 for the side targets), 150 000 points, smaller large "
                    "models")  # fmt: skip
    ap.add_argument("--seeds", default=None, help="e.g. 0-19 or 3,4 (default 0-19; quick 0-1)")
    ap.add_argument("--points", type=int, default=None, help="surface points per scan")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--targets", default=",".join(TARGETS))
    ap.add_argument("--json", default=None, help="also write every run here")
    ap.add_argument(
        "--no-thickness",
        action="store_true",
        help="do not tell the analysis the plates' thickness (plates only)",
    )
    ap.add_argument(
        "--max-node-sigma",
        type=float,
        default=None,
        help="the analyses' max_sigma_rel (default: the analysis default)",
    )
    ap.add_argument("--local-heights", action="store_true",
                    help="heights from 0.3 l around each hinge only (no joint fit)")  # fmt: skip
    return ap


def run_targets(a: argparse.Namespace, sims: list[str], models: list[str], seeds: list[int],
                targets: list[str]) -> dict[str, list[dict[str, Any]]]:  # fmt: skip
    """Every analysis the chosen targets need, by target."""
    few = seeds[: max(1, len(seeds) // 4)] if a.quick else seeds[:10]
    basic = [m for m in models if m in ("quad", "hex")]
    runs: dict[str, list[dict[str, Any]]] = {}
    if "accuracy" in targets or "confidence" in targets:
        runs["accuracy"] = run_sweep(a, sims, models, seeds)
    if "noise" in targets:
        runs["noise"] = run_sweep(a, sims, basic, few, noise=0.005)
    if "perfect" in targets:
        runs["perfect"] = run_sweep(a, sims, basic, few[:5], edge_std=0.0, sphericity_std=0.0)
    if "outliers" in targets:
        runs["outliers"] = [r for f in (0.2, 0.3) for r in run_sweep(a, sims, basic, few,
                                                                     outliers=f)]  # fmt: skip
    if "mismatch" in targets:
        runs["mismatch"] = run_mismatch(a, sims, seeds[:1] if a.quick else seeds[:3])
    return runs


def print_tables(runs: dict[str, list[dict[str, Any]]], targets: list[str]) -> None:
    """One table per target."""
    if "accuracy" in targets:
        runs_table("Every run (noise 0.0025 l)", runs["accuracy"])
        accuracy_table("Edge and sphericity std_rel vs truth (noise 0.0025 l)", runs["accuracy"])
    if "noise" in targets:
        accuracy_table("Noise 0.005 l", runs["noise"], goal=False)
    if "perfect" in targets:
        perfect_table(runs["perfect"])
    if "confidence" in targets:
        confidence_table(runs["accuracy"])
    if "outliers" in targets:
        outliers_table(runs["outliers"])
    if "mismatch" in targets:
        correct = [r for k in ("accuracy", "noise", "perfect", "outliers") for r in runs.get(k, [])]
        mismatch_table(runs["mismatch"], correct)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child(argv[1:])
    ap = _parser()
    a = ap.parse_args(argv)
    global THICKNESS, MAX_SIGMA
    THICKNESS, MAX_SIGMA = not a.no_thickness, a.max_node_sigma
    a.points = a.points or (150_000 if a.quick else 250_000)
    seeds = _seeds(a.seeds or ("0-1" if a.quick else "0-19"))
    sims = ["simple", "plates"] if a.sim == "both" else [a.sim]
    models = a.models.split(",")
    targets = a.targets.split(",")
    for t in targets:
        if t not in TARGETS:
            ap.error(f"unknown target {t!r}; choose from {','.join(TARGETS)}")
    print(f"# scan accuracy: sims {sims}, seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}), "
          f"{a.points:,} points per scan", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    runs = run_targets(a, sims, models, seeds, targets)
    print_tables(runs, targets)
    if "large" in targets:
        run_large(a, sims)
    print(f"\n{time.perf_counter() - t0:.0f} s in all", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(runs, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
