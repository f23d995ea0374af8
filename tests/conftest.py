"""Shared fixtures: small exact C-meshes built from closed-form constructions."""

from __future__ import annotations

import signal

import pytest
from hypothesis import settings

import solver
from solver import CMesh

# Property tests: the same examples on every run (CI never flakes on a new random case)
# and no example database written into the checkout (tests write only under tmp_path).
settings.register_profile("fabkit", derandomize=True, database=None)
settings.load_profile("fabkit")

# The Ctrl-C tests need SIGINT to interrupt. A shell without job control starts a
# background job (`./run test &`) with SIGINT ignored, Python then installs no
# KeyboardInterrupt handler, and the child processes inherit the ignored signal: give
# this process Python's default handler (children start with the default action).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def knet_mesh() -> CMesh:
    """A 12 x 10 K-net with turning Cauchy curves (straight collapse, l = 20 mm)."""
    return solver.knet(12, 10, length=20.0, step=0.1, angle=80.0, turning_u=3.0, turning_v=-2.0)


@pytest.fixture(scope="session")
def demo() -> CMesh:
    """The built-in example (offset K-net, circular collapse)."""
    return solver.demo_mesh()
