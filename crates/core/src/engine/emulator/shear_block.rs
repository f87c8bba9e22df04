//! Step 2: the shear block (§5.1, "carried out on the fly at the shear block ... using DDA").
//!
//! For one level slice it computes, by incremental adds of the doubled fixed-point positions
//! (`docs/datapath.md`), each base-plane column's first i-tap and weights and each base-plane
//! row's first j-tap and weights, and from them the i-stage's schedule:
//!
//! - the **window slot** of a column: the ring position whose lane starts the column's window.
//!   A window of first tap `f` in `0..px` sits at `f`; one that starts left of the row
//!   (`-px <= f < 0`) wraps round to `px + f`, the row's last folds, so that the taps it needs
//!   from the row's first folds have been read (the left-folding delay brings them); one that
//!   starts further out sits in the first or last fold. A slot is always `f mod N_p`, so tap `l`
//!   always comes from the lane `l` places round the ring.
//! - the **tap source** of each tap: which delay of the lane the value entered the ring through
//!   (direct or `d` cycles of folding delay, or the left-folding delay and `d` more), or, where
//!   the tap lies beyond the row's edge, the selector's edge register (clamp to edge).
//! - the **rays completing** at each row, for the j-stage, and the **sample slices completing**
//!   at this level slice, for the k-stage.

use crate::datapath::arith::WeightRow;
use crate::datapath::kernel::MAX_TAPS;
use crate::datapath::sample::{LevelGeometry, WeightTable};
use crate::geometry::shear::Factorization;

/// Where tap `l` of a window comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TapSource {
    /// From the sideways ring, having entered it through delay path `path` of its lane:
    /// `0..=folding` cycles of folding delay, or `folding + 1 + d`: the left-folding delay and
    /// `d` cycles of folding delay after it.
    Ring(u8),
    /// Beyond the row's first voxel: the selector takes the left edge register.
    LeftEdge,
    /// Beyond the row's last voxel: the selector takes the right edge register.
    RightEdge,
}

/// A base-plane column's i-stage data in one level slice.
#[derive(Clone, Copy)]
pub(crate) struct Column<'t, W> {
    /// The base-plane column.
    pub a: u32,
    pub weights: &'t WeightRow<W>,
    pub src: [TapSource; MAX_TAPS],
}

/// A base-plane row whose j-stage completes at some level row: (base row, first j-tap, weights).
pub(crate) type RayRow<'t, W> = (u32, i64, &'t WeightRow<W>);

/// A sample slice whose k-stage completes at this level slice: (k, first level slice, weights).
pub(crate) type Fire<'t, W> = (i64, i64, &'t WeightRow<W>);

/// The shear block's output for one level slice.
pub(crate) struct SliceBlock<'t, W> {
    /// The level slice.
    pub s: usize,
    /// Columns in slot order; `slot_start[w]..slot_start[w + 1]` are slot `w`'s.
    pub columns: Vec<Column<'t, W>>,
    pub slot_start: Vec<u32>,
    /// Rays by the row at which their j-stage completes (`row_start` as `slot_start`).
    pub rows: Vec<RayRow<'t, W>>,
    pub row_start: Vec<u32>,
    /// The sample slices whose k-stage completes at this slice, in order.
    pub fires: Vec<Fire<'t, W>>,
    /// The most columns in one slot.
    pub max_columns: usize,
}

impl<W> SliceBlock<'_, W> {
    #[inline]
    pub fn slot(&self, w: usize) -> &[Column<'_, W>] {
        &self.columns[self.slot_start[w] as usize..self.slot_start[w + 1] as usize]
    }
    #[inline]
    pub fn completing(&self, r: usize) -> &[RayRow<'_, W>] {
        &self.rows[self.row_start[r] as usize..self.row_start[r + 1] as usize]
    }
}

/// The i-stage's ring geometry of one level: what the slot and tap-source rules need.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Ring {
    pub n_p: usize,
    /// Row length in voxels, padded row, folds per row.
    pub ni: usize,
    pub px: usize,
    pub fold: usize,
    pub taps: usize,
    pub folding: usize,
    /// With selectors off (Fig. 5 has none), taps beyond the row read whatever the ring holds.
    pub selectors: bool,
}

