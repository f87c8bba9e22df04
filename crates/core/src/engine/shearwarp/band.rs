//! Steps 2-4 of the engine (`shearwarp/mod.rs`) for one band of base rows: the ring of level slices,
//! and per sample slice and row the chunks to work on, the partial sums they need, and their
//! compositing.

// The loops index several parallel bit arrays (work, live, done, visible) by one word.
#![allow(clippy::needless_range_loop)]

use super::layout::{CHUNK, ROW_PAD};
use super::{Frame, SliceTables};
use crate::data::prepare::Occupancy;
use crate::data::prepare::SliceLevel;
use crate::datapath::arith::Arithmetic;
use crate::datapath::classify::{slice_weight, Classifier, ProjectionMode, SubSteps};
use crate::datapath::kernel::MAX_TAPS;
use crate::datapath::sample::WeightTable;
use crate::engine::shearwarp::lanes::{Lanes, Liveness, RowTaps, RowUse, Segments, ShadeRow};
use crate::engine::shearwarp::ShearWarpSettings;
use crate::geometry::shear::Factorization;

/// Floats of slack after each converted row, so vector loads of 32 taps stay in it.
pub const ROW_SLACK: usize = 32;

/// What one band counted.
#[derive(Default)]
pub(super) struct BandCounts {
    pub samples: u64,
    pub composited: u64,
    pub computed: u64,
    pub skipped_empty: u64,
    pub skipped_opaque: u64,
    pub partials: u64,
}

/// One level slice in a band's ring (Step 3 of the engine).
struct Entry<V> {
    key: Option<(u32, usize)>,
    /// Converted rows `jlo .. jlo + converted.len()` of the level slice.
    jlo: usize,
    scratch: Vec<V>,
    converted: Vec<bool>,
    /// `b` of the band's rays: `b[row * span + c]`, valid where `done` has the chunk's bit.
    b: Vec<V>,
    done: Vec<u64>,
    /// With lanes that split the partial sums ([`Lanes::SPLIT_PASSES`]), the i pass of the
    /// converted rows, `i_pass[slot * span + c]`, valid where `i_done[slot * chunk_words ..]`
    /// has the chunk's bit: the band's base rows that read one voxel row share it.
    i_pass: Vec<V>,
    i_done: Vec<u64>,
    /// Value rows a gradient field's rows are computed from ([`Field::row_into`]).
    tmp: Vec<f32>,
}

impl<V: Copy + Default> Entry<V> {
    /// An empty entry for `rows` band rows of `span` columns, `chunk_words` words of chunk
    /// bits a row.
    fn new(rows: usize, span: usize, chunk_words: usize) -> Entry<V> {
        Entry {
            key: None,
            jlo: 0,
            scratch: Vec::new(),
            converted: Vec::new(),
            b: vec![V::default(); rows * span],
            done: vec![0; rows * chunk_words],
            i_pass: Vec::new(),
            i_done: Vec::new(),
            tmp: Vec::new(),
        }
    }

    /// The entry now holds level slice `key`, rows `jlo ..= jhi` (none converted yet) and no
    /// partial sums.
    fn load(
        &mut self,
        key: (u32, usize),
        (jlo, jhi): (usize, usize),
        row_len: usize,
        (split, span, chunk_words): (bool, usize, usize),
    ) {
        self.key = Some(key);
        self.jlo = jlo;
        self.converted.clear();
        self.converted.resize(jhi + 1 - jlo, false);
        self.scratch
            .resize(self.converted.len() * row_len, V::default());
        self.done.fill(0);
        if split {
            self.i_pass
                .resize(self.converted.len() * span, V::default());
            self.i_done.clear();
            self.i_done.resize(self.converted.len() * chunk_words, 0);
        }
    }
}

/// The chunks of `wanted` not in `done` into `new`, and marks them done; true if any.
fn take_new(wanted: &[u64], done: &mut [u64], new: &mut [u64]) -> bool {
    let mut any = false;
    for ((n, d), &w) in new.iter_mut().zip(done.iter_mut()).zip(wanted) {
        *n = w & !*d;
        *d |= *n;
        any |= *n != 0;
    }
    any
}

/// Sets bits `lo ..= hi` of `words` (and clears the others).
fn set_range(words: &mut [u64], lo: usize, hi: usize) {
    words.fill(0);
    set_bits(words, lo, hi);
}

/// Steps 2-4 of the engine for base rows `b0 .. b0 + rows`, into `out`.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub(super) fn composite_band<A: Arithmetic, L: Lanes<A>>(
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
    let ctx = BandContext {
        arith,
        lanes,
        frame,
        table,
        classifier,
        settings,
    };
    let Some(mut band) = Band::new(&ctx, b0, rows) else {
        return BandCounts::default();
    };
    for k in 0..frame.f.dims[2] as i64 {
        let Some((r_lo, r_hi)) = band.slice_rows(&ctx, k) else {
            continue;
        };
        // Step 3: the ring holds the level slices of this sample slice's k pass.
        band.fill_ring(&ctx, k);
        // Step 4: per row, the chunks to work on, their partial sums, their compositing.
        let sl = &frame.slices[k as usize];
        for b in r_lo..=r_hi {
            let on = |rows: Option<(usize, usize)>| rows.is_some_and(|(a, z)| (a..=z).contains(&b));
            let cols = sl.cols.filter(|_| on(sl.rows));
            if let Some(cols) = band.row_work(&ctx, k, b, cols) {
                band.row_partials(&ctx, k, b);
                band.composite_row(&ctx, k, b, cols, false);
            }
            // A brick's samples that start its next slice's segments: computed, not composited.
            let Some((feed, _)) = sl.feed.filter(|&(_, rows)| on(Some(rows))) else {
                continue;
            };
            for part in outside(feed, cols) {
                if let Some(part) = band.row_work(&ctx, k, b, Some(part)) {
                    band.row_partials(&ctx, k, b);
                    band.composite_row(&ctx, k, b, part, true);
                }
            }
        }
    }
    band.finish(&ctx, out)
}

