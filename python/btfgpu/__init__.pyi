"""Type stubs of btfgpu (the extension btfgpu._btfgpu and the exceptions)."""
import os
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: The share of the free-normal carrier `reconstruct` mixes in by default (the library's).
DEFAULT_FREE_NORMALS: float

PathLike = Union[str, "os.PathLike[str]"]
Progress = Optional[Callable[[int, int], Any]]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

class Error(Exception): ...

class FileError(OSError, Error):
    filename: Optional[str]
    errno: Optional[int]
    def __init__(self, message: str, filename: Optional[str] = ..., errno: Optional[int] = ...) -> None: ...

class Btf:
    """A factorized BTF (Bonn DFMF): per channel value(row, texel) = U[row] . SxV[texel],
    row = view * n_lights + light, texels in image order (row 0 at the top)."""
    @staticmethod
    def open(path: PathLike) -> "Btf": ...
    @staticmethod
    def from_factors(
        views: npt.ArrayLike,
        lights: npt.ArrayLike,
        width: int,
        height: int,
        channels: Sequence[Tuple[F32, F32]],
        sigma: Optional[Sequence[Sequence[float]]] = ...,
        precision: str = ...,
        cosine: bool = ...,
    ) -> "Btf": ...
    def write(self, path: PathLike) -> None: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def views(self) -> F64:
        """(n_views, 2) (theta, phi) radians."""
    @property
    def lights(self) -> F64:
        """(n_lights, 2) (theta, phi) radians."""
    @property
    def channels(self) -> List[str]: ...
    @property
    def components(self) -> List[int]: ...
    @property
    def cosine(self) -> bool: ...
    @property
    def color_model(self) -> int: ...
    @property
    def precision(self) -> List[str]: ...
    def decode(self, view: int, light: int) -> F32:
        """(height, width, 3) linear RGB at stored view and light indices."""
    def decode_at(
        self, view_dir: Tuple[float, float], light_dir: Tuple[float, float], interpolate: bool = ...
    ) -> F32: ...
    def factors(self, channel: Union[int, str]) -> Tuple[F32, F32]:
        """(U (views*lights, C), SxV (width*height, C)), float32."""
    def sigma(self, channel: Union[int, str]) -> F64: ...

class Basis:
    @staticmethod
    def learn(
        paths: Sequence[PathLike],
        rank: Union[int, Tuple[int, int]],
        exclude: Sequence[str] = ...,
        progress: Progress = ...,
    ) -> "Basis": ...
    @staticmethod
    def learn_residual(
        paths: Sequence[PathLike],
        rank: Union[int, Tuple[int, int]],
        device: str = ...,
        photons: float = ...,
        seed: int = ...,
        radius: int = ...,
        carrier: str = ...,
        exclude: Sequence[str] = ...,
        progress: Progress = ...,
    ) -> "Basis":
        """A residual basis (``btfgpu basis --residual``) for the carrier reconstruction."""
    @staticmethod
    def open(path: PathLike) -> "Basis": ...
    def save(self, path: PathLike) -> None: ...
    @property
    def residual(self) -> Optional[Dict[str, Any]]:
        """What a residual basis was learned with; None for a class basis."""
    @property
    def views(self) -> F64: ...
    @property
    def lights(self) -> F64: ...
    @property
    def ranks(self) -> List[int]: ...
    @property
    def rows(self) -> int: ...
    @property
    def materials(self) -> List[str]: ...
    def u(self, channel: Union[int, str]) -> F32:
        """(rows, k) float32."""
    def sigma(self, channel: Union[int, str]) -> F64: ...
    def mean(self, channel: Union[int, str]) -> Optional[F32]: ...

class Capture:
    @staticmethod
    def open(folder: PathLike) -> "Capture": ...
    @staticmethod
    def from_arrays(
        images: Sequence[F32],
        views: npt.ArrayLike,
        lights: npt.ArrayLike,
        kinds: Optional[Sequence[str]] = ...,
        masks: Optional[Sequence[Optional[npt.NDArray[np.bool_]]]] = ...,
    ) -> "Capture":
        """images (h, w) or (h, w, 1) mono, (h, w, 3) rgb float32; views and lights (n, 2)
        radians; masks (h, w) bool, True = valid."""
    def write(self, folder: PathLike) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    def __len__(self) -> int: ...
    @property
    def views(self) -> F64: ...
    @property
    def lights(self) -> F64: ...
    @property
    def kinds(self) -> List[str]: ...
    @property
    def folder(self) -> str: ...
    def image(self, i: int) -> Tuple[F32, Optional[npt.NDArray[np.bool_]]]: ...

def reconstruct(
    basis: Basis,
    capture: Capture,
    lam: Union[str, float, Tuple[float, float], None] = ...,
    sampling: str = ...,
    backend: str = ...,
    confidence: bool = ...,
    precision: str = ...,
    weights: str = ...,
    prior: str = ...,
    anchor: float = ...,
    free_normals: float = ...,
    block_mib: int = ...,
    progress: Progress = ...,
) -> Tuple[Btf, Dict[str, Any]]: ...
def fit_ward(
    capture: Capture, model: str = ..., alpha_min: float = ..., progress: Progress = ...
) -> Dict[str, Any]: ...
def evaluate(
    reference: Union[PathLike, Btf],
    candidate: Union[PathLike, Btf],
    pairs: Union[str, int, None] = ...,
    seed: int = ...,
    basis: Optional[PathLike] = ...,
    training: Sequence[PathLike] = ...,
    progress: Progress = ...,
) -> Dict[str, Any]: ...
def synth(
    klass: str,
    out: PathLike,
    count: int = ...,
    size: Tuple[int, int] = ...,
    directions: str = ...,
    components: int = ...,
    seed: int = ...,
    precision: str = ...,
    progress: Progress = ...,
) -> Dict[str, Any]: ...
def simulate(
    material: PathLike,
    device: str,
    out: PathLike,
    photons: Optional[float] = ...,
    seed: int = ...,
    progress: Progress = ...,
) -> str: ...
