//! The memory a render will take, by part, from the volume's shape, the settings and the
//! cameras alone: made and checked before anything is allocated for it
//! ([`crate::memory::Estimate`], `docs/reliability.md`).
//!
//! Each part is an upper bound of what the engine allocates for it: the mip levels of the
//! averaging rule (`pyramid.rs`), the slice-ordered copies of `prepare.rs` for the principal
//! axes the cameras need (none for z, the storage order), the ray caster's `f32` fields
//! (`raycast::field_bytes`), the emulator's skewed memory, the occupancy bits one transfer
//! function can use on those axes, the base plane of the largest view and the image with its
//! encodings.
//!
//! Shading's stored gradient fields (`prepare.rs`, `Prepared::gradient_level`) are not counted:
//! they are being replaced by gradients computed from the value rows, which need no memory per
//! voxel. Until that change lands, `Renderer::check_memory` still counts them per view.

use crate::data::volume::VoxelType;
use crate::datapath::arith::Arith;
use crate::geometry::camera::Camera;
use crate::memory::{Estimate, RUNTIME_BYTES};
use crate::render::{Engine, RenderSettings};

/// The size of a volume, all an estimate needs of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shape {
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// The spacing.
    pub spacing: [f64; 3],
    /// The voxel type.
    pub voxel_type: VoxelType,
}

impl Shape {
    /// The shape of `volume`.
    pub fn of(volume: &crate::Volume) -> Shape {
        Shape {
            dims: volume.dims(),
            spacing: volume.spacing(),
            voxel_type: volume.voxel_type(),
        }
    }

    fn voxels(&self) -> u64 {
        self.dims
            .iter()
            .map(|&n| n as u64)
            .fold(1, u64::saturating_mul)
    }

    /// `ceil(n / 2^level)` per axis (the pyramid's rule).
    fn level_dims(&self, level: u32) -> [u64; 3] {
        self.dims
            .map(|n| (n as u64).div_ceil(1u64 << level.min(63)))
    }

    /// The coarsest level: every axis 1 voxel.
    fn top_level(&self) -> u32 {
        let n = self.dims.into_iter().max().unwrap_or(1).max(1);
        n.next_power_of_two().trailing_zeros()
    }

    /// Voxels of levels `from ..= to`.
    fn level_voxels(&self, from: u32, to: u32) -> u64 {
        (from..=to)
            .map(|l| self.level_dims(l).into_iter().fold(1, u64::saturating_mul))
            .fold(0, u64::saturating_add)
    }
}

/// Bytes per pixel of the image and its encodings while a frame is written: the `f32` RGBA
/// image (16), the OpenEXR file built in memory with its scanline blocks (at most 24) and the
/// PNG's sRGB bytes and file (8).
pub const IMAGE_BYTES_PER_PIXEL: u64 = 48;

/// Bytes per base-plane pixel of shear-warp (RGBA `f32` and its transmittance and
/// per-band working rows) and of the emulator (its per-pixel state, the partial sums of the
/// slices in flight and its counters): the emulator's peak was measured at about 700 bytes
/// per base-plane pixel (`tests/reliability.rs`, the peak against the estimate).
const BASE_BYTES_SHEARWARP: u64 = 32;
const BASE_BYTES_EMULATOR: u64 = 1024;

/// What rendering `shape` with `settings` from every camera of `cameras` takes, the loading
/// of the volume not included ([`Estimate::loading_bytes`] is the reader's to say).
pub fn render_estimate(
    shape: &Shape,
    settings: &RenderSettings,
    cameras: &mut dyn Iterator<Item = Camera>,
) -> Estimate {
    let size = shape.voxel_type.size() as u64;
    let top = shape.top_level();
    let mip = match settings.engine {
        Engine::Raycast => settings.raycast.mip,
        _ => settings.shearwarp.mip,
    };
    let highest = if mip { top } else { 0 };
    let mut e = Estimate {
        runtime_bytes: RUNTIME_BYTES,
        volume_bytes: shape.voxels().saturating_mul(size),
        pyramid_bytes: if highest > 0 {
            shape.level_voxels(1, highest).saturating_mul(size)
        } else {
            0
        },
        ..Default::default()
    };
    // The views: the principal axes they need, the largest base plane and image.
    let mut axes = [false; 3];
    let (mut base, mut pixels) = (0u64, 0u64);
    for camera in cameras {
        pixels = pixels.max(camera.width() as u64 * camera.height() as u64);
        if settings.engine == Engine::Raycast {
            continue;
        }
        if let Ok(f) = crate::geometry::shear::Factorization::for_view(
            shape.dims,
            shape.spacing,
            &camera,
            settings.shearwarp.base_scale,
        ) {
            axes[f.permutation.axes[2]] = true;
            base = base.max(f.base_size[0] as u64 * f.base_size[1] as u64);
        }
    }
    e.image_bytes = pixels.saturating_mul(IMAGE_BYTES_PER_PIXEL);
    let levels = shape.level_voxels(0, highest);
    match settings.engine {
        Engine::Raycast => {
            e.raycast_field_bytes = levels.saturating_mul(4);
        }
        Engine::ShearWarp => {
            e.base_plane_bytes = base.saturating_mul(BASE_BYTES_SHEARWARP);
            // Copies for x and y; z is the storage order, borrowed.
            let copies = axes[..2].iter().filter(|&&a| a).count() as u64;
            e.slice_copy_bytes = levels.saturating_mul(size).saturating_mul(copies);
            if settings.shearwarp.skip {
                e.occupancy_bytes = occupancy_bytes(shape, highest, &axes);
            }
        }
        Engine::Emulator => {
            e.base_plane_bytes = base.saturating_mul(BASE_BYTES_EMULATOR);
            let word = if settings.shearwarp.arith == Arith::F32 {
                4
            } else {
                8
            };
            // Every level in the datapath's values, rows padded to N_p.
            let padded: u64 = (0..=highest)
                .map(|l| {
                    let [nx, ny, nz] = shape.level_dims(l);
                    (nx + settings.pipelines as u64)
                        .saturating_mul(ny)
                        .saturating_mul(nz)
                })
                .fold(0, u64::saturating_add);
            e.emulator_bytes = padded.saturating_mul(word);
        }
    }
    e
}

/// The occupancy bits one transfer function can use on `axes`: every level up to `highest`
/// and every core (`prepare::MAX_CORES`), rows rounded up to whole words and a summary word
/// a row, as `prepare::Occupancy` stores them.
fn occupancy_bytes(shape: &Shape, highest: u32, axes: &[bool; 3]) -> u64 {
    let cores = crate::data::prepare::MAX_CORES as u64;
    (0..=highest)
        .flat_map(|l| {
            let d = shape.level_dims(l);
            (0..3).filter(|&a| axes[a]).map(move |a| {
                let [ni, nj, nk] = [d[(a + 1) % 3], d[(a + 2) % 3], d[a]];
                ((ni.div_ceil(64) + 1) * 8)
                    .saturating_mul(nj)
                    .saturating_mul(nk)
            })
        })
        .fold(0, u64::saturating_add)
        .saturating_mul(cores)
}
