#!/usr/bin/env python3
"""Measure VTK's CPU fixed-point ray caster against sampar, frame by frame, in one run.

The frames
----------
- `shell`: the built-in `shell` scene at 256^3 (u8), eye (377.7, 322.1, 683.7), target the
  volume centre, up +y, transfer function assets/tf/shell.json (the frame bench's scene).
- the real scans of benches/real-frames.json (`ct`, `ct-shaded`, `mri`, `mri-shaded`): the
  clinical head CT and the head MRI that scripts/fetch-data.sh puts into its cache, with the
  cameras and transfer functions listed there; the `-shaded` frames light the samples (VTK:
  ShadeOn with ambient 0.1, diffuse 0.7, specular 0.2, power 10, its default headlight;
  sampar: --shade on with the same coefficients, its default).
Every frame is 512x512, perspective, vertical fov 30, in the volume's index x spacing frame
(sampar with --orientation ignore), so both programs see the same world.

What it measures
----------------
1. Accuracy: PSNR (peak 1, over all pixels and the 4 channels of premultiplied RGBA) against
   sampar's f64 ray caster at a fine step (`--engine raycast --step 0.25 --spp 4 --pyramid off`,
   rendered once per frame and kept in the work folder), for VTK's own ray image (one ray per
   pixel centre, 15-bit, read from the mapper) and the image it shows (8-bit framebuffer), and
   for sampar at its defaults and at the paper's datapath (--base-scale 1 --preintegrate 1).
2. Speed: wall time of vtkRenderWindow.Render() (after warm-up renders, so VTK's one-time
   gradient encoding is not counted) and sampar's frame_render_seconds (`render --repeat N
   --stats`, the first frame left out for the same reason and reported apart), both on
   --threads threads, alternated --rounds times frame by frame. Printed per frame: medians,
   the ratio VTK / sampar, and the PSNRs; then per sampar variant its frames/s, the
   thread-nanoseconds per computed sample (frame time x threads / samples_computed), the
   share of the datapath's samples computed, the lanes that ran, and the median frame's
   setup / compositing / warp (`--stats` frame_phases).

How to run
----------
    bash scripts/fetch-data.sh                     # the real scans, into ~/.cache/sampar-data
    python3 -m venv ~/.cache/sampar-venv && ~/.cache/sampar-venv/bin/pip install vtk numpy OpenEXR
    cargo build --release -p sampar-cli
    ~/.cache/sampar-venv/bin/python scripts/vtk_compare.py              # every frame
    ~/.cache/sampar-venv/bin/python scripts/vtk_compare.py --frames ct,ct-shaded --rounds 5

Without a display VTK renders offscreen through EGL. Outputs go to --workdir (default
/tmp/vtk): per frame the reference, VTK's images and results.json with every number printed.
The shell scene's raw volume is made by a throwaway crate in the work folder that calls
sampar_core::data::procedural::Scene::Shell.generate, checked to render like --scene shell.
"""

import argparse
import ctypes
import gzip
import json
import os
import statistics
import struct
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
FRAMES_FILE = REPO / "benches" / "real-frames.json"
REFERENCE = ["--engine", "raycast", "--step", "0.25", "--spp", "4", "--pyramid", "off"]
VARIANTS = {"default": [], "paper": ["--base-scale", "1", "--preintegrate", "1"]}
SHADING = dict(ambient=0.1, diffuse=0.7, specular=0.2, power=10.0)
VTK_TYPES = {np.uint8: vtk.VTK_UNSIGNED_CHAR, np.uint16: vtk.VTK_UNSIGNED_SHORT,
             np.int16: vtk.VTK_SHORT, np.float32: vtk.VTK_FLOAT}

