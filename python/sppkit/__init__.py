"""sppkit from Python: render a scene's frames, read and write sppkit's frame
files, read its data sets' training crops into PyTorch (``Dataset``), score
images as the study does (``metrics``) and run exported models
(``sppkit.torch``, with torch installed), with the Rust crates the ``sppkit``
command line uses (no second implementation of any of them).

>>> import sppkit
>>> layers = sppkit.render("scenes/cornell-box", width=32, height=32, spp=4, seed=1, frames=range(0, 2))
>>> layers["color"].shape
(2, 32, 32, 3)
"""
import os
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from typing import Callable

    import numpy.typing as npt

from . import _sppkit, metrics
from ._sppkit import DEMODULATION_EPSILON, SppkitError
from .dataset import Dataset

__all__ = [
    "DEMODULATION_EPSILON",
    "Dataset",
    "SppkitError",
    "cameras",
    "demodulate",
    "metrics",
    "read_frame",
    "read_image",
    "remodulate",
    "render",
    "write_frame",
]


def _frame_range(frames):
    if isinstance(frames, range):
        if frames.step != 1:
            raise SppkitError(f"frames {frames} must be consecutive (step 1)")
        return frames.start, frames.stop
    start, end = frames
    return int(start), int(end)


def _path(path):
    return None if path is None else os.fspath(path)


def render(scene: "os.PathLike | str", *, width: int, height: int, spp: int, seed: int,
           frames: "range | tuple[int, int]", camera: "os.PathLike | str | None" = None,
           environment: "os.PathLike | str | None" = None, max_bounces: int = 1, aovs_only: bool = False,
           progress: "Callable[[int, int], object] | None" = None,
           out: "os.PathLike | str | None" = None) -> "_sppkit.Layers":
    """Path-traces frames of a scene's camera path into memory.

    ``scene`` is an OBJ or glTF file, or a folder holding one (with its
    ``camera.toml`` and ``scene.toml``); ``camera`` overrides its camera path
    and ``environment`` its sky and sun. ``frames`` is a ``range`` or a
    half-open ``(start, end)``. The renderer runs with the GIL released, on
    every core; ``progress(done, total)`` is called after each frame.

    With ``out``, the frames are also written into that folder as ``sppkit
    render --out`` writes them (the same files, byte for byte): frames
    already there that were made the same way are kept, and frames made
    otherwise are refused. An exception raised by ``progress`` is then
    raised once the frames are written.

    Returns a dict of float32 arrays: ``color``, ``albedo`` and ``normal`` of
    shape ``[frames, height, width, 3]`` and ``depth`` of ``[frames, height,
    width]``, bit for bit what ``sppkit render`` writes for the same settings.
    Raises ``SppkitError`` naming the file or the setting it refuses.
    """
    start, end = _frame_range(frames)
    return _sppkit.render(os.fspath(scene), width=width, height=height, spp=spp, seed=seed, frames=(start, end),
                          camera=_path(camera), environment=_path(environment), max_bounces=max_bounces,
                          aovs_only=aovs_only, progress=progress, out=_path(out))


def cameras(scene: "os.PathLike | str", *, frames: "range | tuple[int, int]", width: int, height: int,
            camera: "os.PathLike | str | None" = None) -> "dict[str, np.ndarray]":
    """Each frame's camera as ``render`` places it: ``position``, ``forward``
    (a unit vector), ``right`` and ``up``, float32 ``[frames, 3]`` each,
    the latter two scaled so that the ray through film position ``(x, y)``
    (pixels from the top-left corner; a pixel's centre is ``+ 0.5``) is
    ``forward + ndc_x * right + ndc_y * up``, normalised, with ``ndc_x = 2 x
    / width - 1`` and ``ndc_y = 1 - 2 y / height``. With a frame's
    ``depth`` (the distance along that ray) it places each pixel's first
    hit in the world, to reproject between frames."""
    start, end = _frame_range(frames)
    return _sppkit.cameras(os.fspath(scene), frames=(start, end), width=width, height=height, camera=_path(camera))


def read_frame(path: "os.PathLike | str") -> "tuple[_sppkit.Layers, _sppkit.Header]":
    """A frame file's layers (each with a leading axis of one frame, as
    ``render`` gives them) and its header as a dict (spp, seed, frame, scene,
    camera and their digests, ...)."""
    return _sppkit.read_frame(os.fspath(path))


def read_image(path: "os.PathLike | str") -> "np.ndarray":
    """The RGB channels of any OpenEXR image, float32 ``[height, width, 3]``,
    read as ``sppkit eval`` reads them: a frame file's colour, or a denoised
    frame (``sppkit denoise`` writes colour alone)."""
    return _sppkit.read_image(os.fspath(path))


def write_frame(path: "os.PathLike | str", layers: "_sppkit.Layers", header: "_sppkit.Header") -> None:
    """Writes one frame: ``layers`` as ``read_frame`` or ``render`` give them
    (one frame: a leading axis of 1, or none), ``header`` as ``read_frame``
    gives it. The file is replaced atomically."""
    def one(name, channels):
        array = np.ascontiguousarray(layers[name], dtype=np.float32)
        if array.ndim == channels + 1 and array.shape[0] == 1:
            array = array[0]
        return array
    _sppkit.write_frame(os.fspath(path), one("color", 3), one("albedo", 3), one("normal", 3), one("depth", 2),
                        header)


def demodulate(color: "npt.ArrayLike", albedo: "npt.ArrayLike", epsilon: float = DEMODULATION_EPSILON) -> "np.ndarray":
    """color / (albedo + epsilon), as sppkit's data sets store colour."""
    return _sppkit.demodulate(np.asarray(color, np.float32), np.asarray(albedo, np.float32), epsilon)


def remodulate(demodulated: "npt.ArrayLike", albedo: "npt.ArrayLike",
               epsilon: float = DEMODULATION_EPSILON) -> "np.ndarray":
    """Radiance from de-modulated values: the inverse of ``demodulate``."""
    return _sppkit.remodulate(np.asarray(demodulated, np.float32), np.asarray(albedo, np.float32), epsilon)
