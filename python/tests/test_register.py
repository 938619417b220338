"""uvtrack.register: against the truth, against the CLI, its outputs, errors and Ctrl-C."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import uvtrack
from conftest import (
    ALL_SCANS,
    BAD,
    REFERENCE,
    REPO,
    SAMPLE,
    SCANS,
    cli_path,
    obj_vertices,
    visible_error,
)

OUTPUTS = ["obj", "mtl", "png", "flo", "confidence.npy"]


def test_against_the_truth(sample_run, truth):
    _, regs = sample_run
    assert [r.name for r in regs] == ["scan_01", "scan_04"]
    for r in regs:
        assert r.status == "ok" and r.error is None
        mean, p95 = visible_error(truth, r.name, r.vertices)
        # measured at full resolution: scan_01 0.185 / 0.458 mm, scan_04 0.263 / 0.805 mm
        # (visible vertices, mean / p95); the identity (the reference's own vertices)
        # is 8 to 10 mm off
        assert mean < 0.3 and p95 < 1.0, (r.name, mean, p95)
    ref = uvtrack.load_scan(REFERENCE).vertices
    assert visible_error(truth, "scan_01", ref)[0] > 3.0


def test_dtypes_and_shapes(sample_run):
    _, regs = sample_run
    ref = uvtrack.load_scan(REFERENCE)
    for r in regs:
        assert r.vertices.dtype == np.float32 and r.vertices.shape == ref.vertices.shape
        assert r.faces.dtype == np.uint32
        np.testing.assert_array_equal(r.faces, ref.faces)
        assert r.confidence.dtype == np.float32 and r.confidence.shape == (len(ref.vertices),)
        assert ((r.confidence >= 0) & (r.confidence <= 1)).all()
        assert r.smoothed is None
        assert isinstance(r.report, dict) and r.report["status"] == "ok"
        assert r.report["name"] == r.name and r.report["folds"] == 0


def test_outputs_are_the_clis_files(sample_run):
    out, regs = sample_run
    report = json.loads((out / "report.json").read_text())
    assert [s["name"] for s in report["scans"]] == [r.name for r in regs]
    assert report["run"]["mode"] == "direct" and report["run"]["method"] == "laplacian"
    assert (out / "report.html").is_file()
    for r, entry in zip(regs, report["scans"]):
        for ext in OUTPUTS:
            assert (out / f"{r.name}.{ext}").is_file()
        entry = dict(entry)
        assert entry == r.report
        # the OBJ holds the same vertices, and the .npy the same confidence
        np.testing.assert_array_equal(obj_vertices(out / f"{r.name}.obj").astype(np.float32), r.vertices)
        np.testing.assert_array_equal(np.load(out / f"{r.name}.confidence.npy"), r.confidence)


def test_same_vertices_as_the_cli(sample_run, tmp_path):
    cli = cli_path()
    if cli is None:
        pytest.skip("no uvtrack binary (cargo build --release)")
    out, regs = sample_run
    cmd = [str(cli), "register", "--quiet", "--reference", str(REFERENCE)] + [str(s) for s in SCANS]
    subprocess.run(cmd + ["--out", str(tmp_path)], check=True, capture_output=True)
    for r in regs:
        theirs = obj_vertices(tmp_path / f"{r.name}.obj")
        ours = obj_vertices(out / f"{r.name}.obj")
        assert np.abs(theirs - ours).max() <= 1e-5
        assert np.abs(theirs - r.vertices).max() <= 1e-5
        np.testing.assert_array_equal(np.load(tmp_path / f"{r.name}.confidence.npy"), r.confidence)


def test_rerun_reads_back_and_without_out(sample_run, tmp_path):
    out, regs = sample_run
    again = uvtrack.register(REFERENCE, SCANS, out=out, progress=False)
    for a, r in zip(again, regs):
        assert a.status == "ok" and a.report["status"] == "skipped"
        np.testing.assert_array_equal(a.vertices, r.vertices)
        np.testing.assert_array_equal(a.confidence, r.confidence)


def test_out_none_writes_nothing_and_agrees(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    kept = uvtrack.register(REFERENCE, SCANS[:1], out=tmp_path / "kept", resolution=256, progress=False)
    regs = uvtrack.register(REFERENCE, SCANS[0], resolution=256, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]
    np.testing.assert_array_equal(regs[0].vertices, kept[0].vertices)
    assert regs[0].report["output"] is None


def test_options(tmp_path):
    regs = uvtrack.register(
        REFERENCE,
        SCANS[:1],
        resolution=128,
        confidence=False,
        matches=False,
        prealign="none",
        lighting="local-norm",
        threads=1,
        progress=False,
    )
    r = regs[0]
    assert r.status == "ok" and r.confidence is None and r.report["matches"] == 0
    assert r.report["prealign"] is None
    seq = uvtrack.register(REFERENCE, SCANS, mode="tracked", resolution=128, temporal_smooth=1.0, progress=False)
    assert all(s.smoothed is not None and s.smoothed.shape == s.vertices.shape for s in seq)
    shard = uvtrack.register(REFERENCE, ALL_SCANS, resolution=128, shard="1/3", progress=False)
    assert [s.name for s in shard] == [p.stem for p in ALL_SCANS[1::3]]
    # a preset first, then the options that change it
    fast = uvtrack.register(REFERENCE, SCANS[:1], preset="fast", resolution=128, progress=False)
    assert fast[0].status == "ok" and fast[0].vertices.shape == (8844, 3)


def test_truth_figures_in_the_report(tmp_path, truth):
    out = tmp_path / "out"
    regs = uvtrack.register(
        REFERENCE, SCANS[:1], out=out, resolution=128, truth=SAMPLE / "truth.json", progress=False
    )
    t = json.loads((out / "report.json").read_text())["run"]["truth"]
    assert t["units"] == "mm" and [s["name"] for s in t["scans"]] == ["scan_01"]
    mean, _ = visible_error(truth, "scan_01", regs[0].vertices)
    assert abs(t["visible_mean"] - mean) < 1e-4, (t, mean)
    assert t["scans"][0]["visible"]["p95"] >= t["visible_mean"] > 0
    assert t["all_mean"] >= t["visible_mean"]
    # without a truth, no figures; a truth of another reference is refused before any scan
    uvtrack.register(REFERENCE, SCANS[:1], out=tmp_path / "plain", resolution=128, progress=False)
    assert "truth" not in json.loads((tmp_path / "plain" / "report.json").read_text())["run"]
    bad = tmp_path / "short.json"
    bad.write_text('{"units": "mm", "scans": {"scan_01": [[0, 0, 0]]}}')
    with pytest.raises(uvtrack.Error, match="short.json.*1 positions"):
        uvtrack.register(REFERENCE, SCANS[:1], out=tmp_path / "bad", truth=bad, progress=False)


def test_a_failing_scan_does_not_stop_the_others(tmp_path):
    regs = uvtrack.register(
        REFERENCE,
        [SAMPLE / "nothing.obj", BAD / "mesh" / "no_uvs.obj", SCANS[0]],
        resolution=128,
        progress=False,
    )
    assert [r.status for r in regs] == ["failed", "failed", "ok"]
    assert "nothing.obj" in regs[0].error and "no_uvs.obj" in regs[1].error
    assert regs[0].vertices is None and regs[0].confidence is None
    assert regs[2].vertices.shape == (8844, 3)


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        uvtrack.register(SAMPLE / "missing.obj", SCANS, progress=False)
    with pytest.raises(uvtrack.Error, match="no_uvs.obj"):
        uvtrack.register(BAD / "mesh" / "no_uvs.obj", SCANS, progress=False)
    with pytest.raises(TypeError, match="'resolutoin'"):
        uvtrack.register(REFERENCE, SCANS, resolutoin=256)
    with pytest.raises(TypeError, match="resolution"):
        uvtrack.register(REFERENCE, SCANS, resolution="high")
    with pytest.raises(ValueError, match="mode"):
        uvtrack.register(REFERENCE, SCANS, mode="sideways")
    with pytest.raises(ValueError, match="method"):
        uvtrack.register(REFERENCE, SCANS, method="farneback")
    with pytest.raises(ValueError, match="lighting"):
        uvtrack.register(REFERENCE, SCANS, lighting="dim")
    with pytest.raises(ValueError, match="preset"):
        uvtrack.register(REFERENCE, SCANS, preset="quick")
    with pytest.raises(ValueError, match="shard"):
        uvtrack.register(REFERENCE, SCANS, shard=(3, 2))
    with pytest.raises(ValueError, match="too small"):
        uvtrack.register(REFERENCE, SCANS, resolution=8, progress=False)
    with pytest.raises(ValueError, match="no scans"):
        uvtrack.register(REFERENCE, [])
    with pytest.raises(FileNotFoundError, match="none.landmarks.json"):
        uvtrack.register(REFERENCE, SCANS, landmarks=SAMPLE / "none.landmarks.json", resolution=128, progress=False)


def test_help_is_useful():
    doc = uvtrack.register.__doc__
    for word in ["reference", "scans", "out", "mode", "landmarks", "resolution", "KeyboardInterrupt"]:
        assert word in doc


# one thread: one scan at a time (with more, direct mode registers a few at once, and all
# of those under way are finished)
# SIGINT's default handler restored first: a child started from a shell's background job
# inherits SIGINT ignored, and Python then installs no handler (a .ci/run started with `&`
# failed so, with rc 0 and every scan done)
CHILD = """
import signal, sys, uvtrack
signal.signal(signal.SIGINT, signal.default_int_handler)
uvtrack.register(sys.argv[1], sys.argv[3:], out=sys.argv[2], resolution=256, threads=1)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT")
def test_ctrl_c_leaves_only_complete_outputs(tmp_path):
    out = tmp_path / "out"
    scans = [str(s) for s in ALL_SCANS]
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(REFERENCE), str(out)] + scans,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines = []
    for line in p.stderr:
        lines.append(line)
        if line.startswith("[1/5]"):
            p.send_signal(signal.SIGINT)
            break
    rest = p.stderr.read()
    rc = p.wait(timeout=300)
    assert rc != 0 and "KeyboardInterrupt" in rest, (rc, lines, rest)
    complete = [s.stem for s in ALL_SCANS if (out / f"{s.stem}.flo").exists()]
    # the scan under way when the signal came is finished, no other is started
    assert 1 <= len(complete) <= 2, complete
    for s in ALL_SCANS:
        present = [ext for ext in OUTPUTS if (out / f"{s.stem}.{ext}").exists()]
        assert present in ([], OUTPUTS), (s.stem, present)
    assert not [f.name for f in out.iterdir() if ".tmp" in f.name]
    assert not (out / "report.json").exists()
    # the rerun skips the finished scans and registers the others
    regs = uvtrack.register(REFERENCE, ALL_SCANS, out=out, resolution=256, progress=False)
    assert [r.report["status"] for r in regs].count("skipped") == len(complete)
    assert all(r.status == "ok" for r in regs)
