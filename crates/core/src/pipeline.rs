//! The cycle-level emulator of the pipeline architecture (§4.4, §4.6, §5.1, §5.2, Fig. 5-8,
//! Tables 1-3, App. A): `N_p` hardware pipelines (lanes) fed from the skewed multi-resolution
//! memory, computing the separable convolution with delay FIFOs between the stages, and
//! folding a beam of `V` voxels onto the `N_p` lanes.
//!
//! The blocks, in the order a voxel meets them:
//!
//! 1. **Memory** ([`crate::skew`]): `N_p` modules, one voxel per module per cycle. Level slice
//!    `s`, row `r` and fold `c` take one cycle, in which lane `p` reads position
//!    `i = c N_p + ((p - r) mod N_p)`: the skew rotates one lane per row, as in Table 1. Because
//!    the module is `(x + y + z) mod N_p`, the lanes of one cycle read distinct modules. The
//!    emulator checks that every cycle and counts any conflict.
//! 2. **Shear block**: the ray positions of the slice, computed by DDA (incremental adds of the
//!    doubled fixed-point positions, `docs/datapath.md`). It gives each base-plane column its
//!    first i-tap, window and weights, and each base-plane row its first j-tap and weights.
//! 3. **i-stage** with sideways passing: a window's taps come from the lanes to its right in
//!    the same cycle. Taps from the next fold come through the **folding delay**, and taps of
//!    windows that wrap round the end of the row come from the row's first folds, kept by the
//!    **left-folding delay**. Both are taps of one ring per lane (the lane's voxel history).
//!    **Selectors** replace taps beyond the edge, including the ring's wrap-around that
//!    Table 1 shows, by the edge voxel (clamp to edge).
//! 4. **j-delay and j-stage**: each lane's i-stage outputs go through `M - 1` j-delay rings of
//!    one row of cycles (`px / N_p`). Every row passes them one lane sideways, so the j-stage of
//!    a window sees its last `M` rows and combines them for the rays that complete there.
//! 5. **k-delay and k-stage**: the j-stage outputs of the last `M` level slices (one slice of
//!    cycles each, `(px / N_p) n'_j`) are combined by the k-stage into samples. A ray's
//!    position moves between slices, so the k-delay is addressed by the ray's base-plane
//!    position, which the shear block supplies.
//! 6. **Classification and compositing** into the base-plane pixel memory, then the same warp
//!    as the shear-warp engine.
//!
//! Every sum is taken in the order of `docs/datapath.md`, so the base-plane image equals the
//! shear-warp engine's bit for bit. Level slices are independent until the k-stage. Each rayon
//! task therefore emulates one slice on its own set of `N_p` lanes with their ring buffers, and
//! the k-stage runs in slice order. Neither the image nor the cycle counts depend on the number
//! of threads.

use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use crate::arith::{Arith, Arithmetic, FixedArith, FloatArith, WeightRow};
use crate::camera::Camera;
use crate::classify::Classifier;
use crate::datapath::{slice_footprint, LevelGeometry, WeightTable};
use crate::delay::{delay_lengths, DelayLine};
use crate::kernel::{Kernel, MAX_TAPS};
use crate::output::Image;
use crate::pyramid::Pyramid;
use crate::shear::{Factorization, POS_FRAC_BITS};
use crate::skew::{padded_row, SkewedMemory, MAX_PIPELINES};
use crate::timing::{frame_rate_from_cycles, frame_time_seconds, T_M_SECONDS};
use crate::warp::{BaseImage, Warp};
use crate::{Error, Result};

/// The most base-plane columns that may share one i-stage window. Columns share a window where
/// their positions clamp to the level's edge (rays that leave the volume within a kernel's
/// reach of this slice), or where rays lie closer than a voxel of a coarse level. A lane's
/// i-stage has this many multiply-add chains.
pub const MAX_WINDOW_COLUMNS: usize = 16;

/// Level slices emulated in parallel between two k-stage steps.
const SLICE_CHUNK: usize = 16;

