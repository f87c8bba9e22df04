"""The Python package against the CLI, bit for bit, and its handling of input.

Run by the README's test command after `pip install ./crates/python`. The CLI binary is
$SAMPAR_CLI, else target/ci/sampar-cli or target/release/sampar-cli of this checkout.
"""

import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import sampar

REPO = Path(__file__).resolve().parents[3]


def cli_binary():
    given = os.environ.get("SAMPAR_CLI")
    candidates = [Path(given)] if given else []
    candidates += [REPO / "target" / "ci" / "sampar-cli", REPO / "target" / "release" / "sampar-cli"]
    for c in candidates:
        if c.is_file():
            return c
    pytest.fail(
        "no sampar-cli binary: build it with `cargo build --profile ci -p sampar-cli` "
        "or set SAMPAR_CLI"
    )


def cli_render(tmp_path, args):
    out = tmp_path / "cli.exr"
    subprocess.run(
        [str(cli_binary()), "render", *args, "-o", str(out), "--quiet"],
        check=True,
        capture_output=True,
    )
    return sampar.read_exr(out)


def same_bits(a, b):
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


def smooth_array(nz=20, ny=18, nx=24):
    z, y, x = np.meshgrid(
        np.linspace(-1, 1, nz), np.linspace(-1, 1, ny), np.linspace(-1, 1, nx), indexing="ij"
    )
    blob = np.exp(-4 * ((x - 0.2) ** 2 + (y + 0.1) ** 2 + z**2))
    return (blob * 200).astype(np.float32)


# --------------------------------------------------------------------------------------------
# The same bits as the CLI
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "engine, options, flags",
    [
        ("shearwarp", {}, []),
        ("shearwarp", {"kernel": "lagrange3", "base_scale": 2, "preintegrate": 2},
         ["--kernel", "lagrange3", "--base-scale", "2", "--preintegrate", "2"]),
        ("shearwarp", {"pyramid": False, "mode": "mip"}, ["--pyramid", "off", "--mode", "mip"]),
        ("emulator", {"pipelines": 3}, ["--pipelines", "3"]),
        ("raycast", {"step": 0.5, "spp": 2}, ["--step", "0.5", "--spp", "2"]),
    ],
)
def test_scene_renders_the_clis_bits(tmp_path, engine, options, flags):
    volume = sampar.scene("blobs", 32)
    camera = sampar.Camera(eye=(70.0, 40.0, 90.0), target=(15.5, 15.5, 15.5), fov=35.0)
    image = sampar.render(volume, camera, size=(48, 40), engine=engine, **options)
    assert image.shape == (40, 48, 4) and image.dtype == np.float32
    cli = cli_render(
        tmp_path,
        ["--scene", "blobs", "--scene-size", "32", "--engine", engine, *flags,
         *camera.cli_flags((48, 40))],
    )
    assert same_bits(image, cli)
    assert image[..., 3].max() > 0.5, "the view sees the blobs"


def test_numpy_volume_renders_the_clis_bits_of_its_raw_file(tmp_path):
    array = smooth_array()
    raw = tmp_path / "v.raw"
    array.tofile(raw)  # C order of [z, y, x]: x fastest, as raw files are
    nz, ny, nx = array.shape
    tf = sampar.TransferFunction([(0, 0, 0, 0, 0), (60, 1, 0.5, 0.2, 0.05), (200, 1, 1, 1, 0.5)])
    tf_file = tmp_path / "tf.json"
    tf_file.write_text(tf.to_json())
    camera = sampar.Camera.framing(sampar.Volume(array, spacing=(1, 1.5, 2)), size=(40, 40))
    image = sampar.render(
        sampar.Volume(array, spacing=(1, 1.5, 2)), camera, tf, size=(40, 40), shade=True
    )
    cli = cli_render(
        tmp_path,
        [str(raw), "--dims", f"{nx},{ny},{nz}", "--dtype", "f32", "--spacing", "1,1.5,2",
         "--tf", str(tf_file), "--shade", "on", *camera.cli_flags((40, 40))],
    )
    assert same_bits(image, cli)


