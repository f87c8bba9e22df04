//! The shear-warp engine (§3, §4.1-4.5) in object order: the datapath of `datapath/sample.rs`,
//! computed for whole base-plane rows at a time. The emulator (`emulator`) and the ray-order
//! oracle ([`oracle`]) compute the same numbers; the three base-plane images agree bit for bit.
//!
//! Within one level slice the shear (and in perspective the scale `M_k`) is affine in the
//! base-plane pixel, so a ray's column taps and phases depend on `u` alone and its row taps on
//! `v` alone (`docs/datapath.md` §4). The engine therefore:
//!
//! 1. **per frame**, for every level slice that a sample slice reads, tabulates the first tap,
//!    the weights and the voxel column its footprint starts in of every base column, and the first tap and weights of
//!    every base row; and for every sample slice, its level, its k taps and weights, and the
//!    base rows and columns whose rays lie on the box of voxel centres there;
//! 2. splits the base plane into bands of [`BAND_ROWS`] rows, one rayon task each; a band walks
//!    all sample slices front to back, so there is no synchronisation per slice;
//! 3. keeps, per band, a ring of the `M` level slices the current sample slice reads (the
//!    software twin of the k-delay): each holds the level slice's rows converted from the
//!    voxels' stored type as they are first read, and the in-slice partial sums `b` of the
//!    band's rays, computed per chunk of `CHUNK` columns when a sample first needs them and
//!    kept for every later sample slice that reads them. At base scales above 1, lanes that
//!    split the sums ([`Lanes::SPLIT_PASSES`], AVX2) also keep each converted row's i pass, so
//!    that the base rows reading one voxel row (about `2 S` of them with `S` rays per voxel)
//!    share it and each adds only its j pass: the same sums in the same order;
//! 4. per sample slice and row, composites chunk by chunk: the k pass over the ring's `b`,
//!    classification by table, compositing. With `--skip on` it passes over chunks whose
//!    pixels are all opaque (early ray termination) or whose samples the empty-space occupancy
//!    proves transparent; neither changes a bit, because a skipped sample is one whose composite
//!    would not have changed its pixel.
//!
//! The inner loops (partial sums of a chunk, compositing of a chunk) come from [`crate::engine::shearwarp::lanes`]:
//! a portable scalar form for every arithmetic, and AVX-512 for `f32`, chosen at run time.

use rayon::prelude::*;
use serde::Serialize;
use std::time::{Duration, Instant};

use crate::datapath::arith::{with_arith, Arith, Arithmetic, FixedArith, FloatArith, WeightRow};
use crate::datapath::classify::{Classifier, ProjectionMode};
use crate::datapath::kernel::{Kernel, MAX_TAPS};
use crate::datapath::sample::{LevelGeometry, WeightTable};
use crate::datapath::shade::Shading;
use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::Camera;
use lanes::Lanes;

mod band;
pub mod bricks;
pub mod lanes;
pub(crate) mod layout;
#[cfg(test)]
pub(crate) mod oracle;
use crate::data::brick::VoxelBox;
use crate::data::prepare::{Occupancy, Prepared, SliceLevel, MAX_CORES};
use crate::geometry::shear::{BaseScale, Crop, Factorization, POS_FRAC_BITS};
use crate::geometry::warp::{BaseImage, Warp};
use crate::output::Image;
use crate::Result;
use band::{composite_band, BandCounts};
use layout::{CHUNK, ROW_PAD};

pub use bricks::{max_level_of_views, reach_of_views, window_for, ViewReach};

/// Base rows per band (one rayon task).
pub const BAND_ROWS: usize = 16;

/// Settings of the shear-warp engine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShearWarpSettings {
    /// The separable convolution kernel (`--kernel`).
    pub kernel: Kernel,
    /// Sample deep slices from coarser mip levels (Eq. 2, 6).
    pub mip: bool,
    /// The datapath's arithmetic (`f32` or fixed point).
    pub arith: Arith,
    /// Classify by the transfer function itself (`f64`, `powf`) instead of the table: the
    /// reference that measures the table's error, on the scalar path only.
    pub exact_classification: bool,
    /// Empty-space skipping and the skipping of opaque pixels (`--skip`); the image is the same.
    pub skip: bool,
    /// The inner loops (`--simd`): the fastest vector lanes of this CPU by default; the image
    /// is the same bits with every choice.
    pub lanes: lanes::LaneChoice,
    /// Base-plane rays per voxel (`--base-scale`): `auto` matches the base plane to the image.
    pub base_scale: BaseScale,
    /// Sub-steps per slice step, the value linear between slices (`--preintegrate`,
    /// `classify::SubSteps`): 1 samples the slices alone.
    pub preintegrate: u32,
    /// Compositing, or a maximum, minimum or mean intensity projection (`--mode`).
    pub mode: ProjectionMode,
    /// Render only what lies in this world box (`--crop`).
    pub crop: Option<Crop>,
    /// Gradient shading (`--shade`, `shade.rs`); `None` composites the classified colour.
    pub shading: Option<Shading>,
    /// Composite only the samples this brick of the volume owns (sort-last rendering,
    /// `docs/bricks.md`; `Factorization::owned`): the same factorization and base plane as
    /// the whole volume's, transparent where the brick has no sample. Unlike `crop`, the box's
    /// faces cut no segment between slices (`--preintegrate`): where a brick's sample starts a
    /// segment to its next slice's sample, it is computed but not composited, so that the
    /// bricks, composited front to back, give the whole image. `None` renders every sample.
    pub owned: Option<VoxelBox>,
}

