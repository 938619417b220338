"""uvtrack: dense correspondence for 3D facial capture, from Python.

Textured face scans, each with its own triangulation and UV layout, are registered to a
reference scan through a Laplacian-mesh optical flow between their UV texture maps and
resampled into the reference's topology: vertex i of every result is vertex i of the
reference. This package calls the same Rust library as the ``uvtrack`` command line and
gives the same results; arrays go in and come out as numpy arrays.

Functions: :func:`flow`, :func:`load_scan`, :func:`register`, :func:`flips`,
:func:`build_model`, and the helpers :func:`load_image` and :func:`read_flo`.

Errors raise :class:`Error` (a subclass of ``Exception``), ``FileNotFoundError`` for a
missing file or ``ValueError`` for bad arguments and arrays; messages name the file or
argument and the problem. The GIL is released while the work runs.
"""

import json as _json
import os as _os

import numpy as _np

from . import _uvtrack
from ._uvtrack import Error, Model

__version__ = _uvtrack.__version__

__all__ = [
    "Error",
    "Model",
    "Registration",
    "Scan",
    "build_model",
    "flips",
    "flow",
    "load_image",
    "load_scan",
    "read_flo",
    "register",
]


def _path(p, name):
    try:
        return _os.fspath(p)
    except TypeError:
        raise TypeError(
            f"{name}: expected a path (str or os.PathLike), got {type(p).__name__}"
        ) from None


class Scan:
    """A mesh file's geometry, texture coordinates and texture (see :func:`load_scan`).

    Attributes:
        path: the file it was read from.
        vertices: (N, 3) float32 positions, in the file's vertex order.
        faces: (F, 3) uint32 triangles (indices into ``vertices``).
        uvs: (M, 2) float32 texture coordinates (u right, v up, as in OBJ); (0, 2) if none.
        uv_faces: (F, 3) uint32 triangles of ``uvs``, one per face; (0, 3) if none.
        texture: (H, W, 3) uint8 texture image, or None when the file names none.
        texture_path: the texture's file, or None.
    """

    __slots__ = ("path", "vertices", "faces", "uvs", "uv_faces", "texture", "texture_path")

    def __init__(self, path, vertices, faces, uvs, uv_faces, texture=None, texture_path=None):
        self.path = path
        self.vertices = vertices
        self.faces = faces
        self.uvs = uvs
        self.uv_faces = uv_faces
        self.texture = texture
        self.texture_path = texture_path

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            setattr(self, k, v)

    def __repr__(self):
        tex = "no texture" if self.texture is None else "texture %dx%d" % self.texture.shape[1::-1]
        return "<uvtrack.Scan %s: %d vertices, %d faces, %d UVs, %s>" % (
            self.path,
            len(self.vertices),
            len(self.faces),
            len(self.uvs),
            tex,
        )


class Registration:
    """One scan registered into the reference's topology (see :func:`register`).

    Attributes:
        name: the scan's output name (its file stem).
        status: "ok" or "failed".
        error: why it failed (naming the file and the problem), else None.
        vertices: (V, 3) float32, vertex i where the scan has the reference's vertex i; None
            if it failed.
        faces: (F, 3) uint32, the reference's triangles; None if it failed.
        confidence: (V,) float32 in [0, 1] per vertex; None if it failed or with
            ``confidence=False``.
        smoothed: (V, 3) float32 after the temporal smoothing (``temporal_smooth=``), else None.
        report: the scan's entry of report.json, as a dict (``report["status"]`` is
            "skipped" for a scan whose outputs in ``out`` were up to date and were read back).
    """

    __slots__ = ("name", "status", "error", "vertices", "faces", "confidence", "smoothed", "report")

    def __init__(self, name, status, error, vertices, faces, confidence, smoothed=None, report=None):
        self.name = name
        self.status = status
        self.error = error
        self.vertices = vertices
        self.faces = faces
        self.confidence = confidence
        self.smoothed = smoothed
        self.report = report if report is not None else {}

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            setattr(self, k, v)

    def __repr__(self):
        if self.status != "ok":
            return "<uvtrack.Registration %s: failed: %s>" % (self.name, self.error)
        return "<uvtrack.Registration %s: ok, %d vertices, %d folds>" % (
            self.name,
            len(self.vertices),
            self.report.get("folds", 0),
        )


