//! The window of the volume a brick needs (sort-last rendering, `docs/bricks.md`): which voxels
//! beyond its own the samples it owns read, for the views to be rendered.
//!
//! A rank renders the samples of its brick ([`ShearWarpSettings::owned`]) from a window of the
//! volume ([`Prepared::windowed`](crate::data::prepare::Prepared::windowed)). Its samples read
//! the same voxels as in the whole volume when the window holds, at every level `L` the views
//! read (`D = 2^L`):
//!
//! - **the taps**: the `M` taps per axis of every footprint (`datapath/kernel.rs`): at level
//!   `L`, from the first tap of the lowest level position of the brick to the last tap of the
//!   highest, about `D M / 2` level-0 voxels on each side (and the edge rule's clamp, which is
//!   the same where the window ends with the volume);
//! - **the gradients** (shading): one more level voxel on each side, `D` level-0 voxels, for
//!   the central differences of `band::Field` (`datapath/shade.rs`);
//! - **the drift of the ray** along an in-slice axis: a sample's in-slice partial sums are
//!   taken at the ray's own position in each level slice its k pass weights
//!   (`docs/datapath.md` §4), up to `D M / 2` level-0 slices from the sample's depth, where
//!   the ray has moved by its slope times that. A ray's slope `s` and the level satisfy
//!   `D s <= max(|g|, |delta (n - 1) + g|)` (the slope of the steepest ray at slice 0, over
//!   the volume's width), so the drift is at most that slope times `M / 2` voxels whatever
//!   the level: at most `M / 2` for a parallel view, more for a near perspective eye;
//!   [`ViewReach::slope`] holds it per object axis;
//! - **the flipped levels' floors** along the principal axis: a level's slices are indexed
//!   from the far side when `k` is flipped, and its floors then fall one level voxel apart
//!   from the stored order's: one more level voxel on each side.
//!
//! In level-0 voxels, at level `L`, that is below the brick at most
//! `drift + D (M/2 + e) + (D - 1)/2` and above it at most
//! `drift + D (M/2 + 1 + e) - (D - 1)/2` (`e = 1` with shading, else 0;
//! `drift = ceil(slope M / 2) + 1` along an in-slice axis, 0 along the principal axis, which
//! adds `D` instead), rounded out to whole level voxels: [`window_for`] computes them exactly,
//! in the datapath's integer arithmetic, and takes the widest over the levels and the two roles
//! of each axis. For the default kernel (`lagrange2`, `M = 2`), views with slopes up to 1 (any
//! parallel view) and level 0 alone, that is 3 voxels below the brick and 4 above with
//! shading, 2 and 3 without (`crates/core/src/render/tests/bricks.rs` pins these).
//! Then the window is aligned to `2^Lmax` (its offset a multiple of it, its end too or the
//! volume's end), so that its own mip levels `0 ..= Lmax` are the volume's restricted to it
//! (`data::brick::aligned_levels`), and clamped to the volume.

use crate::data::brick::VoxelBox;
use crate::data::pyramid::{level_dims_of, top_level_for};
use crate::engine::shearwarp::ShearWarpSettings;
use crate::geometry::camera::Camera;
use crate::geometry::shear::{Factorization, POS_FRAC_BITS, POS_ONE};
use crate::Result;

/// What a set of views reads of a volume beyond each sample's own voxels: the inputs of
/// [`window_for`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewReach {
    /// The highest mip level a sample slice of the views reads (0 with mip off).
    pub max_level: u32,
    /// Per object axis, the largest in-slice slope (voxels per slice) of a ray through the
    /// volume, over the views in which the axis lies in the slices (0 where none): the bound
    /// of the drift (the module documentation).
    pub slope: [f64; 3],
}

