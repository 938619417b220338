"""Type stubs of the uvtrack package (see the docstrings in uvtrack/__init__.py)."""

import os
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

PathLike = Union[str, "os.PathLike[str]"]

class Error(Exception):
    """A malformed or unsupported file, inputs that do not fit together, a failed computation."""

class Scan:
    path: str
    vertices: npt.NDArray[np.float32]
    """(N, 3) positions in the file's vertex order."""
    faces: npt.NDArray[np.uint32]
    """(F, 3) triangles."""
    uvs: npt.NDArray[np.float32]
    """(M, 2) texture coordinates, (0, 2) if none."""
    uv_faces: npt.NDArray[np.uint32]
    """(F, 3) triangles of uvs, (0, 3) if none."""
    texture: Optional[npt.NDArray[np.uint8]]
    """(H, W, 3) texture, or None."""
    texture_path: Optional[str]
    def __init__(
        self,
        path: str,
        vertices: npt.NDArray[np.float32],
        faces: npt.NDArray[np.uint32],
        uvs: npt.NDArray[np.float32],
        uv_faces: npt.NDArray[np.uint32],
        texture: Optional[npt.NDArray[np.uint8]] = ...,
        texture_path: Optional[str] = ...,
    ) -> None: ...

class Registration:
    name: str
    status: str
    """"ok" or "failed"."""
    error: Optional[str]
    vertices: Optional[npt.NDArray[np.float32]]
    """(V, 3) in the reference's vertex order; None if failed."""
    faces: Optional[npt.NDArray[np.uint32]]
    """(F, 3), the reference's triangles; None if failed."""
    confidence: Optional[npt.NDArray[np.float32]]
    """(V,) in [0, 1]; None if failed or with confidence=False."""
    smoothed: Optional[npt.NDArray[np.float32]]
    """(V, 3) after temporal_smooth, else None."""
    report: Dict[str, Any]
    """The scan's report.json entry."""
    def __init__(
        self,
        name: str,
        status: str,
        error: Optional[str],
        vertices: Optional[npt.NDArray[np.float32]],
        faces: Optional[npt.NDArray[np.uint32]],
        confidence: Optional[npt.NDArray[np.float32]],
        smoothed: Optional[npt.NDArray[np.float32]] = ...,
        report: Optional[Dict[str, Any]] = ...,
    ) -> None: ...

class Model:
    @property
    def mean(self) -> npt.NDArray[np.float32]:
        """(V, 3) mean shape."""
    @property
    def components(self) -> npt.NDArray[np.float32]:
        """(K, V, 3) kept modes."""
    @property
    def stddev(self) -> npt.NDArray[np.float32]:
        """(K,) standard deviation along each mode."""
    @property
    def explained(self) -> npt.NDArray[np.float64]:
        """(K,) share of the variance of each mode."""
    @property
    def faces(self) -> npt.NDArray[np.uint32]:
        """(F, 3) triangles."""
    @property
    def align(self) -> str: ...
    def sample(self, coefficients: Union[Sequence[float], npt.NDArray[np.floating]]) -> npt.NDArray[np.float32]:
        """The shape for coefficients in standard deviations (mode 1 first; missing modes 0)."""
    def project(
        self, vertices: npt.NDArray[np.floating], components: Optional[int] = ...
    ) -> npt.NDArray[np.float64]:
        """The coefficients (standard deviations) that fit vertices (V, 3), pose removed."""
    def save(self, path: PathLike) -> None:
        """Writes the model as model.npz at path."""

def flow(
    image1: npt.NDArray[Union[np.uint8, np.float32]],
    image2: npt.NDArray[Union[np.uint8, np.float32]],
    method: str = ...,
    mesh: Optional[Tuple[npt.ArrayLike, npt.ArrayLike]] = ...,
    **params: Any,
) -> npt.NDArray[np.float32]:
    """(H, W, 2) flow from image1 to image2: image1(x) ~ image2(x + w(x))."""

def load_scan(path: PathLike) -> Scan:
    """Reads an OBJ (with its MTL and texture), glTF or GLB."""

def register(
    reference: PathLike,
    scans: Union[PathLike, Sequence[PathLike]],
    out: Optional[PathLike] = ...,
    mode: str = ...,
    method: str = ...,
    landmarks: Optional[PathLike] = ...,
    progress: bool = ...,
    **options: Any,
) -> List[Registration]:
    """Registers scans into the reference's topology, as `uvtrack register` does."""

def flips(path: PathLike, resolution: int = ..., by_material: bool = ...) -> Dict[str, Any]:
    """The figures of `uvtrack flips --json PATH`."""

def build_model(
    meshes: Sequence[Union[PathLike, npt.ArrayLike]],
    faces: Optional[npt.ArrayLike] = ...,
    components: Optional[int] = ...,
    align: str = ...,
) -> Model:
    """A shape model (Procrustes alignment, then PCA) of corresponded meshes."""

def load_image(path: PathLike) -> npt.NDArray[np.float32]:
    """A PNG or JPEG as float32 in [0, 1], (H, W) or (H, W, 3)."""

def read_flo(path: PathLike) -> npt.NDArray[np.float32]:
    """A Middlebury .flo file as (H, W, 2)."""
