//! The engine's inner loops, for one base row at a time over a bitmask of chunks of `CHUNK`
//! columns (`shearwarp/mod.rs`, Step 4): the in-slice partial sums of the chunks, and their k pass,
//! classification and compositing. [`Scalar`] runs them lane by lane through the
//! [`Arithmetic`] trait, for every arithmetic; [`Avx512`] runs the `f32` datapath sixteen lanes
//! at a time. Both do the same correctly rounded `f32` operations in the same order (no fused
//! multiply-add), so their images agree bit for bit; tests compare them. The vector kernels
//! are `x86_avx2` and `x86_avx512`, beside this file.

// The loops index several parallel arrays (weights, taps, pixel planes) by one column.
#![allow(clippy::needless_range_loop)]

use crate::datapath::arith::{Arithmetic, FloatArith, WeightRow};
use crate::datapath::classify::{Classifier, Projected, ProjectionMode, SubSteps};
use crate::datapath::kernel::MAX_TAPS;
use crate::datapath::shade::Shading;
use crate::engine::shearwarp::layout::CHUNK;

/// `prev_at` of a pixel without a sample yet: never `k - 1` of a sample slice.
const NO_SAMPLE: u32 = u32::MAX;

/// The values between slices that one sample slice composites before its own samples
/// (`classify::SubSteps`, `--preintegrate N` with `N > 1`): the sub-steps, and per span column
/// the opacity exponent of a sub-step. A pixel gets them only when it has a sample at the
/// previous slice (its row state remembers that sample and its slice).
#[derive(Clone, Copy, Debug)]
pub struct Segments<'a> {
    pub steps: &'a SubSteps,
    pub r: &'a [f32],
}

/// What the i and j passes of one base row in one level slice read.
#[derive(Clone, Copy)]
pub struct RowTaps<'a, V, W> {
    /// The `M` voxel rows of the footprint converted to datapath values with `ROW_PAD` edge
    /// copies on each side (`rows[m]` for tap row `m`), or empty when not converted yet.
    pub(crate) rows: &'a [&'a [V]],
    /// Taps per axis, `M` (the rows there are when converted).
    pub(crate) m: usize,
    /// Per span column, the index of its first tap in a converted row.
    pub(crate) idx: &'a [i32],
    /// Per chunk, the least and greatest of its columns' `idx`.
    pub(crate) chunk_idx: &'a [(i32, i32)],
    /// Per tap `l` and span column `c`, the weight `w[l * stride + c]`.
    pub(crate) w: &'a [W],
    pub(crate) stride: usize,
    /// The row's j weights.
    pub(crate) wj: &'a WeightRow<W>,
}

/// Which pixels of a band row are still compositing (early ray termination): a bit per
/// pixel, a bit per chunk with a live pixel, and the sample slice at which each pixel turned
/// opaque (`u32::MAX` while live).
pub struct Liveness<'a> {
    pub live: &'a mut [u64],
    pub chunks: &'a mut [u64],
    pub opaque_at: &'a mut [u32],
    /// The sample slice being composited.
    pub k: u32,
}

impl Liveness<'_> {
    /// Marks the lanes `opaque` of chunk `c` opaque at this slice, and the chunk dead once none
    /// of its lanes is live.
    #[inline]
    fn turned_opaque(&mut self, c: usize, opaque: u32) {
        if opaque == 0 {
            return;
        }
        let at = c * CHUNK;
        self.live[at / 64] &= !((opaque as u64) << (at % 64));
        if (self.live[at / 64] >> (at % 64)) & 0xFFFF == 0 {
            self.chunks[c / 64] &= !(1u64 << (c % 64));
        }
        let mut bits = opaque;
        while bits != 0 {
            let q = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            self.opaque_at[at + q] = self.k;
        }
    }
}

/// What a shaded row needs besides the planes: the Phong coefficients, the square of the flat
/// threshold (`shade::flat_threshold`, as `f32`), and per span column the unit vector from
/// the samples to the eye, in object axes.
#[derive(Clone, Copy)]
pub struct ShadeRow<'a> {
    pub shading: &'a Shading,
    pub flat: f32,
    /// The x, y and z components, one slice each (for vector loads).
    pub lights: [&'a [f32]; 3],
}

/// What a band row's pixels hold beyond their colour and transmittance: a row is made once
/// per band and frame, so it is made only as large as the frame's loops read it (they check
/// this in debug builds).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RowUse {
    /// Each pixel's last sample and its slice ([`Segments`], `--preintegrate` above 1; the
    /// shaded loops carry them in any case).
    pub segments: bool,
    /// With `segments`, the last sample's gradient (shaded renders).
    pub gradients: bool,
    /// A projection mode's accumulators ([`Lanes::project_row`]).
    pub projection: bool,
}