SHELL = {
    "name": "shell", "scene": "shell", "tf": "shell", "shade": False,
    "eye": [377.7, 322.1, 683.7], "target": [127.5, 127.5, 127.5], "up": [0.0, 1.0, 0.0],
}
DUMP_TOML = """[package]
name = "dump"
version = "0.1.0"
edition = "2021"

[dependencies]
sampar-core = {{ path = "{core}" }}

[workspace]
"""
DUMP_MAIN = """use sampar_core::data::procedural::Scene;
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


def read_nhdr(path):
    """A detached NRRD header with raw data, as fetch-data.sh writes it: (voxels z,y,x, spacing)."""
    fields = {}
    for line in Path(path).read_text().splitlines()[1:]:
        if ":" in line and not line.startswith("#"):
            key, value = line.split(":", 1)
            fields[key.strip()] = value.strip()
    dtype = {"int16": "<i2", "uint8": "u1", "uint16": "<u2", "float": "<f4"}[fields["type"]]
    nx, ny, nz = map(int, fields["sizes"].split())
    data = np.fromfile(Path(path).parent / fields["data file"], dtype=dtype)
    return data.reshape(nz, ny, nx), tuple(map(float, fields["spacings"].split()))


def read_nifti(path):
    """A NIfTI-1 file (gzip or not), little-endian, scl_slope 0 or 1: (voxels z,y,x, spacing)."""
    raw = gzip.open(path).read() if str(path).endswith(".gz") else Path(path).read_bytes()
    assert struct.unpack_from("<i", raw, 0)[0] == 348, "a little-endian NIfTI-1 header"
    dim = struct.unpack_from("<8h", raw, 40)
    datatype = struct.unpack_from("<h", raw, 70)[0]
    pixdim = struct.unpack_from("<8f", raw, 76)
    offset = int(struct.unpack_from("<f", raw, 108)[0])
    slope = struct.unpack_from("<f", raw, 112)[0]
    assert slope in (0.0, 1.0), "an unscaled NIfTI file"
    dtype = {2: "u1", 4: "<i2", 512: "<u2", 16: "<f4"}[datatype]
    nx, ny, nz = dim[1:4]
    data = np.frombuffer(raw, dtype=dtype, count=nx * ny * nz, offset=offset)
    return data.reshape(nz, ny, nx), tuple(float(p) for p in pixdim[1:4])


class Frame:
    """One frame: its volume, transfer function, camera, the flags sampar takes for it."""

    def __init__(self, spec, data_dir, work):
        self.spec = spec
        self.name = spec["name"]
        self.dir = work / self.name
        self.dir.mkdir(parents=True, exist_ok=True)
        if "scene" in spec:
            self.input = ["--scene", "shell", "--scene-size", "256"]
            self.volume_path = work / "shell_256x256x256_uint8.raw"
        else:
            self.volume_path = Path(data_dir) / spec["file"]
            self.input = [self.volume_path, "--orientation", "ignore"]
        self.tf_path = REPO / "assets" / "tf" / f"{spec['tf']}.json"
        w, h = spec["size"]
        self.size = (w, h)
        self.camera = ["--size", f"{w},{h}", "--fov", str(spec["fov_deg"]),
                       "--eye", ",".join(map(str, spec["eye"])),
                       "--target", ",".join(map(str, spec["target"])),
                       "--up", ",".join(map(str, spec["up"]))]
        self.flags = [*self.input, *self.camera, "--tf", spec["tf"],
                      "--shade", "on" if spec["shade"] else "off"]

    def voxels(self):
        p = self.volume_path
        if "scene" in self.spec:
            data = np.fromfile(p, dtype=np.uint8).reshape(256, 256, 256)
            return data, (1.0, 1.0, 1.0)
        return read_nhdr(p) if p.suffix == ".nhdr" else read_nifti(p)


def make_shell_volume(frame, cli):
    raw = frame.volume_path
    if raw.exists():
        return
    crate = raw.parent / "dump"
    (crate / "src").mkdir(parents=True, exist_ok=True)
    (crate / "Cargo.toml").write_text(DUMP_TOML.format(core=REPO / "crates" / "core"))
    (crate / "src" / "main.rs").write_text(DUMP_MAIN)
    run(["cargo", "run", "--release", "--manifest-path", crate / "Cargo.toml", "--", raw])
    # The dump is right if the file renders to the same bits as the built-in scene.
    a, b = frame.dir / "check_scene.exr", frame.dir / "check_file.exr"
    run([cli, "render", *frame.flags, "-q", "-o", a])
    run([cli, "render", raw, *frame.camera, "--tf", "shell", "-q", "-o", b])
    if a.read_bytes() != b.read_bytes():
        sys.exit("the dumped volume does not render like --scene shell")
    a.unlink()
    b.unlink()


def make_images(frame, cli):
    """The reference and sampar's images of the frame, where they are not there yet."""
    ref = frame.dir / "reference.exr"
    if not ref.exists():
        run([cli, "render", *frame.flags, *REFERENCE, "-q", "-o", ref])
    for name, flags in VARIANTS.items():
        out = frame.dir / f"sampar_{name}.exr"
        run([cli, "render", *frame.flags, *flags, "-q", "-o", out])


