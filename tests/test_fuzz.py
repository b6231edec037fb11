"""Fuzzing through the command line in process: random meshes, parameter sets and TOML files give a
passing build or a ``splintcad: error: <file>: <problem>`` (exit 2), never a bug (exit 1).

Bounded: a fixed number of examples from a fixed seed (derandomised). Most mesh builds stop after the
stages that read arbitrary meshes (load, axis); a few limb-sized ones go on through the offset, the
region, the trim and the remesh (the draft lattice), each under a time budget; the B-rep stages run on
real limbs elsewhere.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import splintcad.pipeline as pipeline  # noqa: E402
from splintcad.cli import main  # noqa: E402
from splintcad.errors import ParameterError, StageError  # noqa: E402
from splintcad.io import is_complete  # noqa: E402
from splintcad.params import DesignParams, check_value, fields  # noqa: E402

FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    return rc, err.getvalue()


# --------------------------------------------------------------------------- meshes

@st.composite
def meshes(draw):
    """(vertices, faces) of a limb-like tube, a partial sphere or a triangle soup, then spoilt at random."""
    import trimesh

    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["tube", "partial_sphere", "soup", "flat"]))
    size = draw(st.sampled_from([200.0, 60.0, 900.0]))
    if kind == "tube":
        mesh = trimesh.creation.capsule(height=size, radius=size * draw(st.floats(0.05, 0.5)), count=[12, 12])
    elif kind == "partial_sphere":
        mesh = trimesh.creation.icosphere(2, radius=size / 2)
        mesh.update_faces(mesh.face_normals[:, 2] > draw(st.floats(-0.9, 0.9)))
    elif kind == "flat":
        mesh = trimesh.creation.box((size, size, 0.0))
    else:
        mesh = trimesh.Trimesh(rng.uniform(0, size, (draw(st.integers(3, 300)), 3)),
                               rng.integers(0, 3, (1, 3)), process=False)
        n = len(mesh.vertices)
        mesh = trimesh.Trimesh(mesh.vertices, rng.integers(0, n, (draw(st.integers(1, 200)), 3)), process=False)
    v, f = np.asarray(mesh.vertices, float).copy(), np.asarray(mesh.faces).copy()
    if len(f) and draw(st.booleans()):  # shuffled winding
        flip = rng.random(len(f)) < draw(st.floats(0, 1))
        f[flip] = f[flip][:, ::-1]
    if len(f) > 4 and draw(st.booleans()):  # holes
        f = f[rng.random(len(f)) > draw(st.floats(0, 0.5))]
    if draw(st.booleans()):  # stray vertices
        v = np.vstack([v, rng.uniform(v.min(axis=0), v.max(axis=0), (draw(st.integers(1, 50)), 3))])
    if draw(st.booleans()):  # duplicate and degenerate faces
        extra = f[: draw(st.integers(0, 5))]
        f = np.vstack([f, extra, np.array([[0, 0, 1]])]) if len(v) > 1 else f
    if len(v) and draw(st.integers(0, 9)) == 9:
        v[rng.integers(len(v))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    v = v * draw(st.sampled_from([1.0, 1e-3, 10.0, 1e3, 1e-6, 1e7]))
    return v, f


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_random_meshes_build_or_give_our_error(suffix, monkeypatch):
    import trimesh

    monkeypatch.setattr(pipeline, "STAGES", pipeline.DRAFT_STAGES[:2])  # load, axis

    @settings(FUZZ, max_examples=20)
    @given(meshes())
    def check(mesh):
        v, f = mesh
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"scan{suffix}"
            with np.errstate(all="ignore"):
                trimesh.Trimesh(v, f, process=False).export(path)
            out = Path(tmp) / "out"
            rc, err = _run(["build", str(path), "-o", str(out)])
            assert rc in (0, 2), err
            if rc == 0:
                assert is_complete(out)
            else:
                assert err.strip().splitlines()[-1].startswith(f"splintcad: error: {path}: "), err
                assert not out.exists()
            assert sorted(p.name for p in Path(tmp).iterdir()) in ([path.name], sorted([path.name, "out"]))

    check()


@st.composite
def limbs(draw):
    """(vertices, faces) of a limb-sized tube in mm (a capsule, bent or not, cut open at one or both
    ends, noisy), then spoilt as :func:`meshes` spoils: what the stages after load must survive."""
    import trimesh

    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    length, radius = draw(st.floats(150, 320)), draw(st.floats(18, 45))
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[24, 24])
    v, f = np.asarray(mesh.vertices, float).copy(), np.asarray(mesh.faces).copy()
    bend = draw(st.floats(-0.004, 0.004))  # mm^-1: a joint-like curve of the centre line
    v[:, 0] += bend * v[:, 2] ** 2
    v += rng.normal(0, draw(st.sampled_from([0.0, 0.1, 0.5])), v.shape)
    ends = draw(st.sampled_from(["closed", "one cut", "two cuts"]))
    centre_z = v[f].mean(axis=1)[:, 2]
    if ends != "closed":
        f = f[centre_z < length / 2 - radius * 0.3]
    if ends == "two cuts":
        f = f[v[f].mean(axis=1)[:, 2] > -length / 2 + radius * 0.3]
    if draw(st.booleans()):  # shuffled winding
        flip = rng.random(len(f)) < draw(st.floats(0, 0.5))
        f[flip] = f[flip][:, ::-1]
    if draw(st.booleans()):  # small holes
        f = f[rng.random(len(f)) > draw(st.floats(0, 0.02))]
    if draw(st.booleans()):  # debris
        debris = trimesh.creation.icosphere(1, radius=draw(st.floats(0.5, 5)))
        offset = len(v)
        v = np.vstack([v, debris.vertices + rng.uniform(-100, 100, 3)])
        f = np.vstack([f, debris.faces + offset])
    angles = rng.normal(size=3)
    rotation = trimesh.transformations.rotation_matrix(np.linalg.norm(angles), angles)[:3, :3]
    return v @ rotation.T + rng.uniform(-500, 500, 3), f


@pytest.mark.slow
def test_random_limbs_through_the_draft_stages_build_or_give_our_error(monkeypatch):
    """Limb-like tubes through load, axis, region, offset, trim and remesh: a draft lattice or our error."""
    import trimesh

    monkeypatch.setattr(pipeline, "STAGES", pipeline.DRAFT_STAGES)
    outcomes = []

    # No shrinking: each example costs seconds; the failing example is printed as drawn.
    @settings(FUZZ, max_examples=4, phases=[Phase.explicit, Phase.reuse, Phase.generate])
    @given(limbs())
    def check(mesh):
        v, f = mesh
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "scan.stl"
            trimesh.Trimesh(v, f, process=False).export(path)
            out = Path(tmp) / "out"
            rc, err = _run(["build", str(path), "-o", str(out), "--max-seconds", "120"])
            outcomes.append(err.strip().splitlines()[-1] if rc else "built")
            assert rc in (0, 2), err
            if rc == 0:
                assert is_complete(out) and (out / "draft_lattice.obj").stat().st_size > 0
            else:
                assert err.strip().splitlines()[-1].startswith(f"splintcad: error: {path}: "), err
                assert not out.exists()

    check()
    assert "built" in outcomes, outcomes  # the examples reach the heavy stages, not only refusals


@settings(FUZZ, max_examples=15)
@given(st.binary(min_size=0, max_size=3000), st.sampled_from([".stl", ".obj", ".ply"]))
def test_random_bytes_give_our_error(data, suffix):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"scan{suffix}"
        path.write_bytes(data)
        rc, err = _run(["build", str(path), "-o", str(Path(tmp) / "out")])
        assert rc == 2, err
        assert err.strip().splitlines()[-1].startswith(f"splintcad: error: {path}: "), err
        assert "charset_normalizer" not in err and "Traceback" not in err


# --------------------------------------------------------------------------- parameters

ANY_VALUE = st.one_of(
    st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-100, 100), st.text(max_size=12), st.sampled_from(["screw_block", "clip", "mm", "faithful", "3"]),
    st.lists(st.floats(-10, 10), max_size=4),
)


@settings(FUZZ, max_examples=150)
@given(st.dictionaries(st.sampled_from([f.name for f in fields()]), ANY_VALUE, max_size=5))
def test_random_parameter_sets_are_accepted_or_refused_with_the_field(values):
    try:
        params = DesignParams(**values)
    except ParameterError as exc:
        assert exc.field in {f.name for f in fields()} and exc.field.split("[")[0] in str(exc)
        return
    for f in fields():  # what was accepted passes every field's own check, unchanged
        if f.metadata["type"] in (float, int, str, bool):
            assert check_value(f.name, getattr(params, f.name), f.metadata) == getattr(params, f.name)
    assert DesignParams(**params.as_dict()) == params


# --------------------------------------------------------------------------- TOML


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    return "[" + ", ".join(_toml_value(v) for v in value) + "]"


TOML_VALUE = st.recursive(
    st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(), st.floats(0, 30),
              st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789 ", max_size=10),
              st.sampled_from(["screw_block", "strap_slot", "faithful", "off", "mm", "m"])),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.sampled_from(["point", "normal", "x"]), inner, max_size=3)),
    max_leaves=8,
)
KEYS = st.one_of(st.sampled_from([f.name for f in fields()]), st.sampled_from(["design", "spacing", "bar_radius"]))


@settings(FUZZ, max_examples=60)
@given(st.dictionaries(KEYS, TOML_VALUE, max_size=5), st.booleans(), st.integers(0, 5), st.binary(max_size=3))
def test_random_toml_files_through_the_command_line(table, under_design, cut, junk):
    text = ("[design]\n" if under_design else "") + "".join(f"{k} = {_toml_value(v)}\n" for k, v in table.items())
    data = text.encode()
    if cut:  # damage the file now and then
        data = data[: max(0, len(data) - cut * 3)] + junk

    def stop(*_args, **_kwargs):  # past every check: the build would start here
        raise StageError("stopped by the test")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "design.toml"
        path.write_bytes(data)
        out = Path(tmp) / "out"
        real = pipeline.run_stages
        pipeline.run_stages = stop
        try:
            rc, err = _run(["build", "--example", "-o", str(out), "--config", str(path)])
        finally:
            pipeline.run_stages = real
        assert rc == 2, err
        last = err.strip().splitlines()[-1]
        assert last.startswith(f"splintcad: error: {path}: ") or \
            last == "splintcad: error: built-in example: stopped by the test", err
        assert not out.exists()


FLAG_TEXT = st.one_of(st.sampled_from(["0", "-1", "3", "2.5", "13", "nan", "inf", "1e9", "true", "screw_block",
                                       "nope", "0,0,0,1,0,0", "0,0,0,0,0,0", "1,2", ""]),
                      st.text(alphabet="0123456789.,-eainf", max_size=8))


@settings(FUZZ, max_examples=60)
@given(st.lists(st.tuples(st.sampled_from(range(len(fields()))), FLAG_TEXT), max_size=4))
def test_random_design_flags_through_the_command_line(flags):
    """Generated design flags with random text: a usage error, a parameter error, or a build that starts."""
    from splintcad.options import options

    opts = options()
    argv = [item for i, text in flags for item in (opts[i].flags[0], text)]

    def stop(*_args, **_kwargs):
        raise StageError("stopped by the test")

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        real = pipeline.run_stages
        pipeline.run_stages = stop
        try:
            try:
                rc, err = _run(["build", "--example", "-o", str(out), *argv])
            except SystemExit as exc:  # argparse's usage error
                assert exc.code == 2
                return
        finally:
            pipeline.run_stages = real
        assert rc == 2, err
        last = err.strip().splitlines()[-1]
        assert last.startswith("splintcad: error: ") and "Traceback" not in err, err
        assert not out.exists()
