"""sppkit's Python package against the command line and the eval crate: the
same frames bit for bit, the same scores, the same de-modulation, and clear
errors for bad input. Run by `make test` after the package is built."""
import json

import numpy as np
import pytest

import sppkit
from support import CORNELL, cli, render_cli


def test_a_render_from_python_has_the_bits_of_the_command_lines():
    calls = []
    layers = sppkit.render(CORNELL, width=24, height=24, spp=4, seed=7, frames=range(0, 2),
                           progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]
    assert layers["color"].shape == (2, 24, 24, 3) and layers["depth"].shape == (2, 24, 24)
    assert all(array.dtype == np.float32 for array in layers.values())


def test_frames_rendered_by_both_are_identical(tmp_path):
    render_cli(tmp_path / "frames", 4, 7)
    layers = sppkit.render(CORNELL, width=24, height=24, spp=4, seed=7, frames=(0, 2))
    for frame in range(2):
        on_disk, header = sppkit.read_frame(tmp_path / "frames" / f"frame_{frame:05d}.exr")
        assert header["frame"] == frame and header["spp"] == 4 and header["seed"] == 7
        for name in ["color", "albedo", "normal", "depth"]:
            assert np.array_equal(on_disk[name][0], layers[name][frame]), f"{name} of frame {frame}"
        image = sppkit.read_image(tmp_path / "frames" / f"frame_{frame:05d}.exr")
        assert np.array_equal(image, layers["color"][frame]), "an image's colour is the frame's"