def flow(image1, image2, method="laplacian", mesh=None, **params):
    """Dense optical flow from ``image1`` to ``image2``: image1(x) ~ image2(x + w(x)).

    Args:
        image1, image2: (H, W) or (H, W, 3) numpy arrays of one size, uint8 (0..255) or
            float32 (0..1). A grey and a colour image are compared in grey.
        method: "laplacian" (default; the Laplacian-mesh energy), "brox", "hs"
            (Horn-Schunck) or "lk" (pyramidal Lucas-Kanade).
        mesh: optional ``(points, triangles)``: points (N, 2) in texels of the images
            (x right, y down, pixel centres at integers), triangles (T, 3) vertex indices;
            the Laplacian term's mesh. Default: a regular grid of ``spacing`` pixels.
        **params: the method's parameters: alpha, gamma, zeta, epsilon, data_exponent,
            normalise, ratio, min_size, warps, inner, sor_iters, omega, damping, presmooth, mesh_levels,
            median_radius, spacing (grid mesh, default 10); for "lk": window_sigma, iterations,
            min_eigenvalue, ratio, min_size, median_radius. ``threads=N`` runs on N threads
            (default: all cores). Unknown names raise TypeError.

    Returns:
        (H, W, 2) float32: the flow (u, v) in pixels per pixel of image1.

    Raises:
        ValueError: wrong dtype or shape, a NaN or infinity, an empty image, images of
            different sizes, a bad mesh or parameter.
    """
    points = triangles = None
    if mesh is not None:
        try:
            points, triangles = mesh
        except (TypeError, ValueError):
            raise ValueError("mesh: expected (points (N, 2), triangles (T, 3))") from None
        points = _np.ascontiguousarray(points, dtype=_np.float32)
        triangles = _np.asarray(triangles)
        if triangles.dtype.kind not in "iu":
            raise ValueError(f"mesh triangles: dtype {triangles.dtype}, expected integers")
        triangles = _np.ascontiguousarray(triangles, dtype=_np.int64)
    return _uvtrack.flow(image1, image2, method, points, triangles, params)


def load_scan(path):
    """Reads a mesh file (.obj with its .mtl and texture, .gltf or .glb) into a :class:`Scan`.

    Vertices keep the file's order. Raises FileNotFoundError for a missing file and
    :class:`Error` for a malformed one (the message names the file and the line or part).
    """
    return Scan(**_uvtrack.load_scan(_path(path, "path")))


def register(
    reference,
    scans,
    out=None,
    mode="direct",
    method="laplacian",
    landmarks=None,
    progress=True,
    **options,
):
    """Registers scans into the reference's topology, as ``uvtrack register`` does.

    Args:
        reference: the reference (neutral) scan: a path to an OBJ, glTF or GLB with a texture.
        scans: the scans' paths (str or os.PathLike), in sequence order.
        out: a folder: also write the CLI's files there (``NAME.obj`` + .mtl + .png, .flo,
            .confidence.npy, report.json, report.html); a rerun skips scans whose outputs
            are up to date (``force=True`` recomputes) and reads them back. None (default):
            nothing is kept on disk.
        mode: "direct" (each scan on its own), "tracked" (initialised from the previous
            scan) or "chain" (consecutive flows concatenated).
        method: "laplacian" (default), "brox", "hs", "lk", or "geometry" (no flow: the rigid
            and non-rigid geometric fit alone).
        landmarks: the reference's landmark file; each scan's NAME.landmarks.json is
            beside it (or in ``scan_landmarks=DIR``).
        progress: print a line per scan to sys.stderr.
        **options: as the CLI's flags: preset ("fast", "balanced" (default),
            "accurate"; applied first, the other options change it), resolution (UV map
            width), prealign ("none",
            "translation", "affine" (default), "homography"), lighting ("none",
            "structure-texture", "local-norm"), matches (bool), confidence (bool), mask
            (path), untangle (bool), seam_continuation (bool), landmark_weight, alpha,
            gamma, zeta, warps, sor_iters, max_pixels, max_vertices, force (bool), shard
            ((I, N) or "I/N"), temporal_smooth (sigma in frames), scan_landmarks (folder),
            threads (default: all cores), uv_space ("auto" (default), "scan",
            "registration"), space_layout ("auto", "own", "cylindrical"), scale (bool: a
            similarity alignment, for scans in other units), truth (a truth.json as
            make_sample writes it: each scan's error against it in report.json's
            run.truth, with ``out``). Unknown names raise TypeError.

    Returns:
        A list of :class:`Registration`, one per scan (of the shard), in order. A scan
        that cannot be registered (unreadable, no texture, ...) has status "failed" and its
        error; the others go on.

    Raises:
        FileNotFoundError: the reference (or mask, or reference landmarks) is missing.
        Error: the reference cannot be used (the message names the file and the problem).
        ValueError, TypeError: bad arguments.
        KeyboardInterrupt: on Ctrl-C: the scans under way are finished (one, or in direct
            mode with several threads the few registered at once) and no other is started,
            so ``out`` holds only complete outputs (report.json is not rewritten).
    """
    if isinstance(scans, (str, bytes, _os.PathLike)):
        scans = [scans]
    scans = [_path(s, "scans") for s in scans]
    results = _uvtrack.register(
        _path(reference, "reference"),
        scans,
        None if out is None else _path(out, "out"),
        mode,
        method,
        None if landmarks is None else _path(landmarks, "landmarks"),
        bool(progress),
        options,
    )
    return [Registration(**r) for r in results]