impl ShearWarpSettings {
    /// True when samples may be skipped: `skip` on, and compositing (the projection modes need
    /// every sample: a skipped sample could hold the maximum).
    pub fn skips(&self) -> bool {
        self.skip && self.mode == ProjectionMode::Composite
    }

    /// The classification table of a render of data in `value_range` with these settings: the
    /// transfer function tabulated over that range widened by the kernel's overshoot. The
    /// engine, the emulator and the oracle all take their table from here.
    pub(crate) fn classifier(&self, tf: &TransferFunction, value_range: (f64, f64)) -> Classifier {
        let c = Classifier::new(tf, value_range, self.kernel.overshoot());
        if self.exact_classification {
            c.into_exact()
        } else {
            c
        }
    }
}

impl Default for ShearWarpSettings {
    fn default() -> Self {
        ShearWarpSettings {
            kernel: Kernel::Lagrange2,
            mip: true,
            arith: Arith::F32,
            exact_classification: false,
            skip: true,
            lanes: lanes::LaneChoice::Auto,
            base_scale: BaseScale::Auto,
            preintegrate: crate::datapath::classify::DEFAULT_PREINTEGRATE,
            mode: ProjectionMode::Composite,
            crop: None,
            shading: None,
            owned: None,
        }
    }
}

/// What a shear-warp render counted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShearWarpCounts {
    /// Samples of the datapath: on the box of voxel centres, in a column the warp reads, before
    /// the pixel turned opaque. The same with skipping on or off, and the emulator's count.
    pub samples: u64,
    /// Samples computed (k pass run): `samples` less what skipping saved, or with `--skip off`
    /// every sample on the box in a column the warp reads, opaque pixels included.
    pub samples_computed: u64,
    /// Samples of the datapath that the empty-space occupancy proved transparent: not computed.
    pub skipped_empty: u64,
    /// Samples on the box behind pixels already opaque: not computed (`--skip on`).
    pub skipped_opaque: u64,
    /// In-slice partial sums (i and j passes) computed: each reused by the k passes of the
    /// sample slices that read it.
    pub slice_partials: u64,
    pub voxel_reads: u64,
    pub base_size: [usize; 2],
    /// Base-plane rays per voxel (`--base-scale`, resolved).
    pub base_scale: u32,
    pub base_rows_composited: u64,
    pub principal_axis: usize,
    pub levels_used: Vec<u32>,
    pub levels_built: Vec<u32>,
    pub pyramid_overhead_bytes: u64,
    /// The inner loops that ran: `avx512` or `scalar`.
    pub lanes: &'static str,
}

/// The per-frame tables of one level slice (Step 1 of the module).
struct SliceTables<W> {
    /// The stored slice (`s`, or `n_k - 1 - s` when `k` is flipped).
    kk: usize,
    /// Per span column: the index of its first tap in a converted row (`ROW_PAD` included).
    idx: Vec<i32>,
    /// Per tap `l` and span column `c`: `w[l * span + c]`.
    w: Vec<W>,
    /// Per chunk: the least and greatest of its columns' `idx`.
    chunk_idx: Vec<(i32, i32)>,
    /// Per chunk: the first and last voxel column its columns' footprints start in (clamped
    /// to the level, as the taps are).
    chunk_cols: Vec<(u32, u32)>,
    /// Per voxel column `i`: the first chunk whose last start column is at least `i`, and one
    /// past the last chunk whose first start column is at most `i` (both monotone): the
    /// chunks whose footprints may start in columns `i ..= i'` are
    /// `chunk_reaching[i] .. chunk_past[i']`.
    chunk_reaching: Vec<u32>,
    chunk_past: Vec<u32>,
    /// Per base row: the first tap row (unclamped) and the weight row.
    rows: Vec<(i64, u32)>,
    /// Whether the footprints fall as the base column rises: a coarse level slice centred
    /// behind a near eye (it sits in front of the base plane when `D` does not divide `n_k`
    /// and `k` is flipped), where the rays have crossed. The chunk sweeps then do not apply.
    mirrored: bool,
}

/// One sample slice's part of the frame.
struct SampleSlice<W> {
    level: u32,
    /// The level slices of the k pass (clamped) whose weight is not zero, `kn` of them, and
    /// their weights in the same order (`kw`). A zero weight's product is an exact zero and the
    /// sum it would join is never `-0` (it starts from `+0`), so leaving it out changes no bit.
    taps: [usize; MAX_TAPS],
    kn: usize,
    kw: WeightRow<W>,
    /// Span columns and base rows whose rays lie on the box of voxel centres.
    cols: Option<(usize, usize)>,
    rows: Option<(usize, usize)>,
    /// Of a brick (`ShearWarpSettings::owned`): the span columns and base rows, around
    /// `cols` and `rows`, of the pixels whose samples here are computed but not composited,
    /// because they start the segments to the brick's samples in the next slice.
    feed: Option<((usize, usize), (usize, usize))>,
}