def test_load_reads_what_the_cli_reads(tmp_path):
    array = (smooth_array() / 2).astype(np.uint8)
    raw = tmp_path / "u8.raw"
    array.tofile(raw)
    nz, ny, nx = array.shape
    volume = sampar.load(raw, dims=(nx, ny, nz), dtype="u8")
    assert volume.dims == (nx, ny, nz) and volume.shape == array.shape
    assert np.array_equal(volume.to_numpy(), array)
    assert "u8" in volume.info()
    image = sampar.render(volume, size=(32, 32))
    cli = cli_render(tmp_path, [str(raw), "--dims", f"{nx},{ny},{nz}", "--dtype", "u8",
                                "--size", "32,32"])
    assert same_bits(image, cli)


def test_renderer_reuse_gives_the_same_bits_and_costs_only_frames():
    volume = sampar.scene("shell", 96)
    renderer = sampar.Renderer(volume, kernel="lagrange3")
    cameras = [sampar.Camera.framing(volume, size=(128, 128)).orbited(15 * i) for i in range(6)]
    start = time.perf_counter()
    reused = [renderer.render(c, size=(128, 128)) for c in cameras]
    reuse_seconds = time.perf_counter() - start
    start = time.perf_counter()
    fresh = [sampar.render(volume, c, size=(128, 128), kernel="lagrange3") for c in cameras]
    fresh_seconds = time.perf_counter() - start
    assert all(same_bits(a, b) for a, b in zip(reused, fresh))
    assert not same_bits(reused[0], reused[3]), "the cameras differ"
    # Measured, not asserted (a shared machine's timings vary): printed with pytest -s.
    print(f"\n6 frames: Renderer {reuse_seconds:.3f} s, fresh render() {fresh_seconds:.3f} s")


def test_stats_are_the_frames_stats_file_fields():
    image, stats = sampar.render(sampar.scene("blobs", 24), size=(16, 16), stats=True)
    assert stats["schema"] == 1 and stats["engine"] == "shearwarp"
    assert stats["camera"]["size"] == [16, 16]
    assert stats["engine_counters"]["samples_computed"] <= stats["samples"]
    _, emulated = sampar.render(sampar.scene("blobs", 24), size=(16, 16), engine="emulator",
                                stats=True)
    assert emulated["engine_counters"]["conflicts"] == 0
    assert emulated["engine_counters"]["cycles"] > 0


# --------------------------------------------------------------------------------------------
# Dtypes and layouts
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.float32])
def test_every_supported_dtype_is_read_exactly(dtype):
    array = (np.arange(4 * 5 * 6) % 97).astype(dtype).reshape(4, 5, 6)
    volume = sampar.Volume(array)
    assert volume.dims == (6, 5, 4)
    assert volume.to_numpy().dtype == array.dtype
    assert np.array_equal(volume.to_numpy(), array)


def test_a_transposed_view_renders_as_its_contiguous_copy():
    array = smooth_array(16, 20, 24)
    fortran = np.asfortranarray(array)
    strided = np.ascontiguousarray(np.transpose(array, (2, 1, 0))).transpose(2, 1, 0)
    sliced = np.ascontiguousarray(np.repeat(array, 2, axis=2))[:, :, ::2]
    assert not strided.flags.c_contiguous and not sliced.flags.c_contiguous
    reference = sampar.render(sampar.Volume(array), size=(32, 32))
    for view in (fortran, strided, sliced):
        assert np.array_equal(view, array)
        assert same_bits(sampar.render(sampar.Volume(view), size=(32, 32)), reference)


def test_an_affine_places_the_volume_like_its_spacing():
    array = smooth_array()
    affine = np.diag([2.0, 3.0, 4.0, 1.0])
    placed = sampar.Volume(array, affine=affine)
    spaced = sampar.Volume(array, spacing=(2, 3, 4))
    assert placed.spacing == (2.0, 3.0, 4.0)
    camera = sampar.Camera(eye=(20, 30, 200), target=(23, 25.5, 38), fov=30)
    assert same_bits(sampar.render(placed, camera, size=(24, 24)),
                     sampar.render(spaced, camera, size=(24, 24)))
    # The default camera of an oriented volume is anterior (docs/conventions.md).
    assert not same_bits(sampar.render(placed, size=(24, 24)),
                         sampar.render(spaced, size=(24, 24)))


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------


