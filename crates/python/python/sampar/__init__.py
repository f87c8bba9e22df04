"""sampar: shear-warp volume rendering, from numpy volumes to numpy images.

    import numpy as np, sampar
    volume = sampar.Volume(np.random.rand(64, 64, 64).astype(np.float32))  # [z, y, x]
    image = sampar.render(volume, size=(256, 256))   # (256, 256, 4) float32, premultiplied RGBA

Every keyword of `render` and `Renderer` is the `sampar-cli render` flag of the same name
(`base_scale="auto"` is `--base-scale auto`, `pyramid=True` is `--pyramid on`), with the same
defaults and the same checks; the images are the CLI's bits. Conventions (coordinates, camera,
transfer function, compositing) are those of the project's `docs/conventions.md`.
"""

from ._sampar import (
    Camera,
    Renderer,
    TransferFunction,
    Volume,
    load,
    read_exr,
    render,
    scene,
    write_exr,
    write_png,
)

__all__ = [
    "Camera",
    "Renderer",
    "TransferFunction",
    "Volume",
    "load",
    "read_exr",
    "render",
    "scene",
    "write_exr",
    "write_png",
]