class VtkFrame:
    """The frame in VTK: volume, transfer function, shading, camera, offscreen window."""

    def __init__(self, frame):
        voxels, spacing = frame.voxels()
        nz, ny, nx = voxels.shape
        image = vtk.vtkImageData()
        image.SetDimensions(nx, ny, nz)  # x fastest, as stored
        image.SetSpacing(*spacing)
        image.SetOrigin(0.0, 0.0, 0.0)  # voxel (i, j, k) centred at (i sx, j sy, k sz)
        flat = np.ascontiguousarray(voxels).ravel()
        vtype = VTK_TYPES[flat.dtype.type]
        image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(flat, deep=1, array_type=vtype))

        tf = json.loads(frame.tf_path.read_text())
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
        if frame.spec["shade"]:
            prop.ShadeOn()
            prop.SetAmbient(SHADING["ambient"])
            prop.SetDiffuse(SHADING["diffuse"])
            prop.SetSpecular(SHADING["specular"])
            prop.SetSpecularPower(SHADING["power"])
        else:
            prop.ShadeOff()

        self.mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        self.mapper.SetInputData(image)
        self.mapper.SetBlendModeToComposite()
        self.mapper.AutoAdjustSampleDistancesOff()
        self.mapper.SetSampleDistance(1.0)
        self.mapper.SetImageSampleDistance(1.0)
        volume = vtk.vtkVolume()
        volume.SetMapper(self.mapper)
        volume.SetProperty(prop)

        ren = vtk.vtkRenderer()
        ren.SetBackground(0.0, 0.0, 0.0)
        ren.SetBackgroundAlpha(0.0)
        ren.AddVolume(volume)
        self.size = frame.size
        self.window = vtk.vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetAlphaBitPlanes(1)
        self.window.SetMultiSamples(0)
        self.window.SetSize(*frame.size)
        self.window.AddRenderer(ren)
        cam = ren.GetActiveCamera()
        cam.SetPosition(*frame.spec["eye"])
        cam.SetFocalPoint(*frame.spec["target"])
        cam.SetViewUp(*frame.spec["up"])
        cam.SetViewAngle(frame.spec["fov_deg"])  # vertical (UseHorizontalViewAngle is off)
        cam.SetClippingRange(1.0, 10000.0)
        self.window.Render()
        caps = self.window.ReportCapabilities()
        gl = [line.strip() for line in caps.splitlines() if "renderer string" in line]
        self.context = f"{self.window.GetClassName()}, {gl[0] if gl else 'unknown GL renderer'}"

    def render(self):
        t0 = time.perf_counter()
        self.window.Render()
        return time.perf_counter() - t0

    def screen_image(self):
        """The window's RGBA as float, row 0 at the top."""
        w, h = self.size
        buf = vtk.vtkFloatArray()
        self.window.GetRGBAPixelData(0, 0, w - 1, h - 1, 0, buf)
        return numpy_support.vtk_to_numpy(buf).reshape(h, w, 4)[::-1].astype(np.float64)

    def raw_image(self):
        """The mapper's 15-bit ray-cast image (valid until the next render), row 0 at the top."""
        w, h = self.size
        img = self.mapper.GetRayCastImage()
        mem, use, origin = img.GetImageMemorySize(), img.GetImageInUseSize(), img.GetImageOrigin()
        assert img.GetImageSampleDistance() == 1.0 and tuple(img.GetImageViewportSize()) == (w, h)
        address = int(img.GetImage().split("_")[1], 16)  # the wrapper gives '_<hex>_p_void'
        buf = (ctypes.c_uint16 * (mem[0] * mem[1] * 4)).from_address(address)
        rays = np.frombuffer(buf, dtype=np.uint16).reshape(mem[1], mem[0], 4)
        out = np.zeros((h, w, 4))
        out[origin[1]:origin[1] + use[1], origin[0]:origin[0] + use[0]] = (
            rays[:use[1], :use[0]] / 32767.0  # VTKKW_FP_SCALE
        )
        return out[::-1]