impl Ring {
    /// The slot of a window whose first tap is `first` (see the module docs).
    pub fn slot_of(&self, first: i64) -> usize {
        let (px, n_p) = (self.px as i64, self.n_p as i64);
        let w = if (0..px).contains(&first) {
            first
        } else if first >= px {
            px - n_p + first.rem_euclid(n_p)
        } else if first >= -px {
            px + first
        } else {
            first.rem_euclid(n_p)
        };
        w as usize
    }

    /// The sources of the taps of a window whose first tap is `first`.
    pub fn sources(&self, first: i64) -> [TapSource; MAX_TAPS] {
        let slot = self.slot_of(first) as i64;
        let (n_p, fold, folding) = (self.n_p as i64, self.fold as i64, self.folding as i64);
        let mut src = [TapSource::LeftEdge; MAX_TAPS];
        for (l, s) in src.iter_mut().enumerate().take(self.taps) {
            let x = first + l as i64;
            if self.selectors && x < 0 {
                *s = TapSource::LeftEdge;
                continue;
            }
            if self.selectors && x > self.ni as i64 - 1 {
                *s = TapSource::RightEdge;
                continue;
            }
            // The tap entered the ring at the window's start, d cycles after it was read.
            let mut d = slot / n_p + folding - x.div_euclid(n_p);
            if !self.selectors {
                // The raw ring of Fig. 5 and Table 1: with one fold per row a tap past the row
                // is the lane's voxel of this fold (the wrap-around Table 1 shows).
                d = d.clamp(0, folding);
            }
            *s = if (0..=folding).contains(&d) {
                TapSource::Ring(d as u8)
            } else if (fold..=fold + folding).contains(&d) {
                TapSource::Ring((folding + 1 + d - fold) as u8)
            } else {
                unreachable!("tap {l} of window {first}: delay {d} (fold {fold})")
            };
        }
        src
    }

    /// The delay paths of a lane: `0..=folding` and `folding + 1 + (0..=folding)`.
    pub fn paths(&self) -> usize {
        2 * (self.folding + 1)
    }
}

/// The inputs of the shear block for one level slice.
pub(crate) struct ShearInputs<'a, 't, W> {
    pub f: &'a Factorization,
    pub table: &'t WeightTable<W>,
    pub geometry: &'a LevelGeometry,
    pub ring: Ring,
    /// The sample slices of this level: (k, first level slice, last level slice, weights).
    pub ks: &'a [(i64, i64, usize, &'t WeightRow<W>)],
    /// The base columns any row needs, and the columns each row needs.
    pub cols: (usize, usize),
    pub needed: &'a [Option<(usize, usize)>],
}

