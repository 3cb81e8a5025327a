"""sppkit.Dataset against numpy's reading of the same arrays and against the
Rust batcher `sppkit train` trains on: the same crops, values and order,
and a DataLoader with worker processes over a whole epoch."""
import json

import numpy as np
import pytest

import sppkit
from support import dataset_cli, require

SIZE, FRAMES = 24, 6


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair")
    frames = f"0..{FRAMES}"
    return (dataset_cli(folder / "noisy", 1, 1, frames=frames, size=SIZE),
            dataset_cli(folder / "clean", 8, 2, frames=frames, size=SIZE))


def by_numpy(folder, name, origin, crop, epsilon):
    """A crop of one buffer as numpy reads it, [frames, 3, crop, crop]: the
    memory-mapped slice, de-modulated for colour, turned and transposed."""
    frames, row, column = origin["frames"], origin["row"], origin["column"]
    window = (slice(frames.start, frames.stop), slice(row, row + crop), slice(column, column + crop))
    values = np.load(folder / f"{name if name != 'demodulated' else 'color'}.npy", mmap_mode="r")[window]
    if name == "demodulated":
        albedo = np.load(folder / "albedo.npy", mmap_mode="r")[window]
        values = values / (albedo + np.float32(epsilon))
    turned = np.rot90(values, k=origin["quarter_turns"], axes=(1, 2))
    return np.ascontiguousarray(turned.transpose(0, 3, 1, 2))


def test_items_are_the_data_sets_crops_as_numpy_reads_them(pair):
    noisy, clean = pair
    epsilon = json.loads((noisy / "manifest.json").read_text())["demodulation_epsilon"]
    data = sppkit.Dataset(pair, target="clean", batches=6, crop=8, frames=3, batch_size=2,
                          features="color-normal-albedo", seed=5)
    assert len(data) == 12 and data.channels == 9
    turns = set()
    for index in range(len(data)):
        origin = data.origin(index)
        turns.add(origin["quarter_turns"])
        gain = np.asarray(origin["gain"], np.float32)[None, :, None, None]
        assert all(0 <= g <= 2 for g in origin["gain"]) and len(set(origin["gain"])) == 3
        inputs, target = data[index]
        assert inputs.shape == (3, 9, 8, 8) and target.shape == (3, 3, 8, 8) and inputs.dtype == np.float32
        colour = by_numpy(noisy, "demodulated", origin, 8, epsilon) * gain
        assert np.allclose(inputs[:, 0:3], np.maximum(colour, 0) ** np.float32(0.2), rtol=1e-6, atol=0)
        assert np.array_equal(inputs[:, 3:6], by_numpy(noisy, "normal", origin, 8, epsilon))
        assert np.array_equal(inputs[:, 6:9], by_numpy(noisy, "albedo", origin, 8, epsilon))
        assert np.array_equal(target, by_numpy(clean, "demodulated", origin, 8, epsilon) * gain)
    assert len(turns) > 1, "crops are turned"
    noisy_targets = sppkit.Dataset(pair, target="noisy", batches=2, crop=8, frames=3, seed=5)
    assert all(noisy_targets.origin(i)["gain"] == (1.0, 1.0, 1.0) for i in range(len(noisy_targets)))


@pytest.mark.parametrize("order", ["independent", "sequential"])
def test_items_are_the_crops_of_the_rust_batcher_for_the_same_seed(pair, order):
    data = sppkit.Dataset(pair, target="clean", batches=8, crop=8, frames=2, batch_size=3, order=order, seed=9,
                          epoch=2)
    batches = list(data.rust_batches(8))
    for b, (inputs, target, continues) in enumerate(batches):
        assert inputs.shape == (2, 3, 6, 8, 8), "frame-major, as sppkit train lays batches out"
        for item in range(3):
            mine = data[b * 3 + item]
            assert np.array_equal(inputs[:, item], mine[0]) and np.array_equal(target[:, item], mine[1])
            assert data.continues(b * 3 + item) == continues
    continued = [data.continues(3 * b) for b in range(8)]
    if order == "independent":
        assert continued == [False] * 8
    else:
        assert not continued[0] and any(continued) and not all(continued), continued
        for b in range(1, 8):
            before, now = data.origin(3 * b - 3), data.origin(3 * b)
            follows = now["frames"].start == before["frames"].stop and all(
                now[key] == before[key] for key in ["pair", "row", "column", "quarter_turns", "gain"])
            assert follows == continued[b], f"batch {b} continues the one before exactly when it says so"
            if not follows:
                assert before["frames"].stop + 2 > FRAMES, "a sequence starts anew only at its end"
    other_epoch = sppkit.Dataset(pair, target="clean", batches=8, crop=8, frames=2, batch_size=3, order=order,
                                 seed=9, epoch=3)
    assert [other_epoch.origin(i) for i in range(24)] != [data.origin(i) for i in range(24)]
    data.set_epoch(3)
    assert [other_epoch.origin(i) for i in range(24)] == [data.origin(i) for i in range(24)]


def test_a_dataloader_with_two_workers_reads_a_whole_epoch(pair):
    torch = require("torch")
    data = sppkit.Dataset(pair, target="noisy", batches=4, crop=8, frames=2, batch_size=2, seed=3)
    # spawn: each worker gets a pickled copy and opens the folders itself.
    loader = torch.utils.data.DataLoader(data, batch_size=data.batch_size, num_workers=2,
                                         multiprocessing_context="spawn")
    seen = list(loader)
    assert len(seen) == 4
    for b, (inputs, target) in enumerate(seen):
        assert inputs.shape == (2, 2, 6, 8, 8) and target.shape == (2, 2, 3, 8, 8)
        for item in range(2):
            expected = data[b * 2 + item]
            assert np.array_equal(inputs[item].numpy(), expected[0])
            assert np.array_equal(target[item].numpy(), expected[1])


def test_bad_data_sets_and_settings_raise_an_error_naming_them(pair, tmp_path):
    noisy, clean = pair
    with pytest.raises(sppkit.SppkitError, match="nowhere"):
        sppkit.Dataset((tmp_path / "nowhere", clean), target="clean", batches=1)
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    for name in ["manifest.json", "albedo.npy", "normal.npy"]:
        (truncated / name).write_bytes((noisy / name).read_bytes())
    (truncated / "color.npy").write_bytes((noisy / "color.npy").read_bytes()[:1000])
    with pytest.raises(sppkit.SppkitError, match=r"color\.npy.*truncated"):
        sppkit.Dataset((truncated, clean), target="clean", batches=1, crop=8)
    with pytest.raises(sppkit.SppkitError, match="too small for 32x32 crops"):
        sppkit.Dataset(pair, target="clean", batches=1, crop=32)
    with pytest.raises(sppkit.SppkitError, match="share seed"):
        sppkit.Dataset((noisy, noisy), target="noisy", batches=1, crop=8)
    with pytest.raises(sppkit.SppkitError, match='target "blurry" is not one of clean, noisy'):
        sppkit.Dataset(pair, target="blurry", batches=1, crop=8)
    with pytest.raises(sppkit.SppkitError, match="prefiltered.npy"):
        sppkit.Dataset(pair, target="clean", batches=1, crop=8, frames=3,
                       features="prefiltered-color-normal-albedo")[0]
    data = sppkit.Dataset(pair, target="clean", batches=1, crop=8, frames=3)
    with pytest.raises(IndexError):
        data[len(data)]
