"""`splintcad build` end to end: outputs, report, progress, errors, determinism."""

from __future__ import annotations

import json

import pytest

from splintcad.cli import main
from splintcad.lattice import read_lattice


@pytest.fixture(scope="module")
def example_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("example")
    assert main(["build", "--example", "-o", str(out)]) == 0
    return out


def test_build_writes_lattice_and_report(example_build, capsys):
    out = example_build
    report = json.loads((out / "report.json").read_text())
    lattice = read_lattice(out / "lattice.obj")
    assert report["lattice"]["vertices"] == len(lattice.vertices)
    assert report["parameters"]["bar_radius_mm"] == 2.0 and report["parameters"]["spacing_mm"] == 13.0
    assert report["units"] == {"used": "mm", "inferred": True}
    assert len(report["axis"]["direction"]) == 3
    for stage in ("load", "axis", "offset", "trim", "remesh", "optimize"):
        assert report["timings_s"][stage] >= 0
        assert stage in report["stages"]
    opt = report["stages"]["optimize"]
    assert opt["before"]["closed_holes"] >= opt["after"]["closed_holes"] == 0
    assert set(report["outputs"]) >= {"lattice.obj", "report.json", "draft_lattice.obj"}


def test_build_with_config_and_overrides(tmp_path, capsys):
    config = tmp_path / "design.toml"
    config.write_text("[design]\nspacing_mm = 16.0\noptimizer = 'off'\nbar_radius_mm = 1.5\n")
    out = tmp_path / "out"
    assert main(["build", "--example", "-o", str(out), "--config", str(config), "--bar-radius", "2.5"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["parameters"]["spacing_mm"] == 16.0
    assert report["parameters"]["bar_radius_mm"] == 2.5  # the command line wins over the file
    assert report["stages"]["optimize"] == {"mode": "off"}
    printed = capsys.readouterr().out
    for stage in ("load", "axis", "offset", "trim", "remesh"):
        assert f"[{stage:>9}]" in printed


def test_bad_config_names_the_file(tmp_path, capsys):
    config = tmp_path / "design.toml"
    config.write_text("spacing = 13\n")
    out = tmp_path / "out"
    assert main(["build", "--example", "-o", str(out), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "unknown design parameters" in err
    assert not out.exists()


def test_bad_scan_gives_error_and_no_output(tmp_path, capsys):
    scan = tmp_path / "scan.stl"
    scan.write_bytes(b"solid broken\nendsolid\n")
    out = tmp_path / "out"
    assert main(["build", str(scan), "-o", str(out)]) == 2
    assert str(scan) in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_example_command_writes_a_scan(tmp_path, capsys):
    from splintcad.scan import load_scan

    path = tmp_path / "forearm.stl"
    assert main(["example", "-o", str(path)]) == 0
    mesh, rep = load_scan(path)
    assert rep.watertight and 180 < max(mesh.extents) < 240


@pytest.mark.slow
def test_build_is_deterministic(example_build, tmp_path):
    again = tmp_path / "again"
    assert main(["build", "--example", "-o", str(again)]) == 0
    for name in ("lattice.obj", "draft_lattice.obj"):
        assert (again / name).read_bytes() == (example_build / name).read_bytes()