/// The shear block's work for level slice `s` (the DDA of each axis, then the schedules).
pub(crate) fn shear_slice<'t, W: Copy>(
    inp: &ShearInputs<'_, 't, W>,
    s: usize,
) -> SliceBlock<'t, W> {
    let (f, g, ring) = (inp.f, inp.geometry, inp.ring);
    let [_, nj, nkl] = g.dims;
    let m = ring.taps;
    // The sample slices that read level slice s: only rays inside the volume at one of them
    // need its partial sums.
    let clamp_k = |x: i64| x.clamp(0, nkl as i64 - 1) as usize;
    let (k_lo, k_hi) = inp
        .ks
        .iter()
        .filter(|&&(_, first, last, _)| clamp_k(first) <= s && s <= last)
        .fold((i64::MAX, i64::MIN), |(lo, hi), &(k, ..)| {
            (lo.min(k), hi.max(k))
        });
    let inside_somewhere = |p: i64, axis: usize| {
        (k_lo..=k_hi).any(|k| f.position_inside(axis, f.axis_position(p, axis, k)))
    };
    let depth2 = g.slice_depth2(s as i64);
    // Columns: DDA along u.
    let mut by_slot: Vec<(usize, Column<'t, W>)> = Vec::new();
    let (col_lo, col_hi) = inp.cols;
    dda(f, 0, depth2, col_lo..col_hi + 1, |a, u, x2| {
        if inside_somewhere(u, 0) {
            let (first, weights) = inp.table.footprint(g.scale_up(f.ray_from_numerator(x2), 0));
            let column = Column {
                a: a as u32,
                weights,
                src: ring.sources(first),
            };
            by_slot.push((ring.slot_of(first), column));
        }
    });
    by_slot.sort_by_key(|&(w, c)| (w, c.a));
    let slot_start = bucket_starts(by_slot.iter().map(|&(w, _)| w), ring.px);
    let max_columns = (0..ring.px)
        .map(|w| (slot_start[w + 1] - slot_start[w]) as usize)
        .max()
        .unwrap_or(0);
    let columns = by_slot.into_iter().map(|(_, c)| c).collect();
    // Rows: DDA along v; each ray row completes its j-stage at its last (clamped) tap row.
    let mut by_row: Vec<(usize, RayRow<'t, W>)> = Vec::new();
    let rows_needed = inp.needed.len().min(f.base_size[1]);
    dda(f, 1, depth2, 0..rows_needed, |b, v, y2| {
        if inp.needed[b].is_some() && inside_somewhere(v, 1) {
            let (first, weights) = inp.table.footprint(g.scale_up(f.ray_from_numerator(y2), 1));
            let done_at = (first + m as i64 - 1).clamp(0, nj as i64 - 1) as usize;
            by_row.push((done_at, (b as u32, first, weights)));
        }
    });
    by_row.sort_by_key(|&(r, (b, ..))| (r, b));
    let row_start = bucket_starts(by_row.iter().map(|&(r, _)| r), nj);
    let rows = by_row.into_iter().map(|(_, r)| r).collect();
    // The k-stage: the sample slices whose last (clamped) level slice is s.
    let fires = inp
        .ks
        .iter()
        .filter(|&&(_, _, last, _)| last == s)
        .map(|&(k, first, _, w)| (k, first, w))
        .collect();
    SliceBlock {
        s,
        columns,
        slot_start,
        rows,
        row_start,
        fires,
        max_columns,
    }
}

/// The shear block of Fig. 5's special case for the trace: one window per ring position, its
/// first tap at the position, with `weights`; no rays for the j- and k-stages.
pub(crate) fn paper_slice<'t, W>(
    ring: Ring,
    s: usize,
    rows: usize,
    weights: &'t WeightRow<W>,
) -> SliceBlock<'t, W> {
    let columns = (0..ring.px)
        .map(|w| Column {
            a: w as u32,
            weights,
            src: ring.sources(w as i64),
        })
        .collect();
    SliceBlock {
        s,
        columns,
        slot_start: (0..=ring.px as u32).collect(),
        rows: Vec::new(),
        row_start: vec![0; rows + 1],
        fires: Vec::new(),
        max_columns: 1,
    }
}

/// The shear block's DDA along base axis `axis` (0: u, 1: v) over the base indices `range`:
/// `visit(index, base position, ray numerator)`, the numerator stepped by one increment per
/// index (no multiply per ray), exactly the direct engine's `ray_numerator` of each position.
fn dda(
    f: &Factorization,
    axis: usize,
    depth2: i64,
    range: std::ops::Range<usize>,
    mut visit: impl FnMut(usize, i64, i64),
) {
    if range.is_empty() {
        return;
    }
    let position = |i: usize| {
        let (u, v) = if axis == 0 {
            f.base_position(i, 0)
        } else {
            f.base_position(0, i)
        };
        [u, v][axis]
    };
    let step = f.ray_numerator_step(depth2);
    let mut numerator = f.ray_numerator(position(range.start), axis, depth2);
    for i in range {
        visit(i, position(i), numerator);
        numerator += step;
    }
}

/// Where each bucket starts in a list sorted by bucket: `starts[b]..starts[b + 1]` holds the
/// entries of bucket `b` (of `buckets`), counted from their `keys`.
fn bucket_starts(keys: impl Iterator<Item = usize>, buckets: usize) -> Vec<u32> {
    let mut starts = vec![0u32; buckets + 1];
    for k in keys {
        starts[k + 1] += 1;
    }
    for b in 0..buckets {
        starts[b + 1] += starts[b];
    }
    starts
}