/// The smallest interval holding both.
fn hull(a: Option<(usize, usize)>, b: Option<(usize, usize)>) -> Option<(usize, usize)> {
    match (a, b) {
        (Some(x), Some(y)) => Some((x.0.min(y.0), x.1.max(y.1))),
        (x, None) | (None, x) => x,
    }
}

/// `a` within `b`.
fn within(a: Option<(usize, usize)>, b: Option<(usize, usize)>) -> Option<(usize, usize)> {
    let (a, b) = (a?, b?);
    let (lo, hi) = (a.0.max(b.0), a.1.min(b.1));
    (lo <= hi).then_some((lo, hi))
}

/// Everything one frame's bands share.
struct Frame<'a, 'p, W> {
    f: &'a Factorization,
    needed: &'a [Option<(usize, usize)>],
    /// The base column of span column 0, and the span (a multiple of `CHUNK`).
    col_lo: usize,
    span: usize,
    taps: usize,
    levels: Vec<Option<&'p SliceLevel<'p>>>,
    /// With shading: the slice-order axis of each gradient component (object axes x, y, z),
    /// and per level the divisors of its differences along each (`band::Field`).
    gradient_axes: [usize; 3],
    gradient_steps: Vec<[(f32, f32); 3]>,
    /// With shading: the coefficients and the flat threshold.
    shade: Option<(Shading, f32)>,
    /// Per level, one occupancy per transparent core ([`occupancy_for`]; none without
    /// skipping).
    occupancy: Vec<Vec<std::sync::Arc<Occupancy>>>,
    /// The most cores of a level's occupancy (every level with occupancy has as many).
    cores: usize,
    /// `tables[level][s]`.
    tables: Vec<Vec<Option<SliceTables<W>>>>,
    slices: Vec<SampleSlice<W>>,
    /// Per span column and per base row: the sample slices at which its rays lie on the box
    /// of voxel centres along that axis (positions are affine in `k`, so an interval; empty
    /// when the first exceeds the last).
    col_k: Vec<(i64, i64)>,
    row_k: Vec<(i64, i64)>,
    /// Per span column and per base row: the squares of the step length's in-slice parts
    /// (`Factorization::step_square`).
    col_sq: Vec<f64>,
    row_sq: Vec<f64>,
}

/// Renders with the shear-warp engine: factor, composite the base plane, warp.
pub fn render(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, ShearWarpCounts, FramePhases)> {
    let start = Instant::now();
    let (base, counts, mut phases, warp) =
        render_base_plane(prepared, classifier, camera, settings, progress)?;
    let warped = Instant::now();
    let image = warp.warp_with(&base, settings.lanes != lanes::LaneChoice::Scalar);
    phases.warp_seconds = warped.elapsed().as_secs_f64();
    // Whatever lay between the phases (handing the base plane over) counts as setup.
    let timed = phases.setup_seconds + phases.composite_seconds + phases.warp_seconds;
    phases.setup_seconds += (start.elapsed().as_secs_f64() - timed).max(0.0);
    Ok((image, counts, phases))
}

/// The first two steps of [`render`]: the view factored and its base plane composited, not yet
/// warped; with the warp that would finish it. A sort-last renderer composites the base planes
/// of the bricks of one volume (`ShearWarpSettings::owned`) front to back, then warps once.
pub fn render_base_plane(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(BaseImage, ShearWarpCounts, FramePhases, Warp)> {
    let start = Instant::now();
    let f = factorization(prepared, camera, settings)?;
    check_levels(prepared, &f, settings)?;
    let warp = Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let geometry = start.elapsed();
    let (base, counts, setup) =
        composite_base_plane(prepared, classifier, &f, settings, &needed, progress);
    let phases = FramePhases {
        setup_seconds: (geometry + setup).as_secs_f64(),
        composite_seconds: (start.elapsed() - geometry - setup).as_secs_f64(),
        warp_seconds: 0.0,
    };
    Ok((base, counts, phases, warp))
}

/// Where a shear-warp frame's time went, measured with the wall clock on the calling thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FramePhases {
    /// The factorization, the warp's setup, and the per-frame tables (sample slices, level
    /// slices' taps and weights, occupancy looked up or made): everything before the bands.
    /// The `Renderer` adds what lies outside the engine (handing the frame to its thread pool
    /// and back), so that the three phases add up to `render_seconds`.
    pub setup_seconds: f64,
    /// The bands: interpolation, classification, shading and compositing of the base plane.
    pub composite_seconds: f64,
    /// The 2D warp of the base plane into the image.
    pub warp_seconds: f64,
}

