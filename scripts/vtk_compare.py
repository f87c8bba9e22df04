#!/usr/bin/env python3
"""Measure VTK's CPU fixed-point ray caster against sampar on issue 12's frame.

What it measures
----------------
The frame: the built-in `shell` scene at 256^3 (u8), 512x512, perspective, vertical fov 30
degrees, eye (377.7, 322.1, 683.7), target the volume centre (127.5, 127.5, 127.5), up
(0, 1, 0), transfer function assets/tf/shell.json (its "unit" is VTK's scalar opacity unit
distance). Conventions: docs in shared/CONVENTIONS.md (voxel centres at integer world
coordinates, the field on the box of voxel centres, premultiplied RGBA over transparent black).

1. Accuracy. vtkFixedPointVolumeRayCastMapper (linear interpolation, no shading, composite
   blending) renders the frame at VTK's default settings (AutoAdjustSampleDistances on, which for
   a plain offscreen Render() keeps SampleDistance 1.0 and ImageSampleDistance 1) and with
   AutoAdjustSampleDistances off at each --sample-distances value. Two VTK images are scored:
     screen: what VTK shows, the RGBA float read back from the render window (8-bit framebuffer;
             VTK draws its ray image as a linearly filtered texture, see the note below);
     raw:    the mapper's own 15-bit ray-cast image (one ray per pixel centre), read from
             vtkFixedPointRayCastImage::GetImage() after Render().
   Both are premultiplied already (VTK composites premultiplied colour and blends its image with
   GL_ONE, GL_ONE_MINUS_SRC_ALPHA, so over a transparent black background RGB = C, A = 1 - T).
   PSNR (peak 1) = 10 log10(1 / MSE), the MSE over all pixels and the 4 channels, against
   sampar's f64 ray-cast reference (--engine raycast --step 0.25 --spp 4 --pyramid off); the same
   code scores sampar's default shear-warp frame and its plain one (--base-scale 1
   --preintegrate 1).
2. Speed. Wall time of vtkRenderWindow.Render() (best and median of --reps renders after a
   warm-up; the mapper's own GetTimeToDraw() is reported too), per sample distance and thread
   count, alternated --rounds times with sampar runs (`sampar-cli render ... --repeat 20 --stats`,
   min and median of frame_render_seconds) because the machine is small and noisy.

Note on VTK's display: vtkOpenGLRayCastImageDisplayHelper maps the ray image's texel centres
0.5 .. n-0.5 onto a quad n pixels wide, so the image on screen is the ray image resampled
(linear filter) by (n-1)/n about its centre: up to half a pixel of blur/shift at the edges of
the volume's screen rectangle. That and the 8-bit framebuffer are why `screen` scores below `raw`.

How to run
----------
    python3 -m pip install --user vtk numpy OpenEXR      # VTK 9.4+ wheels render offscreen via EGL
    cd /work/main && cargo build --release -p sampar-cli
    python3 scripts/vtk_compare.py                       # writes into /tmp/vtk (--workdir)

Missing inputs are made first: the raw volume (WORKDIR/shell_256x256x256_uint8.raw, written by a
throwaway crate built in WORKDIR/dump that calls sampar_core::procedural::Scene::Shell.generate and
checked to give the same image bits as --scene shell), the reference (takes a few minutes) and the
two sampar frames. Outputs: WORKDIR/vtk.exr (VTK's default screen image), vtk_{screen,raw}_sd*.exr,
and results.json with every number printed.
"""

import argparse
import ctypes
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

if not os.environ.get("DISPLAY"):
    # No X server: use VTK's EGL window (Mesa llvmpipe here) instead of trying X first.
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import OpenEXR  # noqa: E402
import vtk  # noqa: E402
from vtk.util import numpy_support  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
N = 256
W = H = 512
EYE = (377.7, 322.1, 683.7)
TARGET = (127.5, 127.5, 127.5)  # the centre of the box of voxel centres [0, 255]^3
UP = (0.0, 1.0, 0.0)
FOV = 30.0
FRAME = ["--size", f"{W},{H}", "--eye", ",".join(map(str, EYE))]
SCENE = ["--scene", "shell", "--scene-size", str(N)]
RAW_NAME = f"shell_{N}x{N}x{N}_uint8.raw"
REFERENCE = ["--engine", "raycast", "--step", "0.25", "--spp", "4", "--pyramid", "off"]
SAMPAR_VARIANTS = {"default": [], "plain": ["--base-scale", "1", "--preintegrate", "1"]}

