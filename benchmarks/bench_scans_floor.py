"""The sampling floor of a noise-corrected spread: a perfect build read with an exact noise model.

    .venv/bin/python benchmarks/bench_scans_floor.py [--draws 400] [--seed 0]
        [--cases hex:0.00112,hex:0.00124,quad:0.00110,hex:0.0013:0.0015] [--across 0.0005]

The corrected ``std_rel`` of :mod:`scans.uncertainty` is a method-of-moments estimate,
``sqrt(max(0, s² - mean v))``: unbiased for the variance, but ``s²`` of k stars (or
edges) scatters about its mean by about ``sqrt(2 c / k) mean(v)`` (c > 1 where
neighbouring values share nodes), so a perfect build reads above zero on a share of
scans however exact the noise model is. This script measures that share with no scan
at all: each node of the design (the benchmark's ``quad`` and ``hex`` models, every
node found) is displaced by Gaussian errors of a known covariance (``sigma_h`` l along
its hinge, ``sigma_a`` (``--across``) l in the plane across it, independent between
nodes; the last default case is about the plates hex's node sigmas), the star
diameters and edge lengths are measured, and the spread is corrected with the
propagated noise of that very covariance (:func:`scans.uncertainty.star_noise_variance`,
:func:`scans.uncertainty.edge_noise_variance`). Printed per case: the noise, the mean
raw spread (against the linearised noise: the max/min of a star's diameter), the
median and 90th percentile of the corrected value, the share of draws above the
0.0005 l target and the chance that the largest of 5 seeds is above it.

The cases' height sigmas are the ones measured on the ``simple`` simulator's perfect
builds (250 000 points: 0.00112 l predicted, 0.00124 l actual on the hex; docs/scans.md).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from solver.geometry import edge_lengths, sphericity

TARGET = 0.0005


def floor_case(model: str, sigma_h: float, sigma_a: float, draws: int, seed: int) -> dict:
    """The corrected spreads of ``draws`` perfect builds of ``model`` with known node noise."""
    from bench_scans_accuracy import design

    from scans.asbuilt import measurable_stars
    from scans.uncertainty import corrected_std, edge_noise_variance, star_noise_variance

    m = design(model)
    V = m.vertices
    E = m.edges
    l = float(np.mean(edge_lengths(V, E)))
    N = np.asarray(m.normals)
    n = len(V)
    verts = measurable_stars(m, np.ones(n, dtype=bool))
    P = np.eye(3)[None] - N[:, :, None] * N[:, None, :]
    C = (sigma_h * l) ** 2 * N[:, :, None] * N[:, None, :] + (sigma_a * l) ** 2 * P
    sv = star_noise_variance(V, C, m.stars, verts, N[verts])
    ev = edge_noise_variance(V, C, E)
    rng = np.random.default_rng(seed)
    sph, sph_raw, edge = [], [], []
    for _ in range(draws):
        e = rng.standard_normal((n, 1)) * (sigma_h * l) * N
        e += np.einsum("kij,kj->ki", P, rng.standard_normal((n, 3))) * (sigma_a * l)
        d, _ = sphericity(V + e, m.stars, verts, orient=N[verts])
        raw, _, corr = corrected_std(d, sv)
        sph.append(float(corr[0]) / l)
        sph_raw.append(float(raw[0]) / l)
        edge.append(float(corrected_std(edge_lengths(V + e, E), ev)[2][0]) / l)
    return {
        "stars": len(verts),
        "edges": len(E),
        "sph_noise": float(np.sqrt(sv.mean())) / l,
        "sph_raw": float(np.mean(sph_raw)),
        "sph": np.array(sph),
        "edge_noise": float(np.sqrt(ev.mean())) / l,
        "edge": np.array(edge),
    }


def _row(name: str, k: int, noise: float, raw: float | None, x: np.ndarray) -> str:
    p = float(np.mean(x > TARGET))
    raw_s = f"{raw:.5f}" if raw is not None else "-"
    return (f"| {name} | {k} | {noise:.5f} | {raw_s} | {np.median(x):.5f} | "
            f"{np.quantile(x, 0.9):.5f} | {p:.2f} | {1 - (1 - p) ** 5:.2f} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", default="hex:0.00112,hex:0.00124,quad:0.00110,hex:0.0013:0.0015",
                    help="model:sigma_h[:sigma_across], relative to l")  # fmt: skip
    ap.add_argument("--across", type=float, default=0.0005, help="node sigma across, / l")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    print(f"# perfect builds with an exact noise model: {a.draws} draws per case, seed {a.seed}")
    print("| case | values | noise/l | mean raw/l | corrected median | corrected p90 | "
          "P(> 0.0005) | P(max of 5 > 0.0005) |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for case in a.cases.split(","):
        model, s, *across = case.split(":")
        sa = float(across[0]) if across else a.across
        r = floor_case(model, float(s), sa, a.draws, a.seed)
        tag = f"{model}, heights {float(s):.5f} l, across {sa:.4f} l"
        print(_row(f"{tag}: sphericity", r["stars"], r["sph_noise"], r["sph_raw"], r["sph"]))
        print(_row(f"{tag}: edge", r["edges"], r["edge_noise"], None, r["edge"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