/// The parts of interval `a` outside interval `b`: none, one or two.
fn outside(a: (usize, usize), b: Option<(usize, usize)>) -> impl Iterator<Item = (usize, usize)> {
    let (below, above) = match b {
        None => (Some(a), None),
        Some((lo, hi)) => (
            (a.0 < lo).then(|| (a.0, a.1.min(lo - 1))),
            (a.1 > hi).then(|| (a.0.max(hi + 1), a.1)),
        ),
    };
    below.into_iter().chain(above)
}

/// What every step of a band reads: the engine's frame and settings.
struct BandContext<'c, 'f, 'p, A: Arithmetic, L> {
    arith: &'c A,
    lanes: &'c L,
    frame: &'c Frame<'f, 'p, A::W>,
    table: &'c WeightTable<A::W>,
    classifier: &'c Classifier,
    settings: &'c ShearWarpSettings,
}

/// A band's state across its walk of the sample slices (Step 2 of the engine).
struct Band<A: Arithmetic, L: Lanes<A>> {
    b0: usize,
    rows: usize,
    /// Span columns, and 64-bit words of a per-column and of a per-chunk bit row.
    span: usize,
    words: usize,
    chunk_words: usize,
    /// The band's rows that the warp reads, in span columns.
    wanted: Vec<Option<(usize, usize)>>,
    /// The first and last base rows that the warp reads, and the span columns of all of them.
    band_rows: (usize, usize),
    band_cols: (usize, usize),
    /// With `--preintegrate N` a step is N sub-steps (`classify::SubSteps`).
    steps: SubSteps,
    /// Each voxel row's i pass kept for the band's base rows where several read it.
    split: bool,
    /// Pixel state, opacity exponents (whole steps, half steps at the ends, none for a
    /// single slice), and live bits (one per pixel not yet opaque, one per chunk with one).
    pixels: Vec<L::Row>,
    r_full: Vec<f32>,
    r_half: Vec<f32>,
    r_zero: Vec<f32>,
    live: Vec<u64>,
    live_chunks: Vec<u64>,
    opaque_at: Vec<u32>,
    /// The visible chunks of the neighbouring slices, with segments between slices.
    neighbours: Option<VisibleCache>,
    /// One ring per field: the value, and with shading the three gradient components, whose
    /// entries hold the same level slices (the keys live in the value's ring).
    rings: Vec<Vec<Entry<A::V>>>,
    /// The ring entry of each k tap of the current sample slice.
    slot_of: [usize; MAX_TAPS],
    /// With shading, per band pixel the unit vector from its ray's samples to the eye.
    lights: [Vec<f32>; 3],
    /// The current row's chunks to work on, and scratch masks.
    work: Vec<u64>,
    need: Vec<u64>,
    todo: Vec<u64>,
    visible: Vec<u64>,
    /// Per transparent core, the chunks that may leave it (`visible` is what may leave each).
    per_core: Vec<u64>,
    counts: BandCounts,
}

