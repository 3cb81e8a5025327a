"""A map-style data set over sppkit data set folders, for
``torch.utils.data.DataLoader``: the crops ``sppkit train`` trains on, read
by the same Rust functions, in PyTorch's layout."""
import os
from typing import TYPE_CHECKING, Iterator, Sequence, Tuple, Union

from . import _sppkit

if TYPE_CHECKING:
    import numpy as np

PathLike = Union[str, "os.PathLike[str]"]


def _pairs(pairs):
    if len(pairs) == 2 and all(isinstance(item, (str, os.PathLike)) for item in pairs):
        pairs = [pairs]
    return [(os.fspath(input), os.fspath(target)) for input, target in pairs]


class Dataset:
    """The crops of ``batches`` training batches, one crop per item.

    ``pairs`` is one ``(input, target)`` pair of data set folders or a list
    of them; ``target`` says what the targets are: ``"clean"`` (a converged
    render) or ``"noisy"`` (an independent noisy render, Noise2Noise). The
    items are the crops ``sppkit train`` reads in epoch ``epoch`` of a run
    seeded by ``seed`` with the same ``[batch]`` settings (``crop``,
    ``frames``, ``batch_size``, ``order``) and ``[network] features``: item
    ``i`` is crop ``i % batch_size`` of batch ``i // batch_size``. So a
    ``DataLoader(dataset, batch_size=dataset.batch_size)`` (no shuffling:
    the crops are drawn at random already) yields sppkit's batches.

    An item is ``(input, target)``, float32 numpy arrays of ``[frames,
    channels, crop, crop]`` and ``[frames, 3, crop, crop]``: de-modulated
    colour raised to 0.2 (and the features, as they are) in, de-modulated
    radiance out, rotated and (for clean targets) scaled by the crop's gain.
    ``DataLoader`` stacks them into ``[batch, frames, channels, crop,
    crop]``; ``sppkit train`` lays the same values out frame-major
    (``rust_batches``).

    The arrays are memory-mapped and read when an item is asked for. A copy
    of the data set sent to a ``DataLoader`` worker opens them anew, so
    ``num_workers > 0`` works under every start method. Bad folders raise
    ``SppkitError`` naming the file.
    """

    def __init__(self, pairs: "Union[Tuple[PathLike, PathLike], Sequence[Tuple[PathLike, PathLike]]]", *,
                 target: str, batches: int, crop: int = 128, frames: int = 7, batch_size: int = 4,
                 order: str = "independent", features: str = "color-normal", seed: int = 0, epoch: int = 0):
        self.pairs = _pairs(pairs)
        self.target, self.features, self.crop, self.frames = target, features, crop, frames
        self.batches, self.batch_size, self.order, self.seed = batches, batch_size, order, seed
        self._reader = None
        self.set_epoch(epoch)

    def _open(self) -> "_sppkit.Pairs":
        if self._reader is None:
            self._reader = _sppkit.Pairs(self.pairs, target=self.target, features=self.features, crop=self.crop,
                                         frames=self.frames)
        return self._reader

    def set_epoch(self, epoch: int) -> None:
        """Draws the crops of another epoch (as ``sppkit train`` does each
        epoch). Workers that outlive an epoch (``persistent_workers``) keep
        the crops they were sent."""
        self.epoch = epoch
        stream_seed = _sppkit.epoch_seed(self.seed, epoch)
        self._continues, self._origins = self._open().plan(self.batch_size, self.order, stream_seed, self.batches)

    @property
    def channels(self) -> int:
        """Channels of an input crop: 3 for each of the features' buffers."""
        return self._open().channels

    def __len__(self) -> int:
        return len(self._origins)

    def __getitem__(self, index: int) -> "Tuple[np.ndarray, np.ndarray]":
        return self._open().read(self._origins[self._index(index)])

    def _index(self, index: int) -> int:
        if not -len(self) <= index < len(self):
            raise IndexError(f"item {index} of a data set of {len(self)} crops")
        return index % len(self)

    def origin(self, index: int) -> dict:
        """Where item ``index`` comes from: its pair's index in ``pairs``,
        its frames (a ``range``), the row and column of its top left pixel,
        its counter-clockwise quarter turns and its per-channel gain."""
        pair, first, row, column, quarter_turns, gain = self._origins[self._index(index)]
        return {"pair": pair, "frames": range(first, first + self.frames), "row": row, "column": column,
                "quarter_turns": quarter_turns, "gain": tuple(gain)}

    def continues(self, index: int) -> bool:
        """Whether item ``index``'s batch continues the crops of the batch
        before with their next frames (``order="sequential"``): a recurrent
        network then starts from the state the previous batch left."""
        return self._continues[self._index(index) // self.batch_size]

    def rust_batches(self, count: int) -> "Iterator[Tuple[np.ndarray, np.ndarray, bool]]":
        """The first ``count`` batches of this epoch from sppkit's own
        batcher, as ``sppkit train`` lays them out: ``(input [frames,
        batch_size, channels, crop, crop], target [frames, batch_size, 3,
        crop, crop], continues)``."""
        stream_seed = _sppkit.epoch_seed(self.seed, self.epoch)
        return iter(self._open().batches(self.batch_size, self.order, stream_seed, count))

    def __getstate__(self) -> dict:
        # Memory maps do not travel: a copy opens the folders itself.
        return dict(self.__dict__, _reader=None)
