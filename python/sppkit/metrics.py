"""The study's metrics, as ``sppkit metrics`` and ``sppkit eval`` compute
them: PSNR, RMSE and SSIM (windowed and global) of Reinhard-tonemapped
radiance, and the temporal PSNR of a sequence. Images are arrays of
``[height, width, 3]`` linear radiance; sequences ``[frames, height, width, 3]``.
"""
import numpy as np

from . import _sppkit

__all__ = ["psnr", "rmse", "score", "ssim", "ssim_global", "tpsnr"]


def _f32(array):
    return np.ascontiguousarray(array, dtype=np.float32)


def score(image, reference):
    """All four scores of one image: a dict of psnr (``inf`` for identical
    images), rmse, ssim (``None`` below the 11x11 window) and ssim_global."""
    return _sppkit.score(_f32(image), _f32(reference))


def psnr(image, reference):
    return score(image, reference)["psnr"]


def rmse(image, reference):
    return score(image, reference)["rmse"]


def ssim(image, reference):
    """The windowed SSIM (11x11 Gaussian, as scikit-image's defaults)."""
    return score(image, reference)["ssim"]


def ssim_global(image, reference):
    """The study's SSIM: one window over the whole image."""
    return score(image, reference)["ssim_global"]


def tpsnr(images, references):
    """The PSNR of frame-to-frame differences against the reference's; ``None``
    for a single frame."""
    return _sppkit.tpsnr(_f32(images), _f32(references))
