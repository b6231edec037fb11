"""`splintcad build` end to end: outputs, report, progress, errors, determinism."""

from __future__ import annotations

import json

import pytest

from splintcad.cli import main
from splintcad.lattice.lattice import read_lattice


@pytest.fixture(scope="module")
def example_build(cached_build):
    """The folder of the session's default build of the example (the one other modules share: a full
    build costs tens of seconds); the second build below goes through the command line."""
    return cached_build("example").outdir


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
    assert set(report["outputs"]) >= {"lattice.obj", "report.json", "draft_lattice.obj",
                                      "splint.step", "top.stl", "bottom.stl"}
    for name in report["outputs"]:
        assert (out / name).stat().st_size > 0
    solid = report["stages"]["solid"]
    assert solid["valid"] and solid["solids"] == 1 and abs(solid["volume_difference_percent"]) < 1
    parts = report["stages"]["splint"]
    assert {"top", "bottom"} <= set(parts["parts"])
    assert [p.name for p in out.glob(".*")] == [".complete"]  # the manifest; no temporary files
    assert not any(p.name.startswith(f".{out.name}.") for p in out.parent.iterdir())


def test_build_with_config_and_overrides(tmp_path, capsys):
    config = tmp_path / "design.toml"
    # Coarse struts keep this second full build (B-rep included) short.
    config.write_text("[design]\nspacing_mm = 22.0\noptimizer = 'off'\nbar_radius_mm = 1.5\n")
    out = tmp_path / "out"
    assert main(["build", "--example", "-o", str(out), "--config", str(config), "--bar-radius", "2.5"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["parameters"]["spacing_mm"] == 22.0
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
    from splintcad.mesh.scan import load_scan

    path = tmp_path / "hand.stl"
    assert main(["example", "-o", str(path)]) == 0
    mesh, rep = load_scan(path)
    assert rep.watertight and 300 < max(mesh.extents) < 360  # forearm 200 mm, hand and fingers


def test_lattice_is_deterministic(example_build, tmp_path):
    """Same input and parameters, same lattice (the stages up to the rim band and the
    nodes' lift off the skin, rerun)."""
    from splintcad.lattice.lattice import write_lattice
    from splintcad.params import DesignParams
    from splintcad.pipeline import EXAMPLE, STAGES, BuildState, run_stages

    upto_optimize = STAGES[: [name for name, _ in STAGES].index("clearance") + 1]
    state, _ = run_stages(BuildState(EXAMPLE, DesignParams()), upto_optimize, progress=None)
    write_lattice(state.lattice, tmp_path / "lattice.obj")
    assert (tmp_path / "lattice.obj").read_bytes() == (example_build / "lattice.obj").read_bytes()


@pytest.mark.slow
def test_build_outputs_are_deterministic(example_build, tmp_path):
    """`splintcad build --example`, run after the session's API build of it in the same process (as a
    batch script runs them), writes byte-identical lattices, STEP and STL files, and reports the same
    volumes."""
    out = tmp_path / "again"
    assert main(["build", "--example", "-o", str(out)]) == 0
    for name in ("draft_lattice.obj", "lattice.obj", "splint.step", "top.stl", "bottom.stl", "splint.3mf",
                 "preview.png", "stress.png", "holes.png", "report.html"):
        assert (out / name).read_bytes() == (example_build / name).read_bytes(), name
    first, second = (json.loads((d / "report.json").read_text())["stages"] for d in (example_build, out))
    assert first["solid"]["volume_mm3"] == second["solid"]["volume_mm3"]
    assert first["splint"]["parts"] == second["splint"]["parts"]
    # The whole report but for the times.
    reports = [_without_times(json.loads((d / "report.json").read_text())) for d in (example_build, out)]
    assert reports[0] == reports[1]
    hashes = [json.loads((d / ".complete").read_text())["files"] for d in (example_build, out)]
    assert set(hashes[0]) == set(hashes[1]) and {k for k in hashes[0] if hashes[0][k] != hashes[1][k]} <= {"report.json"}


def _without_times(value):
    """A report without its timings: ``timings_s``, ``seconds`` and keys ending in ``_s``."""
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items()
                if k not in ("timings_s", "seconds", "levels") and not k.endswith("_s")}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def test_holders_placed_beside_the_solid_end_with_the_stages():
    """A stage list that ends before the splint stage ends the holders' placement process too."""
    from splintcad.params import DesignParams
    from splintcad.pipeline import EXAMPLE, BuildState, run_stages

    closed = []

    class Job:
        def close(self):
            closed.append(True)

    state = BuildState(EXAMPLE, DesignParams())
    state.holders_job = Job()
    state, _ = run_stages(state, [("noop", lambda s: {})], progress=None)
    assert closed == [True] and state.holders_job is None