DUMP_TOML = """[package]
name = "dump"
version = "0.1.0"
edition = "2021"

[dependencies]
sampar-core = {{ path = "{core}" }}

[workspace]
"""
DUMP_MAIN = """use sampar_core::procedural::Scene;
fn main() {
    let path = std::env::args().nth(1).expect("output path");
    let v = Scene::Shell.generate([256, 256, 256]).expect("generate");
    std::fs::write(&path, v.data().to_bytes(false)).expect("write");
}
"""


def log(*args):
    print(*args, flush=True)


def run(cmd):
    log("$", " ".join(map(str, cmd)))
    subprocess.run(list(map(str, cmd)), check=True)


def read_exr(path):
    with OpenEXR.File(str(path)) as f:
        return np.asarray(f.channels()["RGBA"].pixels, dtype=np.float64)


def write_exr(path, rgba):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGBA": np.ascontiguousarray(rgba, dtype=np.float32)}).write(str(path))


def psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def make_inputs(work, cli):
    """Dump the volume and render the sampar frames that are not there yet."""
    raw = work / RAW_NAME
    if not raw.exists():
        crate = work / "dump"
        (crate / "src").mkdir(parents=True, exist_ok=True)
        (crate / "Cargo.toml").write_text(DUMP_TOML.format(core=REPO / "crates" / "core"))
        (crate / "src" / "main.rs").write_text(DUMP_MAIN)
        run(["cargo", "run", "--release", "--manifest-path", crate / "Cargo.toml", "--", raw])
        # The dump is right if the file renders to the same bits as the built-in scene.
        a, b = work / "check_scene.exr", work / "check_file.exr"
        run([cli, "render", *SCENE, *FRAME, "--tf", "shell", "-q", "-o", a])
        run([cli, "render", raw, *FRAME, "--tf", "shell", "-q", "-o", b])
        if a.read_bytes() != b.read_bytes():
            sys.exit("the dumped volume does not render like --scene shell")
        a.unlink()
        b.unlink()
    if not (work / "reference.exr").exists():
        run([cli, "render", *SCENE, *FRAME, *REFERENCE, "-q", "-o", work / "reference.exr"])
    for name, flags in SAMPAR_VARIANTS.items():
        out = work / f"sampar_{name}.exr"
        if not out.exists():
            run([cli, "render", *SCENE, *FRAME, *flags, "-q", "-o", out])
    return raw