/// Settings of the emulator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorSettings {
    pub kernel: Kernel,
    pub mip: bool,
    /// The datapath's arithmetic, as the shear-warp engine's.
    pub arith: Arith,
    /// `N_p`, the hardware pipelines (1 to 64).
    pub pipelines: usize,
}

impl Default for EmulatorSettings {
    fn default() -> Self {
        EmulatorSettings {
            kernel: Kernel::Lagrange2,
            mip: true,
            arith: Arith::F32,
            pipelines: 4,
        }
    }
}

/// What the emulated hardware did for one mip level.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LevelCounters {
    pub level: u32,
    /// Level dims in normalized order.
    pub dims: [usize; 3],
    /// Level slices streamed through the lanes.
    pub slices: u64,
    /// Voxels read from the skewed memory.
    pub voxels_read: u64,
    /// Cycles the level's slices took.
    pub cycles: u64,
    /// Ring lengths in cycles, as configured for this level (Table 2, adaptive column).
    pub j_delay: usize,
    pub k_delay: usize,
    pub left_folding_delay: usize,
    pub folding_delay: usize,
}

/// What the emulated hardware did for one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EmulatorCounts {
    pub pipelines: usize,
    /// Cycles per frame: the slices' cycles plus the fill latency.
    pub cycles: u64,
    /// Cycles from the last voxel read to the last sample composited.
    pub fill_latency: u64,
    /// Cycles in which two lanes addressed one module (must be 0).
    pub conflicts: u64,
    /// i-stage results (one per window column and row).
    pub i_outputs: u64,
    /// j-stage results (in-slice partial sums of rays).
    pub j_outputs: u64,
    /// k-stage results (samples) for rays the warp reads.
    pub samples_produced: u64,
    /// Samples composited (inside the volume, before the pixel turned opaque).
    pub samples_composited: u64,
    /// The most columns one window served in one cycle.
    pub max_columns_per_window: usize,
    pub levels: Vec<LevelCounters>,
    /// The skewed memory's footprint, every level of the pyramid the view may read (object
    /// order dims; words of one voxel each).
    pub memory: Vec<crate::skew::LevelFootprint>,
    /// Frame time and rate at `T_m = 8 ns` per cycle (Eq. 10-12).
    pub frame_seconds: f64,
    pub frame_rate_hz: f64,
    pub base_size: [usize; 2],
    pub principal_axis: usize,
}

/// Lane `p`'s position in the row at fold `c` of row `r`: the skewed read schedule.
#[inline]
pub fn lane_position(p: usize, r: usize, c: usize, n_p: usize) -> usize {
    c * n_p + (p + n_p - r % n_p) % n_p
}

/// The lane that holds position `i` of row `r`: the inverse of [`lane_position`].
#[inline]
pub fn lane_of(i: usize, r: usize, n_p: usize) -> usize {
    (i + r) % n_p
}

/// A column's i-stage data in one level slice: its first tap and its weights.
#[derive(Clone, Copy)]
struct Column<'t, W> {
    first: i64,
    weights: &'t WeightRow<W>,
}

/// Everything the lanes need about one level: its voxels laid out in the skewed modules.
struct LevelMemory<V> {
    geometry: LevelGeometry,
    /// Object-order level dims.
    object_dims: [usize; 3],
    modules: Vec<Vec<V>>,
    level: u32,
}