def test_a_render_into_a_folder_writes_the_command_lines_files_and_resumes(tmp_path):
    render_cli(tmp_path / "cli", 4, 7)
    calls = []
    layers = sppkit.render(CORNELL, width=24, height=24, spp=4, seed=7, frames=range(0, 2), out=tmp_path / "python",
                           progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]
    for frame in range(2):
        name = f"frame_{frame:05d}.exr"
        assert (tmp_path / "python" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name
        assert np.array_equal(sppkit.read_frame(tmp_path / "python" / name)[0]["color"][0], layers["color"][frame])
    calls.clear()
    again = sppkit.render(CORNELL, width=24, height=24, spp=4, seed=7, frames=range(0, 2), out=tmp_path / "python",
                          progress=lambda done, total: calls.append((done, total)))
    assert calls == [] and np.array_equal(again["color"], layers["color"]), "frames on disk are kept"
    with pytest.raises(sppkit.SppkitError, match="frame_00000.exr"):
        sppkit.render(CORNELL, width=24, height=24, spp=4, seed=8, frames=range(0, 2), out=tmp_path / "python")


def test_cameras_are_the_camera_files_keys_with_axes_spanning_the_field_of_view():
    # scenes/cornell-box/camera.toml: keys at frames 0 and 23, 39.3 degrees.
    cameras = sppkit.cameras(CORNELL, frames=(0, 24), width=32, height=16)
    assert cameras["position"].shape == (24, 3)
    for frame, position, look_at in [(0, (0.278, 0.273, -0.8), (0.278, 0.273, 0.0)),
                                     (23, (0.30, 0.28, -0.75), (0.27, 0.26, 0.0))]:
        forward = np.subtract(look_at, position) / np.linalg.norm(np.subtract(look_at, position))
        assert np.allclose(cameras["position"][frame], position, atol=1e-6)
        assert np.allclose(cameras["forward"][frame], forward, atol=1e-6)
        # The up axis spans half the field of view, the right one half the width's.
        half_height = np.tan(np.radians(39.3) / 2)
        assert np.isclose(np.linalg.norm(cameras["up"][frame]), half_height, rtol=1e-5)
        assert np.isclose(np.linalg.norm(cameras["right"][frame]), 2 * half_height, rtol=1e-5)
        assert abs(np.dot(cameras["right"][frame], forward)) < 1e-6 and abs(np.dot(cameras["up"][frame], forward)) < 1e-6
    with pytest.raises(sppkit.SppkitError, match="nothing to place"):
        sppkit.cameras(CORNELL, frames=(3, 3), width=32, height=16)


def test_a_frame_written_from_python_reads_back_as_it_was(tmp_path):
    render_cli(tmp_path / "frames", 2, 3, frames="0..1")
    layers, header = sppkit.read_frame(tmp_path / "frames" / "frame_00000.exr")
    layers["color"] = layers["color"] * 2.0
    sppkit.write_frame(tmp_path / "copy.exr", layers, header)
    again, header_again = sppkit.read_frame(tmp_path / "copy.exr")
    assert header_again == header
    for name in layers:
        assert np.array_equal(again[name], layers[name]), name


def test_scores_equal_the_command_lines(tmp_path):
    render_cli(tmp_path / "noisy", 2, 1, frames="0..1", size=32)
    render_cli(tmp_path / "clean", 64, 2, frames="0..1", size=32)
    image, reference = (tmp_path / "noisy" / "frame_00000.exr", tmp_path / "clean" / "frame_00000.exr")
    expected = json.loads(cli("metrics", image, reference, "--json"))
    got = sppkit.metrics.score(sppkit.read_frame(image)[0]["color"][0], sppkit.read_frame(reference)[0]["color"][0])
    for key in ["psnr", "rmse", "ssim", "ssim_global"]:
        assert got[key] == expected[key], key
    same = sppkit.read_frame(reference)[0]["color"][0]
    assert sppkit.metrics.psnr(same, same) == float("inf")


def test_data_sets_hold_the_frames_radiance_and_the_temporal_psnr_equals_evals(tmp_path):
    for name, spp, seed in [("noisy", 2, 1), ("clean", 32, 2)]:
        render_cli(tmp_path / f"{name}-frames", spp, seed, frames="0..3")
        cli("dataset", "build", "--frames", tmp_path / f"{name}-frames", "--out", tmp_path / name)
    def radiance(name):
        frames = [sppkit.read_frame(tmp_path / f"{name}-frames" / f"frame_{f:05d}.exr")[0] for f in range(3)]
        return np.concatenate([layers["color"] for layers in frames])
    noisy, clean = radiance("noisy"), radiance("clean")
    assert np.array_equal(np.load(tmp_path / "noisy" / "color.npy"), noisy), "a data set packs the radiance"
    cli("eval", "--input", tmp_path / "noisy", "--target", tmp_path / "clean", "--out", tmp_path / "eval.json")
    evaluation = json.loads((tmp_path / "eval.json").read_text())
    assert sppkit.metrics.tpsnr(noisy, clean) == pytest.approx(evaluation["tpsnr"], rel=1e-12)
    assert sppkit.metrics.tpsnr(noisy[:1], clean[:1]) is None
    for frame, scores in enumerate(evaluation["frames"]):
        assert sppkit.metrics.psnr(noisy[frame], clean[frame]) == pytest.approx(scores["psnr"], rel=1e-12)


def test_demodulation_divides_by_the_albedo_plus_epsilon_and_remodulation_undoes_it():
    layers = sppkit.render(CORNELL, width=16, height=16, spp=2, seed=3, frames=(0, 1))
    color, albedo = layers["color"], layers["albedo"]
    demodulated = sppkit.demodulate(color, albedo)
    assert np.array_equal(demodulated, color / (albedo + np.float32(sppkit.DEMODULATION_EPSILON)))
    assert np.allclose(sppkit.remodulate(demodulated, albedo), color, rtol=1e-6, atol=0)


def test_bad_input_raises_an_error_naming_the_file_or_setting(tmp_path):
    with pytest.raises(sppkit.SppkitError, match="nowhere"):
        sppkit.render(tmp_path / "nowhere", width=8, height=8, spp=1, seed=1, frames=(0, 1))
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nf 1 2 3\n")
    with pytest.raises(sppkit.SppkitError, match="broken.obj"):
        sppkit.render(broken, width=8, height=8, spp=1, seed=1, frames=(0, 1))
    with pytest.raises(sppkit.SppkitError, match="spp must be at least 1"):
        sppkit.render(CORNELL, width=8, height=8, spp=0, seed=1, frames=(0, 1))
    with pytest.raises(sppkit.SppkitError, match=r"frames 0..100000 at 1024x1024 need about \d+\.\d GiB in memory"):
        sppkit.render(CORNELL, width=1024, height=1024, spp=1, seed=1, frames=(0, 100_000))
    with pytest.raises(sppkit.SppkitError, match="half-open"):
        sppkit.render(CORNELL, width=8, height=8, spp=1, seed=1, frames=(3, 3))
    truncated = tmp_path / "frame_00000.exr"
    render_cli(tmp_path / "frames", 1, 1, frames="0..1")
    truncated.write_bytes((tmp_path / "frames" / "frame_00000.exr").read_bytes()[:200])
    with pytest.raises(sppkit.SppkitError, match="frame_00000.exr"):
        sppkit.read_frame(truncated)
    with pytest.raises(sppkit.SppkitError, match="differ in shape"):
        sppkit.metrics.score(np.zeros((8, 8, 3)), np.zeros((8, 9, 3)))
    with pytest.raises(sppkit.SppkitError, match="images are"):
        sppkit.metrics.score(np.zeros((8, 8)), np.zeros((8, 8)))
