//! The shear-warp engine (§3, §4.1-4.5) in object order: the datapath of `datapath.rs`,
//! computed for whole base-plane rows at a time. The emulator (`pipeline`) and the ray-order
//! oracle (`ray_order`) compute the same numbers; the three base-plane images agree bit for bit.
//!
//! Within one level slice the shear (and in perspective the scale `M_k`) is affine in the
//! base-plane pixel, so a ray's column taps and phases depend on `u` alone and its row taps on
//! `v` alone (`docs/datapath.md` §4). The engine therefore:
//!
//! 1. **per frame**, for every level slice that a sample slice reads, tabulates the first tap,
//!    the weights and the label block of every base column, and the first tap and weights of
//!    every base row; and for every sample slice, its level, its k taps and weights, and the
//!    base rows and columns whose rays lie on the box of voxel centres there;
//! 2. splits the base plane into bands of [`BAND_ROWS`] rows, one rayon task each; a band walks
//!    all sample slices front to back, so there is no synchronisation per slice;
//! 3. keeps, per band, a ring of the `M` level slices the current sample slice reads (the
//!    software twin of the k-delay): each holds the level slice's rows converted from the
//!    voxels' stored type as they are first read, and the in-slice partial sums `b` of the
//!    band's rays, computed per chunk of [`CHUNK`] columns when a sample first needs them and
//!    kept for every later sample slice that reads them;
//! 4. per sample slice and row, composites chunk by chunk: the k pass over the ring's `b`,
//!    classification by table, compositing. With `--skip on` it passes over chunks whose
//!    pixels are all opaque (early ray termination) or whose samples the empty-space labels
//!    prove transparent; neither changes a bit, because a skipped sample is one whose composite
//!    would not have changed its pixel.
//!
//! The inner loops (partial sums of a chunk, compositing of a chunk) come from [`crate::lanes`]:
//! a portable scalar form for every arithmetic, and AVX-512 for `f32`, chosen at run time.

use rayon::prelude::*;

use crate::arith::{Arith, Arithmetic, FixedArith, FloatArith};
use crate::camera::Camera;
use crate::classify::Classifier;
use crate::datapath::{LevelGeometry, WeightTable};
use crate::kernel::{Kernel, MAX_TAPS};
use crate::lanes::{self, Lanes};
use crate::output::Image;
use crate::prepare::{Labels, Prepared, SliceLevel, LABEL_BLOCK, MIXED};
use crate::shear::{Factorization, POS_FRAC_BITS};
use crate::warp::{BaseImage, Warp};
use crate::Result;

pub use crate::datapath::PHASE_BITS;

/// Base rows per band (one rayon task).
pub const BAND_ROWS: usize = 8;
/// Base columns per chunk: the unit of skipping and of the vector loops.
pub const CHUNK: usize = 16;
/// Edge copies on each side of a converted row, so taps need no clamp (at least `M - 1`).
pub const ROW_PAD: usize = MAX_TAPS;

/// Settings of the shear-warp engine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShearWarpSettings {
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
    /// Use the SIMD inner loops where the machine has them (`--simd`); the image is the same.
    pub simd: bool,
}