/// The reach of the views of `cameras` of a volume of `dims` voxels with `spacing`, rendered
/// with `settings` (its kernel, mip and base scale); refused where a view is (an eye inside
/// the volume).
pub fn reach_of_views(
    dims: [usize; 3],
    spacing: [f64; 3],
    cameras: &[Camera],
    settings: &ShearWarpSettings,
) -> Result<ViewReach> {
    let top = if settings.mip { top_level_for(dims) } else { 0 };
    let mut reach = ViewReach {
        max_level: 0,
        slope: [0.0; 3],
    };
    for camera in cameras {
        let f = Factorization::for_view(dims, spacing, camera, settings.base_scale)?;
        // The level of a slice never falls with its depth: the last slice's is the highest.
        reach.max_level = reach
            .max_level
            .max(f.level_of_slice(f.dims[2] as i64 - 1, top));
        let delta = f.delta_q as f64 / POS_ONE as f64;
        for a in 0..2 {
            let g = f.g_q[a] as f64 / POS_ONE as f64;
            let n = (f.dims[a] - 1) as f64;
            let s = g.abs().max((delta * n + g).abs());
            let axis = f.permutation.axes[a];
            reach.slope[axis] = reach.slope[axis].max(s);
        }
    }
    Ok(reach)
}

/// The highest mip level the views of `cameras` read ([`ViewReach::max_level`]).
pub fn max_level_of_views(
    dims: [usize; 3],
    spacing: [f64; 3],
    cameras: &[Camera],
    settings: &ShearWarpSettings,
) -> Result<u32> {
    Ok(reach_of_views(dims, spacing, cameras, settings)?.max_level)
}

/// The window of a volume of `dims` voxels that brick `brick` needs to render the samples it
/// owns bit for bit as the whole volume would, for views of reach `reach` rendered with
/// `settings` (its kernel and shading): the brick grown by the ghost voxels of the module
/// documentation, aligned to `2^reach.max_level`, within the volume.
pub fn window_for(
    brick: VoxelBox,
    dims: [usize; 3],
    settings: &ShearWarpSettings,
    reach: &ViewReach,
) -> VoxelBox {
    let m = settings.kernel.taps() as i64;
    let e = i64::from(settings.shading.is_some());
    // With sub-steps between slices, the samples that start the segments to the brick's own
    // lie one slice step out of it: along the rays, at most `slope` voxels in a slice and one
    // slice across (`ShearWarpSettings::owned`). Those samples' taps are the ghost's too.
    let brick = if settings.preintegrate > 1 {
        let step = reach.slope.map(|s| s.ceil().max(1.0) as usize + 1);
        VoxelBox::new(
            [0, 1, 2].map(|a| brick.lo[a].saturating_sub(step[a])),
            [0, 1, 2].map(|a| (brick.hi[a] + step[a]).min(dims[a])),
        )
    } else {
        brick
    };
    let mut need = brick;
    for a in 0..3 {
        let n = dims[a] as i64;
        let (lo, hi) = (brick.lo[a] as i64, brick.hi[a] as i64);
        // As an in-slice axis: the drift, no flip. As the principal axis: a level voxel of
        // the flipped floors, no drift.
        let drift = (reach.slope[a] * m as f64 * 0.5).ceil() as i64 + 1;
        let mut want = (lo, hi);
        for (shift, flip) in [(drift, 0), (0, 1)] {
            for level in 0..=reach.max_level {
                let d = 1i64 << level;
                let n_level = level_dims_of(dims, level)[a] as i64;
                // The level position of a level-0 position, clamped to the level's box of voxel
                // centres (`LevelGeometry::scale_up`), and its first tap (`WeightTable::footprint`).
                let scale_up = |x: i64| {
                    ((x - ((d - 1) << (POS_FRAC_BITS - 1))) >> level)
                        .clamp(0, (n_level - 1) << POS_FRAC_BITS)
                };
                let first_tap = |p: i64| ((p - (m << (POS_FRAC_BITS - 1))) >> POS_FRAC_BITS) + 1;
                let low = scale_up((lo - shift) << POS_FRAC_BITS);
                let high = scale_up(((hi + shift) << POS_FRAC_BITS) - 1);
                let a_level = (first_tap(low) - flip - e).clamp(0, n_level - 1);
                let b_level = (first_tap(high) + m - 1 + flip + e).clamp(0, n_level - 1);
                want.0 = want.0.min(d * a_level);
                want.1 = want.1.max((d * (b_level + 1)).min(n));
            }
        }
        need.lo[a] = want.0 as usize;
        need.hi[a] = want.1 as usize;
    }
    need.grown_aligned([0; 3], [0; 3], reach.max_level, dims)
}