/// `vec![value; n]` where `wanted`, else empty.
fn vec_if<T: Clone>(wanted: bool, value: T, n: usize) -> Vec<T> {
    if wanted {
        vec![value; n]
    } else {
        Vec::new()
    }
}

/// The inner loops of the engine in arithmetic `A`.
pub trait Lanes<A: Arithmetic>: Sync {
    /// The pixel state of one band row (colour and transmittance of every span column).
    type Row: Send;
    /// Which loops these are (`--stats`).
    const NAME: &'static str;

    /// A row of `span` transparent pixels, holding what `uses` says beyond their colour and
    /// transmittance.
    fn new_row(&self, arith: &A, span: usize, uses: RowUse) -> Self::Row;

    /// The in-slice partial sums of the chunks set in `chunks` into `out` (one per span
    /// column): for column `c`, `b = dot(wj, [dot(w_c, rows[m][idx[c] ..]) for m])`
    /// (`docs/datapath.md` §4). Chunks that need the converted rows while `taps.rows` is empty
    /// are left set in `chunks`, the others cleared. Returns the number of chunks computed.
    fn partials_row(
        &self,
        arith: &A,
        taps: &RowTaps<'_, A::V, A::W>,
        chunks: &mut [u64],
        out: &mut [A::V],
    ) -> u64;

    /// True when the engine should call [`Lanes::i_pass_row`] and [`Lanes::j_pass_row`]
    /// instead of [`Lanes::partials_row`] on converted rows where more than one ray per voxel
    /// makes that pay, keeping the i pass of each voxel row for every base row of the band
    /// that reads it (about `2 S` of them; at `S = 1` the bookkeeping costs more than the
    /// sharing saves).
    const SPLIT_PASSES: bool = false;

    /// The i pass of one converted voxel row (`taps.rows[0]`) for the chunks set in
    /// `chunks`: `out[c] = dot(w_c, row[idx[c] ..])`, the inner dot of
    /// [`Lanes::partials_row`].
    fn i_pass_row(
        &self,
        arith: &A,
        taps: &RowTaps<'_, A::V, A::W>,
        chunks: &[u64],
        out: &mut [A::V],
    ) {
        let m = taps.m;
        for c in set_bits(chunks) {
            for col in c * CHUNK..(c + 1) * CHUNK {
                let mut wi = [A::W::default(); MAX_TAPS];
                for (l, x) in wi[..m].iter_mut().enumerate() {
                    *x = taps.w[l * taps.stride + col];
                }
                let first = taps.idx[col] as usize;
                out[col] = arith.dot(&wi[..m], &taps.rows[0][first..first + m]);
            }
        }
    }

    /// The j pass of a base row for the chunks set in `chunks` (then cleared) from the i
    /// passes `a` of its tap rows: `out[c] = dot(wj, [a[m][c] for m])`, the outer dot of
    /// [`Lanes::partials_row`]. Returns the number of chunks computed.
    fn j_pass_row(
        &self,
        arith: &A,
        a: &[&[A::V]],
        wj: &WeightRow<A::W>,
        chunks: &mut [u64],
        out: &mut [A::V],
    ) -> u64 {
        let mut n = 0;
        for c in set_bits(chunks) {
            n += 1;
            for col in c * CHUNK..(c + 1) * CHUNK {
                let mut v = [A::V::default(); MAX_TAPS];
                for (x, row) in v.iter_mut().zip(a) {
                    *x = row[col];
                }
                out[col] = arith.dot(wj.as_slice(), &v[..a.len()]);
            }
        }
        chunks.fill(0);
        n
    }

    /// For each chunk set in `work`: the k pass `s = dot(wk, [planes[n][c] for n])` of its
    /// columns in `range`, classification, and compositing with opacity exponent `r[c]` of
    /// the columns live in `liveness`, which records the pixels that turn opaque (after the
    /// whole slice). With `segments`, each live pixel whose previous sample was at slice
    /// `liveness.k - 1` first composites the values between that sample and `s`
    /// (`classify::SubSteps`), and every live pixel remembers `s`.
    /// Returns (samples composited, samples computed).
    #[allow(clippy::too_many_arguments)]
    fn composite_row(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        liveness: Liveness<'_>,
    ) -> (u64, u64);