/// The emulated frame: the base-plane image and the counters, in `settings.arith`.
pub fn composite_base_plane(
    f: &Factorization,
    pyramid: &Pyramid,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(BaseImage, EmulatorCounts)> {
    match settings.arith {
        Arith::F32 => emulate(
            &FloatArith,
            f,
            pyramid,
            classifier,
            settings,
            needed,
            progress,
        ),
        Arith::Fixed(format) => emulate(
            &FixedArith::new(format),
            f,
            pyramid,
            classifier,
            settings,
            needed,
            progress,
        ),
    }
}

/// [`composite_base_plane`] in the arithmetic `arith`.
fn emulate<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    pyramid: &Pyramid,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(BaseImage, EmulatorCounts)> {
    let n_p = settings.pipelines;
    if n_p == 0 || n_p > MAX_PIPELINES {
        return Err(Error::InvalidSetting(format!(
            "--pipelines {n_p} must be between 1 and {MAX_PIPELINES}"
        )));
    }
    let table = WeightTable::new(settings.kernel, arith);
    let m = table.taps();
    let top = if settings.mip { pyramid.top_level() } else { 0 };
    let nk = f.dims[2] as i64;
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    let [bw, bh] = f.base_size;
    let skew = SkewedMemory::for_pyramid(n_p, pyramid.base().dims(), top + 1)?;

    // Per-pixel compositing state and the exponent of its step length (as the direct engine).
    let mut pixels = vec![arith.new_pixel(); bw * bh];
    let exponents: Vec<(f32, f32)> = (0..bw * bh)
        .map(|idx| {
            let (u, v) = f.base_position(idx % bw, idx / bw);
            f.step_exponents(classifier, u, v)
        })
        .collect();
    // The columns any row needs: the shear block computes these.
    let (col_lo, col_hi) = needed
        .iter()
        .flatten()
        .fold((usize::MAX, 0), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
    let mut counts = EmulatorCounts {
        memory: skew.footprint(),
        pipelines: n_p,
        base_size: f.base_size,
        principal_axis: f.permutation.axes[2],
        ..Default::default()
    };
    let total_slices: u64 = levels_used.len() as u64;
    for (done, &level) in levels_used.iter().enumerate() {
        // Step 0: the level in the skewed memory, and its ring lengths (Table 2).
        let memory = level_memory(arith, f, pyramid, &skew, level);
        let g = memory.geometry;
        let [ni, nj, nkl] = g.dims;
        let fold = padded_row(ni, n_p) / n_p;
        let lengths = delay_lengths([ni, nj, nkl], n_p);
        let folding = folding_delay(m, n_p);
        // The sample slices of this level and the level slices they read.
        let ks: Vec<i64> = (0..nk).filter(|&k| levels[k as usize] == level).collect();
        let footprints: Vec<(i64, usize, &WeightRow<A::W>)> = ks
            .iter()
            .map(|&k| {
                let (first, w) = slice_footprint(&table, &g, k);
                let done_at = (first + m as i64 - 1).clamp(0, nkl as i64 - 1) as usize;
                (first, done_at, w)
            })
            .collect();
        let s_lo = footprints
            .iter()
            .map(|x| x.0.clamp(0, nkl as i64 - 1))
            .min()
            .unwrap_or(0) as usize;
        let s_hi = footprints.iter().map(|x| x.1).max().unwrap_or(0);
        let mut level_counters = LevelCounters {
            level,
            dims: g.dims,
            j_delay: lengths.j_delay,
            k_delay: lengths.k_delay,
            left_folding_delay: lengths.left_folding,
            folding_delay: folding,
            ..Default::default()
        };
        // The k-delay: the in-slice partial sums of the last M level slices, by base pixel.
        let mut planes: Vec<(usize, Vec<A::V>)> = Vec::new();
        // A fixed chunk of slices per parallel step (not one tied to the thread count), so the
        // opacity snapshot, and with it every counter, is the same on any number of threads.
        let chunk = SLICE_CHUNK;
        let mut s0 = s_lo;
        while s0 <= s_hi {
            let s1 = (s0 + chunk).min(s_hi + 1);
            // Steps 1-4, one level slice per task: memory, shear block, i-stage, j-stage.
            let opaque: Vec<bool> = pixels.iter().map(|p| arith.is_opaque(p)).collect();
            let slices: Vec<SliceResult<A::V>> = (s0..s1)
                .into_par_iter()
                .map(|s| {
                    // The sample slices that read level slice s: only rays inside the volume
                    // at one of them need its partial sums.
                    let users = ks.iter().zip(&footprints).filter(|(_, fp)| {
                        (fp.0.clamp(0, nkl as i64 - 1) as usize) <= s && s <= fp.1
                    });
                    let (k_min, k_max) = users.fold((i64::MAX, i64::MIN), |(lo, hi), (&k, _)| {
                        (lo.min(k), hi.max(k))
                    });
                    let job = SliceJob {
                        s,
                        k_range: (k_min, k_max),
                        cols: (col_lo, col_hi),
                    };
                    emulate_slice(arith, f, &table, &memory, &skew, n_p, &job, needed, &opaque)
                })
                .collect();
            for (s, result) in (s0..s1).zip(slices) {
                if result.max_columns > MAX_WINDOW_COLUMNS {
                    return Err(Error::InvalidSetting(format!(
                        "the emulator's i-stage serves at most {MAX_WINDOW_COLUMNS} rays per \
                         window, and this view puts {} in one (level {level}, slice {s}); \
                         use --engine shearwarp",
                        result.max_columns
                    )));
                }
                counts.conflicts += result.conflicts;
                counts.i_outputs += result.i_outputs;
                counts.j_outputs += result.j_outputs;
                counts.max_columns_per_window =
                    counts.max_columns_per_window.max(result.max_columns);
                level_counters.voxels_read += result.reads;
                level_counters.cycles += (nj * fold) as u64;
                level_counters.slices += 1;
                planes.retain(|(t, _)| t + m > s);
                planes.push((s, result.partials));
                // Step 5: the k-stage for the sample slices that complete at this slice.
                let plane = |t: usize| {
                    &planes
                        .iter()
                        .find(|(q, _)| *q == t)
                        .expect("k-delay holds the slice")
                        .1
                };
                for (&k, &(first, done_at, wk)) in ks.iter().zip(&footprints) {
                    if done_at != s {
                        continue;
                    }
                    let taps: Vec<&Vec<A::V>> = (0..m)
                        .map(|n| plane((first + n as i64).clamp(0, nkl as i64 - 1) as usize))
                        .collect();
                    let (produced, composited) = k_stage(
                        arith,
                        f,
                        classifier,
                        needed,
                        &mut pixels,
                        &exponents,
                        &taps,
                        wk,
                        k,
                        nk,
                    );
                    counts.samples_produced += produced;
                    counts.samples_composited += composited;
                }
            }
            s0 = s1;
        }
        counts.levels.push(level_counters);
        progress(1, total_slices.max(1));
        let _ = done;
    }
    // The pipeline drains: i-stage registers, folding delay, j-, k-stage, classify, composite.
    counts.fill_latency = (m + folding_delay(m, n_p) + 4) as u64;
    counts.cycles = counts.levels.iter().map(|l| l.cycles).sum::<u64>() + counts.fill_latency;
    counts.frame_seconds = frame_time_seconds(counts.cycles, T_M_SECONDS);
    counts.frame_rate_hz = frame_rate_from_cycles(counts.cycles, T_M_SECONDS);
    let mut base = BaseImage::new(bw, bh);
    for (b, row) in needed.iter().enumerate() {
        if let Some((lo, hi)) = row {
            for a in *lo..=*hi {
                base.pixels[b * bw + a] = arith.rgba(&pixels[b * bw + a]);
            }
        }
    }
    Ok((base, counts))
}

/// The folding delay in cycles: how many folds a window of `m` taps can span beyond its own
/// (1 whenever `m <= N_p + 1`, as in Table 2).
pub fn folding_delay(m: usize, n_p: usize) -> usize {
    (m - 1).div_ceil(n_p)
}

/// Lays level `level` out in the skewed modules (object order) and describes it in normalized
/// order.
fn level_memory<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    pyramid: &Pyramid,
    skew: &SkewedMemory,
    level: u32,
) -> LevelMemory<A::V> {
    let vol = pyramid.level(level);
    let data = vol.data();
    let values: Vec<A::V> = (0..vol.len())
        .map(|i| arith.voxel(data.get_f32(i)))
        .collect();
    LevelMemory {
        geometry: LevelGeometry::new(f, level, f.permutation.permute(vol.dims())),
        object_dims: vol.dims(),
        modules: skew.store(level, &values),
        level,
    }
}

/// A base row whose j-stage completes at some row: (base row, first j-tap, weights).
type RayRow<'t, W> = (usize, i64, &'t WeightRow<W>);

