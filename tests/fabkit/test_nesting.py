"""Nesting: parts inside their sheet, at least the spacing apart; splitting long strips."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from fabkit import contour as G
from fabkit import features as F
from fabkit import nesting as N
from fabkit import parts as P
from fabkit import strips as S

shapely = pytest.importorskip("shapely")
from shapely.geometry import Polygon, box  # noqa: E402
from shapely.strtree import STRtree  # noqa: E402


def _layout(mesh: solver.CMesh, **kw: object) -> S.Layout:
    lay = S.flatten(mesh, solver.check(mesh), S.Options(**kw))  # type: ignore[arg-type]
    F.check_options(lay)
    return lay


#: chord error of the sampled arcs: a sampled concave edge may stick out by this much,
#: so two sampled parts can look up to twice this closer than the true arcs are
TOL = 0.001


def _check_sheets(ne: N.Nesting) -> None:
    for sh in ne.sheets:
        polys = [
            Polygon(G.polygon(p.outer.transformed(pl.rotation, (pl.x, pl.y)), TOL))
            for p, pl in sh.parts
        ]
        sheet = box(0, 0, sh.width, sh.height)
        tree = STRtree(polys)
        for i, q in enumerate(polys):
            assert q.is_valid
            assert sheet.contains(q)
            assert q.exterior.distance(sheet.exterior) >= ne.spacing - 1e-6
            for j in tree.query(q.buffer(ne.spacing)):
                if j > i:
                    assert q.distance(polys[j]) >= ne.spacing - 2 * TOL, (i, j)


@pytest.mark.parametrize(
    "mesh",
    [
        pytest.param(lambda: solver.demo_mesh(), id="arc-quad"),
        pytest.param(lambda: solver.knet(20, 12), id="straight"),
        pytest.param(lambda: solver.brickwall(solver.demo_mesh()), id="arc-hex"),
        pytest.param(lambda: solver.demo_mesh(30, 24), id="arc-quad-large"),
    ],
)
@pytest.mark.parametrize("kerf", [0.0, 0.25])
def test_no_overlap_and_inside_sheet(mesh, kerf: float) -> None:  # type: ignore[no-untyped-def]
    lay = _layout(mesh(), kerf=kerf, hinge="hole")
    ne = N.nest(lay, (600.0, 400.0), 5.0)
    assert len(ne.parts) >= len(lay.strips)
    assert {p.name for p in ne.parts} == set(ne.placements)
    assert sum(len(s.parts) for s in ne.sheets) == len(ne.parts)
    _check_sheets(ne)


def test_arc_bands_are_stacked() -> None:
    """Stacking identical arcs uses much less height than their bounding boxes."""
    lay = _layout(solver.demo_mesh())
    ne = N.nest(lay, (600.0, 400.0), 5.0)
    fam0 = [p for p in ne.parts if lay.strips[p.strip].family == 0]
    box_h = G.bbox(fam0[0].outer.transformed(N._orient(fam0[0]), (0, 0)))
    h = box_h[3] - box_h[1]
    assert h > 3 * lay.width  # the band is strongly curved
    same = [ne.placements[p.name] for p in fam0]
    assert len({pl.sheet for pl in same}) == 1
    ys = sorted(pl.y for pl in same)
    assert np.max(np.diff(ys)) < 0.6 * h


def test_long_strip_split_at_a_hinge_with_overlap() -> None:
    mesh = solver.knet(70, 4, length=20.0)  # strips of 69 edges: 1380 mm + 2 x 10 mm margins
    lay = _layout(mesh, hinge="hole", overlap=8.0)
    ne = N.nest(lay, (600.0, 400.0), 5.0)
    _check_sheets(ne)
    long = [fs for fs in lay.strips if fs.length > 590]
    assert long
    for fs in long:
        pcs = sorted((p for p in ne.parts if p.strip == fs.id), key=lambda p: p.piece)
        assert len(pcs) >= 3
        assert pcs[0].start == 0.0 and pcs[-1].end == pytest.approx(fs.length)
        for a, b in zip(pcs, pcs[1:], strict=False):
            # both pieces carry the split node; they overlap by 8 mm around it
            assert a.nodes[-1] == b.nodes[0]
            s = float(a.stations[-1])
            assert a.end - s == pytest.approx(4.0) and s - b.start == pytest.approx(4.0)
            assert a.end - b.start == pytest.approx(8.0)
        covered = np.concatenate([p.nodes for p in pcs])
        assert set(covered.tolist()) == set(fs.nodes.tolist())
        for p in pcs:
            x0, y0, x1, y1 = G.bbox(p.outer)
            assert x1 - x0 <= 590 + 1e-9
            assert len(p.holes) == 2 * len(p.nodes)


def test_overlap_too_small_for_the_joint_holes() -> None:
    lay = _layout(solver.knet(70, 4, length=20.0), hinge="hole", overlap=3.0)
    with pytest.raises(S.FabricationError, match="larger --overlap"):
        N.nest(lay, (600.0, 400.0), 5.0)


def test_refuse_long_strip_names_it() -> None:
    mesh = solver.knet(70, 4, length=20.0)
    lay = _layout(mesh)
    with pytest.raises(S.FabricationError, match=r"strip \d+ \(1400\.0 mm long"):
        N.nest(lay, (600.0, 400.0), 5.0, split=False)


def test_parse_sheet() -> None:
    assert N.parse_sheet("600x400") == (600.0, 400.0)
    assert N.parse_sheet("300X500") == (500.0, 300.0)
    for bad in ("600", "ax4", "0x10", "-3x4"):
        with pytest.raises(S.FabricationError, match="sheet size"):
            N.parse_sheet(bad)


hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(
    max_examples=12, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    rows=st.integers(3, 30),
    cols=st.integers(3, 12),
    angle=st.floats(40.0, 140.0),
    offset=st.sampled_from([0.0, -30.0, 40.0]),
    width=st.floats(4.0, 14.0),
    kerf=st.sampled_from([0.0, 0.2]),
    sheet=st.sampled_from([(600.0, 400.0), (300.0, 200.0)]),
)
def test_random_meshes_nest_without_overlap(rows, cols, angle, offset, width, kerf, sheet):  # type: ignore[no-untyped-def]
    mesh = solver.knet(rows, cols, length=20.0, step=0.05, angle=angle)
    if offset:
        mesh = solver.offset(mesh, offset)
    lay = _layout(mesh, width=width, kerf=kerf)
    ne = N.nest(lay, sheet, 5.0)
    _check_sheets(ne)
    # never more sheets than the shelf packer
    assert len(ne.sheets) <= len(N.place(ne.parts, sheet, 5.0, engine="shelf").sheets)
    for p in ne.parts:
        assert G.area(p.outer) > 0


@pytest.mark.parametrize("kerf", [0.0, 0.3])
def test_stack_pitch_keeps_the_spacing(kerf: float) -> None:
    """Two congruent arc bands shifted by stack_pitch are at least `spacing` apart, and
    hardly more (the bound ignores that the corners of A pass beside B's end caps)."""
    lay = _layout(solver.demo_mesh(), kerf=kerf)
    fs = lay.strips[0]
    p = P.make_part(lay, fs, 0, len(fs.nodes) - 1, 0.0, fs.length, 1, 1)
    d = lay.width / 2 + kerf / 2
    assert lay.radius is not None
    pitch = N.stack_pitch(lay.radius, d, 5.0, p.sweep / 2, kerf)
    # shift towards the bulge: away from the centre, through the apex of the centre line
    apex = p.chord.mean(axis=0)
    e = apex - p.center
    e /= np.linalg.norm(e)
    a = Polygon(G.polygon(p.outer, 1e-5))
    b = Polygon(G.polygon(p.outer.transformed(0.0, tuple(pitch * e)), 1e-5))
    assert 5.0 - 2e-5 <= a.distance(b) <= 5.1


# ---------------------------------------------------------------- engines (issue 14)
def _parts(mesh: solver.CMesh, **kw: object) -> list[P.Part]:
    return P.make_parts(_layout(mesh, **kw), (600.0, 400.0), 5.0)


@pytest.mark.parametrize(
    "mesh",
    [
        pytest.param(lambda: solver.demo_mesh(), id="demo"),
        pytest.param(lambda: solver.brickwall(solver.demo_mesh()), id="brickwall-hex"),
    ],
)
def test_examples_fit_one_sheet_with_the_rect_engine(mesh) -> None:  # type: ignore[no-untyped-def]
    """The demo and the brick-wall hex took two sheets on shelves; their area bound is one
    sheet and the rectangle bin packer (stacks turned a quarter) reaches it."""
    parts = _parts(mesh())
    shelf = N.place(parts, engine="shelf")
    assert len(shelf.sheets) == 2 and N.sheet_bound(parts, (600.0, 400.0), 5.0) == 1
    ne = N.place(parts)
    assert len(ne.sheets) == 1
    assert ne.engine == "rect" and ne.tried == ("shelf", "rect")
    assert {p.name for p, _ in ne.sheets[0].parts} == {p.name for p in parts}
    _check_sheets(ne)
    s = ne.summary()
    assert s["engine"] == "rect" and s["sheets"] == 1 and s["area_bound_sheets"] == 1
    assert s["usage"] == pytest.approx(2 * shelf.summary()["usage"], abs=0.002)


def test_auto_keeps_the_shelf_result_when_it_is_at_the_area_bound() -> None:
    ne = N.place(_parts(solver.knet(10, 6)))
    assert len(ne.sheets) == 1 and ne.engine == "shelf" and ne.tried == ("shelf",)


def test_sheet_bound_is_the_area_over_the_room() -> None:
    parts = _parts(solver.knet(10, 6))
    a = sum(G.area(p.outer) for p in parts)
    assert N.sheet_bound(parts, (600.0, 400.0), 5.0) == 1
    # a sheet just smaller than the parts' area needs two
    side = (a / 1.5) ** 0.5
    assert N.sheet_bound(parts, (side + 10, 1.5 * side + 10), 5.0) == 1
    assert N.sheet_bound(parts, (side + 10, 0.9 * side + 10), 5.0) == 2


def test_rect_engine_turns_items_a_quarter() -> None:
    """Bin packing places a rectangle turned when only so it fits beside another."""
    from fabkit.nesting import _Bin

    b = _Bin(100.0, 60.0)
    b.take(0.0, 0.0, 70.0, 60.0)
    assert b.best(40.0, 25.0) is None  # 30 wide left
    assert b.best(25.0, 40.0) is not None
    assert b.free == [(70.0, 0.0, 30.0, 60.0)]


def test_bad_engine_or_time_is_refused() -> None:
    parts = _parts(solver.knet(5, 4))
    with pytest.raises(S.FabricationError, match="nesting engine"):
        N.place(parts, engine="magic")
    with pytest.raises(S.FabricationError, match="nesting time"):
        N.place(parts, time_limit=-1.0)


def test_spyrrow_is_reproducible_and_valid() -> None:
    """Two spyrrow runs with one seed give the same placements (one thread, evaluation
    budget), and the parts keep the spacing inside the sheet."""
    from fabkit import nesting_spyrrow as NS

    parts = sorted(_parts(solver.demo_mesh()), key=lambda p: G.area(p.outer))[:8]
    rots = [N._orient(p) for p in parts]
    kw = {"rotations": rots, "time_limit": 30, "seed": 3, "evaluations": 500}
    runs = [NS.pack(parts, (300.0, 200.0), 5.0, **kw) for _ in range(2)]  # type: ignore[arg-type]
    flat = [[(p.name, x, y, a) for sh in run for p, x, y, a in sh] for run in runs]
    assert flat[0] == flat[1]
    sheets = [
        N.Sheet(i + 1, 300.0, 200.0, [(p, N.Placement(i + 1, x, y, r)) for p, x, y, r in sh])
        for i, sh in enumerate(runs[0])
    ]
    ne = N.Nesting(sheets, {}, parts, 300.0, 200.0, 5.0)
    assert sum(len(s.parts) for s in sheets) == len(parts)
    _check_sheets(ne)
