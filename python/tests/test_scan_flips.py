"""uvtrack.load_scan and uvtrack.flips: arrays, known counts, errors naming the file."""

import json
import pickle
import subprocess

import numpy as np
import pytest

import uvtrack
from conftest import BAD, REFERENCE, REPO, SAMPLE, cli_path

HEAD = REPO / "meshes" / "lee_perry_smith" / "head.obj"


def check_scan(s):
    assert s.vertices.dtype == np.float32 and s.vertices.ndim == 2 and s.vertices.shape[1] == 3
    assert s.faces.dtype == np.uint32 and s.faces.shape[1] == 3
    assert s.uvs.dtype == np.float32 and s.uvs.shape[1] == 2
    assert s.uv_faces.dtype == np.uint32 and s.uv_faces.shape == s.faces.shape
    assert s.faces.max() < len(s.vertices) and s.uv_faces.max() < len(s.uvs)
    assert np.isfinite(s.vertices).all()


def test_load_obj_with_texture():
    s = uvtrack.load_scan(REFERENCE)
    check_scan(s)
    # the reference of the sample: the Lee Perry-Smith head's 8844 vertices, 17684 triangles
    assert s.vertices.shape == (8844, 3) and s.faces.shape == (17684, 3)
    assert s.texture.dtype == np.uint8 and s.texture.shape == (1024, 1024, 3)
    assert s.texture_path.endswith("neutral.jpg")
    # the OBJ's first vertex line, parsed here
    with open(REFERENCE) as f:
        first = next(line for line in f if line.startswith("v "))
    np.testing.assert_allclose(s.vertices[0], [float(x) for x in first.split()[1:4]], rtol=1e-7)
    s2 = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(s2.vertices, s.vertices)
    assert s2.texture_path == s.texture_path


def test_load_glb():
    s = uvtrack.load_scan(SAMPLE / "scan_04.glb")
    check_scan(s)
    assert s.texture is not None and s.texture.shape[2] == 3


def test_load_without_texture():
    s = uvtrack.load_scan(HEAD)  # no mtllib line
    check_scan(s)
    assert s.texture is None and s.texture_path is None


def test_load_errors():
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        uvtrack.load_scan(SAMPLE / "missing.obj")
    for name in ["index_out_of_range.obj", "nan.obj", "truncated.glb", "not_json.gltf", "empty.obj"]:
        with pytest.raises(uvtrack.Error, match=name.replace(".", r"\.")):
            uvtrack.load_scan(BAD / "mesh" / name)
    with pytest.raises(TypeError, match="path"):
        uvtrack.load_scan(42)
    assert issubclass(uvtrack.Error, Exception)


def test_flips_of_the_head():
    f = uvtrack.flips(HEAD)
    # the figures in the README (uvtrack flips meshes/lee_perry_smith/head.obj)
    assert f["triangles"] == 17684
    assert f["islands"] == 10
    assert f["degenerate"] == 465
    assert f["flipped"] == 160
    assert f["overlapping_texels"] == 202
    assert len(f["flipped_faces"]) == 160 and len(f["degenerate_faces"]) == 465
    assert f["vertices"] == 8844 and f["mesh"] == str(HEAD)


def grid_obj(path, flip=None, n=4):
    lines = []
    for j in range(n + 1):
        for i in range(n + 1):
            lines.append(f"v {i} {j} 0\nvt {i / n} {j / n}")
    k = 0
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i + 1, j * (n + 1) + i + 2, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 2
            for t in ([a, b, d], [a, d, c]):
                if k == flip:
                    t = [t[0], t[2], t[1]]
                lines.append("f " + " ".join(f"{x}/{x}" for x in t))
                k += 1
    path.write_text("\n".join(lines) + "\n")
    return path


def test_flips_known_counts(tmp_path):
    clean = uvtrack.flips(grid_obj(tmp_path / "clean.obj"))
    assert (clean["triangles"], clean["flipped"], clean["degenerate"], clean["islands"]) == (32, 0, 0, 1)
    assert clean["overlapping_texels"] == 0
    one = uvtrack.flips(grid_obj(tmp_path / "one.obj", flip=13))
    assert one["flipped"] == 1 and one["flipped_faces"] == [13]
    # reversed in order only: still one island, covering the same texels once
    assert (one["islands"], one["degenerate"], one["overlapping_texels"]) == (1, 0, 0)


def test_flips_same_as_cli(tmp_path):
    cli = cli_path()
    if cli is None:
        pytest.skip("no uvtrack binary (cargo build --release)")
    out = subprocess.run([str(cli), "flips", "--json", str(HEAD)], capture_output=True, text=True, check=True)
    assert uvtrack.flips(HEAD) == json.loads(out.stdout)


def test_flips_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.obj"):
        uvtrack.flips(tmp_path / "nothing.obj")
    with pytest.raises(uvtrack.Error, match="zero_uv_area.obj"):
        uvtrack.flips(BAD / "mesh" / "zero_uv_area.obj")