/// What one level slice produced.
struct SliceResult<V> {
    /// In-slice partial sums `b` by base pixel (NaN where not computed: rays outside the
    /// volume at every sample slice that reads this level slice).
    partials: Vec<V>,
    reads: u64,
    conflicts: u64,
    i_outputs: u64,
    j_outputs: u64,
    max_columns: usize,
}

/// Which level slice to emulate, the sample slices that read it, and the base columns the
/// warp reads.
struct SliceJob {
    s: usize,
    k_range: (i64, i64),
    cols: (usize, usize),
}

/// True when the ray through base position `p` (`u` or `v`) lies on the box of voxel centres along `axis`
/// at some sample slice in `k_range`: the edge rule of the k-stage, applied ahead.
fn inside_somewhere(f: &Factorization, p: i64, axis: usize, k_range: (i64, i64)) -> bool {
    (k_range.0..=k_range.1).any(|k| f.position_inside(axis, f.axis_position(p, axis, k)))
}

/// One lane: its voxel history (folding and left-folding delays) and its j-delay rings.
struct Lane<V> {
    history: DelayLine<V>,
    j_rings: Vec<DelayLine<[V; MAX_WINDOW_COLUMNS]>>,
}

/// Emulates level slice `s` cycle by cycle on `N_p` lanes (steps 1-4 of the module).
#[allow(clippy::too_many_arguments)]
fn emulate_slice<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    table: &WeightTable<A::W>,
    memory: &LevelMemory<A::V>,
    skew: &SkewedMemory,
    n_p: usize,
    job: &SliceJob,
    needed: &[Option<(usize, usize)>],
    opaque: &[bool],
) -> SliceResult<A::V> {
    let (s, (col_lo, col_hi)) = (job.s, job.cols);
    let g = memory.geometry;
    let [ni, nj, _] = g.dims;
    let m = table.taps();
    let px = padded_row(ni, n_p);
    let fold = px / n_p;
    let folding = folding_delay(m, n_p);
    let [bw, bh] = f.base_size;
    let mut result = SliceResult {
        partials: vec![A::V::default(); bw * bh],
        reads: 0,
        conflicts: 0,
        i_outputs: 0,
        j_outputs: 0,
        max_columns: 0,
    };
    // Step 2: the shear block. Doubled positions walk by DDA along columns and rows.
    let depth2 = g.slice_depth2(s as i64);
    let mut columns: Vec<(usize, Column<A::W>)> = Vec::new();
    if col_lo <= col_hi {
        let (u0, _) = f.base_position(col_lo, 0);
        let step = (2i64 << POS_FRAC_BITS) + depth2 * f.delta_q;
        let mut x2 = (u0 << (POS_FRAC_BITS + 1)) + depth2 * (f.delta_q * u0 + f.g_q[0]);
        for a in col_lo..=col_hi {
            let (u, _) = f.base_position(a, 0);
            if inside_somewhere(f, u, 0, job.k_range) {
                let (first, weights) = table.footprint(g.scale_up(x2 >> 1, 0));
                columns.push((a, Column { first, weights }));
            }
            x2 += step;
        }
    }
    // Windows: the columns whose first tap sits at each ring position.
    let mut window_columns: Vec<Vec<usize>> = vec![Vec::new(); px];
    for (idx, (_, col)) in columns.iter().enumerate() {
        window_columns[col.first.rem_euclid(px as i64) as usize].push(idx);
    }
    result.max_columns = window_columns.iter().map(Vec::len).max().unwrap_or(0);
    if result.max_columns > MAX_WINDOW_COLUMNS {
        return result;
    }
    // Rays by the row at which their j-stage completes.
    let mut completing: Vec<Vec<RayRow<A::W>>> = vec![Vec::new(); nj];
    {
        let (_, v0) = f.base_position(0, 0);
        let step = (2i64 << POS_FRAC_BITS) + depth2 * f.delta_q;
        let mut y2 = (v0 << (POS_FRAC_BITS + 1)) + depth2 * (f.delta_q * v0 + f.g_q[1]);
        for (b, row) in needed.iter().enumerate().take(bh) {
            let (_, v) = f.base_position(0, b);
            if row.is_some() && inside_somewhere(f, v, 1, job.k_range) {
                let (first, weights) = table.footprint(g.scale_up(y2 >> 1, 1));
                let done_at = (first + m as i64 - 1).clamp(0, nj as i64 - 1) as usize;
                completing[done_at].push((b, first, weights));
            }
            y2 += step;
        }
    }
    // The lanes and their rings, sized for this level.
    let history_depth = fold + folding + m + 1;
    let mut lanes: Vec<Lane<A::V>> = (0..n_p)
        .map(|_| Lane {
            history: DelayLine::new(history_depth),
            j_rings: (0..m.saturating_sub(1))
                .map(|_| DelayLine::new(fold))
                .collect(),
        })
        .collect();
    let perm = f.permutation;
    let nk_obj = memory.object_dims[perm.axes[2]];
    let mut used = vec![false; n_p];
    let mut outs: Vec<Vec<[A::V; MAX_WINDOW_COLUMNS]>> =
        vec![vec![[A::V::default(); MAX_WINDOW_COLUMNS]; m]; n_p];
    let total_cycles = nj * fold + folding;
    for t in 0..total_cycles {
        let (r, c) = (t / fold, t % fold);
        // Step 1: memory. Every lane reads its position of this row; padding is a bubble.
        used.fill(false);
        for (p, lane) in lanes.iter_mut().enumerate() {
            let mut value = A::V::default();
            if r < nj {
                let i = lane_position(p, r, c, n_p);
                if i < ni {
                    let mut o = [0usize; 3];
                    o[perm.axes[0]] = i;
                    o[perm.axes[1]] = r;
                    o[perm.axes[2]] = if perm.flip { nk_obj - 1 - s } else { s };
                    let addr = skew.address(memory.level, o[0], o[1], o[2]);
                    if std::mem::replace(&mut used[addr.module], true) {
                        result.conflicts += 1;
                    }
                    value = memory.modules[addr.module][addr.index];
                    result.reads += 1;
                }
            }
            lane.history.step(value);
        }
        // Steps 3-4: the windows of fold c - folding complete now (possibly of the last row).
        let Some(done) = t.checked_sub(folding) else {
            continue;
        };
        let (r_w, c_w) = (done / fold, done % fold);
        // The j-delay outputs this cycle, before any ring steps.
        for (p, lane) in lanes.iter().enumerate() {
            for (n, ring) in lane.j_rings.iter().enumerate() {
                outs[(p + 1) % n_p][n + 1] = ring.peek();
            }
        }
        // The lane index is the hardware's: it selects the window, the rings and the taps.
        #[allow(clippy::needless_range_loop)]
        for p in 0..n_p {
            let w = lane_position(p, r_w, c_w, n_p);
            // i-stage: the window's taps through sideways passing, folding and left-folding
            // delays; selectors clamp taps beyond the edge.
            let mut a_now = [A::V::default(); MAX_WINDOW_COLUMNS];
            let cols = &window_columns[w];
            for (slot, &idx) in cols.iter().take(MAX_WINDOW_COLUMNS).enumerate() {
                let col = columns[idx].1;
                let mut taps = [A::V::default(); MAX_TAPS];
                for (l, tap) in taps[..m].iter_mut().enumerate() {
                    let q = (col.first + l as i64).clamp(0, ni as i64 - 1) as usize;
                    let read_at = r_w * fold + q / n_p;
                    *tap = lanes[lane_of(q, r_w, n_p)].history.tap(t - read_at);
                }
                a_now[slot] = arith.dot(col.weights.as_slice(), &taps[..m]);
                result.i_outputs += 1;
            }
            outs[p][0] = a_now;
            // j-stage: the rays that complete at this row combine their last M rows.
            for &(b, first, wj) in &completing[r_w] {
                let Some((lo, hi)) = needed[b] else { continue };
                for (slot, &idx) in cols.iter().take(MAX_WINDOW_COLUMNS).enumerate() {
                    let a = columns[idx].0;
                    if a < lo || a > hi || opaque[b * bw + a] {
                        continue;
                    }
                    let mut rows = [A::V::default(); MAX_TAPS];
                    for (mm, row) in rows[..m].iter_mut().enumerate() {
                        let q = (first + mm as i64).clamp(0, nj as i64 - 1) as usize;
                        *row = outs[p][r_w - q][slot];
                    }
                    result.partials[b * bw + a] = arith.dot(wj.as_slice(), &rows[..m]);
                    result.j_outputs += 1;
                }
            }
        }
        // The rings step: lane p's ring n takes what its stage n saw (sideways next row).
        for (p, lane) in lanes.iter_mut().enumerate() {
            for (n, ring) in lane.j_rings.iter_mut().enumerate() {
                ring.step(outs[p][n]);
            }
        }
    }
    result
}