    /// [`Lanes::composite_row`] with gradient shading (`shade.rs`): `gradient[a]` are the
    /// planes of gradient component `a`, combined by the same k pass as the value, and
    /// `shade.lights[c]` the unit vector to the eye of column `c`. Each composited value
    /// (sub-steps included, their gradient taken between the samples' like the value) has its
    /// colour shaded by `shade::lit`. Every lane type runs the same scalar step per pixel
    /// (`ShadedLanes`); the SIMD lanes bring their vector partial sums.
    #[allow(clippy::too_many_arguments)]
    fn composite_row_shaded(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        gradient: [&[&[A::V]]; 3],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        liveness: Liveness<'_>,
        shade: ShadeRow<'_>,
    ) -> (u64, u64);

    /// Premultiplied RGBA of span column `c`.
    fn rgba(&self, arith: &A, row: &Self::Row, c: usize) -> [f32; 4];

    /// For each chunk set in `work`: the k pass of its columns in `range`, and the sample's
    /// value (`Arithmetic::sample_value`) added with weight `w` to the pixel's [`Projected`]
    /// of `mode` (not [`ProjectionMode::Composite`]). Returns the samples computed.
    #[allow(clippy::too_many_arguments)]
    fn project_row(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        mode: ProjectionMode,
        w: f32,
        range: (usize, usize),
        work: &[u64],
    ) -> u64;

    /// The projected state of span column `c`.
    fn projected(&self, row: &Self::Row, c: usize) -> Projected;
}

/// The chunks set in `words`, ascending.
fn set_bits(words: &[u64]) -> SetBits<'_> {
    SetBits {
        words,
        at: 0,
        bits: words.first().copied().unwrap_or(0),
    }
}

/// [`set_bits`]: a word at a time, each set bit by its trailing zeros (a plain loop of words,
/// which compiles to what the kernels wrote by hand).
struct SetBits<'a> {
    words: &'a [u64],
    /// The word `bits` is what is left of.
    at: usize,
    bits: u64,
}

impl Iterator for SetBits<'_> {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        while self.bits == 0 {
            self.at += 1;
            self.bits = *self.words.get(self.at)?;
        }
        let b = self.bits.trailing_zeros() as usize;
        self.bits &= self.bits - 1;
        Some(self.at * 64 + b)
    }
}

/// The lanes of chunk `c` that lie in `lo ..= hi`.
#[inline]
fn range_lanes(c: usize, (lo, hi): (usize, usize)) -> u32 {
    let at = c * CHUNK;
    let a = lo.saturating_sub(at).min(CHUNK);
    let b = (hi + 1).saturating_sub(at).min(CHUNK);
    if a >= b {
        0
    } else {
        (((1u64 << b) - 1) & !((1u64 << a) - 1)) as u32
    }
}

/// The lanes of chunk `c` that lie in `lo ..= hi`, and those of them live in `live`.
#[inline]
fn chunk_lanes(c: usize, (lo, hi): (usize, usize), live: &[u64]) -> (u32, u32) {
    let at = c * CHUNK;
    let range = range_lanes(c, (lo, hi));
    let live = ((live[at / 64] >> (at % 64)) & 0xFFFF) as u32;
    (range, range & live)
}

/// A pixel's memory of its last sample, for [`Segments`].
struct LaneState<V> {
    prev: V,
    prev_gradient: [V; 3],
    prev_at: u32,
}

/// The inputs of [`Lanes::composite_row_shaded`], and its per-lane step, shared by every
/// lane type: the shaded datapath is the same scalar code whatever holds the pixels, so its
/// bits are the same in every lane.
struct ShadedLanes<'a, 'b, V, W> {
    planes: &'a [&'b [V]],
    gradient: [&'a [&'b [V]]; 3],
    wk: &'a WeightRow<W>,
    classifier: &'a Classifier,
    r: &'a [f32],
    segments: Option<Segments<'a>>,
    shade: ShadeRow<'a>,
}

/// One pixel's shaded step: composites its sample (and the segment before it) and says
/// whether the pixel turned opaque.
type ShadedStep<'s, P, V> = dyn FnMut(&mut P, &mut LaneState<V>) -> bool + 's;