/// The base-plane image of a view in the settings' arithmetic and inner loops.
pub fn composite_base_plane(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    f: &Factorization,
    settings: &ShearWarpSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> (BaseImage, ShearWarpCounts, Duration) {
    match settings.arith {
        Arith::F32 => {
            let a = FloatArith;
            let choice = if classifier.is_exact() {
                lanes::LaneChoice::Scalar
            } else {
                settings.lanes.resolve()
            };
            macro_rules! run {
                ($lanes:expr) => {
                    composite(
                        &a, &$lanes, prepared, classifier, f, settings, needed, progress,
                    )
                };
            }
            match choice {
                #[cfg(target_arch = "x86_64")]
                lanes::LaneChoice::Avx512 if lanes::avx512().is_some() => {
                    run!(lanes::avx512().expect("AVX-512"))
                }
                #[cfg(target_arch = "x86_64")]
                lanes::LaneChoice::Avx2 if lanes::avx2().is_some() => {
                    run!(lanes::avx2().expect("AVX2"))
                }
                lanes::LaneChoice::Scalar => run!(lanes::Scalar),
                // Portable, or lanes this CPU lacks (refused before rendering: see
                // `LaneChoice::check`).
                _ => run!(lanes::portable()),
            }
        }
        Arith::Fixed(format) => composite(
            &FixedArith::new(format),
            &lanes::Scalar,
            prepared,
            classifier,
            f,
            settings,
            needed,
            progress,
        ),
    }
}

/// The transparent cores of `classifier` for a kernel that overshoots by `overshoot`, with the
/// arithmetic's rounding `slack`, over data in `range` (`prepare.rs`): value intervals such that
/// a sample whose taps all lie in one reads a zero-opacity entry.
pub fn transparent_cores(
    classifier: &Classifier,
    overshoot: f64,
    slack: f64,
    range: (f64, f64),
) -> Vec<(f64, f64)> {
    let (vmin, vmax) = range;
    let f = overshoot;
    classifier
        .transparent_intervals()
        .into_iter()
        .filter_map(|(z0, z1)| {
            let (z0, z1) = (z0 + slack, z1 - slack);
            let core = match (z0.is_finite(), z1.is_finite()) {
                (false, false) => (f64::NEG_INFINITY, f64::INFINITY),
                // Taps never lie beyond the data: the far end of the tap hull is bounded by it.
                (false, true) => (f64::NEG_INFINITY, (z1 + f * vmin) / (1.0 + f)),
                (true, false) => ((z0 + f * vmax) / (1.0 + f), f64::INFINITY),
                (true, true) => {
                    let d = f * (z1 - z0) / (1.0 + 2.0 * f);
                    (z0 + d, z1 - d)
                }
            };
            (core.0 <= core.1).then_some(core)
        })
        .collect()
}

/// How far a computed sample may lie from the convex combination of its taps through rounding,
/// for data of largest magnitude `max_abs` (`docs/datapath.md` §6).
fn rounding_slack<A: Arithmetic>(arith: &A, taps: usize, max_abs: f64) -> f64 {
    max_abs.max(1.0) * (1.0 / 4096.0) + arith.rounding_bound(taps)
}

/// The empty-space occupancy of level `level` for principal axis `axis` in the arithmetic and
/// weights of a render, one per transparent core (`docs/datapath.md` §6): first the core that
/// holds the data's minimum (the background of most volumes), then the others in value order,
/// at most [`MAX_CORES`]. Empty when nothing can be skipped (no core, or this datapath might
/// saturate).
fn occupancy_for<A: Arithmetic>(
    arith: &A,
    table: &WeightTable<A::W>,
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    axis: usize,
    level: u32,
) -> Vec<std::sync::Arc<Occupancy>> {
    let range = prepared.value_range();
    let max_abs = range.0.abs().max(range.1.abs());
    let overshoot = table_overshoot(arith, table);
    let reach = max_abs * (1.0 + 2.0 * overshoot);
    let slack = rounding_slack(arith, table.taps(), reach);
    if !arith.holds(reach + slack) {
        return Vec::new();
    }
    // Only cores that overlap the data's value range can spare work.
    let mut cores: Vec<(f64, f64)> = transparent_cores(classifier, overshoot, slack, range)
        .into_iter()
        .filter(|&(lo, hi)| lo <= range.1 && range.0 <= hi)
        .collect();
    if let Some(at) = cores
        .iter()
        .position(|&(lo, hi)| lo <= range.0 && range.0 <= hi)
    {
        let background = cores.remove(at);
        cores.insert(0, background);
    }
    cores.truncate(MAX_CORES);
    cores
        .into_iter()
        .map(|core| prepared.occupancy(axis, level, table.taps(), core))
        .collect()
}

/// Factors the view of `camera` and builds the mip levels its slices read: the factorization
/// and the levels used, in slice order.
pub fn levels_of_view(
    pyramid: &crate::data::pyramid::Pyramid,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> Result<(Factorization, Vec<u32>)> {
    let volume = pyramid.base();
    let f = Factorization::for_view(volume.dims(), volume.spacing(), camera, settings.base_scale)?
        .cropped(settings.crop)?
        .owned(settings.owned)?;
    let used = slice_levels(&f, if settings.mip { pyramid.top_level() } else { 0 });
    for &l in &used {
        pyramid.level(l);
    }
    Ok((f, used))
}

/// The levels the sample slices of `f` read with levels capped at `top`, ascending, each once
/// (the level of a slice does not fall with its depth).
fn slice_levels(f: &Factorization, top: u32) -> Vec<u32> {
    let mut used: Vec<u32> = (0..f.dims[2] as i64)
        .map(|k| f.level_of_slice(k, top))
        .collect();
    used.dedup();
    used
}

/// The factorization of a render of `prepared` from `camera`: the whole volume's view (for a
/// window too: the same shear, base plane and warp as the whole volume's), with the crop and
/// the owned box of the settings. Refuses a window without an owned box in it, and an owned
/// box with settings whose bricks would not composite into the whole image (`docs/bricks.md`).
pub fn factorization(
    prepared: &Prepared<'_>,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> Result<Factorization> {
    if let Some(w) = prepared.window() {
        let hi = [0, 1, 2].map(|a| w.offset[a] + prepared.pyramid().base().dims()[a]);
        let window = VoxelBox::new(w.offset, hi);
        if !settings.owned.is_some_and(|b| window.contains(&b)) {
            return Err(crate::Error::InvalidSetting(format!(
                "a window of the volume ({:?} .. {hi:?}) renders only a brick inside it: set \
                 ShearWarpSettings::owned to the brick the window was cut for (got {:?})",
                w.offset, settings.owned
            )));
        }
    }
    if settings.owned.is_some() && settings.mode != ProjectionMode::Composite {
        return Err(crate::Error::InvalidSetting(
            "an owned brick (sort-last rendering) composites with over; the projection \
             modes (--mode mip, minip, average) do not: use --mode composite"
                .into(),
        ));
    }
    Factorization::for_view(
        prepared.dims(),
        prepared.spacing(),
        camera,
        settings.base_scale,
    )?
    .cropped(settings.crop)?
    .owned(settings.owned)
}

/// Refuses a view of `f` that reads a mip level `prepared` does not hold (a window holds the
/// levels it is aligned for: `window_for`).
fn check_levels(
    prepared: &Prepared<'_>,
    f: &Factorization,
    settings: &ShearWarpSettings,
) -> Result<()> {
    let top = if settings.mip {
        prepared.top_level()
    } else {
        0
    };
    let highest = slice_levels(f, top).last().copied().unwrap_or(0);
    if highest > prepared.levels() {
        return Err(crate::Error::InvalidSetting(format!(
            "this view reads mip level {highest}, but the window was aligned for levels up to \
             {}: cut the window with window_for for the views' highest level (max_level_of_views)",
            prepared.levels()
        )));
    }
    Ok(())
}

/// Builds what a view needs that no camera changes: its mip levels, each in slice order for its
/// principal axis, and with skipping on their empty-space occupancy (kept in `prepared`).
pub fn prepare_view(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> Result<()> {
    let f = factorization(prepared, camera, settings)?;
    check_levels(prepared, &f, settings)?;
    let used = slice_levels(
        &f,
        if settings.mip {
            prepared.top_level()
        } else {
            0
        },
    );
    let axis = f.permutation.axes[2];
    for &l in &used {
        prepared.slice_level(axis, l);
        if settings.skips() {
            with_arith!(settings.arith, |arith| {
                let table = WeightTable::new(settings.kernel, arith);
                occupancy_for(arith, &table, prepared, classifier, axis, l);
            })
        }
    }
    Ok(())
}

/// Steps 1-4 of the module in arithmetic `A` with inner loops `L`.
#[allow(clippy::too_many_arguments)]
fn composite<A: Arithmetic, L: Lanes<A>>(
    arith: &A,
    lanes: &L,
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    f: &Factorization,
    settings: &ShearWarpSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> (BaseImage, ShearWarpCounts, Duration) {
    let start = Instant::now();
    let pyramid = prepared.pyramid();
    let [bw, bh] = f.base_size;
    let table = WeightTable::new(settings.kernel, arith);
    // The whole volume's levels (for a window too: its factorization is the whole volume's).
    let top = if settings.mip {
        prepared.top_level()
    } else {
        0
    };
    let nk = f.dims[2] as i64;
    let axis = f.permutation.axes[2];
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    let geometries: Vec<LevelGeometry> = (0..=top)
        .map(|l| LevelGeometry::new(f, l, f.permutation.permute(prepared.level_dims(l))))
        .collect();
    // The span of base columns any row needs, padded to whole chunks.
    let (col_lo, col_hi) = needed
        .iter()
        .flatten()
        .fold((usize::MAX, 0), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
    let mut counts = ShearWarpCounts {
        base_size: f.base_size,
        base_scale: f.base_scale as u32,
        principal_axis: axis,
        levels_used: levels_used.clone(),
        lanes: L::NAME,
        ..Default::default()
    };
    let mut base = BaseImage::new(bw, bh);
    if col_lo > col_hi {
        counts.levels_built = pyramid.levels_built();
        counts.pyramid_overhead_bytes = pyramid.overhead_bytes();
        return (base, counts, start.elapsed());
    }
    let span = (col_hi - col_lo + 1).div_ceil(CHUNK) * CHUNK;
    let m = table.taps();

    // Step 1a: the sample slices: level, k taps, and where their rays are inside. A brick's
    // segments reach back to samples its owned box leaves out (`Factorization::segments`).
    let segments = f.segments_reach_out().then(|| f.segments_factorization());
    let slices: Vec<SampleSlice<A::W>> = (0..nk)
        .map(|k| {
            let level = levels[k as usize];
            let g = &geometries[level as usize];
            let (fk, wk) = table.footprint_index(g.scale_up(k << POS_FRAC_BITS, 2));
            let nkl = g.dims[2] as i64;
            let mut taps = [0usize; MAX_TAPS];
            let mut kw = WeightRow {
                w: [A::W::default(); MAX_TAPS],
                len: 0,
            };
            for n in 0..m {
                let w = table.rows()[wk].w[n];
                if !arith.is_zero_weight(w) {
                    taps[kw.len] = (fk + n as i64).clamp(0, nkl - 1) as usize;
                    kw.w[kw.len] = w;
                    kw.len += 1;
                }
            }
            let cols_of = |g: &Factorization, k: i64| {
                inside_range(g, 0, k, g.base_origin[0], bw).and_then(|(a, b)| {
                    let (a, b) = (a.max(col_lo), b.min(col_lo + span - 1));
                    (a <= b).then(|| (a - col_lo, b - col_lo))
                })
            };
            let rows_of = |g: &Factorization, k: i64| inside_range(g, 1, k, g.base_origin[1], bh);
            let (cols, rows) = (cols_of(f, k), rows_of(f, k));
            // A brick's pixels whose next sample it composites: their samples here start
            // those segments (within the hull of this slice's and the next one's rectangles).
            let feed = segments.as_ref().and_then(|seg| {
                let c = within(hull(cols, cols_of(f, k + 1)), cols_of(seg, k))?;
                let r = within(hull(rows, rows_of(f, k + 1)), rows_of(seg, k))?;
                Some((c, r))
            });
            SampleSlice {
                level,
                taps,
                kn: kw.len,
                kw,
                cols,
                rows,
                feed,
            }
        })
        .collect();

    // Step 1b: the levels in slice order, their occupancy, and the tables of every level slice
    // read by a sample slice with something inside.
    let data_levels: Vec<Option<&SliceLevel<'_>>> = (0..=top)
        .map(|l| {
            levels_used
                .contains(&l)
                .then(|| prepared.slice_level(axis, l))
        })
        .collect();
    let occupancy: Vec<Vec<std::sync::Arc<Occupancy>>> = (0..=top)
        .map(|l| {
            if settings.skips() && levels_used.contains(&l) {
                occupancy_for(arith, &table, prepared, classifier, axis, l)
            } else {
                Vec::new()
            }
        })
        .collect();
    let mut wanted: Vec<Vec<bool>> = geometries.iter().map(|g| vec![false; g.dims[2]]).collect();
    for sl in slices
        .iter()
        .filter(|s| (s.cols.is_some() && s.rows.is_some()) || s.feed.is_some())
    {
        for &t in &sl.taps[..sl.kn] {
            wanted[sl.level as usize][t] = true;
        }
    }
    let tables: Vec<Vec<Option<SliceTables<A::W>>>> = wanted
        .iter()
        .enumerate()
        .map(|(l, want)| {
            want.par_iter()
                .enumerate()
                .map(|(s, &w)| {
                    w.then(|| {
                        slice_tables(
                            f,
                            &table,
                            &geometries[l],
                            data_levels[l].expect("a level a sample reads"),
                            s,
                            col_lo,
                            span,
                            bh,
                            !occupancy[l].is_empty(),
                        )
                    })
                })
                .collect()
        })
        .collect();
    let shading = settings
        .shading
        .filter(|_| settings.mode == ProjectionMode::Composite);
    // The gradient's component along object axis `g` lies along slice-order axis
    // `(g - c - 1) mod 3` for principal axis `c`; its divisors are the level's spacing.
    let gradient_axes = [0, 1, 2].map(|g| (g + 2 - axis) % 3);
    let gradient_steps = (0..=top)
        .map(|l| {
            let s = prepared.level_spacing(l);
            [0, 1, 2].map(|g| (s[g] as f32, (2.0 * s[g]) as f32))
        })
        .collect();
    let flat = crate::datapath::shade::flat_threshold(prepared.value_range()) as f32;
    let frame = Frame {
        f,
        needed,
        col_lo,
        span,
        taps: m,
        levels: data_levels,
        gradient_axes,
        gradient_steps,
        shade: shading.map(|s| (s, flat)),
        cores: occupancy.iter().map(Vec::len).max().unwrap_or(0),
        occupancy,
        tables,
        slices,
        col_k: (0..span)
            .map(|c| inside_slices(f, 0, f.base_position(col_lo + c, 0).0))
            .collect(),
        row_k: (0..bh)
            .map(|b| inside_slices(f, 1, f.base_position(0, b).1))
            .collect(),
        col_sq: (0..span)
            .map(|c| f.step_square(0, f.base_position(col_lo + c, 0).0 as f64))
            .collect(),
        row_sq: (0..bh)
            .map(|b| f.step_square(1, f.base_position(0, b).1 as f64))
            .collect(),
    };

    let setup = start.elapsed();

    // Steps 2-4: the bands.
    let results: Vec<BandCounts> = base
        .pixels
        .par_chunks_mut(bw * BAND_ROWS)
        .enumerate()
        .map(|(n, out)| {
            let b0 = n * BAND_ROWS;
            let rows = out.len() / bw;
            let c = composite_band(
                arith, lanes, &frame, &table, classifier, settings, b0, rows, out,
            );
            progress(rows as u64, bh as u64);
            c
        })
        .collect();
    for r in &results {
        counts.samples += r.samples;
        counts.samples_computed += r.computed;
        counts.skipped_empty += r.skipped_empty;
        counts.skipped_opaque += r.skipped_opaque;
        counts.slice_partials += r.partials;
    }
    counts.voxel_reads = counts.slice_partials * (m * m) as u64;
    counts.base_rows_composited = needed.iter().filter(|r| r.is_some()).count() as u64;
    counts.levels_built = pyramid.levels_built();
    counts.pyramid_overhead_bytes = pyramid.overhead_bytes();
    (base, counts, setup)
}

/// The largest overshoot of a sample beyond its taps' range, as a fraction of that range, for
/// the weights of `table` (`Kernel::overshoot`, computed on the rounded weights in use).
fn table_overshoot<A: Arithmetic>(arith: &A, table: &WeightTable<A::W>) -> f64 {
    let negative = table
        .rows()
        .iter()
        .map(|row| {
            row.as_slice()
                .iter()
                .map(|&w| arith.weight_value(w))
                .filter(|&w| w < 0.0)
                .map(|w| -w)
                .sum::<f64>()
        })
        .fold(0.0, f64::max);
    ((1.0 + 2.0 * negative).powi(3) - 1.0) * 0.5
}

/// The base pixels (as indices `0 .. n`, base origin `origin`) whose rays at slice `k` lie on
/// the box of voxel centres along `axis` (0: columns, 1: rows), or `None`. The position
/// `floor((p (2^24 + k delta) + k S g) / S)` is increasing in `p`, so the set is an interval.
fn inside_range(
    f: &Factorization,
    axis: usize,
    k: i64,
    origin: i64,
    n: usize,
) -> Option<(usize, usize)> {
    // With S rays per voxel the position is floor((p slope + offset) / S), on [0, top] exactly
    // when p slope + offset is on [0, S top + S - 1].
    if !f.slice_inside(k) {
        return None;
    }
    let scale = f.base_scale as i128;
    let slope = (1i128 << POS_FRAC_BITS) + k as i128 * f.delta_q as i128;
    let offset = k as i128 * scale * f.g_q[axis] as i128;
    // The positions inside (the box of voxel centres, or its crop), times S.
    let [inside_lo, inside_hi] = f.inside[axis].map(|x| x as i128);
    let bottom = inside_lo * scale;
    let top = (inside_hi + 1) * scale - 1;
    // p slope + offset in [bottom, top]: p >= ceil((bottom - offset) / slope),
    // p <= floor((top - offset) / slope).
    let lo = -((offset - bottom).div_euclid(slope));
    let lo = if lo * slope + offset < bottom {
        lo + 1
    } else {
        lo
    };
    let lo = if (lo - 1) * slope + offset >= bottom {
        lo - 1
    } else {
        lo
    };
    let hi = (top - offset).div_euclid(slope);
    let (lo, hi) = (lo - origin as i128, hi - origin as i128);
    let (lo, hi) = (lo.max(0), hi.min(n as i128 - 1));
    if lo > hi {
        return None;
    }
    debug_assert!(f.position_inside(axis, f.axis_position(lo as i64 + origin, axis, k)));
    debug_assert!(f.position_inside(axis, f.axis_position(hi as i64 + origin, axis, k)));
    Some((lo as usize, hi as usize))
}

/// The sample slices `k` at which the ray through base position `p` (`u` or `v`) lies on the
/// box of voxel centres along `axis`: `p 2^24 + k (delta p + S g)` (over `S`) is affine in `k`.
fn inside_slices(f: &Factorization, axis: usize, p: i64) -> (i64, i64) {
    // (With S rays per voxel: floor((a + k slope) / S) on [0, top'] as in `inside_range`.)
    let scale = f.base_scale as i128;
    let [inside_lo, inside_hi] = f.inside[axis].map(|x| x as i128);
    // Relative to the bottom of the inside interval (times S), which then starts at 0.
    let a = ((p as i128) << POS_FRAC_BITS) - inside_lo * scale;
    let slope = f.delta_q as i128 * p as i128 + scale * f.g_q[axis] as i128;
    let top = (inside_hi + 1 - inside_lo) * scale - 1;
    let (first, last) = (f.inside[2][0] as i128, f.inside[2][1] as i128);
    // Floor and ceiling of n / d for any sign of d (div_euclid floors only for d > 0).
    let floor_div = |n: i128, d: i128| {
        if d > 0 {
            n.div_euclid(d)
        } else {
            (-n).div_euclid(-d)
        }
    };
    let ceil_div = |n: i128, d: i128| -floor_div(-n, d);
    let (lo, hi) = if slope == 0 {
        if (0..=top).contains(&a) {
            (0, last)
        } else {
            (1, 0)
        }
    } else if slope > 0 {
        (ceil_div(-a, slope), floor_div(top - a, slope))
    } else {
        (ceil_div(top - a, slope), floor_div(-a, slope))
    };
    let (lo, hi) = (lo.max(first), hi.min(last));
    debug_assert!(lo > hi || f.position_inside(axis, f.axis_position(p, axis, lo as i64)));
    debug_assert!(lo > hi || f.position_inside(axis, f.axis_position(p, axis, hi as i64)));
    (lo as i64, hi as i64)
}

/// Step 1 for level slice `s` of the level of `g`, whose voxels `data` holds: the taps are
/// the whole level's, offset once here to the voxels held (a window's: `data.offset`), so that
/// the band reads a window's rows at the same whole-volume indices, with no offset per sample.
/// Taps beyond the voxels held clamp to them, as taps beyond the level clamp to its edge: the
/// same rule where the window ends with the volume, and elsewhere only for samples the window
/// was not cut for (`window_for`).
#[allow(clippy::too_many_arguments)]
fn slice_tables<W: Copy + Default>(
    f: &Factorization,
    table: &WeightTable<W>,
    g: &LevelGeometry,
    data: &SliceLevel<'_>,
    s: usize,
    col_lo: usize,
    span: usize,
    base_rows: usize,
    with_occupancy: bool,
) -> SliceTables<W> {
    let nkl = g.dims[2];
    let [ni, _, nk_held] = data.dims;
    let [oi, oj, ok] = data.offset.map(|o| o as i64);
    let m = table.taps();
    let depth2 = g.slice_depth2(s as i64);
    let kk = if f.permutation.flip { nkl - 1 - s } else { s };
    assert!(
        (ok..ok + nk_held as i64).contains(&(kk as i64)),
        "level {} slice {kk} is read but the window holds slices {ok} .. {}: cut the window \
         with window_for",
        g.level,
        ok + nk_held as i64
    );
    let mut t = SliceTables {
        kk: kk - ok as usize,
        idx: vec![0; span],
        w: vec![W::default(); m * span],
        chunk_idx: Vec::new(),
        chunk_cols: Vec::new(),
        chunk_reaching: Vec::new(),
        chunk_past: Vec::new(),
        rows: Vec::with_capacity(base_rows),
        mirrored: false,
    };
    let (u0, v0) = f.base_position(col_lo, 0);
    for (c, x) in (0..span).zip(f.ray_axis_positions(u0, 0, depth2)) {
        let (first, row) = table.footprint_index(g.scale_up(x, 0));
        t.idx[c] = ((first - oi).clamp(-(ROW_PAD as i64), ni as i64 - 1) + ROW_PAD as i64) as i32;
        for l in 0..m {
            t.w[l * span + c] = table.rows()[row].w[l];
        }
    }
    t.mirrored = t.idx.windows(2).any(|w| w[1] < w[0]);
    t.chunk_idx = t
        .idx
        .chunks(CHUNK)
        .map(|c| {
            c.iter()
                .fold((i32::MAX, i32::MIN), |(a, b), &i| (a.min(i), b.max(i)))
        })
        .collect();
    if with_occupancy {
        let start_col = |i: i32| (i as i64 - ROW_PAD as i64).clamp(0, ni as i64 - 1) as u32;
        t.chunk_cols = t
            .chunk_idx
            .iter()
            .map(|&(lo, hi)| (start_col(lo), start_col(hi)))
            .collect();
        // Both are monotone in i: one sweep each (a binary search per column cost more).
        let n = t.chunk_cols.len();
        t.chunk_reaching = Vec::with_capacity(ni);
        t.chunk_past = Vec::with_capacity(ni);
        let (mut reach, mut past) = (0usize, 0usize);
        for i in 0..ni as u32 {
            while reach < n && t.chunk_cols[reach].1 < i {
                reach += 1;
            }
            while past < n && t.chunk_cols[past].0 <= i {
                past += 1;
            }
            t.chunk_reaching.push(reach as u32);
            t.chunk_past.push(past as u32);
        }
    }
    for y in f.ray_axis_positions(v0, 1, depth2).take(base_rows) {
        let (first, row) = table.footprint_index(g.scale_up(y, 1));
        t.rows.push((first - oj, row as u32));
    }
    t
}
