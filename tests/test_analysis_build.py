"""The analysis in a build: report.json sections, pictures, report.html; design by target."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh

from splintcad.errors import InputError
from splintcad.params import DesignParams


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_pictures_are_deterministic_and_sized():
    from splintcad.analysis import pictures
    from splintcad.analysis.loads import analyse_strength
    from tube_lattice import tube

    lattice, axis, skin = tube(nu=14, nv=9, radius=25.0)
    s = analyse_strength(lattice, axis=axis.direction, dorsal=axis.v)
    b = s.cases["bending"]
    args = (lattice.vertices, s.frame.bars, b.solution.stress_mpa, axis.direction, axis.v, 50.0,
            b.loaded_nodes, b.support_nodes)
    one, two = pictures.stress_png(*args), pictures.stress_png(*args)
    assert one == two and png_size(one) == (1200, 480)
    assert b"Software" not in one  # no version stamp
    prev = pictures.preview_png(skin, {}, axis.direction, axis.v)
    assert png_size(prev) == (1200, 480) and len(prev) > 10_000
    holes = pictures.holes_png(np.arange(0.0, 6.0), np.array([1, 4, 2, 0, 3]), 2)
    assert png_size(holes) == (700, 400)


def test_preview_with_its_views_drawn_in_workers_is_the_same_picture():
    """PreviewJob draws its views (and a picture put beside them) in forked processes: the same bytes
    as drawing them here, also when the job is closed before its picture is asked for (then they
    are drawn here)."""
    from splintcad.analysis import pictures
    from tube_lattice import tube

    _, axis, skin = tube(nu=14, nv=9, radius=25.0)
    parts = {"top": trimesh.creation.icosphere(3, 12.0), "bottom": trimesh.creation.box((20.0, 30.0, 10.0))}
    parts["bottom"].apply_translation((0.0, 0.0, -15.0))
    here = pictures.preview_png(skin, parts, axis.direction, axis.v, "parts")
    holes = (np.arange(0.0, 6.0), np.array([1, 4, 2, 0, 3]), 2)
    job = pictures.PreviewJob(skin, parts, axis.direction, axis.v, "parts", workers=2)
    try:
        assert job._futures is not None  # the views are drawn in workers
        beside = job.beside(pictures.holes_png, *holes)  # another picture drawn in a worker after them
        assert job.png() == here
        assert beside() == pictures.holes_png(*holes)
    finally:
        job.close()
    closed = pictures.PreviewJob(skin, parts, axis.direction, axis.v, "parts", workers=2)
    closed.close()
    assert closed.png() == here
    assert closed.beside(pictures.holes_png, *holes)() == pictures.holes_png(*holes)  # drawn here
    assert png_size(here) == (1200, 480)


def test_raster_paints_the_nearest_triangle_in_front():
    """Two overlapping triangles: where both cover a pixel the nearer one's colour shows (whatever
    their order), elsewhere each its own, and outside them the image is transparent."""
    from splintcad.analysis.pictures import raster

    p = np.array([[0, 0, 1.0], [10, 0, 1.0], [0, 10, 1.0],  # far, red
                  [2, 2, 5.0], [12, 2, 5.0], [2, 12, 5.0]])  # near, blue
    colours = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    lo, hi = np.array([0.0, 0.0]), np.array([12.0, 12.0])
    for order in ([0, 1], [1, 0]):
        faces = np.array([[0, 1, 2], [3, 4, 5]])[order]
        img = raster(p, faces, colours[order], lo, hi, width_px=120)
        assert img.shape == (120, 120, 4)
        at = lambda x, y: tuple(img[int(y * 10), int(x * 10)])  # noqa: E731 (row 0 at y = 0)
        assert at(4, 4) == (0, 0, 255, 255)  # both: the near one
        assert at(1, 1) == (255, 0, 0, 255)  # the far one alone
        assert at(9, 9)[3] == 0 and at(11.5, 0.5)[3] == 0


def test_raster_covers_a_closed_mesh_without_gaps():
    """A whole sphere (front and back, hundreds of small triangles sharing edges) fills its disc:
    every pixel well inside is painted with a front triangle's colour, none well outside."""
    from splintcad.analysis.pictures import raster

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    v, f = sphere.vertices, sphere.faces
    front = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2] > 0
    colours = np.where(front[:, None], [0.5, 0.5, 0.5], [0.0, 0.0, 1.0])  # the back ones blue
    lo, hi = np.array([-12.0, -12.0]), np.array([12.0, 12.0])
    img = raster(v, f, colours, lo, hi, width_px=240)
    y, x = (np.indices(img.shape[:2]) + 0.5) / 10.0 - 12.0  # pixel centres, mm
    r = np.hypot(x, y)
    assert (img[r < 9.8] == (128, 128, 128, 255)).all()
    assert (img[r > 10.1, 3] == 0).all()


@pytest.mark.slow
def test_example_build_writes_the_analysis(cached_build):
    result = cached_build("example")
    out = result.outdir
    facts = result.report["stages"]["analysis"]
    for name in ("preview.png", "stress.png", "holes.png", "report.html"):
        assert (out / name).is_file() and (out / name).stat().st_size > 5_000, name
        assert name in result.report["outputs"]
    assert png_size((out / "preview.png").read_bytes()) == (1200, 480)
    cases = facts["strength"]["cases"]
    assert set(cases) == {"bending", "squeeze", "torsion"}
    assert facts["strength"]["rigid_links"] == len(result.splint.holders)
    assert cases["bending"]["stiffness"] > 0 and cases["bending"]["safety_factor"] > 0
    printing = facts["printing"]
    assert set(printing["parts"]) == {"top", "bottom"}
    assert printing["estimate"] is True  # slicer "none" by default
    assert printing["total"]["cost"] == pytest.approx(
        printing["total"]["mass_g"] * result.params.cost_per_kg / 1000, abs=0.02)
    # mass from the parts' volumes (100 % infill) = the parts' weights in the splint report
    for name, part in printing["parts"].items():
        assert part["mass_g"] == pytest.approx(result.report["stages"]["splint"]["parts"][name]["weight_g"], rel=0.01)
        assert part["orientation"]["fits_bed"]
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 3
    assert f"{cases['bending']['stiffness']:.4g} N/mm" in page
    assert f"{printing['total']['mass_g']:.1f} g" in page
    assert "ESTIMATE" in page and "spacing_mm" in page
    json.dumps(facts)  # JSON-ready


def test_target_search_chooses_and_explains(wrist_scan_path):
    from splintcad.analysis.target import search

    params = DesignParams(spacing_min_mm=13.0, spacing_max_mm=17.0, bar_radius_min_mm=1.75, bar_radius_max_mm=2.25,
                          min_stiffness_n_per_mm=60.0)
    result = search(str(wrist_scan_path), params, points=2)
    assert len(result.table) == 4
    c = result.chosen
    assert c["meets"] and c["bending_n_per_mm"] >= 60.0
    assert c["weight_g"] == min(r["weight_g"] for r in result.table if r["meets"])
    # stiffness grows with the bar radius at one spacing
    for s in (13.0, 17.0):
        k = [r["bending_n_per_mm"] for r in result.table if r["spacing_mm"] == s]
        assert k[1] > k[0]
    impossible = params.replace(min_stiffness_n_per_mm=1e5, max_weight_g=1.0)
    with pytest.raises(InputError, match="no spacing/bar radius pair in range meets.*best found: stiffest"):
        search(str(wrist_scan_path), impossible, points=2)