def test_bad_input_raises_with_a_clear_message(tmp_path):
    with pytest.raises(ValueError, match="3D, indexed"):
        sampar.Volume(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="float64 are not supported.*float32"):
        sampar.Volume(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="not supported"):
        sampar.Volume(np.zeros((2, 2, 2), dtype=bool))
    with pytest.raises(TypeError, match="numpy array"):
        sampar.Volume([[[1, 2]]])
    with pytest.raises(ValueError, match="at least one voxel"):
        sampar.Volume(np.zeros((0, 2, 2), dtype=np.uint8))
    nan = smooth_array()
    nan[3, 4, 5] = np.nan
    with pytest.raises(ValueError, match=r"voxel \(5, 4, 3\).*nan=VALUE"):
        sampar.Volume(nan)
    assert sampar.Volume(nan, nan="min").dtype == "f32"
    with pytest.raises(ValueError, match="camera"):
        sampar.Camera(eye=(1, 2, 3), target=(1, 2, 3))
    with pytest.raises(ValueError, match="fov"):
        sampar.Camera(eye=(0, 0, 9), target=(0, 0, 0), fov=200)
    volume = sampar.scene("blobs", 16)
    with pytest.raises(ValueError, match="step applies to engine=raycast"):
        sampar.render(volume, step=0.5)
    with pytest.raises(ValueError, match="base_scale="):
        sampar.render(volume, base_scale=99)
    with pytest.raises(ValueError, match="threads=0"):
        sampar.render(volume, threads=0)
    with pytest.raises(TypeError, match="unknown keyword 'kernal'"):
        sampar.render(volume, kernal="lagrange3")
    with pytest.raises(ValueError, match="engine"):
        sampar.render(volume, engine="gpu")
    with pytest.raises(ValueError):
        sampar.TransferFunction.preset("no-such-preset")
    with pytest.raises(OSError, match="no such file"):
        sampar.load(tmp_path / "missing.nrrd")
    with pytest.raises(ValueError, match=r"\(height, width, 4\)"):
        sampar.write_exr(tmp_path / "x.exr", np.zeros((4, 4, 3), dtype=np.float32))
    assert not (tmp_path / "x.exr").exists()


def test_messages_name_keywords_not_flags():
    with pytest.raises(ValueError) as e:
        sampar.render(sampar.scene("blobs", 16), ambient=0.5)
    text = str(e.value)
    assert "--" not in text and "ambient sets" in text and "shade=on" in text, text


# --------------------------------------------------------------------------------------------
# Threads
# --------------------------------------------------------------------------------------------


def test_renders_release_the_gil_and_run_at_once():
    volume = sampar.scene("blobs", 64)
    camera = sampar.Camera.framing(volume, size=(96, 96))
    options = dict(engine="raycast", step=0.25, spp=2, size=(96, 96), threads=1)
    alone = sampar.render(volume, camera, **options)
    results = [None, None]

    def work(i):
        results[i] = sampar.render(volume, camera, **options)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    ticks = 0
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        ticks += 1  # runs only while the renders have let go of the GIL
        time.sleep(0.001)
    for t in threads:
        t.join()
    assert all(same_bits(r, alone) for r in results)
    assert ticks > 10, f"the main thread ran {ticks} times while two frames rendered"


def test_images_round_trip_through_exr_and_png(tmp_path):
    image = sampar.render(sampar.scene("blobs", 16), size=(20, 10))
    sampar.write_exr(tmp_path / "a.exr", image)
    assert same_bits(sampar.read_exr(tmp_path / "a.exr"), image)
    sampar.write_png(tmp_path / "a.png", image)
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