def time_vtk(vf, threads, reps, warmup):
    vf.mapper.SetNumberOfThreads(threads)
    for _ in range(warmup):
        vf.render()
    return [vf.render() for _ in range(reps)]


def time_sampar(cli, frame, flags, threads, repeat):
    stats = frame.dir / "timing_stats.json"
    cmd = [cli, "render", *frame.flags, *flags, "--threads", threads, "--repeat", repeat,
           "--stats", stats, "-q", "-o", "/dev/null"]
    subprocess.run(list(map(str, cmd)), check=True)
    s = json.loads(stats.read_text())
    counters = {**s["engine_counters"], "samples": s["samples"]}
    # Where each frame after the first went (setup, compositing, warp), as medians.
    phases = [f.get("frame_phases") for f in (s.get("frames") or [])[1:]]
    if phases and all(phases):
        counters["phases_ms"] = {k: 1e3 * statistics.median(p[k] for p in phases)
                                 for k in phases[0]}
    return s["frame_render_seconds"], s.get("prepare_seconds"), counters


def ms(xs):
    return 1e3 * statistics.median(xs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", default="shell,ct,ct-shaded,mri,mri-shaded")
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("SAMPAR_DATA") or
                                 Path(os.environ.get("XDG_CACHE_HOME") or
                                      Path.home() / ".cache") / "sampar-data"))
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/vtk"))
    ap.add_argument("--cli", type=Path, default=REPO / "target" / "release" / "sampar-cli")
    ap.add_argument("--threads", type=int, default=2, help="threads of VTK's mapper and sampar")
    ap.add_argument("--reps", type=int, default=6, help="timed VTK renders per round")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=7, help="sampar frames per round (first dropped)")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of VTK and sampar")
    ap.add_argument("--no-timing", action="store_true")
    args = ap.parse_args()
    work = args.workdir
    work.mkdir(parents=True, exist_ok=True)

    real = json.loads(FRAMES_FILE.read_text())
    specs = {f["name"]: {**f, "size": real["size"], "fov_deg": real["fov_deg"]}
             for f in real["frames"]}
    specs["shell"] = {**SHELL, "size": real["size"], "fov_deg": real["fov_deg"]}
    frames = []
    for name in args.frames.split(","):
        if name not in specs:
            sys.exit(f"--frames: no frame {name!r}; the frames are {', '.join(specs)}")
        frame = Frame(specs[name], args.data, work)
        if "file" in specs[name] and not frame.volume_path.exists():
            log(f"skipped {name}: {frame.volume_path} is missing (run scripts/fetch-data.sh)")
            continue
        frames.append(frame)

    results = {"vtk_version": vtk.vtkVersion.GetVTKVersion(), "threads": args.threads,
               "cpu": cpu_model(), "frames": {}}
    vtk_frames = {}
    for frame in frames:
        if "scene" in frame.spec:
            make_shell_volume(frame, args.cli)
        make_images(frame, args.cli)
        ref = read_exr(frame.dir / "reference.exr")
        vf = VtkFrame(frame)
        vtk_frames[frame.name] = vf
        vf.mapper.SetNumberOfThreads(args.threads)
        vf.render()
        screen, rays = vf.screen_image(), vf.raw_image()
        write_exr(frame.dir / "vtk_screen.exr", screen)
        write_exr(frame.dir / "vtk_raw.exr", rays)
        r = {"context": vf.context, "psnr_db": {"vtk_raw": psnr(rays, ref),
                                                "vtk_screen": psnr(screen, ref)}}
        for name in VARIANTS:
            r["psnr_db"][f"sampar_{name}"] = psnr(read_exr(frame.dir / f"sampar_{name}.exr"), ref)
        results["frames"][frame.name] = r
        p = r["psnr_db"]
        log(f"{frame.name}: PSNR VTK {p['vtk_raw']:.2f} dB (screen {p['vtk_screen']:.2f}), "
            f"sampar default {p['sampar_default']:.2f} dB, paper {p['sampar_paper']:.2f} dB")

    if not args.no_timing:
        times = {f.name: {"vtk": [], **{v: [] for v in VARIANTS}} for f in frames}
        firsts = {f.name: {v: [] for v in VARIANTS} for f in frames}
        counters = {}
        for rnd in range(args.rounds):
            for frame in frames:
                t = times[frame.name]
                t["vtk"] += time_vtk(vtk_frames[frame.name], args.threads, args.reps,
                                     args.warmup)
                for name, flags in VARIANTS.items():
                    xs, prep, c = time_sampar(args.cli, frame, flags, args.threads,
                                              args.repeat)
                    firsts[frame.name][name].append(xs[0])
                    t[name] += xs[1:]
                    counters[(frame.name, name)] = (prep, c)
                log(f"round {rnd + 1} {frame.name}: VTK {ms(t['vtk']):.1f} ms, sampar "
                    + ", ".join(f"{v} {ms(t[v]):.1f} ms" for v in VARIANTS))
        log(f"\nmedians over {args.rounds} rounds, {args.threads} threads, {results['cpu']}:")
        log(f"{'frame':12s} {'VTK':>9s} {'default':>9s} {'ratio':>6s} {'paper':>9s} "
            f"{'ratio':>6s}  PSNR VTK / default / paper")
        for frame in frames:
            t, r = times[frame.name], results["frames"][frame.name]
            r["timing_ms"] = {k: {"median": ms(v), "best": 1e3 * min(v), "n": len(v)}
                              for k, v in t.items()}
            for name in VARIANTS:
                prep, c = counters[(frame.name, name)]
                r["timing_ms"][name]["first_frames"] = [1e3 * x for x in firsts[frame.name][name]]
                r["timing_ms"][name]["prepare"] = None if prep is None else 1e3 * prep
                r[f"counters_{name}"] = c
            vt = ms(t["vtk"])
            p = r["psnr_db"]
            log(f"{frame.name:12s} {vt:7.1f}ms {ms(t['default']):7.1f}ms "
                f"{vt / ms(t['default']):5.2f}x {ms(t['paper']):7.1f}ms "
                f"{vt / ms(t['paper']):5.2f}x  {p['vtk_raw']:.2f} / {p['sampar_default']:.2f}"
                f" / {p['sampar_paper']:.2f} dB")
        log(f"\n{'frame':12s} {'variant':8s} {'frames/s':>8s} {'ns/sample':>9s} "
            f"{'computed':>8s} {'lanes':>7s}  setup / compositing / warp (ms)")
        for frame in frames:
            r = results["frames"][frame.name]
            for name in VARIANTS:
                c, t = r[f"counters_{name}"], r["timing_ms"][name]["median"]
                # Thread-nanoseconds of the frame per sample computed (the k pass run).
                per = t * 1e6 * args.threads / max(c.get("samples_computed", 0), 1)
                share = c.get("samples_computed", 0) / max(c["samples"], 1)
                ph = c.get("phases_ms", {})
                log(f"{frame.name:12s} {name:8s} {1e3 / t:8.1f} {per:9.1f} {100 * share:7.1f}% "
                    f"{c.get('lanes', '?'):>7s}  {ph.get('setup_seconds', 0):.2f} / "
                    f"{ph.get('composite_seconds', 0):.2f} / {ph.get('warp_seconds', 0):.2f}")
    (work / "results.json").write_text(json.dumps(results, indent=2))
    log(f"wrote {work / 'results.json'}")


def cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


if __name__ == "__main__":
    main()