/// The k-stage of one sample slice `k`: for every needed pixel, the sample from the in-slice
/// partial sums of its `M` level slices, then classification and compositing. Returns
/// (samples produced, samples composited).
#[allow(clippy::too_many_arguments)]
fn k_stage<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    classifier: &Classifier,
    needed: &[Option<(usize, usize)>],
    pixels: &mut [A::Pixel],
    exponents: &[(f32, f32)],
    taps: &[&Vec<A::V>],
    wk: &WeightRow<A::W>,
    k: i64,
    nk: i64,
) -> (u64, u64) {
    let [bw, _] = f.base_size;
    let rows: Vec<(u64, u64)> = pixels
        .par_chunks_mut(bw)
        .enumerate()
        .map(|(b, row)| {
            let Some((lo, hi)) = needed[b] else {
                return (0, 0);
            };
            let (mut produced, mut composited) = (0, 0);
            for (a, pixel) in row.iter_mut().enumerate().take(hi + 1).skip(lo) {
                if arith.is_opaque(pixel) {
                    continue;
                }
                let idx = b * bw + a;
                let mut bs = [A::V::default(); MAX_TAPS];
                for (n, tap) in taps.iter().enumerate() {
                    bs[n] = tap[idx];
                }
                let sample = arith.dot(wk.as_slice(), &bs[..taps.len()]);
                produced += 1;
                // The edge rule on the level-0 sample position, as the direct engine.
                let (u, v) = f.base_position(a, b);
                if !f.sample_inside(u, v, k) {
                    continue;
                }
                let (r_full, r_half) = exponents[idx];
                let r = crate::classify::slice_exponent(k, nk, r_full, r_half);
                arith.composite(pixel, classifier, sample, r);
                composited += 1;
            }
            (produced, composited)
        })
        .collect();
    rows.iter()
        .fold((0, 0), |acc, r| (acc.0 + r.0, acc.1 + r.1))
}

