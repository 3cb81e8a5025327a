"""Types of the native module; sppkit/__init__.py and sppkit/metrics.py
document each function."""
from typing import Callable, Dict, List, Optional, Tuple, TypedDict

import numpy as np
import numpy.typing as npt

DEMODULATION_EPSILON: float

class SppkitError(Exception): ...

Array = npt.NDArray[np.float32]

class Layers(TypedDict):
    color: Array
    albedo: Array
    normal: Array
    depth: Array

class Header(TypedDict):
    spp: int
    seed: int
    frame: int
    max_bounces: int
    aovs_only: bool
    materials: str
    masking: str
    scene: str
    scene_digest: str
    camera: str
    camera_digest: str
    nonfinite_samples: int
    renderer: str

class Scores(TypedDict):
    psnr: float
    rmse: float
    ssim: Optional[float]
    ssim_global: float

def render(scene: str, *, width: int, height: int, spp: int, seed: int, frames: Tuple[int, int],
           camera: Optional[str] = None, environment: Optional[str] = None, max_bounces: int = 1,
           aovs_only: bool = False, progress: Optional[Callable[[int, int], object]] = None,
           out: Optional[str] = None) -> Layers: ...
def cameras(scene: str, *, frames: Tuple[int, int], width: int, height: int,
            camera: Optional[str] = None) -> Dict[str, Array]: ...
def read_frame(path: str) -> Tuple[Layers, Header]: ...
def read_image(path: str) -> Array: ...
def write_frame(path: str, color: Array, albedo: Array, normal: Array, depth: Array, header: Header) -> None: ...
def score(image: Array, reference: Array) -> Scores: ...
def tpsnr(images: Array, references: Array) -> Optional[float]: ...
class Pairs:
    channels: int
    def __init__(self, pairs: List[Tuple[str, str]], *, target: str, features: str, crop: int,
                 frames: int) -> None: ...
    def plan(self, batch_size: int, order: str, seed: int,
             batches: int) -> Tuple[List[bool], List[Tuple[int, int, int, int, int, Tuple[float, float, float]]]]: ...
    def read(self, origin: Tuple[int, int, int, int, int, Tuple[float, float, float]]) -> Tuple[Array, Array]: ...
    def batches(self, batch_size: int, order: str, seed: int, count: int) -> List[Tuple[Array, Array, bool]]: ...

def epoch_seed(seed: int, epoch: int) -> int: ...
def demodulate(colour: Array, albedo: Array, epsilon: float = ...) -> Array: ...
def remodulate(demodulated: Array, albedo: Array, epsilon: float = ...) -> Array: ...