impl<V: Copy + Default, W: Copy> ShadedLanes<'_, '_, V, W> {
    /// For each live column in `range` of the chunks set in `work`: `lane(col, step)` hands
    /// the column's pixel and state to `step`. Returns (composited, computed).
    fn run<A: Arithmetic<V = V, W = W>>(
        &self,
        arith: &A,
        range: (usize, usize),
        work: &[u64],
        mut liveness: Liveness<'_>,
        mut lane: impl FnMut(usize, &mut ShadedStep<'_, A::Pixel, V>) -> bool,
    ) -> (u64, u64) {
        let k = liveness.k;
        let (mut composited, mut computed) = (0, 0);
        let k_pass = |planes: &[&[V]], col: usize| {
            let mut b = [V::default(); MAX_TAPS];
            for (bn, plane) in b.iter_mut().zip(planes) {
                *bn = plane[col];
            }
            arith.dot(self.wk.as_slice(), &b[..planes.len()])
        };
        let shade = self.shade;
        let lit_of = |g: [V; 3], l: [f32; 3]| {
            crate::datapath::shade::lit(
                g.map(|x| arith.sample_value(x)),
                l,
                shade.flat,
                shade.shading,
            )
        };
        for c in set_bits(work) {
            let (in_range, active) = chunk_lanes(c, range, liveness.live);
            computed += in_range.count_ones() as u64;
            composited += active.count_ones() as u64;
            let mut opaque = 0;
            let mut bits = active;
            while bits != 0 {
                let q = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let col = c * CHUNK + q;
                let sample = k_pass(self.planes, col);
                let g = self.gradient.map(|p| k_pass(p, col));
                let l = shade.lights.map(|c| c[col]);
                let mut step = |pixel: &mut A::Pixel, state: &mut LaneState<V>| {
                    if let Some(seg) = self.segments {
                        // The segment from the previous slice's sample, its gradient between
                        // the two samples' as the value is, then this sample.
                        if k > 0 && state.prev_at == k - 1 {
                            let (prev, prev_g) = (state.prev, state.prev_gradient);
                            for j in 0..seg.steps.weights().len() {
                                let v = arith.between(prev, sample, j, seg.steps);
                                let gj =
                                    [0, 1, 2].map(|a| arith.between(prev_g[a], g[a], j, seg.steps));
                                arith.composite_lit(pixel, self.classifier, v, seg.r[col], || {
                                    lit_of(gj, l)
                                });
                            }
                        }
                        state.prev = sample;
                        state.prev_gradient = g;
                        state.prev_at = k;
                    }
                    arith.composite_lit(pixel, self.classifier, sample, self.r[col], || {
                        lit_of(g, l)
                    });
                    arith.is_opaque(pixel)
                };
                if lane(col, &mut step) {
                    opaque |= 1 << q;
                }
            }
            liveness.turned_opaque(c, opaque);
        }
        (composited, computed)
    }
}

/// Lane by lane, through the [`Arithmetic`] trait: every arithmetic, any machine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scalar;

/// The pixel state of a band row for [`Scalar`]: the pixels, and each one's last sample and
/// the slice it was taken at (for [`Segments`]).
pub struct ScalarRow<P, V> {
    pixels: Vec<P>,
    prev: Vec<V>,
    /// The last sample's gradient (shaded renders with sub-steps).
    prev_gradient: Vec<[V; 3]>,
    prev_at: Vec<u32>,
    /// The pixels of a projection mode.
    proj: Vec<Projected>,
}

impl<A: Arithmetic> Lanes<A> for Scalar {
    type Row = ScalarRow<A::Pixel, A::V>;
    const NAME: &'static str = "scalar";

    fn new_row(&self, arith: &A, span: usize, uses: RowUse) -> Self::Row {
        let gradients = uses.segments && uses.gradients;
        ScalarRow {
            pixels: vec![arith.new_pixel(); span],
            prev: vec_if(uses.segments, A::V::default(), span),
            prev_gradient: vec_if(gradients, [A::V::default(); 3], span),
            prev_at: vec_if(uses.segments, NO_SAMPLE, span),
            proj: vec_if(uses.projection, Projected::default(), span),
        }
    }

    fn partials_row(
        &self,
        arith: &A,
        taps: &RowTaps<'_, A::V, A::W>,
        chunks: &mut [u64],
        out: &mut [A::V],
    ) -> u64 {
        let m = taps.m;
        if taps.rows.len() < m {
            return 0;
        }
        let mut n = 0;
        for c in set_bits(chunks) {
            n += 1;
            for col in c * CHUNK..(c + 1) * CHUNK {
                let mut wi = [A::W::default(); MAX_TAPS];
                for (l, x) in wi[..m].iter_mut().enumerate() {
                    *x = taps.w[l * taps.stride + col];
                }
                let first = taps.idx[col] as usize;
                let mut a = [A::V::default(); MAX_TAPS];
                for (am, row) in a[..m].iter_mut().zip(taps.rows) {
                    *am = arith.dot(&wi[..m], &row[first..first + m]);
                }
                out[col] = arith.dot(taps.wj.as_slice(), &a[..m]);
            }
        }
        chunks.fill(0);
        n
    }

