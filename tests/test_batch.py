"""`splintcad batch`: inputs and manifests, resuming, failures, the summary, worker crashes."""

from __future__ import annotations

import csv
import json

import pytest

from splintcad import batch
from splintcad.batch import Job, collect_jobs, read_manifest, up_to_date
from splintcad.cli import main
from splintcad.errors import InputError
from splintcad.fingerprint import input_hash
from splintcad.io import sha256
from splintcad.params import DesignParams


def _scans(folder, names):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"solid broken\nendsolid\n")
    return folder


def test_inputs_folder_glob_file_and_example(tmp_path):
    scans = _scans(tmp_path / "scans", ["b.stl", "a.OBJ", "c.ply", "notes.txt"])
    _scans(tmp_path / "more", ["a.stl"])
    jobs = collect_jobs([scans, str(tmp_path / "more" / "*.stl"), "example"], example=False)
    assert [j.name for j in jobs] == ["a", "b", "c", "a-2", "example"]  # names made unique, in order
    assert jobs[0].scan == str((scans / "a.OBJ").resolve())
    assert all(j.params == DesignParams() for j in jobs)
    with pytest.raises(InputError, match="matches no scan"):
        collect_jobs([str(tmp_path / "nothing" / "*.stl")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no scans"):
        collect_jobs([tmp_path / "empty"])


def test_csv_manifest_rows_override_the_base_design(tmp_path):
    _scans(tmp_path / "scans", ["wrist.stl"])
    manifest = tmp_path / "clinic.csv"
    manifest.write_text("scan,name,spacing_mm,optimizer,planes\n"
                        "scans/wrist.stl,,,,\n"
                        "\n"
                        "example,fine,11,faithful,0,0,0,1,0,0\n".replace("0,0,0,1,0,0", '"0,0,0,1,0,0"'))
    jobs = read_manifest(manifest, DesignParams(bar_radius_mm=1.8))
    assert [j.name for j in jobs] == ["wrist", "fine"]
    assert jobs[0].scan == str((tmp_path / "scans" / "wrist.stl").resolve())
    assert jobs[0].params == DesignParams(bar_radius_mm=1.8)
    assert jobs[1].scan == "example"
    assert jobs[1].params.spacing_mm == 11 and jobs[1].params.optimizer == "faithful"
    assert jobs[1].params.bar_radius_mm == 1.8 and len(jobs[1].params.planes) == 1


def test_manifest_columns_are_field_names(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("scan,spacing\nexample,12\n")
    with pytest.raises(InputError, match=r"unknown design parameters \['spacing'\]"):
        read_manifest(manifest)


def test_toml_manifest(tmp_path):
    manifest = tmp_path / "m.toml"
    manifest.write_text('[design]\nbar_radius_mm = 1.5\n\n[[scans]]\nscan = "example"\n\n'
                        '[[scans]]\nscan = "example"\nname = "coarse"\nspacing_mm = 20.0\n'
                        '[[scans]]\nscan = "example"\nname = "bad"\nspacing_mm = 2.0\n')
    jobs = read_manifest(manifest, DesignParams(spacing_mm=14))
    assert [(j.name, j.params and j.params.spacing_mm) for j in jobs] == [
        ("example", 14), ("coarse", 20.0), ("bad", None)]
    assert jobs[0].params.bar_radius_mm == 1.5
    assert "bad" not in jobs[2].error and "[[scans]] number 3" in jobs[2].error and "spacing_mm" in jobs[2].error
    manifest.write_text('[[scans]]\nname = "x"\n')
    with pytest.raises(InputError, match="needs scan"):
        read_manifest(manifest)
    manifest.write_text('[[scans]]\nscan = "example"\nspacing = 3\n')
    with pytest.raises(InputError, match="unknown design parameters"):
        read_manifest(manifest)


def test_input_hash_follows_content_and_parameters(tmp_path):
    a, b = tmp_path / "a.stl", tmp_path / "b.stl"
    a.write_bytes(b"one")
    b.write_bytes(b"one")
    p = DesignParams()
    assert input_hash(a, p) == input_hash(b, p)  # only the bytes count, not the name
    assert input_hash(a, p) != input_hash(a, p.replace(spacing_mm=12))
    b.write_bytes(b"two")
    assert input_hash(a, p) != input_hash(b, p)
    assert input_hash("example", p) != input_hash("example", p.replace(seed=1))


def _fake_build_folder(outdir, job, weight=50.0):
    outdir.mkdir(parents=True)
    for name in ("splint.step", "top.stl"):
        (outdir / name).write_text("data")
    report = {"source": job.scan, "input_hash": input_hash(job.scan, job.params),
              "lattice": {"open_area_fraction": 0.3}, "stages": {"splint": {"total_weight_g": weight}},
              "timings_s": {"total": 40.0}, "outputs": ["report.json", "splint.step", "top.stl"]}
    (outdir / "report.json").write_text(json.dumps(report))
    files = {name: sha256(outdir / name) for name in report["outputs"]}
    (outdir / ".complete").write_text(json.dumps({"format": 1, "files": files}))
    return report


def test_up_to_date_needs_same_input_hash_and_a_complete_manifest(tmp_path):
    job = Job("example", "example", DesignParams())
    _fake_build_folder(tmp_path / "example", job)
    assert up_to_date(tmp_path / "example", job.hash)["stages"]["splint"]["total_weight_g"] == 50.0
    assert up_to_date(tmp_path / "example", Job("example", "x", DesignParams(spacing_mm=12)).hash) is None
    (tmp_path / "example" / "top.stl").write_text("changed")
    assert up_to_date(tmp_path / "example", job.hash) is None  # the manifest's hash no longer matches
    (tmp_path / "example" / "top.stl").unlink()
    assert up_to_date(tmp_path / "example", job.hash) is None


def test_batch_goes_on_after_failures_and_skips_up_to_date(tmp_path, capsys):
    """Two bad scans and a missing one fail, a row with a bad design fails, the up-to-date
    example is skipped; batch.csv/json list every scan and the exit code is 2 (bad input)."""
    scans = _scans(tmp_path / "scans", ["broken.stl"])
    (scans / "random.obj").write_bytes(bytes(range(256)) * 4)
    out = tmp_path / "out"
    _fake_build_folder(out / "example", Job("example", "example", DesignParams()), weight=61.0)
    manifest = tmp_path / "m.csv"
    manifest.write_text("scan,name,spacing_mm\nexample,,\nexample,tight,3\nscans/missing.stl,,\n")
    code = main(["batch", str(scans), str(manifest), "-o", str(out), "--jobs", "2"])
    assert code == 2
    rows = list(csv.DictReader((out / "batch.csv").open()))
    assert [r["name"] for r in rows] == ["broken", "random", "example", "tight", "missing"]
    status = {r["name"]: r["status"] for r in rows}
    assert status == {"broken": "failed", "random": "failed", "example": "skipped", "tight": "failed",
                      "missing": "failed"}
    assert list(rows[0]) == list(batch.COLUMNS)
    example = rows[2]
    assert example["weight_g"] == "61.0" and example["open_area_pct"] == "30.0" and example["kind"] == ""
    for r in rows:
        if r["status"] == "failed":
            assert r["error"] and "internal" not in r["error"], r
    assert "broken.stl" in rows[0]["error"] and "missing.stl" in rows[4]["error"]
    summary = json.loads((out / "batch.json").read_text())
    assert summary["counts"] == {"ok": 0, "skipped": 1, "failed": 4, "pending": 0}
    assert not (out / "broken").exists() or not any((out / "broken").iterdir())
    printed = capsys.readouterr().out
    assert "skipped example" in printed.replace("  ", " ") and "1 skipped" in printed


def test_a_crashing_worker_fails_only_its_scan(tmp_path):
    """A worker killed by a signal (as by the OOM killer) breaks the pool: the others are rerun and pass."""
    import batch_helpers

    jobs = [Job("example", n, DesignParams()) for n in ("a", "crash", "b", "c")]
    todo = [(i, j, str(tmp_path / j.name)) for i, j in enumerate(jobs)]
    rows = dict(batch._run_local(todo, 2, 1, build=batch_helpers.crash_or_row))
    assert sorted(rows) == [0, 1, 2, 3]
    assert rows[1]["status"] == "failed" and rows[1]["error_kind"] == "crash" and "died" in rows[1]["error"]
    assert all(rows[i]["status"] == "ok" and rows[i]["solid_workers"] == "1" for i in (0, 2, 3))
    assert batch.status_exit_code({"rows": list(rows.values())}) == 1


# ---------------------------------------------------------------- full builds (slow)

BUILT = ("draft_lattice.obj", "lattice.obj", "splint.step", "top.stl", "bottom.stl")
VARIATION = {"spacing_mm": 16.0}  # the example's one variation: coarser struts, a shorter build


@pytest.fixture(scope="module")
def clinic_run(cached_build, tmp_path_factory):
    """examples/batch_clinic.py over a manifest of the example (up to date: a copy of the cached build),
    one variation (built by a worker process) and a broken scan (fails)."""
    import runpy
    import shutil
    from pathlib import Path

    root = tmp_path_factory.mktemp("clinic")
    out = root / "out"
    shutil.copytree(cached_build("example").outdir, out / "example")
    (root / "broken.stl").write_bytes(b"solid broken\nendsolid\n")
    manifest = root / "clinic.csv"
    manifest.write_text("scan,name,spacing_mm\nexample,example,\nexample,coarse,16\nbroken.stl,broken,\n")
    recipe = runpy.run_path(str(Path(__file__).parents[1] / "examples" / "batch_clinic.py"), run_name="recipe")
    code = recipe["main"]([str(manifest), str(out), "2"])
    return root, out, code


@pytest.mark.slow
def test_batch_clinic_recipe_builds_skips_and_fails(clinic_run, capsys):
    root, out, code = clinic_run
    assert code == 2  # the broken scan
    summary = json.loads((out / "batch.json").read_text())
    status = {r["name"]: r["status"] for r in summary["rows"]}
    assert status == {"example": "skipped", "coarse": "ok", "broken": "failed"}
    coarse = next(r for r in summary["rows"] if r["name"] == "coarse")
    report = json.loads((out / "coarse" / "report.json").read_text())
    assert report["parameters"]["spacing_mm"] == 16.0
    assert report["input_hash"] == coarse["input_hash"] == input_hash("example", DesignParams(**VARIATION))
    assert coarse["weight_g"] > 0 and 0 < coarse["open_area_pct"] < 100
    for name in BUILT:
        assert (out / "coarse" / name).stat().st_size > 0, name
    # Run again: everything up to date is skipped, the broken scan fails again.
    assert main(["batch", str(root / "clinic.csv"), "-o", str(out), "--jobs", "2", "--json"]) == 2
    again = json.loads(capsys.readouterr().out)
    assert [r["status"] for r in again["rows"]] == ["skipped", "skipped", "failed"]


@pytest.mark.slow
def test_dask_cluster_builds_the_same_files_as_a_local_run(clinic_run, tmp_path, capsys):
    """A LocalCluster's worker process builds the example through --dask, byte for byte the files of
    the in-process build (copied into the clinic's folder)."""
    distributed = pytest.importorskip("distributed")
    _, local, _ = clinic_run
    manifest = tmp_path / "m.csv"
    manifest.write_text("scan,name\nexample,example\n")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code = main(["batch", str(manifest), "-o", str(out), "--dask", cluster.scheduler_address, "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0, summary
    assert [r["status"] for r in summary["rows"]] == ["ok"] and summary["runner"].startswith("dask")
    for name in BUILT:  # STEP included: export orders OCCT's colour styles (byte-identical across processes)
        assert (out / "example" / name).read_bytes() == (local / "example" / name).read_bytes(), name


@pytest.mark.slow  # the budget is noticed when the offset stage's C++ call returns: tens of seconds
def test_max_seconds_fails_a_slow_build_and_the_batch_goes_on(tmp_path, capsys):
    out = tmp_path / "out"
    _scans(tmp_path, ["broken.stl"])
    code = main(["batch", "--example", str(tmp_path / "broken.stl"), "-o", str(out), "--max-seconds", "0.5",
                 "--json"])
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert code == 2 and [r["status"] for r in rows] == ["failed", "failed"]
    assert "time budget" in rows[0]["error"] and rows[0]["error_kind"] == "input"
    assert not (out / "example").exists()


def test_a_job_stuck_where_its_budget_cannot_be_noticed_is_killed(tmp_path, monkeypatch):
    """A batch job's max_seconds is a hard limit too: a stage that never lets the budget be noticed
    (signals held, as in a long C++ call) is killed; the row says so and the folder is not made."""
    import signal
    import time

    from splintcad import pipeline

    def stuck(state):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM, signal.SIGINT, signal.SIGTERM})
        time.sleep(120)

    monkeypatch.setattr(pipeline, "STAGES", [("stuck", stuck)])
    out = tmp_path / "stuck"
    t0 = time.monotonic()
    row = batch.build_job(Job("example", "stuck", DesignParams(), max_seconds=1.0), str(out))
    assert time.monotonic() - t0 < 30
    assert row["status"] == "failed" and row["error_kind"] == "input", row
    assert "time budget of 1 s" in row["error"] and "cannot be interrupted" in row["error"]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".splintcad-" in p.name]