def flips(path, resolution=1024, by_material=False):
    """Checks a mesh's UV layout: the figures of ``uvtrack flips --json PATH``.

    Returns a dict with ``triangles``, ``islands``, ``degenerate``, ``flipped``,
    ``overlapping_texels`` (at ``resolution`` texels per tile side), ``flipped_faces``,
    ``degenerate_faces``, ``tiles`` (per UV tile), ``resolution``, ``mesh`` and
    ``vertices``. ``by_material`` counts overlaps within each material.
    """
    return _json.loads(_uvtrack.flips(_path(path, "path"), int(resolution), bool(by_material)))


def build_model(meshes, faces=None, components=None, align="procrustes"):
    """Builds a morphable shape model (generalised Procrustes alignment, then PCA).

    Args:
        meshes: corresponded meshes (same vertex count and order, e.g. the vertices of
            :func:`register`'s results): a list of (V, 3) arrays, or a list of paths.
        faces: (F, 3) triangles for a model of arrays (kept as ``Model.faces``); with paths
            the files' triangles are used (and must agree).
        components: keep this many modes; default: the fewest that explain 98 % of the
            variance (as ``uvtrack model``).
        align: "procrustes" (rotation, translation, scale), "rigid" or "none".

    Returns:
        A :class:`Model` with ``mean`` (V, 3), ``components`` (K, V, 3), ``stddev`` (K,),
        ``sample(coefficients)`` and ``project(vertices)``.
    """
    items = []
    for m in meshes:
        if isinstance(m, (str, bytes, _os.PathLike)):
            items.append(_path(m, "meshes"))
        else:
            a = _np.asarray(m)
            if a.dtype.kind == "f" and a.dtype != _np.float32:
                a = a.astype(_np.float32)
            items.append(a)
    if faces is not None:
        faces = _np.asarray(faces)
        if faces.dtype.kind not in "iu":
            raise ValueError(f"faces: dtype {faces.dtype}, expected integers")
        faces = _np.ascontiguousarray(faces, dtype=_np.int64)
    if components is not None:
        components = int(components)
    return _uvtrack.build_model(items, faces, components, align)


def load_image(path):
    """Reads a PNG or JPEG (8 or 16 bit) as float32 in [0, 1]: (H, W) grey or (H, W, 3)
    colour (alpha dropped), as the CLI reads images."""
    return _uvtrack.load_image(_path(path, "path"))


def read_flo(path):
    """Reads a Middlebury .flo file as (H, W, 2) float32 (unknown flow stays as stored,
    above 1e9)."""
    return _uvtrack.read_flo(_path(path, "path"))