/// Renders with the emulator: factor, emulate the base plane, warp (as the shear-warp engine).
pub fn render(
    pyramid: &Pyramid,
    camera: &Camera,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, EmulatorCounts)> {
    let volume: &Arc<crate::Volume> = pyramid.base();
    let f = Factorization::new(volume.dims(), volume.spacing(), camera)?;
    let warp = Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let (base, counts) =
        composite_base_plane(&f, pyramid, classifier, settings, &needed, progress)?;
    Ok((warp.warp(&base), counts))
}

/// A voxel's logical address `(i, j, k)` in the i-stage trace (`v_ijk` in Table 1).
pub type VoxelLabel = [usize; 3];

/// One lane's i-stage registers at one time of the trace: `W0-D` (the voxel just read) and
/// the partial sums `W_l-c`, each the taps it has gathered so far (`None` before the pipeline
/// is full, `(-, -, -)` in Table 1), with the taps not yet added as `0`.
#[derive(Clone, Debug, PartialEq)]
pub struct LaneRegisters {
    pub w0_d: Option<VoxelLabel>,
    /// `stages[l]` is `W_l-c`: `M` entries, `Some(v)` for a tap added, `None` for a `0`.
    pub stages: Vec<Option<Vec<Option<VoxelLabel>>>>,
}

