"""examples/python/dask_register.py on a 2-worker LocalCluster."""

import json
import subprocess
import sys

import numpy as np
import pytest

import uvtrack
from conftest import REFERENCE, REPO, SCANS, obj_vertices

pytest.importorskip("distributed")

EXAMPLE = REPO / "examples" / "python" / "dask_register.py"


def test_two_workers(tmp_path):
    out, summary = tmp_path / "out", tmp_path / "summary.json"
    scans = [str(s) for s in SCANS]
    cmd = [sys.executable, str(EXAMPLE), str(REFERENCE), *scans, "--workers", "2", "--resolution", "256"]
    r = subprocess.run(cmd + ["--out", str(out), "--json", str(summary)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads(summary.read_text())
    assert s["workers"] == 2
    assert [x["name"] for x in s["scans"]] == ["scan_01", "scan_04"]
    assert all(x["status"] == "ok" for x in s["scans"])
    # one task on each worker
    assert len({x["worker"] for x in s["scans"]}) == 2
    # the same vertices as uvtrack.register in this process (direct mode: scans are independent)
    here = uvtrack.register(REFERENCE, SCANS, resolution=256, progress=False)
    for reg in here:
        theirs = obj_vertices(out / reg.name / f"{reg.name}.obj")
        assert np.abs(theirs - reg.vertices).max() <= 1e-5
    report = json.loads((out / "report.json").read_text())
    assert [e["name"] for e in report["scans"]] == ["scan_01", "scan_04"]
    # two meshes: one mode, which the model file holds
    assert s["model"]["components"] == 1
    with np.load(out / "model.npz") as z:
        assert z["mean"].shape == here[0].vertices.shape
        assert z["components"].shape == (1,) + here[0].vertices.shape
