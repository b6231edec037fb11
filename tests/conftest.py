"""Shared fixtures: the real demo data (when ../shared exists) and built pipelines."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
WRIST_SCAN = SHARED_DATA / "wrist_scan.obj"
WRIST_DRAFT = SHARED_DATA / "wrist_draft_lattice.obj"


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"real demo data not available ({path})")
    return path


@pytest.fixture(scope="session")
def wrist_scan_path() -> Path:
    return _need(WRIST_SCAN)


@pytest.fixture(scope="session")
def wrist_draft_path() -> Path:
    return _need(WRIST_DRAFT)


@pytest.fixture(scope="session")
def example_draft_state():
    """The built-in example through the draft stages (load .. remesh), once per session."""
    from splintcad.params import DesignParams
    from splintcad.pipeline import DRAFT_STAGES, EXAMPLE, BuildState, run_stages

    state, report = run_stages(BuildState(EXAMPLE, DesignParams()), DRAFT_STAGES, progress=None)
    return state, report


@pytest.fixture(scope="session")
def wrist_draft_state(wrist_scan_path):
    """The real wrist scan through the draft stages, once per session."""
    from splintcad.params import DesignParams
    from splintcad.pipeline import DRAFT_STAGES, BuildState, run_stages

    state, report = run_stages(BuildState(str(wrist_scan_path), DesignParams()), DRAFT_STAGES, progress=None)
    return state, report


SCANS = SHARED_DATA / "scans"


@pytest.fixture(scope="session")
def cached_build(tmp_path_factory):
    """``cached_build(source, **design) -> BuildResult``: one full build per (source, design) per session.

    Tests of different modules that need the same build of the same scan share
    it (each full build costs tens of seconds). ``source`` is ``"example"`` or a
    path; a missing path skips the test. A build that fails raises its error
    again for every test that asks for it, without building again.
    """
    from splintcad.params import DesignParams
    from splintcad.pipeline import build

    cache: dict = {}

    def get(source, **design):
        if source != "example":
            _need(Path(source))
        key = (str(source), tuple(sorted(design.items())))
        if key not in cache:
            out = tmp_path_factory.mktemp("build")
            try:
                cache[key] = build(source, out, DesignParams(**design), progress=None)
            except Exception as exc:  # a failed build is not run again: its error is raised again
                cache[key] = exc
        if isinstance(cache[key], Exception):
            raise cache[key]
        return cache[key]

    return get


@pytest.fixture(scope="session")
def wrist_sleeve_state(wrist_draft_state):
    """The real wrist as a forced ``sleeve`` (today's forearm band): the default
    build's scan, offset for the sleeve's region, trimmed and remeshed again."""
    from dataclasses import replace

    from splintcad.params import DesignParams
    from splintcad.mesh.offset import offset_surface
    from splintcad.mesh.remesh import remesh
    from splintcad.mesh.trim import plan_region, region_planes, trim

    state, _ = wrist_draft_state
    params = DesignParams(kind="sleeve")
    plan = plan_region(state.scan, state.axis, state.profile, state.landmarks, params, state.source)
    offset, _ = offset_surface(state.scan, params.offset_mm, planes=region_planes(plan, state.axis))
    patch, report = trim(offset, state.axis, state.profile, params, plan)
    draft = remesh(patch, params.spacing_mm, params.bar_radius_mm)
    return replace(state, params=params, region=plan, offset=offset, patch=patch, draft=draft, lattice=draft), report
