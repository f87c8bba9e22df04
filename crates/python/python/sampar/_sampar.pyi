"""Type stubs of sampar's extension module (what editors complete)."""

from os import PathLike
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike]
_Vec3 = Tuple[float, float, float]
_Size = Tuple[int, int]
_Engine = Literal["shearwarp", "emulator", "raycast"]
_Image = npt.NDArray[np.float32]

class Volume:
    """A volume of nx x ny x nz voxels, copied from a 3D array indexed [z, y, x].

    `array` is uint8, uint16, int16 or float32, in any layout (C, Fortran, strided): the voxels
    are always copied once, so the array may change afterwards. `spacing` is (sx, sy, sz);
    `affine` a 4x4 voxel-to-world matrix (nibabel's `img.affine`: voxel index (x, y, z) to
    RAS+ mm), instead of `spacing`. nibabel's arrays are indexed [x, y, z]: pass
    `np.asarray(img.dataobj).transpose(2, 1, 0)` with its affine. `nan` maps NaN and infinities in float32 data to a value,
    "min" or "max" (they are refused without it).
    """

    def __init__(
        self,
        array: npt.ArrayLike,
        spacing: _Vec3 = (1.0, 1.0, 1.0),
        affine: Optional[Sequence[Sequence[float]]] = None,
        nan: Union[None, float, str] = None,
    ) -> None: ...
    @property
    def dims(self) -> Tuple[int, int, int]:
        """Voxels along x, y, z."""
    @property
    def shape(self) -> Tuple[int, int, int]:
        """numpy's shape of the voxels: (nz, ny, nx)."""
    @property
    def spacing(self) -> _Vec3:
        """World units per voxel along x, y, z."""
    @property
    def dtype(self) -> Literal["u8", "u16", "i16", "f32"]:
        """The voxel type."""
    def info(self) -> str:
        """What `sampar-cli info` prints about the volume."""
    def to_numpy(self) -> npt.NDArray[Any]:
        """The voxels as a new array indexed [z, y, x]."""

def load(path: _Path, **options: Any) -> Volume:
    """Loads a raw, NRRD, NIfTI or DICOM file (or folder), with the reader keywords of
    `sampar-cli render`: dims, dtype, spacing, big_endian, nan, timepoint, orientation,
    series, max_voxels."""

def scene(name: str = "blobs", size: int = 128) -> Volume:
    """A built-in procedural scene: blobs, constant[:V], ramp, checker[:CELL], phantom, shell,
    head."""

class Camera:
    """An eye looking at a target, in the volume's world (RAS+ mm for an oriented volume).

    Perspective with a vertical `fov` in degrees (30 when neither is given), or parallel with
    `parallel_scale`, half the view height. The image size is given to `render`.
    """

    def __init__(
        self,
        eye: _Vec3,
        target: _Vec3,
        up: _Vec3 = (0.0, 1.0, 0.0),
        fov: Optional[float] = None,
        parallel_scale: Optional[float] = None,
    ) -> None: ...
    @staticmethod
    def framing(
        volume: Volume,
        view: Optional[str] = None,
        parallel: bool = False,
        fov: Optional[float] = None,
        size: _Size = (512, 512),
    ) -> "Camera":
        """The camera `sampar-cli render` frames the whole volume with: the default oblique
        view, or a named one (anterior, posterior, left, right, superior, inferior, +x ... -z),
        for images of `size`'s aspect."""
    @property
    def eye(self) -> _Vec3: ...
    @property
    def target(self) -> _Vec3: ...
    @property
    def up(self) -> _Vec3: ...
    @property
    def fov(self) -> Optional[float]: ...
    @property
    def parallel_scale(self) -> Optional[float]: ...
    def orbited(self, degrees: float) -> "Camera":
        """The camera turned by `degrees` about the up vector through the target."""
    def cli_flags(self, size: _Size = (512, 512)) -> List[str]:
        """The `sampar-cli render` flags of this camera."""

class TransferFunction:
    """Raw value to colour and opacity, piecewise linear between `(value, r, g, b, a)` points;
    `a` is the opacity per `unit` world length."""

    def __init__(
        self, points: Sequence[Tuple[float, float, float, float, float]], unit: float = 1.0
    ) -> None: ...
    @staticmethod
    def preset(name: str) -> "TransferFunction": ...
    @staticmethod
    def presets() -> List[str]: ...
    @staticmethod
    def load(name_or_path: str) -> "TransferFunction":
        """A preset name or a JSON file, as `--tf` takes it."""
    @staticmethod
    def window(width: float, level: float) -> "TransferFunction":
        """A grey ramp from level - width/2 (black, transparent) to level + width/2."""
    @property
    def points(self) -> List[Tuple[float, float, float, float, float]]: ...
    @property
    def unit(self) -> float: ...
    def to_json(self) -> str: ...

@overload
def render(
    volume: Volume,
    camera: Optional[Camera] = None,
    tf: Optional[TransferFunction] = None,
    size: _Size = (512, 512),
    engine: _Engine = "shearwarp",
    stats: Literal[False] = False,
    **options: Any,
) -> _Image: ...
@overload
def render(
    volume: Volume,
    camera: Optional[Camera] = None,
    tf: Optional[TransferFunction] = None,
    size: _Size = (512, 512),
    engine: _Engine = "shearwarp",
    *,
    stats: Literal[True],
    **options: Any,
) -> Tuple[_Image, Dict[str, Any]]:
    """Renders `volume`: a float32 array (height, width, 4) of premultiplied linear RGBA.

    `camera` None frames the volume; `tf` None takes the scene's preset or one made from the
    histogram, as the CLI does. `options` are the flags of `sampar-cli render` for the engine,
    by the same names: kernel, kernel_size, pyramid, mode, arith, pipelines, base_scale,
    preintegrate, shade, ambient, diffuse, specular, specular_power, skip, simd, step, spp,
    threads, crop. `stats=True` also returns the frame's stats (docs/stats.md)."""

class Renderer:
    """A volume prepared once for a transfer function and settings: render many cameras for the
    cost of the frames."""

    def __init__(
        self,
        volume: Volume,
        tf: Optional[TransferFunction] = None,
        engine: _Engine = "shearwarp",
        **options: Any,
    ) -> None: ...
    @overload
    def render(
        self, camera: Optional[Camera] = None, size: _Size = (512, 512), stats: Literal[False] = False
    ) -> _Image: ...
    @overload
    def render(
        self, camera: Optional[Camera] = None, size: _Size = (512, 512), *, stats: Literal[True]
    ) -> Tuple[_Image, Dict[str, Any]]: ...
    @property
    def prepare_seconds(self) -> float: ...
    @property
    def threads(self) -> int: ...

def write_exr(path: _Path, image: _Image) -> None:
    """Writes (height, width, 4) float32 premultiplied RGBA as OpenEXR, whole or not at all."""

def write_png(path: _Path, image: _Image, background: _Vec3 = (0.1, 0.1, 0.12)) -> None:
    """Writes the image over `background` (linear RGB) as an sRGB PNG."""

def read_exr(path: _Path) -> _Image:
    """Reads an RGBA OpenEXR file as (height, width, 4) float32."""
