"""Shared paths and fixtures of the uvtrack Python tests.

The data are the repository's own: the shipped sample (meshes/sample, with its truth.json),
the Middlebury pairs (tests/data/middlebury) and the malformed files (tests/data/bad).
The comparison with the command line runs the binary named by UVTRACK_CLI (default
target/release/uvtrack, which `cargo build --release` or `cargo test --release` makes).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

import uvtrack

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "meshes" / "sample"
REFERENCE = SAMPLE / "neutral.obj"
# one OBJ and one binary glTF scan of the sample
SCANS = [SAMPLE / "scan_01.obj", SAMPLE / "scan_04.glb"]
ALL_SCANS = sorted(SAMPLE.glob("scan_*.obj")) + sorted(SAMPLE.glob("scan_*.glb"))
MIDDLEBURY = REPO / "tests" / "data" / "middlebury"
BAD = REPO / "tests" / "data" / "bad"


def cli_path():
    """The uvtrack binary, or None. With UVTRACK_CLI set (as .ci/run does) it must exist."""
    env = os.environ.get("UVTRACK_CLI")
    if env:
        p = Path(env)
        if not p.is_file():
            pytest.fail(f"UVTRACK_CLI={env} does not exist")
        return p
    p = REPO / "target" / "release" / "uvtrack"
    return p if p.is_file() else None


@pytest.fixture(scope="session")
def truth():
    with open(SAMPLE / "truth.json") as f:
        return json.load(f)


@pytest.fixture(scope="session")
def sample_run(tmp_path_factory):
    """The two sample scans registered at full resolution with out=DIR (as the CLI would)."""
    out = tmp_path_factory.mktemp("py_out")
    regs = uvtrack.register(REFERENCE, SCANS, out=out, progress=False)
    return out, regs


def visible_error(truth, name, vertices):
    """Mean and 95th percentile of the distance to the truth over the visible vertices (mm)."""
    t = np.asarray(truth["scans"][name], dtype=np.float64)
    vis = np.asarray(truth["visible"][name]) != 0
    e = np.linalg.norm(vertices.astype(np.float64) - t, axis=1)[vis]
    return e.mean(), np.percentile(e, 95)


def obj_vertices(path):
    """The `v` lines of an OBJ file as (N, 3) float64 (parsed here, not by uvtrack)."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                rows.append([float(x) for x in line.split()[1:4]])
    return np.asarray(rows)