impl<A: Arithmetic, L: Lanes<A>> Band<A, L> {
    /// Step 2: the band's state, or `None` when the warp reads none of its rows.
    fn new(ctx: &BandContext<'_, '_, '_, A, L>, b0: usize, rows: usize) -> Option<Self> {
        let (frame, settings) = (ctx.frame, ctx.settings);
        let f = frame.f;
        let span = frame.span;
        let chunk_words = (span / CHUNK).div_ceil(64);
        let wanted: Vec<Option<(usize, usize)>> = (0..rows)
            .map(|r| frame.needed[b0 + r].map(|(lo, hi)| (lo - frame.col_lo, hi - frame.col_lo)))
            .collect();
        let first_row = wanted.iter().position(Option::is_some)?;
        let last_row = wanted.iter().rposition(Option::is_some)?;
        let band_cols = wanted
            .iter()
            .flatten()
            .fold((usize::MAX, 0), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
        let steps = SubSteps::new(settings.preintegrate);
        let mode = settings.mode;
        let uses = RowUse {
            // The shaded loops carry a pixel's last sample whether or not it is read.
            segments: mode == ProjectionMode::Composite
                && (steps.between_slices() || frame.shade.is_some()),
            gradients: frame.shade.is_some(),
            projection: mode != ProjectionMode::Composite,
        };
        let mut r_full = vec![0f32; rows * span];
        let mut r_half = vec![0f32; rows * span];
        for (r, want) in wanted.iter().enumerate() {
            let Some((lo, hi)) = *want else { continue };
            let y2 = frame.row_sq[b0 + r];
            let z2 = f.spacing[2] * f.spacing[2];
            steps.row_exponents(
                ctx.classifier,
                (&frame.col_sq[lo..=hi], y2, z2),
                &mut r_full[r * span + lo..=r * span + hi],
                &mut r_half[r * span + lo..=r * span + hi],
            );
        }
        let fields = if frame.shade.is_some() { 4 } else { 1 };
        let rings = (0..fields)
            .map(|_| {
                (0..frame.taps)
                    .map(|_| Entry::new(rows, span, chunk_words))
                    .collect()
            })
            .collect();
        let mut lights: [Vec<f32>; 3] = Default::default();
        if frame.shade.is_some() {
            for n in 0..rows * span {
                let l = light(f, frame.col_lo + n % span, b0 + n / span);
                for (c, x) in lights.iter_mut().zip(l) {
                    c.push(x);
                }
            }
        }
        let cores = frame.cores.max(1);
        Some(Band {
            b0,
            rows,
            span,
            words: span.div_ceil(64),
            chunk_words,
            band_rows: (b0 + first_row, b0 + last_row),
            band_cols,
            split: L::SPLIT_PASSES && f.base_scale > 1,
            pixels: (0..rows)
                .map(|_| ctx.lanes.new_row(ctx.arith, span, uses))
                .collect(),
            r_full,
            r_half,
            r_zero: if f.dims[2] <= 1 || f.segments_reach_out() {
                vec![0f32; rows * span]
            } else {
                Vec::new()
            },
            live: vec![!0u64; rows * span.div_ceil(64)],
            live_chunks: vec![!0u64; rows * chunk_words],
            opaque_at: vec![u32::MAX; rows * span],
            neighbours: steps
                .between_slices()
                .then(|| VisibleCache::new(rows, chunk_words, cores)),
            steps,
            wanted,
            rings,
            slot_of: [0; MAX_TAPS],
            lights,
            work: vec![0; chunk_words],
            need: vec![0; chunk_words],
            todo: vec![0; chunk_words],
            visible: vec![0; chunk_words],
            per_core: vec![0; cores * chunk_words],
            counts: BandCounts::default(),
        })
    }

    /// The band's base rows with samples in sample slice `k`, or `None` when there are none
    /// or (skipping) the band's own empty-space test finds nothing to work on there: then no
    /// row's test would find a chunk either.
    fn slice_rows(&self, ctx: &BandContext<'_, '_, '_, A, L>, k: i64) -> Option<(usize, usize)> {
        let frame = ctx.frame;
        let sl = &frame.slices[k as usize];
        // A brick's rows that start segments hold those that composite.
        let (rlo, rhi) = match sl.feed {
            Some((_, rows)) => rows,
            None => sl.cols.and(sl.rows)?,
        };
        let (r_lo, r_hi) = (rlo.max(self.b0), rhi.min(self.b0 + self.rows - 1));
        if r_lo > r_hi {
            return None;
        }
        let neighbours = self.neighbours.is_some();
        if ctx.settings.skips()
            && band_is_empty(frame, k, self.band_rows, self.band_cols, neighbours)
        {
            return None;
        }
        Some((r_lo, r_hi))
    }

    /// Step 3: the ring entries of sample slice `k`'s level slices, loading those it lacks
    /// into entries that no k tap of the slice uses (their rows converted on demand).
    fn fill_ring(&mut self, ctx: &BandContext<'_, '_, '_, A, L>, k: i64) {
        let frame = ctx.frame;
        let f = frame.f;
        let m = frame.taps;
        let sl = &frame.slices[k as usize];
        let level = sl.level as usize;
        let data = frame.levels[level].expect("level prepared");
        // The rows the level's data holds (a window's, with the tables' taps offset to it).
        let nj = data.dims[1];
        let row_len = data.dims[0] + 2 * ROW_PAD + ROW_SLACK;
        let (first, last) = (self.band_rows.0, self.band_rows.1);
        let kn = sl.kn;
        for n in 0..kn {
            let key = (sl.level, sl.taps[n]);
            if let Some(e) = self.rings[0].iter().position(|e| e.key == Some(key)) {
                self.slot_of[n] = e;
                continue;
            }
            let free = (0..m)
                .find(|&e| {
                    self.rings[0][e]
                        .key
                        .is_none_or(|(l, s)| l != sl.level || !sl.taps[..kn].contains(&s))
                        && !self.slot_of[..n].contains(&e)
                })
                .expect("a free ring entry");
            let t = tables(frame, level, sl.taps[n]);
            // The rows this band's footprints read in this level slice. First tap rows are
            // monotone in the base row but may fall: a coarse level slice centred in front of
            // the base plane (`k_offset < 0`) and behind a near eye sees the rays mirrored.
            let (first_lo, first_hi) = t.rows[first..=last]
                .iter()
                .fold((i64::MAX, i64::MIN), |(lo, hi), &(j, _)| {
                    (lo.min(j), hi.max(j))
                });
            let jlo = first_lo.clamp(0, nj as i64 - 1) as usize;
            let jhi = (first_hi + m as i64 - 1).clamp(0, nj as i64 - 1) as usize;
            for ring in self.rings.iter_mut() {
                ring[free].load(
                    key,
                    (jlo, jhi),
                    row_len,
                    (self.split, self.span, self.chunk_words),
                );
            }
            // The next level slice along the walk comes soon: ask for its rows now.
            let next = if f.permutation.flip {
                t.kk.checked_sub(1)
            } else {
                Some(t.kk + 1)
            };
            if let Some(kk) = next.filter(|&kk| kk < data.dims[2]) {
                for core in &frame.occupancy[level] {
                    prefetch_rows(core, kk, jlo, jhi);
                }
            }
            self.slot_of[n] = free;
        }
    }

    /// The chunks of base row `b` to work on at sample slice `k` into `work`: those the warp
    /// reads in the slice, and with skipping those still live that may leave every
    /// transparent core (with segments, here or at a neighbouring slice). Returns the row's
    /// columns there, or `None` when there is no chunk.
    // Inlined into the band walk as when it had one call site: a brick's rows call it twice.
    #[inline(always)]
    fn row_work(
        &mut self,
        ctx: &BandContext<'_, '_, '_, A, L>,
        k: i64,
        b: usize,
        cols: Option<(usize, usize)>,
    ) -> Option<(usize, usize)> {
        let frame = ctx.frame;
        let r = b - self.b0;
        let want = self.wanted[r]?;
        let (clo, chi) = cols?;
        let (lo, hi) = (want.0.max(clo), want.1.min(chi));
        if lo > hi {
            return None;
        }
        set_range(&mut self.work, lo / CHUNK, hi / CHUNK);
        if !ctx.settings.skips() {
            return Some((lo, hi));
        }
        let cw = self.chunk_words;
        if !and_any(&mut self.work, &self.live_chunks[r * cw..(r + 1) * cw]) {
            return None;
        }
        let cores = frame.cores.max(1);
        if let Some(cache) = self.neighbours.as_mut() {
            // A sample slice composites the segments to its neighbours' samples: a chunk is
            // empty when its samples there and here all lie in one core (a segment between
            // two cores crosses what lies between them). With one core (the common case)
            // straight into `visible`.
            let acc = if cores == 1 {
                &mut self.visible[..]
            } else {
                &mut self.per_core[..]
            };
            acc.fill(0);
            for kk in [k - 1, k, k + 1] {
                let v = cache.get(frame, want, kk, b, r);
                for w in 0..acc.len() {
                    acc[w] |= v[w];
                }
            }
            if cores > 1 {
                self.visible.fill(!0);
                for core in self.per_core.chunks_exact(cw) {
                    for w in 0..cw {
                        self.visible[w] &= core[w];
                    }
                }
            }
        } else if !frame.occupancy[frame.slices[k as usize].level as usize].is_empty() {
            // The chunks whose footprints, in some weighted level slice, may leave each core:
            // the others are empty.
            visible_chunks(frame, want, k, b, &mut self.visible, &mut self.per_core);
        } else {
            return Some((lo, hi));
        }
        and_any(&mut self.work, &self.visible).then_some((lo, hi))
    }

    /// The partial sums of the worked chunks of base row `b` in each level slice that sample
    /// slice `k` reads, computed once, of each field.
    // Inlined into the band walk as when it had one call site: a brick's rows call it twice.
    #[inline(always)]
    fn row_partials(&mut self, ctx: &BandContext<'_, '_, '_, A, L>, k: i64, b: usize) {
        let frame = ctx.frame;
        let sl = &frame.slices[k as usize];
        let level = sl.level as usize;
        let data = frame.levels[level].expect("level prepared");
        // The rows the level's data holds (a window's, with the tables' taps offset to it).
        let nj = data.dims[1];
        let row_len = data.dims[0] + 2 * ROW_PAD + ROW_SLACK;
        let shape = (self.span, self.chunk_words, frame.taps, nj, row_len);
        for n in 0..sl.kn {
            let t = tables(frame, level, sl.taps[n]);
            for (n_field, ring) in self.rings.iter_mut().enumerate() {
                let field = match n_field {
                    0 => Field::Value(data),
                    g => Field::Gradient {
                        level: data,
                        axis: frame.gradient_axes[g - 1],
                        steps: frame.gradient_steps[level][g - 1],
                    },
                };
                let computed = row_partials(
                    ctx.arith,
                    ctx.lanes,
                    ctx.table,
                    &mut ring[self.slot_of[n]],
                    &field,
                    t,
                    (b, b - self.b0),
                    shape,
                    &self.work,
                    (&mut self.need, &mut self.todo),
                    self.split,
                );
                self.counts.partials += computed * CHUNK as u64;
            }
        }
    }

    /// The k passes, classification, shading and compositing (or projection) of the worked
    /// chunks of base row `b`, columns `(lo, hi)`, at sample slice `k`.
    // Inlined into the band walk as when it had one call site: a brick's rows call it twice.
    #[inline(always)]
    fn composite_row(
        &mut self,
        ctx: &BandContext<'_, '_, '_, A, L>,
        k: i64,
        b: usize,
        (lo, hi): (usize, usize),
        feed: bool,
    ) {
        let (frame, arith, lanes) = (ctx.frame, ctx.arith, ctx.lanes);
        let nk = frame.f.dims[2] as i64;
        let sl = &frame.slices[k as usize];
        let (kn, wk) = (sl.kn, &sl.kw);
        let (r, span, cw) = (b - self.b0, self.span, self.chunk_words);
        let rows = r * span..(r + 1) * span;
        let plane_of = |field: usize| {
            let mut planes: [&[A::V]; MAX_TAPS] = [&[]; MAX_TAPS];
            for n in 0..kn {
                planes[n] = &self.rings[field][self.slot_of[n]].b[rows.clone()];
            }
            planes
        };
        let planes = plane_of(0);
        let mode = ctx.settings.mode;
        if feed && mode != ProjectionMode::Composite {
            // A projection has no segments to start.
            return;
        }
        if mode != ProjectionMode::Composite {
            // A projection mode: every sample, no classification until the end.
            let computed = lanes.project_row(
                arith,
                &mut self.pixels[r],
                &planes[..kn],
                wk,
                mode,
                slice_weight(k, nk),
                (lo, hi),
                &self.work,
            );
            self.counts.composited += computed;
            self.counts.computed += computed;
            return;
        }
        // A sample that only starts a segment composites with exponent 0: opacity 0, which
        // leaves the pixel's every bit as it was, and it is kept as the segment's start.
        let r_steps = if feed { &self.r_zero } else { &self.r_full };
        let segments = self.steps.between_slices().then(|| Segments {
            steps: &self.steps,
            r: &r_steps[rows.clone()],
        });
        let words = self.words;
        let liveness = Liveness {
            live: &mut self.live[r * words..(r + 1) * words],
            chunks: &mut self.live_chunks[r * cw..(r + 1) * cw],
            opaque_at: &mut self.opaque_at[rows.clone()],
            k: k as u32,
        };
        let r_plane = if nk <= 1 || feed {
            &self.r_zero
        } else if k == 0 || k == nk - 1 {
            &self.r_half
        } else {
            &self.r_full
        };
        let r_row = &r_plane[rows.clone()];
        let (composited, computed) = match &frame.shade {
            Some((shading, flat)) => {
                let g = [plane_of(1), plane_of(2), plane_of(3)];
                lanes.composite_row_shaded(
                    arith,
                    &mut self.pixels[r],
                    &planes[..kn],
                    [&g[0][..kn], &g[1][..kn], &g[2][..kn]],
                    wk,
                    ctx.classifier,
                    r_row,
                    (lo, hi),
                    &self.work,
                    segments,
                    liveness,
                    ShadeRow {
                        shading,
                        flat: *flat,
                        lights: self.lights.each_ref().map(|c| &c[rows.clone()]),
                    },
                )
            }
            None => lanes.composite_row(
                arith,
                &mut self.pixels[r],
                &planes[..kn],
                wk,
                ctx.classifier,
                r_row,
                (lo, hi),
                &self.work,
                segments,
                liveness,
            ),
        };
        if !feed {
            self.counts.composited += composited;
            self.counts.computed += computed;
        }
    }

    /// The datapath's samples of every pixel (the slices of its inside interval up to the
    /// one at which it turned opaque; with skipping on, those it did not composite were
    /// skipped: empty space, and the inside ones behind it too: opaque pixels), and the
    /// band's pixels into the base plane.
    fn finish(mut self, ctx: &BandContext<'_, '_, '_, A, L>, out: &mut [[f32; 4]]) -> BandCounts {
        let (frame, span) = (ctx.frame, self.span);
        let skip = ctx.settings.skips();
        let counts = &mut self.counts;
        for (r, want) in self.wanted.iter().enumerate() {
            let Some((lo, hi)) = *want else { continue };
            let (rk0, rk1) = frame.row_k[self.b0 + r];
            for c in lo..=hi {
                let (ck0, ck1) = frame.col_k[c];
                let (k0, k1) = (rk0.max(ck0), rk1.min(ck1));
                if k0 > k1 {
                    continue;
                }
                let stop = self.opaque_at[r * span + c].min(k1 as u32) as i64;
                counts.samples += (stop - k0 + 1) as u64;
                if skip {
                    counts.skipped_opaque += (k1 - stop) as u64;
                }
            }
        }
        if skip {
            counts.skipped_empty = counts.samples - counts.composited;
        }
        let [bw, _] = frame.f.base_size;
        let mode = ctx.settings.mode;
        for (r, want) in self.wanted.iter().enumerate() {
            let Some((lo, hi)) = *want else { continue };
            for c in lo..=hi {
                out[r * bw + frame.col_lo + c] = if mode == ProjectionMode::Composite {
                    ctx.lanes.rgba(ctx.arith, &self.pixels[r], c)
                } else {
                    ctx.lanes
                        .projected(&self.pixels[r], c)
                        .rgba(mode, ctx.classifier)
                };
            }
        }
        self.counts
    }
}

/// `work &= mask` word by word; true if any bit is left.
fn and_any(work: &mut [u64], mask: &[u64]) -> bool {
    let mut any = false;
    for (w, &m) in work.iter_mut().zip(mask) {
        *w &= m;
        any |= *w != 0;
    }
    any
}

/// Where a field's converted rows come from: the value's level slice, or one component of
/// its gradient, computed from the value's rows as they are converted (the differences of
/// `shade::gradient_component`, in the same operations: the same bits as a stored gradient
/// field, with no memory per voxel and nothing to prepare).
pub(super) enum Field<'a, 'p> {
    Value(&'a SliceLevel<'p>),
    Gradient {
        level: &'a SliceLevel<'p>,
        /// The component's axis in slice order: 0 along the rows (`i`), 1 across them (`j`),
        /// 2 across the slices (`k`).
        axis: usize,
        /// `(s, 2 s)` rounded to `f32`, `s` the level's spacing along the component's axis:
        /// the divisors of the one-sided and central differences.
        steps: (f32, f32),
    },
}

impl Field<'_, '_> {
    /// Row `j` of stored slice `kk` with [`ROW_PAD`] edge copies on each side, through
    /// `conv` (`SliceLevel::row_into`'s layout).
    /// `tmp` holds the value rows the differences read (kept, to save an allocation a row).
    fn row_into<V: Copy>(
        &self,
        kk: usize,
        j: usize,
        out: &mut [V],
        tmp: &mut Vec<f32>,
        conv: impl Fn(f32) -> V,
    ) {
        let (level, axis, (d1, d2)) = match *self {
            Field::Value(level) => return level.row_into(kk, j, ROW_PAD, out, conv),
            Field::Gradient { level, axis, steps } => (level, axis, steps),
        };
        let [ni, nj, nk] = level.dims;
        let n = [ni, nj, nk][axis];
        let at = [0, j, kk][axis];
        let body = &mut out[ROW_PAD..ROW_PAD + ni];
        tmp.resize(2 * ni, 0.0);
        let (a, b) = tmp.split_at_mut(ni);
        if n < 2 {
            body.iter_mut().for_each(|o| *o = conv(0.0));
        } else if axis == 0 {
            // Along the row: central differences inside, one-sided at both ends.
            let v = a;
            level.row_into(kk, j, 0, v, |x| x);
            body[0] = conv((v[1] - v[0]) / d1);
            for t in 1..ni - 1 {
                body[t] = conv((v[t + 1] - v[t - 1]) / d2);
            }
            body[ni - 1] = conv((v[ni - 1] - v[ni - 2]) / d1);
        } else {
            // Across rows or slices: the neighbours' rows, one-sided at the faces.
            let (lo, hi, d) = if at == 0 {
                (0, 1, d1)
            } else if at == n - 1 {
                (n - 2, n - 1, d1)
            } else {
                (at - 1, at + 1, d2)
            };
            let row_at = |c: usize| if axis == 1 { (kk, c) } else { (c, j) };
            let ((ka, ja), (kb, jb)) = (row_at(lo), row_at(hi));
            level.row_into(ka, ja, 0, a, |x| x);
            level.row_into(kb, jb, 0, b, |x| x);
            for ((o, &x), &y) in body.iter_mut().zip(&*a).zip(&*b) {
                *o = conv((y - x) / d);
            }
        }
        let (first, last) = (out[ROW_PAD], out[ROW_PAD + ni - 1]);
        out[..ROW_PAD].fill(first);
        out[ROW_PAD + ni..ni + 2 * ROW_PAD].fill(last);
    }
}

/// The partial sums of one field's level slice (`entry`, of `data`, tables `t`) for the chunks
/// of band row `r` (base row `b`) set in `work` that it has not computed yet: first what the
/// stored voxels serve directly, then the rest from rows converted (once) with their edge
/// copies. Returns the chunks computed.
#[allow(clippy::too_many_arguments)]
fn row_partials<A: Arithmetic, L: Lanes<A>>(
    arith: &A,
    lanes: &L,
    table: &WeightTable<A::W>,
    entry: &mut Entry<A::V>,
    field: &Field<'_, '_>,
    t: &SliceTables<A::W>,
    (b, r): (usize, usize),
    (span, chunk_words, m, nj, row_len): (usize, usize, usize, usize, usize),
    work: &[u64],
    (need, todo): (&mut [u64], &mut [u64]),
    split: bool,
) -> u64 {
    if !take_new(
        work,
        &mut entry.done[r * chunk_words..(r + 1) * chunk_words],
        need,
    ) {
        return 0;
    }
    let (fj, wrow) = t.rows[b];
    let mut js = [0usize; MAX_TAPS];
    for (mm, j) in js[..m].iter_mut().enumerate() {
        *j = (fj + mm as i64).clamp(0, nj as i64 - 1) as usize;
    }
    let wj = &table.rows()[wrow as usize];
    let b_row = &mut entry.b[r * span..(r + 1) * span];
    let taps = |rows| RowTaps {
        rows,
        m,
        idx: &t.idx,
        chunk_idx: &t.chunk_idx,
        w: &t.w,
        stride: span,
        wj,
    };
    let mut computed = 0;
    {
        let mut row_at = [0usize; MAX_TAPS];
        for (mm, at_m) in row_at[..m].iter_mut().enumerate() {
            let slot = js[mm] - entry.jlo;
            if !entry.converted[slot] {
                let dst = &mut entry.scratch[slot * row_len..(slot + 1) * row_len];
                field.row_into(t.kk, js[mm], dst, &mut entry.tmp, |v| arith.voxel(v));
                entry.converted[slot] = true;
            }
            *at_m = slot * row_len;
        }
        if split {
            // The i pass of each tap row, once per voxel row for the whole band, then the
            // j pass of this base row: the same sums in the same order.
            for mm in 0..m {
                let slot = js[mm] - entry.jlo;
                let done = &mut entry.i_done[slot * chunk_words..(slot + 1) * chunk_words];
                if take_new(need, done, todo) {
                    let row = [&entry.scratch[row_at[mm]..row_at[mm] + row_len]];
                    let one_row = RowTaps {
                        rows: &row,
                        ..taps(&[])
                    };
                    lanes.i_pass_row(
                        arith,
                        &one_row,
                        todo,
                        &mut entry.i_pass[slot * span..(slot + 1) * span],
                    );
                }
            }
            let mut a_rows: [&[A::V]; MAX_TAPS] = [&[]; MAX_TAPS];
            for mm in 0..m {
                let slot = js[mm] - entry.jlo;
                a_rows[mm] = &entry.i_pass[slot * span..(slot + 1) * span];
            }
            computed += lanes.j_pass_row(arith, &a_rows[..m], wj, need, b_row);
        } else {
            let mut row_refs: [&[A::V]; MAX_TAPS] = [&[]; MAX_TAPS];
            for mm in 0..m {
                row_refs[mm] = &entry.scratch[row_at[mm]..row_at[mm] + row_len];
            }
            computed += lanes.partials_row(arith, &taps(&row_refs[..m]), need, b_row);
        }
        debug_assert!(need.iter().all(|&w| w == 0));
    }
    computed
}

/// The unit vector from the samples of base pixel `(a, b)` to the eye, in object axes and
/// world units (`shade.rs`): the ray's direction reversed. The rays of a perspective base
/// plane all leave the eye, so it is the same at every sample of the ray; in parallel it is
/// `-f`. In `f64`, rounded to `f32` once.
fn light(f: &Factorization, a: usize, b: usize) -> [f32; 3] {
    let (u, v) = f.base_position(a, b);
    let step = f.ray_step(u as f64, v as f64);
    let p = f.permutation;
    let mut d = [0.0f64; 3];
    d[p.axes[0]] = step.x;
    d[p.axes[1]] = step.y;
    d[p.axes[2]] = if p.flip { -step.z } else { step.z };
    let spacing = p.inverse_permute(f.spacing);
    let world = glam::DVec3::from_array([0, 1, 2].map(|i| d[i] * spacing[i]));
    (-world.normalize()).to_array().map(|x| x as f32)
}

/// The chunks of base row `b` (wanted columns `want`) whose samples in sample slice `k` may
/// leave every transparent core, into `out` (the others lie in one core: transparent), with
/// `scratch` of `out`'s length per core; [`visible_chunks_of`] per core.
fn visible_chunks<W>(
    frame: &Frame<'_, '_, W>,
    want: (usize, usize),
    k: i64,
    b: usize,
    out: &mut [u64],
    scratch: &mut [u64],
) {
    visible_chunks_of(frame, want, k, b, 0, out);
    let words = out.len();
    for core in 1..frame.cores {
        let mask = &mut scratch[..words];
        visible_chunks_of(frame, want, k, b, core, mask);
        for (o, v) in out.iter_mut().zip(mask.iter()) {
            *o &= v;
        }
    }
}

/// The chunks of base row `b` (wanted columns `want`) whose samples in sample slice `k` may
/// leave transparent core `core`, into `out`: those whose footprints, in some level slice that
/// the sample weights, start at a set bit of its occupancy; every chunk in the slice where its
/// level has no occupancy; none where the slice has no sample in the row (or there is no slice
/// `k`).
#[allow(clippy::too_many_arguments)]
fn visible_chunks_of<W>(
    frame: &Frame<'_, '_, W>,
    want: (usize, usize),
    k: i64,
    b: usize,
    core: usize,
    out: &mut [u64],
) {
    out.fill(0);
    if k < 0 || k as usize >= frame.slices.len() {
        return;
    }
    let sl = &frame.slices[k as usize];
    // A brick's samples that start segments count as the samples it composites: a visible
    // one makes its segment visible.
    let Some(((clo, chi), (rlo, rhi))) = sl.feed.or(sl.cols.zip(sl.rows)) else {
        return;
    };
    let (lo, hi) = (want.0.max(clo), want.1.min(chi));
    if b < rlo || b > rhi || lo > hi {
        return;
    }
    let (c0, c1) = (lo / CHUNK, hi / CHUNK);
    let level = sl.level as usize;
    let Some(occupancy) = frame.occupancy[level].get(core) else {
        set_bits(out, c0, c1);
        return;
    };
    let nj = occupancy.dims[1];
    for n in 0..sl.kn {
        let t = tables(frame, level, sl.taps[n]);
        let j = t.rows[b].0.clamp(0, nj as i64 - 1) as usize;
        if t.mirrored {
            // The sweeps behind `mark_visible` need rising footprints.
            set_bits(out, c0, c1);
        } else {
            mark_visible(t, occupancy.row(t.kk, j), c0, c1, out);
        }
    }
}

/// True when no chunk of a band can leave every transparent core at sample slice `k` (and,
/// with `neighbours`, at `k - 1` and `k + 1`): for some core, the occupancy rows that the
/// band's rows start their footprints in (from its first and last rows' first tap rows, which
/// are monotone in the base row), over the words holding its chunks' start columns, have no
/// set bit (by the rows' summaries). Then each row's test ([`visible_chunks`], or the OR of
/// three of them) finds nothing either: a sufficient test, one word a row.
fn band_is_empty<W>(
    frame: &Frame<'_, '_, W>,
    k: i64,
    (b_first, b_last): (usize, usize),
    (col_lo, col_hi): (usize, usize),
    neighbours: bool,
) -> bool {
    let slices = if neighbours { k - 1..=k + 1 } else { k..=k };
    (0..frame.cores.max(1)).any(|core| {
        slices.clone().all(|kk| {
            if kk < 0 || kk as usize >= frame.slices.len() {
                return true;
            }
            let sl = &frame.slices[kk as usize];
            // A brick's samples that start segments are tested with those it composites.
            let Some(((clo, chi), (rlo, rhi))) = sl.feed.or(sl.cols.zip(sl.rows)) else {
                return true;
            };
            let (b0, b1) = (b_first.max(rlo), b_last.min(rhi));
            let (lo, hi) = (col_lo.max(clo), col_hi.min(chi));
            if b0 > b1 || lo > hi {
                return true;
            }
            let level = sl.level as usize;
            let Some(occupancy) = frame.occupancy[level].get(core) else {
                return false;
            };
            let nj = occupancy.dims[1] as i64;
            let (c0, c1) = (lo / CHUNK, hi / CHUNK);
            sl.taps[..sl.kn].iter().all(|&s| {
                let t = tables(frame, level, s);
                if t.mirrored {
                    return false;
                }
                let (j0, j1) = (
                    t.rows[b0].0.clamp(0, nj - 1) as usize,
                    t.rows[b1].0.clamp(0, nj - 1) as usize,
                );
                let (i0, i1) = (t.chunk_cols[c0].0 as usize, t.chunk_cols[c1].1 as usize);
                !occupancy.any_in(t.kk, (j0.min(j1), j0.max(j1)), (i0 / 64, i1 / 64))
            })
        })
    })
}

/// [`visible_chunks`] of the last three sample slices asked for, per band row: a slice
/// composited with segments to both neighbours asks for `k - 1`, `k` and `k + 1`, and the next
/// one for two of them again.
struct VisibleCache {
    /// Words of one mask; the masks of all cores, one after another, per row and slot.
    words: usize,
    cores: usize,
    masks: Vec<u64>,
    slice_of: Vec<[i64; 3]>,
}

impl VisibleCache {
    fn new(rows: usize, words: usize, cores: usize) -> VisibleCache {
        VisibleCache {
            words,
            cores,
            masks: vec![0; rows * 3 * cores * words],
            slice_of: vec![[i64::MIN; 3]; rows],
        }
    }