class VtkFrame:
    """The frame in VTK: volume, transfer function, camera, offscreen window."""

    def __init__(self, raw_path, tf_path):
        voxels = np.fromfile(raw_path, dtype=np.uint8)
        assert voxels.size == N**3, "raw volume has the wrong size"
        image = vtk.vtkImageData()
        image.SetDimensions(N, N, N)  # x fastest, as in the raw file
        image.SetSpacing(1.0, 1.0, 1.0)
        image.SetOrigin(0.0, 0.0, 0.0)  # voxel (i, j, k) centred at world (i, j, k)
        scalars = numpy_support.numpy_to_vtk(voxels, deep=1, array_type=vtk.VTK_UNSIGNED_CHAR)
        image.GetPointData().SetScalars(scalars)

        tf = json.loads(Path(tf_path).read_text())
        color = vtk.vtkColorTransferFunction()
        opacity = vtk.vtkPiecewiseFunction()
        for value, r, g, b, a in tf["points"]:
            color.AddRGBPoint(value, r, g, b)  # linear (midpoint 0.5, sharpness 0)
            opacity.AddPoint(value, a)
        color.ClampingOn()
        opacity.ClampingOn()
        prop = vtk.vtkVolumeProperty()
        prop.SetColor(color)
        prop.SetScalarOpacity(opacity)
        prop.SetScalarOpacityUnitDistance(float(tf.get("unit", 1.0)))
        prop.SetInterpolationTypeToLinear()
        prop.ShadeOff()

        self.mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        self.mapper.SetInputData(image)
        self.mapper.SetBlendModeToComposite()
        self.default_threads = self.mapper.GetNumberOfThreads()
        self.default_sample_distance = self.mapper.GetSampleDistance()
        volume = vtk.vtkVolume()
        volume.SetMapper(self.mapper)
        volume.SetProperty(prop)

        ren = vtk.vtkRenderer()
        ren.SetBackground(0.0, 0.0, 0.0)
        ren.SetBackgroundAlpha(0.0)
        ren.AddVolume(volume)
        self.window = vtk.vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetAlphaBitPlanes(1)
        self.window.SetMultiSamples(0)
        self.window.SetSize(W, H)
        self.window.AddRenderer(ren)
        cam = ren.GetActiveCamera()
        cam.SetPosition(*EYE)
        cam.SetFocalPoint(*TARGET)
        cam.SetViewUp(*UP)
        cam.SetViewAngle(FOV)  # vertical (UseHorizontalViewAngle is off)
        cam.SetClippingRange(1.0, 5000.0)
        self.renderer = ren
        self.window.Render()
        caps = self.window.ReportCapabilities()
        gl = [line.strip() for line in caps.splitlines() if "renderer string" in line]
        self.context = f"{self.window.GetClassName()}, {gl[0] if gl else 'unknown GL renderer'}"

    def configure(self, sample_distance, threads):
        """sample_distance None: VTK's defaults (auto-adjust on, 1.0)."""
        m = self.mapper
        if sample_distance is None:
            m.AutoAdjustSampleDistancesOn()
            m.SetSampleDistance(self.default_sample_distance)
        else:
            m.AutoAdjustSampleDistancesOff()
            m.SetSampleDistance(sample_distance)
        m.SetImageSampleDistance(1.0)
        m.SetNumberOfThreads(self.default_threads if threads is None else threads)

    def render(self):
        t0 = time.perf_counter()
        self.window.Render()
        return time.perf_counter() - t0

    def screen_image(self):
        """The window's RGBA as float, row 0 at the top."""
        buf = vtk.vtkFloatArray()
        self.window.GetRGBAPixelData(0, 0, W - 1, H - 1, 0, buf)
        return numpy_support.vtk_to_numpy(buf).reshape(H, W, 4)[::-1].astype(np.float64)

    def raw_image(self):
        """The mapper's 15-bit ray-cast image (valid until the next render), row 0 at the top."""
        img = self.mapper.GetRayCastImage()
        mem, use, origin = img.GetImageMemorySize(), img.GetImageInUseSize(), img.GetImageOrigin()
        assert img.GetImageSampleDistance() == 1.0 and tuple(img.GetImageViewportSize()) == (W, H)
        address = int(img.GetImage().split("_")[1], 16)  # the wrapper gives '_<hex>_p_void'
        buf = (ctypes.c_uint16 * (mem[0] * mem[1] * 4)).from_address(address)
        rays = np.frombuffer(buf, dtype=np.uint16).reshape(mem[1], mem[0], 4)
        out = np.zeros((H, W, 4))
        out[origin[1]:origin[1] + use[1], origin[0]:origin[0] + use[0]] = (
            rays[:use[1], :use[0]] / 32767.0  # VTKKW_FP_SCALE
        )
        return out[::-1]


def sample_distance_name(sd):
    return "default" if sd is None else f"{sd:g}"


def time_vtk(frame, sd, threads, reps, warmup):
    frame.configure(sd, threads)
    for _ in range(warmup):
        frame.render()
    walls, mapper = [], []
    for _ in range(reps):
        walls.append(frame.render())
        mapper.append(frame.mapper.GetTimeToDraw())
    return walls, mapper


def time_sampar(cli, work, flags, repeat):
    stats = work / "timing_stats.json"
    cmd = [cli, "render", *SCENE, *FRAME, *flags, "--repeat", repeat, "--stats", stats, "-q",
           "-o", "/dev/null"]
    subprocess.run(list(map(str, cmd)), check=True)
    return json.loads(stats.read_text())["frame_render_seconds"]