    fn composite_row(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        mut liveness: Liveness<'_>,
    ) -> (u64, u64) {
        let k = liveness.k;
        let (mut composited, mut computed) = (0, 0);
        for c in set_bits(work) {
            let (in_range, active) = chunk_lanes(c, range, liveness.live);
            computed += in_range.count_ones() as u64;
            composited += active.count_ones() as u64;
            let mut opaque = 0;
            let mut bits = active;
            while bits != 0 {
                let q = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let col = c * CHUNK + q;
                let mut b = [A::V::default(); MAX_TAPS];
                for (bn, plane) in b.iter_mut().zip(planes) {
                    *bn = plane[col];
                }
                let sample = arith.dot(wk.as_slice(), &b[..planes.len()]);
                let pixel = &mut row.pixels[col];
                if let Some(seg) = segments {
                    // The segment from the previous slice's sample, then this sample.
                    if k > 0 && row.prev_at[col] == k - 1 {
                        let prev = row.prev[col];
                        arith.composite_between(
                            pixel, classifier, prev, sample, seg.steps, seg.r[col],
                        );
                    }
                    row.prev[col] = sample;
                    row.prev_at[col] = k;
                }
                arith.composite(pixel, classifier, sample, r[col]);
                if arith.is_opaque(pixel) {
                    opaque |= 1 << q;
                }
            }
            liveness.turned_opaque(c, opaque);
        }
        (composited, computed)
    }

    fn composite_row_shaded(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        gradient: [&[&[A::V]]; 3],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        liveness: Liveness<'_>,
        shade: ShadeRow<'_>,
    ) -> (u64, u64) {
        let lanes = ShadedLanes {
            planes,
            gradient,
            wk,
            classifier,
            r,
            segments,
            shade,
        };
        lanes.run(arith, range, work, liveness, |col, step| {
            let mut state = LaneState {
                prev: row.prev[col],
                prev_gradient: row.prev_gradient[col],
                prev_at: row.prev_at[col],
            };
            let opaque = step(&mut row.pixels[col], &mut state);
            (row.prev[col], row.prev_gradient[col], row.prev_at[col]) =
                (state.prev, state.prev_gradient, state.prev_at);
            opaque
        })
    }

    fn rgba(&self, arith: &A, row: &Self::Row, c: usize) -> [f32; 4] {
        arith.rgba(&row.pixels[c])
    }

    fn project_row(
        &self,
        arith: &A,
        row: &mut Self::Row,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        mode: ProjectionMode,
        w: f32,
        range: (usize, usize),
        work: &[u64],
    ) -> u64 {
        let mut computed = 0;
        for c in set_bits(work) {
            let in_range = range_lanes(c, range);
            computed += in_range.count_ones() as u64;
            let mut bits = in_range;
            while bits != 0 {
                let q = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let col = c * CHUNK + q;
                let mut b = [A::V::default(); MAX_TAPS];
                for (bn, plane) in b.iter_mut().zip(planes) {
                    *bn = plane[col];
                }
                let sample = arith.dot(wk.as_slice(), &b[..planes.len()]);
                row.proj[col].add(mode, arith.sample_value(sample), w);
            }
        }
        computed
    }

    fn projected(&self, row: &Self::Row, c: usize) -> Projected {
        row.proj[c]
    }
}

/// The pixel state of a band row in structure-of-arrays form, for vector loads.
pub struct SoaRow {
    red: Vec<f32>,
    green: Vec<f32>,
    blue: Vec<f32>,
    t: Vec<f32>,
    /// Each pixel's last sample and its slice (for [`Segments`]).
    prev: Vec<f32>,
    /// The last sample's gradient, a component per vector (shaded renders with sub-steps).
    prev_gradient: [Vec<f32>; 3],
    prev_at: Vec<u32>,
    /// The pixels of a projection mode ([`Projected`]).
    acc: Vec<f32>,
    weight: Vec<f32>,
}

impl SoaRow {
    /// A row of `span` transparent pixels, holding what `uses` says.
    fn new(span: usize, uses: RowUse) -> SoaRow {
        let gradients = uses.segments && uses.gradients;
        SoaRow {
            red: vec![0.0; span],
            green: vec![0.0; span],
            blue: vec![0.0; span],
            t: vec![1.0; span],
            prev: vec_if(uses.segments, 0.0, span),
            prev_gradient: std::array::from_fn(|_| vec_if(gradients, 0.0, span)),
            prev_at: vec_if(uses.segments, NO_SAMPLE, span),
            acc: vec_if(uses.projection, 0.0, span),
            weight: vec_if(uses.projection, 0.0, span),
        }
    }