    #[allow(clippy::too_many_arguments)]
    // Inlined into the band walk as when it had one call site: a brick's rows call it twice.
    #[inline(always)]
    fn get<W>(
        &mut self,
        frame: &Frame<'_, '_, W>,
        want: (usize, usize),
        k: i64,
        b: usize,
        r: usize,
    ) -> &[u64] {
        let slot = k.rem_euclid(3) as usize;
        let len = self.cores * self.words;
        let at = (r * 3 + slot) * len;
        if self.slice_of[r][slot] != k {
            for core in 0..self.cores {
                let from = at + core * self.words;
                let mask = &mut self.masks[from..from + self.words];
                visible_chunks_of(frame, want, k, b, core, mask);
            }
            self.slice_of[r][slot] = k;
        }
        &self.masks[at..at + len]
    }
}

fn tables<'f, W>(frame: &'f Frame<'_, '_, W>, level: usize, s: usize) -> &'f SliceTables<W> {
    frame.tables[level][s]
        .as_ref()
        .expect("tables of a level slice a sample reads")
}

/// Sets in `visible` the chunks `c0 ..= c1` of a base row whose footprints in one level slice
/// (`t`) may start at a set bit of `occupancy` (the row's bits): it walks the runs of set bits
/// in the chunks' start columns, not the chunks.
fn mark_visible<W>(
    t: &SliceTables<W>,
    occupancy: &[u64],
    c0: usize,
    c1: usize,
    visible: &mut [u64],
) {
    let (lo, hi) = (t.chunk_cols[c0].0 as usize, t.chunk_cols[c1].1 as usize);
    for w in lo / 64..=hi / 64 {
        let mut x = occupancy[w];
        if w == lo / 64 {
            x &= !0u64 << (lo % 64);
        }
        if w == hi / 64 {
            x &= !0u64 >> (63 - hi % 64);
        }
        while x != 0 {
            let start = x.trailing_zeros() as usize;
            let len = (!(x >> start)).trailing_zeros() as usize;
            let (i0, i1) = (w * 64 + start, w * 64 + start + len - 1);
            let a = (t.chunk_reaching[i0] as usize).max(c0);
            let b = (t.chunk_past[i1] as usize).min(c1 + 1);
            if a < b {
                set_bits(visible, a, b - 1);
            }
            x = if start + len >= 64 {
                0
            } else {
                x & (!0u64 << (start + len))
            };
        }
    }
}

/// Sets bits `lo ..= hi` of `words`, leaving the others.
#[inline]
fn set_bits(words: &mut [u64], lo: usize, hi: usize) {
    if lo / 64 == hi / 64 {
        words[lo / 64] |= (!0u64 >> (63 - hi % 64)) & (!0u64 << (lo % 64));
        return;
    }
    for (w, word) in words.iter_mut().enumerate().take(hi / 64 + 1).skip(lo / 64) {
        let (a, b) = (w * 64, w * 64 + 63);
        let from = lo.max(a) - a;
        let to = hi.min(b) - a;
        *word |= (!0u64 >> (63 - to)) & (!0u64 << from);
    }
}

/// Hints the cache to fetch the occupancy of rows `jlo ..= jhi` of stored slice `kk` (the
/// voxel rows stream well enough without: measured no faster with their prefetch).
fn prefetch_rows(occupancy: &Occupancy, kk: usize, jlo: usize, jhi: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T1};
        for j in jlo..=jhi {
            let bits = occupancy.row(kk, j);
            // SAFETY: as above, within the occupancy row.
            unsafe { _mm_prefetch::<_MM_HINT_T1>(bits.as_ptr() as *const i8) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (occupancy, kk, jlo, jhi);
}