/// The i-stage registers of every lane at time `t` (1-based, as the paper counts).
#[derive(Clone, Debug, PartialEq)]
pub struct TraceStep {
    pub time: usize,
    pub lanes: Vec<LaneRegisters>,
}

/// Traces the i-stage of `n_p` lanes for `times` cycles while level slices of `dims`
/// (normalized order, level 0, an axis-aligned view) stream in: the register view of
/// Table 1. The window of lane `p` started at time `tau` adds tap `l` from lane `p + l`
/// (sideways, cyclically) and sits in `W_l-c` at time `tau + 1 + l`.
///
/// The ring wraps round at the slice edge: at `V = N_p = 4` lane 3's `W2-c` at time 5 holds
/// `(v210, v310, v010)`, whose last tap is the row's first voxel, not a neighbour. The
/// emulator's selectors mask exactly these taps: a tap whose position lies past the row's
/// last voxel takes the edge voxel instead (clamp to edge), and a window that starts before
/// the row takes the first voxel, so the images equal the direct computation.
pub fn trace_i_stage(dims: [usize; 3], n_p: usize, taps: usize, times: usize) -> Vec<TraceStep> {
    let [ni, nj, nk] = dims;
    let fold = padded_row(ni, n_p) / n_p;
    let mut history: Vec<DelayLine<Option<VoxelLabel>>> =
        (0..n_p).map(|_| DelayLine::new(taps + 1)).collect();
    let mut steps = Vec::with_capacity(times);
    for t in 1..=times {
        // The read of this time: the same skewed schedule as the emulator.
        let cycle = t - 1;
        let (s, r, c) = (cycle / (nj * fold), cycle / fold % nj, cycle % fold);
        let mut lanes = Vec::with_capacity(n_p);
        for (p, h) in history.iter_mut().enumerate() {
            let i = lane_position(p, r, c, n_p);
            let label = (s < nk && i < ni).then_some([i, r, s]);
            h.step(label);
            lanes.push(LaneRegisters {
                w0_d: label,
                stages: Vec::new(),
            });
        }
        // The partial sums: W_l-c holds the window started at tau = t - 1 - l.
        for p in 0..n_p {
            let stages = (0..taps)
                .map(|l| {
                    let age = l + 1;
                    (t > age).then(|| {
                        (0..taps)
                            .map(|q| (q <= l).then(|| history[(p + q) % n_p].tap(age)).flatten())
                            .collect()
                    })
                })
                .collect();
            lanes[p].stages = stages;
        }
        steps.push(TraceStep { time: t, lanes });
    }
    steps
}

/// The paper's notation for a voxel: `v` and the three indices, `v310`.
pub fn label_name(v: &VoxelLabel) -> String {
    format!("v{}{}{}", v[0], v[1], v[2])
}

/// The paper's notation for a partial sum: `(v000, v100, 0)`, or `(-, -, -)` when empty.
pub fn stage_name(stage: &Option<Vec<Option<VoxelLabel>>>, taps: usize) -> String {
    match stage {
        None => format!("({})", vec!["-"; taps].join(", ")),
        Some(t) => format!(
            "({})",
            t.iter()
                .map(|x| x.as_ref().map_or("0".to_string(), label_name))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}
