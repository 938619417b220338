"""uvtrack.flow: accuracy against known answers, dtypes and shapes, bad arrays."""

import numpy as np
import pytest

import uvtrack
from conftest import MIDDLEBURY


def epe(w, gt):
    known = (np.abs(gt) < 1e9).all(axis=2)
    return np.linalg.norm(w - gt, axis=2)[known].mean()


def texture(h=96, w=128, seed=0):
    """A smooth random texture in [0, 1] (a sum of sinusoids), float32."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.full((h, w), 0.5)
    for _ in range(12):
        kx, ky = rng.uniform(-0.35, 0.35, 2)
        img += 0.04 * np.sin(kx * x + ky * y + rng.uniform(0, 2 * np.pi))
    return img.clip(0, 1).astype(np.float32)


def grid_mesh(h, w, step=8):
    ys, xs = np.arange(0, h, step), np.arange(0, w, step)
    pts = np.array([[x, y] for y in ys for x in xs], dtype=np.float32)
    n = len(xs)
    tris = []
    for j in range(len(ys) - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i, (j + 1) * n + i + 1
            tris += [[a, b, d], [a, d, c]]
    return pts, np.array(tris)


def test_middlebury_rubberwhale_epe():
    d = MIDDLEBURY / "RubberWhale"
    a, b = uvtrack.load_image(d / "frame10.png"), uvtrack.load_image(d / "frame11.png")
    gt = uvtrack.read_flo(d / "flow10.flo")
    assert a.shape == (388, 584, 3) and a.dtype == np.float32
    assert gt.shape == (388, 584, 2) and gt.dtype == np.float32
    w = uvtrack.flow(a, b)
    assert w.shape == (388, 584, 2) and w.dtype == np.float32
    # the CLI's figure for this pair is EPE 0.1038 px (README); the zero flow scores 0.28
    assert epe(w, gt) < 0.12
    assert epe(np.zeros_like(gt), gt) > 0.25


def test_uint8_and_float32_inputs_agree():
    d = MIDDLEBURY / "Venus"
    a = uvtrack.load_image(d / "frame10.png")[100:196, 150:278]
    b = uvtrack.load_image(d / "frame11.png")[100:196, 150:278]
    a8 = np.round(a * 255).astype(np.uint8)
    b8 = np.round(b * 255).astype(np.uint8)
    # an 8-bit PNG read as float32 is exactly its bytes times 1/255 (in float32)
    np.testing.assert_array_equal(a8.astype(np.float32) * np.float32(1 / 255), a)
    np.testing.assert_array_equal(uvtrack.flow(a8, b8), uvtrack.flow(a, b))


@pytest.mark.parametrize("method", ["laplacian", "brox", "hs", "lk"])
def test_known_translation(method):
    img = texture()
    dx, dy = 2, -1
    moved = np.roll(img, shift=(dy, dx), axis=(0, 1))  # moved(x) = img(x - d)
    w = uvtrack.flow(img, moved, method=method)
    inner = w[12:-12, 12:-12]
    assert abs(np.median(inner[..., 0]) - dx) < 0.1
    assert abs(np.median(inner[..., 1]) - dy) < 0.1
    assert np.abs(inner - [dx, dy]).mean() < 0.3


def test_known_translation_with_a_mesh_and_colour():
    grey = texture(seed=1)
    img = np.stack([grey, texture(seed=2), texture(seed=3)], axis=2)
    moved = np.roll(img, shift=(1, -2), axis=(0, 1))
    mesh = grid_mesh(*grey.shape)
    w = uvtrack.flow((img * 255).round().astype(np.uint8), (moved * 255).round().astype(np.uint8), mesh=mesh)
    assert w.shape == grey.shape + (2,)
    inner = w[12:-12, 12:-12]
    assert np.abs(inner - [-2, 1]).mean() < 0.3
    # a mesh with float64 points and int32 triangles is converted
    pts, tris = mesh
    w2 = uvtrack.flow(img, moved, mesh=(pts.astype(np.float64), tris.astype(np.int32)))
    assert np.abs(w2[12:-12, 12:-12] - [-2, 1]).mean() < 0.3


def test_params_change_the_flow():
    img = texture()
    moved = np.roll(img, shift=(0, 2), axis=(0, 1))
    a = uvtrack.flow(img, moved, method="brox")
    b = uvtrack.flow(img, moved, method="brox", alpha=1.0, warps=1, threads=1)
    assert not np.array_equal(a, b)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((0, 8), np.uint8), "empty"),
        (np.zeros((8, 0, 3), np.float32), "empty"),
        (np.zeros((8, 8), np.float64), "dtype float64"),
        (np.zeros((8, 8), np.int16), "dtype int16"),
        (np.zeros((8, 8, 4), np.uint8), "shape"),
        (np.zeros((8,), np.uint8), "shape"),
        (np.full((8, 8), np.nan, np.float32), "not finite"),
        (np.full((8, 8, 3), np.inf, np.float32), "not finite"),
        ([[0, 1], [1, 0]], "numpy array"),
    ],
)
def test_bad_images(bad, message):
    good = np.zeros((8, 8), np.float32)
    with pytest.raises(ValueError, match=message) as e:
        uvtrack.flow(bad, good)
    assert "image1" in str(e.value)
    with pytest.raises(ValueError, match="image2"):
        uvtrack.flow(good, bad)


def test_nan_is_located():
    img = np.zeros((8, 8), np.float32)
    img[3, 5] = np.nan
    with pytest.raises(ValueError, match="row 3, column 5"):
        uvtrack.flow(img, np.zeros((8, 8), np.float32))


def test_bad_arguments():
    a = np.zeros((16, 16), np.float32)
    with pytest.raises(ValueError, match="same size"):
        uvtrack.flow(a, np.zeros((16, 17), np.float32))
    with pytest.raises(ValueError, match="method"):
        uvtrack.flow(a, a, method="farneback")
    with pytest.raises(TypeError, match="'alhpa'"):
        uvtrack.flow(a, a, alhpa=0.1)
    with pytest.raises(TypeError, match="alpha"):
        uvtrack.flow(a, a, alpha="strong")
    with pytest.raises(ValueError, match="grid spacing"):
        uvtrack.flow(a, a, spacing=0.5)
    pts, tris = grid_mesh(16, 16, 8)
    with pytest.raises(ValueError, match="index"):
        uvtrack.flow(a, a, mesh=(pts, tris + 100))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        uvtrack.flow(a, a, mesh=(pts[:, :1], tris))
    bad = pts.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        uvtrack.flow(a, a, mesh=(bad, tris))
    with pytest.raises(ValueError, match="integers"):
        uvtrack.flow(a, a, mesh=(pts, tris.astype(np.float32)))
    with pytest.raises(ValueError, match="mesh"):
        uvtrack.flow(a, a, mesh=pts)


def test_image_and_flo_readers():
    with pytest.raises(FileNotFoundError, match="nope.png"):
        uvtrack.load_image(MIDDLEBURY / "nope.png")
    from conftest import BAD

    with pytest.raises(uvtrack.Error, match="truncated.png"):
        uvtrack.load_image(BAD / "image" / "truncated.png")
    with pytest.raises(uvtrack.Error, match="wrong_magic.flo"):
        uvtrack.read_flo(BAD / "flo" / "wrong_magic.flo")
    grey = uvtrack.load_image(MIDDLEBURY / "Venus" / "frame10.png")
    assert grey.dtype == np.float32 and grey.ndim in (2, 3)
    assert 0.0 <= grey.min() and grey.max() <= 1.0