def summary(xs):
    return {"best_ms": 1e3 * min(xs), "median_ms": 1e3 * statistics.median(xs), "n": len(xs)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/vtk"))
    ap.add_argument("--cli", type=Path, default=REPO / "target" / "release" / "sampar-cli")
    ap.add_argument("--sample-distances", default="default,1.0,0.5,0.25",
                    help="comma list; 'default' is VTK's defaults (auto-adjust on)")
    ap.add_argument("--threads", default="default,2",
                    help="comma list of mapper thread counts; 'default' is VTK's own")
    ap.add_argument("--reps", type=int, default=15, help="timed VTK renders per setting")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=20, help="sampar --repeat per run")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of VTK and sampar")
    ap.add_argument("--no-timing", action="store_true")
    args = ap.parse_args()
    work = args.workdir
    work.mkdir(parents=True, exist_ok=True)
    sds = [None if s == "default" else float(s) for s in args.sample_distances.split(",")]
    thread_opts = [None if t == "default" else int(t) for t in args.threads.split(",")]

    raw = make_inputs(work, args.cli)
    ref = read_exr(work / "reference.exr")
    frame = VtkFrame(raw, REPO / "assets" / "tf" / "shell.json")
    default_threads = frame.default_threads
    results = {
        "vtk_version": vtk.vtkVersion.GetVTKVersion(),
        "context": frame.context,
        "vtk_default_threads": default_threads,
        "vtk_default_sample_distance": frame.default_sample_distance,
        "psnr_db": {},
        "timing": {},
    }
    log(f"VTK {results['vtk_version']}, {frame.context}, "
        f"mapper default: {default_threads} threads, sample distance "
        f"{frame.default_sample_distance:g}")

    # Accuracy.
    for name in SAMPAR_VARIANTS:
        p = psnr(read_exr(work / f"sampar_{name}.exr"), ref)
        results["psnr_db"][f"sampar_{name}"] = p
        log(f"PSNR sampar {name:8s} {p:6.2f} dB")
    for sd in sds:
        frame.configure(sd, None)
        frame.render()
        used = frame.mapper.GetSampleDistance()
        screen, rays = frame.screen_image(), frame.raw_image()
        tag = sample_distance_name(sd)
        write_exr(work / f"vtk_screen_sd{tag}.exr", screen)
        write_exr(work / f"vtk_raw_sd{tag}.exr", rays)
        if sd is None:
            write_exr(work / "vtk.exr", screen)
        r = {"sample_distance_used": used,
             "image_sample_distance": frame.mapper.GetImageSampleDistance(),
             "screen": psnr(screen, ref), "raw": psnr(rays, ref),
             "raw_vs_screen": psnr(rays, screen),
             "raw_mean_error_rgba": (rays - ref).mean(axis=(0, 1)).tolist()}
        results["psnr_db"][f"vtk_sd{tag}"] = r
        log(f"PSNR VTK sd {tag:7s} (used {used:g}): screen {r['screen']:6.2f} dB, "
            f"raw {r['raw']:6.2f} dB (raw vs screen {r['raw_vs_screen']:.1f} dB)")

    if not args.no_timing:
        vtk_t, sampar_t = {}, {}
        for rnd in range(args.rounds):
            for sd in sds:
                for th in thread_opts:
                    key = (f"sd {sample_distance_name(sd)}, threads "
                           f"{default_threads if th is None else th}"
                           f"{' (default)' if th is None else ''}")
                    walls, mapper = time_vtk(frame, sd, th, args.reps, args.warmup)
                    vtk_t.setdefault(key, []).append((walls, mapper))
                    log(f"round {rnd + 1} VTK {key}: best {1e3 * min(walls):.1f} ms, "
                        f"median {1e3 * statistics.median(walls):.1f} ms "
                        f"(mapper {1e3 * statistics.median(mapper):.1f} ms)")
            for name, flags in SAMPAR_VARIANTS.items():
                xs = time_sampar(args.cli, work, flags, args.repeat)
                sampar_t.setdefault(name, []).append(xs)
                log(f"round {rnd + 1} sampar {name}: best {1e3 * min(xs):.1f} ms, "
                    f"median {1e3 * statistics.median(xs):.1f} ms")
        for key, runs in vtk_t.items():
            results["timing"][f"vtk {key}"] = {
                "rounds": [summary(w) for w, _ in runs],
                "all": summary([x for w, _ in runs for x in w]),
                "mapper_time_to_draw_all": summary([x for _, m in runs for x in m]),
            }
        for name, runs in sampar_t.items():
            results["timing"][f"sampar {name}"] = {
                "rounds": [summary(xs) for xs in runs],
                "all": summary([x for xs in runs for x in xs]),
            }
        log("\nAll rounds pooled (best / median ms):")
        for key, t in results["timing"].items():
            log(f"  {key:40s} {t['all']['best_ms']:7.1f} / {t['all']['median_ms']:7.1f}")

    (work / "results.json").write_text(json.dumps(results, indent=2))
    log(f"wrote {work / 'results.json'}")


if __name__ == "__main__":
    main()
