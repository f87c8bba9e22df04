#!/usr/bin/env python3
"""A turntable as PNGs: one volume prepared once, rendered from N angles about its up axis.

    pip install ./crates/python
    python3 examples/turntable.py                      # the built-in Shepp-Logan head, shaded
    python3 examples/turntable.py ct.nii.gz --frames 72 --size 512 --out turntable

It prints what the prepared renderer saves: the first frame (which builds what the view needs)
and the rest, against a fresh `sampar.render` of the same camera.
"""

import argparse
import time
from pathlib import Path

import sampar


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("volume", nargs="?", help="a raw, NRRD, NIfTI or DICOM volume")
    parser.add_argument("--frames", type=int, default=36)
    parser.add_argument("--size", type=int, default=384)
    parser.add_argument("--out", default="turntable")
    parser.add_argument("--tf", help="a transfer function preset or JSON file")
    args = parser.parse_args()

    volume = sampar.load(args.volume) if args.volume else sampar.scene("head", 128)
    tf = sampar.TransferFunction.load(args.tf) if args.tf else None
    size = (args.size, args.size)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    renderer = sampar.Renderer(volume, tf)
    prepared = time.perf_counter() - start
    camera = sampar.Camera.framing(volume, size=size)
    times = []
    for n in range(args.frames):
        start = time.perf_counter()
        image = renderer.render(camera.orbited(360.0 * n / args.frames), size=size)
        times.append(time.perf_counter() - start)
        sampar.write_png(out / f"frame_{n:03d}.png", image)
    start = time.perf_counter()
    sampar.render(volume, camera, tf, size=size)
    fresh = time.perf_counter() - start

    rest = sorted(times[1:]) or times
    print(f"{volume}: {args.frames} frames of {args.size}x{args.size} in {out}/")
    print(f"  Renderer: {prepared * 1e3:.0f} ms to start, first frame {times[0] * 1e3:.0f} ms, "
          f"then {rest[len(rest) // 2] * 1e3:.0f} ms a frame (median)")
    print(f"  a fresh sampar.render of one frame: {fresh * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