    /// Premultiplied RGBA of column `c`.
    fn rgba(&self, c: usize) -> [f32; 4] {
        [self.red[c], self.green[c], self.blue[c], 1.0 - self.t[c]]
    }
}

/// The lengths the vector `partials_row` kernels rely on: weight and output rows of whole
/// chunks, chunk bounds for every chunk (those of `idx`: the kernels trust them).
fn check_partials(taps: &RowTaps<'_, f32, f32>, chunks: &[u64], out: &[f32]) {
    let (m, span) = (taps.m, taps.stride);
    assert!(taps.idx.len() >= span && out.len() >= span && taps.w.len() >= m * span);
    assert!(span.is_multiple_of(CHUNK) && (1..=MAX_TAPS).contains(&m));
    assert!(taps.chunk_idx.len() * CHUNK >= span && chunks.len() * 64 * CHUNK >= span);
    debug_assert!(taps.chunk_idx.iter().enumerate().all(|(c, &(lo, hi))| {
        let i = &taps.idx[c * CHUNK..(c + 1) * CHUNK];
        i.iter().all(|&x| x >= lo && x <= hi)
    }));
}

/// With segments, the lengths the vector kernels rely on: the sub-steps' exponents and the
/// row's last samples (and gradients, `shaded`), which a row holds only when made for them
/// ([`RowUse`]).
fn check_segments(row: &SoaRow, segments: Option<&Segments<'_>>, shaded: bool) {
    let span = row.t.len();
    if let Some(seg) = segments {
        assert!(seg.r.len() >= span);
        assert!(row.prev.len() >= span && row.prev_at.len() >= span);
        assert!(!shaded || row.prev_gradient.iter().all(|g| g.len() >= span));
    }
}

/// The lengths the vector `composite_row` kernels rely on: planes, exponents, work and
/// liveness covering the row's span.
fn check_composite(
    row: &SoaRow,
    planes: &[&[f32]],
    r: &[f32],
    work: &[u64],
    liveness: &Liveness<'_>,
) {
    let span = row.t.len();
    assert!(r.len() >= span && planes.iter().all(|p| p.len() >= span));
    assert!(work.len() * 64 * CHUNK >= span && liveness.live.len() * 64 >= span);
    assert!(liveness.opaque_at.len() >= span);
}

/// `Lanes::project_row` on a structure-of-arrays row, eight lanes at a time in portable code
/// that the compiler vectorizes (the k pass, then the mode's update, as `Projected::add`): the
/// projection modes do no classification per sample, so they need no intrinsics.
#[allow(clippy::too_many_arguments)]
fn project_soa(
    row: &mut SoaRow,
    planes: &[&[f32]],
    wk: &WeightRow<f32>,
    mode: ProjectionMode,
    w: f32,
    range: (usize, usize),
    work: &[u64],
) -> u64 {
    let span = row.t.len();
    assert!(planes.iter().all(|p| p.len() >= span));
    let mut computed = 0;
    for c in set_bits(work) {
        if c * CHUNK >= span {
            break;
        }
        let in_range = range_lanes(c, range);
        computed += in_range.count_ones() as u64;
        let at = c * CHUNK;
        let mut s = [0f32; CHUNK];
        for (n, plane) in planes.iter().enumerate() {
            let wn = wk.w[n];
            for (q, sq) in s.iter_mut().enumerate() {
                *sq += wn * plane[at + q];
            }
        }
        for (q, &v) in s.iter().enumerate() {
            if in_range & (1 << q) != 0 {
                let mut p = Projected {
                    acc: row.acc[at + q],
                    weight: row.weight[at + q],
                };
                p.add(mode, v, w);
                row.acc[at + q] = p.acc;
                row.weight[at + q] = p.weight;
            }
        }
    }
    computed
}

/// The vector lanes of instruction set `S` (`kernels.rs` compiled for it), holding rows as
/// [`SoaRow`]s; made only where the CPU has the instructions ([`avx2`], [`avx512`]) or, for
/// [`simd::Portable`], anywhere ([`portable`]).
#[derive(Clone, Copy, Debug)]
pub struct Vector<S> {
    _private: std::marker::PhantomData<S>,
}

/// The AVX2 lanes: eight `f32` lanes.
#[cfg(target_arch = "x86_64")]
pub type Avx2 = Vector<x86_avx2::X86Avx2>;
/// The AVX-512 lanes: sixteen `f32` lanes.
#[cfg(target_arch = "x86_64")]
pub type Avx512 = Vector<x86_avx512::X86Avx512>;
/// The vector kernels on sixteen portable lanes (plain Rust arrays).
pub type Portable16 = Vector<simd::Portable<16>>;

/// The AVX2 lanes, when this machine has them (with POPCNT and BMI1).
#[cfg(target_arch = "x86_64")]
pub fn avx2() -> Option<Avx2> {
    crate::cpu::has_avx2().then_some(Vector {
        _private: std::marker::PhantomData,
    })
}

/// The AVX-512 lanes, when this machine has them (AVX-512F with AVX2, POPCNT and BMI1/2).
#[cfg(target_arch = "x86_64")]
pub fn avx512() -> Option<Avx512> {
    crate::cpu::has_avx512().then_some(Vector {
        _private: std::marker::PhantomData,
    })
}

/// No AVX2 lanes off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub fn avx2() -> Option<Portable16> {
    None
}