impl Default for ShearWarpSettings {
    fn default() -> Self {
        ShearWarpSettings {
            kernel: Kernel::Lagrange2,
            mip: true,
            arith: Arith::F32,
            exact_classification: false,
            skip: true,
            simd: true,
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
    /// Samples of the datapath that the empty-space labels proved transparent: not computed.
    pub skipped_empty: u64,
    /// Samples on the box behind pixels already opaque: not computed (`--skip on`).
    pub skipped_opaque: u64,
    /// In-slice partial sums (i and j passes) computed: each reused by the k passes of the
    /// sample slices that read it.
    pub slice_partials: u64,
    pub voxel_reads: u64,
    pub base_size: [usize; 2],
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
    /// Per chunk: the first and last label block its columns' footprints start in.
    chunk_blocks: Vec<(u32, u32)>,
    /// Per base row: the first tap row (unclamped) and the weight row.
    rows: Vec<(i64, u32)>,
}

/// One sample slice's part of the frame.
struct SampleSlice {
    level: u32,
    /// The level slices of the k pass (clamped), and which of them carry a non-zero weight.
    taps: [usize; MAX_TAPS],
    weighted: [bool; MAX_TAPS],
    /// The k weights (index into the weight table).
    wk: usize,
    /// Span columns and base rows whose rays lie on the box of voxel centres.
    cols: Option<(usize, usize)>,
    rows: Option<(usize, usize)>,
}

/// Everything one frame's bands share.
struct Frame<'a, 'p, W> {
    f: &'a Factorization,
    needed: &'a [Option<(usize, usize)>],
    /// The base column of span column 0, and the span (a multiple of `CHUNK`).
    col_lo: usize,
    span: usize,
    taps: usize,
    geometries: Vec<LevelGeometry>,
    levels: Vec<Option<&'p SliceLevel<'p>>>,
    labels: Vec<Option<std::sync::Arc<Labels>>>,
    /// `tables[level][s]`.
    tables: Vec<Vec<Option<SliceTables<W>>>>,
    slices: Vec<SampleSlice>,
}

/// Renders with the shear-warp engine: factor, composite the base plane, warp.
pub fn render(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, ShearWarpCounts)> {
    let volume = prepared.pyramid().base();
    let f = Factorization::new(volume.dims(), volume.spacing(), camera)?;
    let warp = Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let (base, counts) =
        composite_base_plane(prepared, classifier, &f, settings, &needed, progress);
    Ok((warp.warp(&base), counts))
}

/// The base-plane image of a view in the settings' arithmetic and inner loops.
pub fn composite_base_plane(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    f: &Factorization,
    settings: &ShearWarpSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> (BaseImage, ShearWarpCounts) {
    match settings.arith {
        Arith::F32 => {
            let simd = settings.simd && !classifier.is_exact();
            match lanes::avx512() {
                Some(l) if simd => composite::<FloatArith, _>(
                    &FloatArith,
                    &l,
                    prepared,
                    classifier,
                    f,
                    settings,
                    needed,
                    progress,
                ),
                _ => composite(
                    &FloatArith,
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

/// The empty-space labels of level `level` for principal axis `axis` in the arithmetic and
/// weights of a render, or `None` when this datapath might saturate (no skipping then).
fn labels_for<A: Arithmetic>(
    arith: &A,
    table: &WeightTable<A::W>,
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    axis: usize,
    level: u32,
) -> Option<std::sync::Arc<Labels>> {
    let range = prepared.value_range();
    let max_abs = range.0.abs().max(range.1.abs());
    let overshoot = table_overshoot(arith, table);
    let reach = max_abs * (1.0 + 2.0 * overshoot);
    let slack = rounding_slack(arith, table.taps(), reach);
    if !arith.holds(reach + slack) {
        return None;
    }
    let cores = transparent_cores(classifier, overshoot, slack, range);
    Some(prepared.labels(axis, level, table.taps(), &cores))
}

/// Factors the view of `camera` and builds the mip levels its slices read: the factorization
/// and the levels used, in slice order.
pub fn levels_of_view(
    pyramid: &crate::pyramid::Pyramid,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> Result<(Factorization, Vec<u32>)> {
    let volume = pyramid.base();
    let f = Factorization::new(volume.dims(), volume.spacing(), camera)?;
    let top = if settings.mip { pyramid.top_level() } else { 0 };
    let mut used: Vec<u32> = (0..f.dims[2] as i64)
        .map(|k| f.level_of_slice(k, top))
        .collect();
    used.dedup();
    for &l in &used {
        pyramid.level(l);
    }
    Ok((f, used))
}

/// Builds what a view needs that no camera changes: its mip levels, each in slice order for its
/// principal axis, and with skipping on their empty-space labels (kept in `prepared`).
pub fn prepare_view(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> Result<()> {
    let (f, used) = levels_of_view(prepared.pyramid(), camera, settings)?;
    let axis = f.permutation.axes[2];
    for &l in &used {
        prepared.slice_level(axis, l);
        if settings.skip {
            match settings.arith {
                Arith::F32 => {
                    let table = WeightTable::new(settings.kernel, &FloatArith);
                    labels_for(&FloatArith, &table, prepared, classifier, axis, l);
                }
                Arith::Fixed(format) => {
                    let arith = FixedArith::new(format);
                    let table = WeightTable::new(settings.kernel, &arith);
                    labels_for(&arith, &table, prepared, classifier, axis, l);
                }
            }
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
) -> (BaseImage, ShearWarpCounts) {
    let pyramid = prepared.pyramid();
    let [bw, bh] = f.base_size;
    let table = WeightTable::new(settings.kernel, arith);
    let top = if settings.mip { pyramid.top_level() } else { 0 };
    let nk = f.dims[2] as i64;
    let axis = f.permutation.axes[2];
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    let geometries: Vec<LevelGeometry> = (0..=top)
        .map(|l| LevelGeometry::new(f, l, f.permutation.permute(pyramid.level_dims(l))))
        .collect();
    // The span of base columns any row needs, padded to whole chunks.
    let (col_lo, col_hi) = needed
        .iter()
        .flatten()
        .fold((usize::MAX, 0), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
    let mut counts = ShearWarpCounts {
        base_size: f.base_size,
        principal_axis: axis,
        levels_used: levels_used.clone(),
        lanes: L::NAME,
        ..Default::default()
    };
    let mut base = BaseImage::new(bw, bh);
    if col_lo > col_hi {
        counts.levels_built = pyramid.levels_built();
        counts.pyramid_overhead_bytes = pyramid.overhead_bytes();
        return (base, counts);
    }
    let span = (col_hi - col_lo + 1).div_ceil(CHUNK) * CHUNK;
    let m = table.taps();

    // Step 1a: the sample slices: level, k taps, and where their rays are inside.
    let slices: Vec<SampleSlice> = (0..nk)
        .map(|k| {
            let level = levels[k as usize];
            let g = &geometries[level as usize];
            let (fk, wk) = table.footprint_index(g.scale_up(k << POS_FRAC_BITS, 2));
            let nkl = g.dims[2] as i64;
            let mut taps = [0usize; MAX_TAPS];
            let mut weighted = [false; MAX_TAPS];
            for n in 0..m {
                taps[n] = (fk + n as i64).clamp(0, nkl - 1) as usize;
                weighted[n] = !arith.is_zero_weight(table.rows()[wk].w[n]);
            }
            let cols = inside_range(f, 0, k, f.base_origin[0], bw).and_then(|(a, b)| {
                let (a, b) = (a.max(col_lo), b.min(col_lo + span - 1));
                (a <= b).then(|| (a - col_lo, b - col_lo))
            });
            let rows = inside_range(f, 1, k, f.base_origin[1], bh);
            SampleSlice {
                level,
                taps,
                weighted,
                wk,
                cols,
                rows,
            }
        })
        .collect();

    // Step 1b: the levels in slice order, their labels, and the tables of every level slice
    // read by a sample slice with something inside.
    let data_levels: Vec<Option<&SliceLevel<'_>>> = (0..=top)
        .map(|l| {
            levels_used
                .contains(&l)
                .then(|| prepared.slice_level(axis, l))
        })
        .collect();
    let labels: Vec<Option<std::sync::Arc<Labels>>> = (0..=top)
        .map(|l| {
            (settings.skip && levels_used.contains(&l))
                .then(|| labels_for(arith, &table, prepared, classifier, axis, l))
                .flatten()
        })
        .collect();
    let mut wanted: Vec<Vec<bool>> = geometries.iter().map(|g| vec![false; g.dims[2]]).collect();
    for sl in slices
        .iter()
        .filter(|s| s.cols.is_some() && s.rows.is_some())
    {
        for &t in &sl.taps[..m] {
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
                            s,
                            col_lo,
                            span,
                            bh,
                            labels[l].is_some(),
                        )
                    })
                })
                .collect()
        })
        .collect();
    let frame = Frame {
        f,
        needed,
        col_lo,
        span,
        taps: m,
        geometries,
        levels: data_levels,
        labels,
        tables,
        slices,
    };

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
    (base, counts)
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
/// `p (2^24 + k delta) + k g` is increasing in `p`, so the set is an interval.
fn inside_range(
    f: &Factorization,
    axis: usize,
    k: i64,
    origin: i64,
    n: usize,
) -> Option<(usize, usize)> {
    let slope = (1i128 << POS_FRAC_BITS) + k as i128 * f.delta_q as i128;
    let offset = k as i128 * f.g_q[axis] as i128;
    let top = ((f.dims[axis] as i128) - 1) << POS_FRAC_BITS;
    // p slope + offset in [0, top]: p >= ceil(-offset / slope), p <= floor((top - offset) / slope).
    let lo = -((offset).div_euclid(slope));
    let lo = if lo * slope + offset < 0 { lo + 1 } else { lo };
    let lo = if (lo - 1) * slope + offset >= 0 {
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

/// Step 1 for level slice `s` of the level of `g`.
#[allow(clippy::too_many_arguments)]
fn slice_tables<W: Copy + Default>(
    f: &Factorization,
    table: &WeightTable<W>,
    g: &LevelGeometry,
    s: usize,
    col_lo: usize,
    span: usize,
    base_rows: usize,
    with_labels: bool,
) -> SliceTables<W> {
    let [ni, nj, nkl] = g.dims;
    let m = table.taps();
    let depth2 = g.slice_depth2(s as i64);
    let mut t = SliceTables {
        kk: if f.permutation.flip { nkl - 1 - s } else { s },
        idx: vec![0; span],
        w: vec![W::default(); m * span],
        chunk_blocks: Vec::new(),
        rows: Vec::with_capacity(base_rows),
    };
    let mut block = vec![0u32; span];
    for c in 0..span {
        let (u, _) = f.base_position(col_lo + c, 0);
        let x = f.ray_axis_position(u, 0, depth2);
        let (first, row) = table.footprint_index(g.scale_up(x, 0));
        t.idx[c] = (first.clamp(-(ROW_PAD as i64), ni as i64 - 1) + ROW_PAD as i64) as i32;
        for l in 0..m {
            t.w[l * span + c] = table.rows()[row].w[l];
        }
        block[c] = (first.clamp(0, ni as i64 - 1) as usize / LABEL_BLOCK) as u32;
    }
    if with_labels {
        t.chunk_blocks = block.chunks(CHUNK).map(|c| (c[0], c[CHUNK - 1])).collect();
    }
    for b in 0..base_rows {
        let (_, v) = f.base_position(0, b);
        let y = f.ray_axis_position(v, 1, depth2);
        let (first, row) = table.footprint_index(g.scale_up(y, 1));
        t.rows.push((first, row as u32));
    }
    let _ = nj;
    t
}

/// What one band counted.
#[derive(Default)]
struct BandCounts {
    samples: u64,
    computed: u64,
    skipped_empty: u64,
    skipped_opaque: u64,
    partials: u64,
}

/// One level slice in a band's ring (Step 3 of the module).
struct Entry<V> {
    key: Option<(u32, usize)>,
    /// Converted rows `jlo .. jlo + converted.len()` of the level slice.
    jlo: usize,
    scratch: Vec<V>,
    converted: Vec<bool>,
    /// `b` of the band's rays: `b[row * span + c]`, valid where `done` has the chunk's bit.
    b: Vec<V>,
    done: Vec<u64>,
    /// Per band row and chunk: the label common to the chunk's footprints, or `MIXED`.
    chunk_labels: Vec<u8>,
}

/// Steps 2-4 of the module for base rows `b0 .. b0 + rows`, into `out`.
#[allow(clippy::too_many_arguments)]
fn composite_band<A: Arithmetic, L: Lanes<A>>(
    arith: &A,
    lanes: &L,
    frame: &Frame<'_, '_, A::W>,
    table: &WeightTable<A::W>,
    classifier: &Classifier,
    settings: &ShearWarpSettings,
    b0: usize,
    rows: usize,
    out: &mut [[f32; 4]],
) -> BandCounts {
    let f = frame.f;
    let span = frame.span;
    let chunks = span / CHUNK;
    let words = span.div_ceil(64);
    let m = frame.taps;
    let nk = f.dims[2] as i64;
    let [bw, _] = f.base_size;
    let mut counts = BandCounts::default();
    // The band's rows that the warp reads, in span columns.
    let wanted: Vec<Option<(usize, usize)>> = (0..rows)
        .map(|r| frame.needed[b0 + r].map(|(lo, hi)| (lo - frame.col_lo, hi - frame.col_lo)))
        .collect();
    if wanted.iter().all(Option::is_none) {
        return counts;
    }
    // Pixel state, opacity exponents and live bits (one per pixel not yet opaque).
    let mut pixels: Vec<L::Row> = (0..rows).map(|_| lanes.new_row(arith, span)).collect();
    let mut r_full = vec![0f32; rows * span];
    let mut r_half = vec![0f32; rows * span];
    for r in 0..rows {
        let Some((lo, hi)) = wanted[r] else { continue };
        for c in lo..=hi {
            let (u, v) = f.base_position(frame.col_lo + c, b0 + r);
            let (full, half) = f.step_exponents(classifier, u, v);
            r_full[r * span + c] = full;
            r_half[r * span + c] = half;
        }
    }
    let r_zero = vec![0f32; rows * span];
    let mut live = vec![!0u64; rows * words];
    let mut ring: Vec<Entry<A::V>> = (0..m)
        .map(|_| Entry {
            key: None,
            jlo: 0,
            scratch: Vec::new(),
            converted: Vec::new(),
            b: vec![A::V::default(); rows * span],
            done: vec![0; rows * chunks.div_ceil(64)],
            chunk_labels: vec![MIXED; rows * chunks],
        })
        .collect();
    let done_words = chunks.div_ceil(64);
    let mut slot_of = [0usize; MAX_TAPS];
    let mut partial = vec![A::V::default(); CHUNK];
    for k in 0..nk {
        let sl = &frame.slices[k as usize];
        let (Some((clo, chi)), Some((rlo, rhi))) = (sl.cols, sl.rows) else {
            continue;
        };
        let (r_lo, r_hi) = (rlo.max(b0), rhi.min(b0 + rows - 1));
        if r_lo > r_hi {
            continue;
        }
        let level = sl.level as usize;
        let data = frame.levels[level].expect("level prepared");
        let labels = frame.labels[level].as_deref();
        let nj = frame.geometries[level].dims[1];
        // Step 3: the ring holds the level slices of this sample slice's k pass.
        for n in 0..m {
            let key = (sl.level, sl.taps[n]);
            if let Some(e) = ring.iter().position(|e| e.key == Some(key)) {
                slot_of[n] = e;
                continue;
            }
            let free = (0..m)
                .find(|&e| {
                    ring[e]
                        .key
                        .is_none_or(|(l, s)| l != sl.level || !sl.taps[..m].contains(&s))
                        && !slot_of[..n].contains(&e)
                })
                .expect("a free ring entry");
            let t = frame.tables[level][sl.taps[n]]
                .as_ref()
                .expect("tables of a level slice a sample reads");
            let e = &mut ring[free];
            e.key = Some(key);
            // The rows this band's footprints read in this level slice.
            let (mut jlo, mut jhi) = (usize::MAX, 0);
            for r in 0..rows {
                if wanted[r].is_none() {
                    continue;
                }
                let fj = t.rows[b0 + r].0;
                jlo = jlo.min(fj.clamp(0, nj as i64 - 1) as usize);
                jhi = jhi.max((fj + m as i64 - 1).clamp(0, nj as i64 - 1) as usize);
            }
            e.jlo = jlo;
            e.converted.clear();
            e.converted.resize(jhi + 1 - jlo, false);
            let row_len = data.dims[0] + 2 * ROW_PAD;
            e.scratch
                .resize(e.converted.len() * row_len, A::V::default());
            e.done.fill(0);
            if let Some(labels) = labels {
                for r in 0..rows {
                    let Some((lo, hi)) = wanted[r] else { continue };
                    let j = t.rows[b0 + r].0.clamp(0, nj as i64 - 1) as usize;
                    let lrow = labels.row(t.kk, j);
                    for c in lo / CHUNK..=hi / CHUNK {
                        let (first, last) = t.chunk_blocks[c];
                        let l0 = lrow[first as usize];
                        let same = lrow[first as usize..=last as usize]
                            .iter()
                            .all(|&x| x == l0);
                        e.chunk_labels[r * chunks + c] = if same { l0 } else { MIXED };
                    }
                }
            }
            slot_of[n] = free;
        }
        let wk = &table.rows()[sl.wk];
        let r_plane = if nk <= 1 {
            &r_zero
        } else if k == 0 || k == nk - 1 {
            &r_half
        } else {
            &r_full
        };
        // Step 4: per row, chunk by chunk.
        for b in r_lo..=r_hi {
            let r = b - b0;
            let Some((lo, hi)) = wanted[r] else { continue };
            let (lo, hi) = (lo.max(clo), hi.min(chi));
            if lo > hi {
                continue;
            }
            let live_row = &mut live[r * words..(r + 1) * words];
            let in_range = count_range(live_row, lo, hi, false);
            let live_in_range = count_range(live_row, lo, hi, true);
            let mut processed_live = 0u64;
            for c in lo / CHUNK..=hi / CHUNK {
                let at = c * CHUNK;
                let range_bits = lane_range(lo, hi, at);
                let live_bits = ((live_row[at / 64] >> (at % 64)) as u32) & 0xFFFF;
                let mut active = range_bits & live_bits;
                if settings.skip {
                    if active == 0 {
                        continue;
                    }
                    if labels.is_some() {
                        let l0 = ring[slot_of[0]].chunk_labels[r * chunks + c];
                        let first = (0..m).find(|&n| sl.weighted[n]).unwrap_or(0);
                        let lf = ring[slot_of[first]].chunk_labels[r * chunks + c];
                        let _ = l0;
                        let empty = lf != MIXED
                            && (0..m).all(|n| {
                                !sl.weighted[n]
                                    || ring[slot_of[n]].chunk_labels[r * chunks + c] == lf
                            });
                        if empty {
                            continue;
                        }
                    }
                }
                // The partial sums of the chunk in each level slice read, computed once.
                for n in 0..m {
                    let e = slot_of[n];
                    let word = r * done_words + c / 64;
                    if ring[e].done[word] >> (c % 64) & 1 == 1 {
                        continue;
                    }
                    let t = frame.tables[level][sl.taps[n]].as_ref().expect("tables");
                    let entry = &mut ring[e];
                    let (fj, wrow) = t.rows[b];
                    let row_len = data.dims[0] + 2 * ROW_PAD;
                    let mut row_at = [0usize; MAX_TAPS];
                    for (mm, at_m) in row_at[..m].iter_mut().enumerate() {
                        let j = (fj + mm as i64).clamp(0, nj as i64 - 1) as usize;
                        let slot = j - entry.jlo;
                        if !entry.converted[slot] {
                            let dst = &mut entry.scratch[slot * row_len..(slot + 1) * row_len];
                            data.row_into(t.kk, j, ROW_PAD, dst, |v| arith.voxel(v));
                            entry.converted[slot] = true;
                        }
                        *at_m = slot * row_len;
                    }
                    let row_refs: [&[A::V]; MAX_TAPS] = std::array::from_fn(|mm| {
                        if mm < m {
                            &entry.scratch[row_at[mm]..row_at[mm] + row_len]
                        } else {
                            &[][..]
                        }
                    });
                    lanes.partials(
                        arith,
                        &row_refs[..m],
                        &t.idx[at..at + CHUNK],
                        &t.w,
                        span,
                        at,
                        &table.rows()[wrow as usize],
                        &mut partial,
                    );
                    entry.b[r * span + at..r * span + at + CHUNK].copy_from_slice(&partial);
                    entry.done[word] |= 1 << (c % 64);
                    counts.partials += CHUNK as u64;
                }
                let planes: [&[A::V]; MAX_TAPS] = std::array::from_fn(|n| {
                    if n < m {
                        &ring[slot_of[n]].b[r * span + at..r * span + at + CHUNK]
                    } else {
                        &[][..]
                    }
                });
                let computed_lanes = if settings.skip { active } else { range_bits };
                let opaque = lanes.composite(
                    arith,
                    &mut pixels[r],
                    at,
                    &planes[..m],
                    wk,
                    classifier,
                    &r_plane[r * span + at..r * span + at + CHUNK],
                    active,
                    computed_lanes,
                );
                counts.computed += computed_lanes.count_ones() as u64;
                processed_live += active.count_ones() as u64;
                counts.samples += active.count_ones() as u64;
                active &= !opaque;
                let _ = active;
                if opaque != 0 {
                    live_row[at / 64] &= !((opaque as u64) << (at % 64));
                }
            }
            if settings.skip {
                counts.skipped_empty += live_in_range - processed_live;
                counts.samples += live_in_range - processed_live;
                counts.skipped_opaque += in_range - live_in_range;
            }
        }
    }
    // The band's pixels into the base plane.
    for r in 0..rows {
        let Some((lo, hi)) = wanted[r] else { continue };
        for c in lo..=hi {
            out[r * bw + frame.col_lo + c] = lanes.rgba(arith, &pixels[r], c);
        }
    }
    counts
}

/// The lanes of the chunk at span column `at` that lie in `lo ..= hi`.
#[inline]
fn lane_range(lo: usize, hi: usize, at: usize) -> u32 {
    let a = lo.saturating_sub(at).min(CHUNK);
    let b = (hi + 1).saturating_sub(at).min(CHUNK);
    if a >= b {
        0
    } else {
        (((1u64 << b) - 1) & !((1u64 << a) - 1)) as u32
    }
}

/// Bits `lo ..= hi` of `words` counted: all of them, or only the set ones.
fn count_range(words: &[u64], lo: usize, hi: usize, set_only: bool) -> u64 {
    if !set_only {
        return (hi + 1 - lo) as u64;
    }
    let mut n = 0u64;
    for w in lo / 64..=hi / 64 {
        let mut bits = words[w];
        if w == lo / 64 {
            bits &= !0u64 << (lo % 64);
        }
        if w == hi / 64 && hi % 64 != 63 {
            bits &= (1u64 << (hi % 64 + 1)) - 1;
        }
        n += bits.count_ones() as u64;
    }
    n
}
