"""uvtrack.build_model and uvtrack.Model: shapes, known answers, round trips, errors."""

import pickle

import numpy as np
import pytest

import uvtrack
from conftest import REFERENCE


def synthetic(n=6, v=50, posed=False, seed=0):
    """n meshes = base + a_i * mode1 + b_i * mode2; `posed`: each moved by a rigid motion."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(v, 3))
    m1, m2 = rng.normal(size=(v, 3)), rng.normal(size=(v, 3))
    meshes = []
    for _ in range(n):
        a, b = rng.normal(scale=[1.0, 0.3])
        mesh = base + a * m1 + b * m2
        if posed:
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            if np.linalg.det(q) < 0:
                q[:, 0] *= -1
            mesh = mesh @ q.T + rng.normal(size=3) * 5
        meshes.append(mesh)
    return meshes


def rigid_rms(a, b):
    """RMS distance between point sets a and b after the best rotation and translation."""
    a = a - a.mean(0)
    b = b - b.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1, 1, d]) @ vt
    return np.sqrt(((a @ r - b) ** 2).sum(1).mean())


def test_known_modes():
    meshes = synthetic()
    m = uvtrack.build_model(meshes, align="none")
    # two modes of variation: two components hold all of it
    assert m.components.shape[0] == 2
    assert m.mean.dtype == np.float32 and m.mean.shape == (50, 3)
    np.testing.assert_allclose(m.mean, np.mean(meshes, axis=0), atol=1e-5)
    assert m.components.dtype == np.float32 and m.components.shape == (2, 50, 3)
    assert m.stddev.dtype == np.float32 and m.stddev.shape == (2,)
    assert m.stddev[0] > m.stddev[1] > 0
    assert m.explained.sum() == pytest.approx(1.0, abs=1e-6)
    flat = m.components.reshape(2, -1).astype(np.float64)
    np.testing.assert_allclose(flat @ flat.T, np.eye(2), atol=1e-5)
    # the total variance is that of the meshes
    total = np.var(np.reshape(meshes, (6, -1)), axis=0, ddof=1).sum()
    assert (m.stddev.astype(np.float64) ** 2).sum() == pytest.approx(total, rel=1e-4)
    for mesh in meshes:
        c = m.project(mesh)
        assert c.shape == (2,) and c.dtype == np.float64
        np.testing.assert_allclose(m.sample(c), mesh, atol=1e-4)


def test_rigid_motion_is_removed():
    meshes = synthetic(posed=True)
    m = uvtrack.build_model(meshes, align="rigid", components=5)
    assert m.align == "rigid"
    # with every mode, each training mesh is reconstructed up to its rigid motion
    for mesh in meshes:
        assert rigid_rms(m.sample(m.project(mesh)), mesh) < 1e-3
    # while the mean alone is far from them
    assert max(rigid_rms(m.mean, mesh) for mesh in meshes) > 0.1
    # and the first two modes carry almost all the variance
    assert m.explained[:2].sum() > 0.95


def test_sample_and_project(sample_run):
    _, regs = sample_run
    ref = uvtrack.load_scan(REFERENCE)
    meshes = [ref.vertices] + [r.vertices for r in regs]
    m = uvtrack.build_model(meshes, faces=ref.faces)
    k = m.components.shape[0]
    assert 1 <= k <= 2
    assert m.mean.shape == ref.vertices.shape and m.components.shape == (k,) + ref.vertices.shape
    np.testing.assert_array_equal(m.faces, ref.faces)
    c = np.array([1.5, -0.5][:k])
    shape = m.sample(c)
    assert shape.dtype == np.float32 and shape.shape == ref.vertices.shape
    np.testing.assert_allclose(m.project(shape), c, atol=1e-3)
    np.testing.assert_allclose(m.sample([]), m.mean, atol=1e-4)
    # a posed copy projects to the same coefficients (procrustes alignment)
    th = 0.3
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    posed = (shape.astype(np.float64) @ rot.T) * 1.2 + [10.0, -4.0, 2.0]
    np.testing.assert_allclose(m.project(posed), c, atol=1e-3)
    m2 = pickle.loads(pickle.dumps(m))
    np.testing.assert_array_equal(m2.sample(c), shape)


def test_from_paths_agrees_with_arrays(sample_run, tmp_path):
    out, regs = sample_run
    paths = [out / f"{r.name}.obj" for r in regs]
    a = uvtrack.build_model(paths, components=1)
    b = uvtrack.build_model([r.vertices for r in regs], components=1)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-5)
    np.testing.assert_array_equal(a.faces, regs[0].faces)
    a.save(tmp_path / "model.npz")
    with np.load(tmp_path / "model.npz") as z:
        np.testing.assert_allclose(z["mean"], a.mean, atol=0)


def test_errors(tmp_path):
    meshes = synthetic(n=3, v=10)
    with pytest.raises(ValueError, match="at least 2"):
        uvtrack.build_model(meshes[:1])
    with pytest.raises(ValueError, match=r"meshes\[1\] has 9 vertices"):
        uvtrack.build_model([meshes[0], meshes[1][:9]])
    bad = meshes[1].copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match="vertex 4 is not finite"):
        uvtrack.build_model([meshes[0], bad])
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        uvtrack.build_model([meshes[0][:, :2], meshes[1][:, :2]])
    with pytest.raises(ValueError, match="not a mix"):
        uvtrack.build_model([meshes[0], str(REFERENCE)])
    with pytest.raises(ValueError, match="align"):
        uvtrack.build_model(meshes, align="affine")
    with pytest.raises(ValueError, match="vertex index"):
        uvtrack.build_model(meshes, faces=[[0, 1, 99]])
    with pytest.raises(FileNotFoundError, match="gone.obj"):
        uvtrack.build_model([REFERENCE, tmp_path / "gone.obj"])
    m = uvtrack.build_model(meshes, components=1)
    with pytest.raises(ValueError, match="coefficients"):
        m.sample([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="vertices"):
        m.project(meshes[0][:5])
    with pytest.raises(ValueError, match="dtype"):
        m.project(meshes[0].astype(np.int32))
