"""Shared fixtures: simulated scans with known truth (seeded), written under tmp_path."""

from __future__ import annotations

from pathlib import Path

import pytest

import solver
from scans.simulate import SimulatedScan, simulate, write_scan


def hex_design() -> solver.CMesh:
    """The Fig. 22 hex case: brick wall of the demo quad mesh scaled to l = 14 mm."""
    q = solver.demo_mesh()
    return solver.brickwall(q.with_vertices(q.vertices * (14.0 / 20.0)))


@pytest.fixture(scope="session")
def quad_scan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimulatedScan]:
    """Demo quad model (l = 20 mm), paper magnitudes, in metres, noise/outliers/holes/motion."""
    d = tmp_path_factory.mktemp("quad")
    sim = simulate(solver.demo_mesh(), seed=11, units="m", edge_std=0.009, sphericity_std=0.006)
    p, _ = write_scan(sim, d / "scan.ply")
    return p, sim


@pytest.fixture(scope="session")
def hex_scan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimulatedScan]:
    d = tmp_path_factory.mktemp("hex")
    sim = simulate(hex_design(), seed=12, units="mm", edge_std=0.035, sphericity_std=0.005)
    p, _ = write_scan(sim, d / "scan.ply")
    return p, sim