/// No AVX-512 lanes off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub fn avx512() -> Option<Portable16> {
    None
}

/// The vector kernels on sixteen portable lanes: any machine.
pub fn portable() -> Portable16 {
    Vector {
        _private: std::marker::PhantomData,
    }
}

impl<S: kernels::Isa> Lanes<FloatArith> for Vector<S> {
    type Row = SoaRow;
    const NAME: &'static str = S::NAME;
    const SPLIT_PASSES: bool = true;

    fn new_row(&self, _arith: &FloatArith, span: usize, uses: RowUse) -> SoaRow {
        SoaRow::new(span, uses)
    }

    fn partials_row(
        &self,
        _arith: &FloatArith,
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        check_partials(taps, chunks, out);
        // SAFETY: a `Vector<S>` exists only where the CPU has `S`'s instructions; every
        // chunk's tap indices are checked against the rows in the loop before its loads.
        unsafe { S::partials_row(taps, chunks, out) }
    }

    fn i_pass_row(
        &self,
        _arith: &FloatArith,
        taps: &RowTaps<'_, f32, f32>,
        chunks: &[u64],
        out: &mut [f32],
    ) {
        check_partials(taps, chunks, out);
        assert_eq!(taps.rows.len(), 1);
        // SAFETY: as for `partials_row`.
        unsafe { S::i_pass_row(taps, chunks, out) }
    }

    fn j_pass_row(
        &self,
        _arith: &FloatArith,
        a: &[&[f32]],
        wj: &WeightRow<f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        let span = out.len();
        assert!(span.is_multiple_of(CHUNK) && chunks.len() * 64 * CHUNK >= span);
        assert!((1..=MAX_TAPS).contains(&a.len()) && a.iter().all(|r| r.len() >= span));
        // SAFETY: the CPU has `S`'s instructions; chunks beyond the span are not read
        // (checked in the loop), the rows hold the span.
        unsafe { S::j_pass_row(a, wj, chunks, out) }
    }

    fn composite_row(
        &self,
        _arith: &FloatArith,
        row: &mut SoaRow,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        liveness: Liveness<'_>,
    ) -> (u64, u64) {
        check_composite(row, planes, r, work, &liveness);
        check_segments(row, segments.as_ref(), false);
        let args = kernels::CompositeArgs {
            row,
            planes,
            wk,
            classifier,
            r,
            range,
            work,
            segments,
            liveness,
        };
        // SAFETY: the CPU has `S`'s instructions; the lengths the kernel relies on are
        // checked above, and table indices are clamped to the table.
        unsafe { S::composite_row(args) }
    }

    fn composite_row_shaded(
        &self,
        _arith: &FloatArith,
        row: &mut SoaRow,
        planes: &[&[f32]],
        gradient: [&[&[f32]]; 3],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<Segments<'_>>,
        liveness: Liveness<'_>,
        shade: ShadeRow<'_>,
    ) -> (u64, u64) {
        check_composite(row, planes, r, work, &liveness);
        assert!(gradient
            .iter()
            .all(|g| g.len() == planes.len() && g.iter().all(|p| p.len() >= row.t.len())));
        assert!(shade.lights.iter().all(|l| l.len() >= row.t.len()));
        check_segments(row, segments.as_ref(), true);
        let args = kernels::CompositeArgs {
            row,
            planes,
            wk,
            classifier,
            r,
            range,
            work,
            segments,
            liveness,
        };
        // SAFETY: as for `composite_row`.
        unsafe { S::composite_row_shaded(args, gradient, shade) }
    }

    fn rgba(&self, _arith: &FloatArith, row: &SoaRow, c: usize) -> [f32; 4] {
        row.rgba(c)
    }

    fn project_row(
        &self,
        _arith: &FloatArith,
        row: &mut SoaRow,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        mode: ProjectionMode,
        w: f32,
        range: (usize, usize),
        work: &[u64],
    ) -> u64 {
        project_soa(row, planes, wk, mode, w, range, work)
    }

    fn projected(&self, row: &SoaRow, c: usize) -> Projected {
        Projected {
            acc: row.acc[c],
            weight: row.weight[c],
        }
    }
}

mod choice;
mod kernels;
pub mod simd;

pub use choice::LaneChoice;

#[cfg(target_arch = "x86_64")]
pub mod x86_avx2;

#[cfg(target_arch = "x86_64")]
pub mod x86_avx512;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::shearwarp::layout::ROW_PAD;

    /// `set_bits` yields every set bit once, ascending: empty and all-zero words, bits 0 and
    /// 63, words after empty ones.
    #[test]
    fn set_bits_yields_each_set_bit_in_order() {
        let cases: [&[u64]; 6] = [
            &[],
            &[0],
            &[0, 0, 1 << 63],
            &[1, 0, 0, 1 | 1 << 40],
            &[!0, 0x8000_0000_0000_0001],
            &[0x0123_4567_89ab_cdef, 0, 0xfedc_ba98_7654_3210, 0],
        ];
        for words in cases {
            let naive: Vec<usize> = (0..words.len() * 64)
                .filter(|&b| words[b / 64] >> (b % 64) & 1 == 1)
                .collect();
            assert_eq!(set_bits(words).collect::<Vec<_>>(), naive, "{words:x?}");
        }
    }

    /// The two passes (the trait's scalar definition, and the AVX2 kernels where the CPU has
    /// them) give `partials_row`'s bits, for a chunk whose taps fit the permute window and one
    /// that needs gathers, with three taps per axis.
    /// An i pass of one row into its output, and a j pass of the i passes over the chunks.
    type IPass<'a> = &'a dyn Fn(&RowTaps<'_, f32, f32>, &mut [f32]);
    type JPass<'a> = &'a dyn Fn(&[&[f32]], &mut [u64], &mut [f32]) -> u64;

    #[test]
    fn split_passes_give_the_fused_partial_sums() {
        let (m, span, ni) = (3usize, 64usize, 40usize);
        let row_len = ni + 2 * ROW_PAD + 32;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.3
        };
        let rows: Vec<Vec<f32>> = (0..m)
            .map(|_| (0..row_len).map(|_| next() * 200.0).collect())
            .collect();
        // Chunks 0-2 rise by about half a voxel per column (a permute window); chunk 3
        // spreads over 2 voxels per column (gathers).
        let idx: Vec<i32> = (0..span)
            .map(|c| {
                if c < 48 {
                    (c / 2) as i32 + 1
                } else {
                    ((c - 48) * 2) as i32
                }
            })
            .collect();
        let chunk_idx: Vec<(i32, i32)> = idx
            .chunks(CHUNK)
            .map(|c| (*c.iter().min().unwrap(), *c.iter().max().unwrap()))
            .collect();
        let w: Vec<f32> = (0..m * span).map(|_| next()).collect();
        let mut wj = WeightRow {
            w: [0.0; MAX_TAPS],
            len: m,
        };
        for x in &mut wj.w[..m] {
            *x = next();
        }
        let refs: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
        let taps = RowTaps {
            rows: &refs,
            m,
            idx: &idx,
            chunk_idx: &chunk_idx,
            w: &w,
            stride: span,
            wj: &wj,
        };
        let chunks = [0b1111u64];
        let mut fused = vec![0.0f32; span];
        Scalar.partials_row(&FloatArith, &taps, &mut chunks.clone(), &mut fused);
        let split = |i_pass: IPass<'_>, j_pass: JPass<'_>| {
            let a: Vec<Vec<f32>> = refs
                .iter()
                .map(|row| {
                    let mut a = vec![0.0; span];
                    let one = RowTaps {
                        rows: std::slice::from_ref(row),
                        ..taps
                    };
                    i_pass(&one, &mut a);
                    a
                })
                .collect();
            let a: Vec<&[f32]> = a.iter().map(|r| r.as_slice()).collect();
            let mut out = vec![0.0f32; span];
            let mut left = chunks;
            assert_eq!(j_pass(&a, &mut left, &mut out), 4);
            assert_eq!(left, [0]);
            out
        };
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let scalar = split(
            &|t, a| Scalar.i_pass_row(&FloatArith, t, &chunks, a),
            &|a, c, out| Lanes::<FloatArith>::j_pass_row(&Scalar, &FloatArith, a, &wj, c, out),
        );
        assert_eq!(bits(&scalar), bits(&fused));
        if let Some(avx2) = avx2() {
            let mut fused_avx2 = vec![0.0f32; span];
            avx2.partials_row(&FloatArith, &taps, &mut chunks.clone(), &mut fused_avx2);
            assert_eq!(bits(&fused_avx2), bits(&fused));
            let lanes = split(
                &|t, a| avx2.i_pass_row(&FloatArith, t, &chunks, a),
                &|a, c, out| avx2.j_pass_row(&FloatArith, a, &wj, c, out),
            );
            assert_eq!(bits(&lanes), bits(&fused));
        }
    }
}
