//! The engine's inner loops, for one base row at a time over a bitmask of chunks of [`CHUNK`]
//! columns (`shearwarp.rs`, Step 4): the in-slice partial sums of the chunks, and their k pass,
//! classification and compositing. [`Scalar`] runs them lane by lane through the
//! [`Arithmetic`] trait, for every arithmetic; [`Avx512`] runs the `f32` datapath sixteen lanes
//! at a time. Both do the same correctly rounded `f32` operations in the same order (no fused
//! multiply-add), so their images agree bit for bit; tests compare them.

// The loops index several parallel arrays (weights, taps, pixel planes) by one column.
#![allow(clippy::needless_range_loop)]

use crate::arith::{Arithmetic, FloatArith, WeightRow};
use crate::classify::{Classifier, Composite, Projected, ProjectionMode, SubSteps};
use crate::kernel::MAX_TAPS;
use crate::shade::Shading;
use crate::shearwarp::CHUNK;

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

/// A voxel row in its stored type, from its first voxel to the end of its level's data.
#[derive(Clone, Copy, Debug)]
pub enum RawRow<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
    I16(&'a [i16]),
    F32(&'a [f32]),
}

impl RawRow<'_> {
    /// Voxels from the row's start to the end of the data.
    pub fn len(&self) -> usize {
        match self {
            RawRow::U8(v) => v.len(),
            RawRow::U16(v) => v.len(),
            RawRow::I16(v) => v.len(),
            RawRow::F32(v) => v.len(),
        }
    }

    /// Never empty in use; for clippy's sake.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What the i and j passes of one base row in one level slice read.
pub struct RowTaps<'a, V, W> {
    /// The `M` voxel rows of the footprint converted to datapath values with `ROW_PAD` edge
    /// copies on each side (`rows[m]` for tap row `m`), or empty when not converted yet.
    pub(crate) rows: &'a [&'a [V]],
    /// The same rows in their stored type, and their length `n_i`.
    pub(crate) raw: &'a [RawRow<'a>],
    pub(crate) ni: usize,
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

/// The inner loops of the engine in arithmetic `A`.
pub trait Lanes<A: Arithmetic>: Sync {
    /// The pixel state of one band row (colour and transmittance of every span column).
    type Row: Send;
    /// Which loops these are (`--stats`).
    const NAME: &'static str;
    /// True when [`Lanes::partials_row`] can read interior taps from the stored voxels, so
    /// rows need converting only for the chunks it leaves.
    const DIRECT: bool;

    /// A row of `span` transparent pixels.
    fn new_row(&self, arith: &A, span: usize) -> Self::Row;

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
fn set_bits(words: &[u64]) -> impl Iterator<Item = usize> + '_ {
    words.iter().enumerate().flat_map(|(w, &word)| {
        let mut bits = word;
        std::iter::from_fn(move || {
            (bits != 0).then(|| {
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                w * 64 + b
            })
        })
    })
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
            crate::shade::lit(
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

/// [`Lanes::composite_row_shaded`] on a structure-of-arrays row: the shared scalar step, lane
/// by lane (the partial sums before it ran in the vector lanes).
#[allow(clippy::too_many_arguments)]
fn composite_shaded_soa(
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
    let lanes = ShadedLanes {
        planes,
        gradient,
        wk,
        classifier,
        r,
        segments,
        shade,
    };
    lanes.run(&FloatArith, range, work, liveness, |col, step| {
        let mut pixel = Composite {
            c: [row.red[col], row.green[col], row.blue[col]],
            t: row.t[col],
        };
        let mut state = LaneState {
            prev: row.prev[col],
            prev_gradient: row.prev_gradient.each_ref().map(|g| g[col]),
            prev_at: row.prev_at[col],
        };
        let opaque = step(&mut pixel, &mut state);
        [row.red[col], row.green[col], row.blue[col]] = pixel.c;
        row.t[col] = pixel.t;
        (row.prev[col], row.prev_at[col]) = (state.prev, state.prev_at);
        for (g, v) in row.prev_gradient.iter_mut().zip(state.prev_gradient) {
            g[col] = v;
        }
        opaque
    })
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
    const DIRECT: bool = false;

    fn new_row(&self, arith: &A, span: usize) -> Self::Row {
        ScalarRow {
            pixels: vec![arith.new_pixel(); span],
            prev: vec![A::V::default(); span],
            prev_gradient: vec![[A::V::default(); 3]; span],
            prev_at: vec![NO_SAMPLE; span],
            proj: vec![Projected::default(); span],
        }
    }

    fn partials_row(
        &self,
        arith: &A,
        taps: &RowTaps<'_, A::V, A::W>,
        chunks: &mut [u64],
        out: &mut [A::V],
    ) -> u64 {
        let m = taps.raw.len();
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

/// The AVX-512 loops, when this machine has them.
pub fn avx512() -> Option<Avx512> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("popcnt")
            && std::arch::is_x86_feature_detected!("bmi1")
            && std::arch::is_x86_feature_detected!("bmi2")
        {
            return Some(Avx512 { _private: () });
        }
    }
    None
}

/// Sixteen `f32` lanes with AVX-512 (x86-64 only; with POPCNT and BMI1/2 for the chunk
/// masks); made only by [`avx512`], on a machine that has the instructions.
#[derive(Clone, Copy, Debug)]
pub struct Avx512 {
    _private: (),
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
    /// A row of `span` transparent pixels.
    fn new(span: usize) -> SoaRow {
        SoaRow {
            red: vec![0.0; span],
            green: vec![0.0; span],
            blue: vec![0.0; span],
            t: vec![1.0; span],
            prev: vec![0.0; span],
            prev_gradient: std::array::from_fn(|_| vec![0.0; span]),
            prev_at: vec![NO_SAMPLE; span],
            acc: vec![0.0; span],
            weight: vec![0.0; span],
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
    let (m, span) = (taps.raw.len(), taps.stride);
    assert!(taps.idx.len() >= span && out.len() >= span && taps.w.len() >= m * span);
    assert!(span.is_multiple_of(CHUNK) && (1..=MAX_TAPS).contains(&m));
    assert!(taps.chunk_idx.len() * CHUNK >= span && chunks.len() * 64 * CHUNK >= span);
    debug_assert!(taps.chunk_idx.iter().enumerate().all(|(c, &(lo, hi))| {
        let i = &taps.idx[c * CHUNK..(c + 1) * CHUNK];
        i.iter().all(|&x| x >= lo && x <= hi)
    }));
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

/// Floats a vector load of taps may read past a chunk's first tap (`band::ROW_SLACK`).
const TAP_WINDOW: usize = 32;

impl Lanes<FloatArith> for Avx512 {
    type Row = SoaRow;
    const NAME: &'static str = "avx512";
    const DIRECT: bool = true;

    fn new_row(&self, _arith: &FloatArith, span: usize) -> SoaRow {
        SoaRow::new(span)
    }

    fn partials_row(
        &self,
        _arith: &FloatArith,
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        // Every read stays in bounds: the weight and output rows hold whole chunks, and each
        // chunk's tap indices are checked against the rows (a tap index is at most
        // n_i - 1 + PAD and a converted row holds n_i + 2 PAD + TAP_WINDOW values).
        check_partials(taps, chunks, out);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx512` exists only where the CPU has AVX-512F; every chunk's tap
        // indices are checked against the rows in the loop before its loads.
        unsafe {
            x86::partials_row(taps, chunks, out)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no AVX-512 lanes off x86-64")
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
        if let Some(seg) = segments {
            assert!(seg.r.len() >= row.t.len());
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx512` exists only where the CPU has AVX-512F; chunks beyond the span
        // are not read (checked in the loop), and table indices are clamped to the table.
        unsafe {
            match segments {
                None => x86::composite_row(row, planes, wk, classifier, r, range, work, liveness),
                Some(seg) => x86::composite_row_segments(
                    row, planes, wk, classifier, r, range, work, seg, liveness,
                ),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no AVX-512 lanes off x86-64")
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
        composite_shaded_soa(
            row, planes, gradient, wk, classifier, r, range, work, segments, liveness, shade,
        )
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

/// The AVX2 loops, when this machine has them (for CPUs without AVX-512).
pub fn avx2() -> Option<Avx2> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
            && std::arch::is_x86_feature_detected!("bmi1")
        {
            return Some(Avx2 { _private: () });
        }
    }
    None
}

/// Eight `f32` lanes with AVX2 (x86-64 only), each chunk in two halves; made only by
/// [`avx2`], on a machine that has the instructions. It reads the converted rows by gathers
/// (no direct reads of the stored voxels).
#[derive(Clone, Copy, Debug)]
pub struct Avx2 {
    _private: (),
}

impl Lanes<FloatArith> for Avx2 {
    type Row = SoaRow;
    const NAME: &'static str = "avx2";
    const DIRECT: bool = false;

    fn new_row(&self, _arith: &FloatArith, span: usize) -> SoaRow {
        SoaRow::new(span)
    }

    fn partials_row(
        &self,
        _arith: &FloatArith,
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        check_partials(taps, chunks, out);
        if taps.rows.len() < taps.raw.len() {
            return 0;
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2` exists only where the CPU has AVX2; every chunk's tap indices are
        // checked against the rows in the loop before its gathers.
        unsafe {
            x86_avx2::partials_row(taps, chunks, out)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no AVX2 lanes off x86-64")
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
        if let Some(seg) = segments {
            assert!(seg.r.len() >= row.t.len());
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as for `partials_row`; table indices are clamped to the table.
        unsafe {
            x86_avx2::composite_row(
                row, planes, wk, classifier, r, range, work, segments, liveness,
            )
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no AVX2 lanes off x86-64")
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
        // SAFETY: `avx2()` made this value only where the CPU has AVX2; the lengths the
        // kernel relies on are checked above.
        unsafe {
            x86_avx2::composite_row_shaded(
                row, planes, gradient, wk, classifier, r, range, work, segments, liveness, shade,
            )
        }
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

#[cfg(target_arch = "x86_64")]
mod x86_avx2 {
    //! The AVX2 kernels: the scalar datapath's operations, eight lanes at a time, in the same
    //! order (`classify.rs`, `kernel::dot1`); a chunk of sixteen columns is two halves.

    use std::arch::x86_64::*;

    use super::{RowTaps, SoaRow};
    use crate::arith::WeightRow;
    use crate::classify::{Classifier, EXP2M1_COEFFS, OPAQUE_TRANSMITTANCE};
    use crate::shearwarp::CHUNK;

    /// `Lanes::partials_row` for AVX2, from the converted rows by gathers.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    pub(super) unsafe fn partials_row(
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        let m = taps.rows.len();
        let span = taps.stride;
        let row_len = taps.rows.iter().map(|r| r.len()).min().unwrap_or(0);
        let mut n = 0;
        for w in 0..chunks.len() {
            let mut bits = chunks[w];
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                chunks[w] &= !(1u64 << (c % 64));
                if c * CHUNK >= span {
                    continue;
                }
                let (lo, hi) = taps.chunk_idx[c];
                assert!(lo >= 0 && hi as usize + m <= row_len);
                n += 1;
                for half in 0..2 {
                    let at = c * CHUNK + 8 * half;
                    let first = _mm256_loadu_si256(taps.idx.as_ptr().add(at) as *const __m256i);
                    let mut b = _mm256_setzero_ps();
                    for (mm, row) in taps.rows.iter().enumerate() {
                        let mut a = _mm256_setzero_ps();
                        for l in 0..m {
                            let i = _mm256_add_epi32(first, _mm256_set1_epi32(l as i32));
                            let v = _mm256_i32gather_ps::<4>(row.as_ptr(), i);
                            let wl = _mm256_loadu_ps(taps.w.as_ptr().add(l * taps.stride + at));
                            a = _mm256_add_ps(a, _mm256_mul_ps(wl, v));
                        }
                        b = _mm256_add_ps(b, _mm256_mul_ps(_mm256_set1_ps(taps.wj.w[mm]), a));
                    }
                    _mm256_storeu_ps(out.as_mut_ptr().add(at), b);
                }
            }
        }
        n
    }

    /// `1 - 2^x` lane by lane: `classify::one_minus_exp2`.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn one_minus_exp2(x: __m256) -> __m256 {
        let big = _mm256_cmp_ps::<_CMP_NGE_UQ>(x, _mm256_set1_ps(-126.0));
        let y = _mm256_add_ps(x, _mm256_set1_ps(0.5));
        let t = _mm256_cvttps_epi32(y);
        // Where trunc(y) lies above y, one less: the comparison's all-ones is -1.
        let above = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_cvtepi32_ps(t), y));
        let n = _mm256_add_epi32(t, above);
        let f = _mm256_sub_ps(x, _mm256_cvtepi32_ps(n));
        let c = EXP2M1_COEFFS;
        let mut p = _mm256_set1_ps(c[5]);
        for &ci in c[..5].iter().rev() {
            p = _mm256_add_ps(_mm256_mul_ps(p, f), _mm256_set1_ps(ci));
        }
        let e = _mm256_mul_ps(f, p);
        let near = _mm256_sub_ps(_mm256_setzero_ps(), e);
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            n,
            _mm256_set1_epi32(127),
        )));
        let one = _mm256_set1_ps(1.0);
        let far = _mm256_sub_ps(one, _mm256_mul_ps(scale, _mm256_add_ps(one, e)));
        let zero_n = _mm256_castsi256_ps(_mm256_cmpeq_epi32(n, _mm256_setzero_si256()));
        let alpha = _mm256_blendv_ps(far, near, zero_n);
        _mm256_blendv_ps(alpha, one, big)
    }

    /// The lanes of `bits` (eight) as a vector mask.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn lane_mask(bits: u32) -> __m256 {
        let lanes = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let set = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lanes);
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lanes))
    }

    /// Colour and opacity of eight samples, for compositing.
    #[derive(Clone, Copy)]
    struct Classified {
        red: __m256,
        green: __m256,
        blue: __m256,
        alpha: __m256,
    }

    /// Entries `e` of the interleaved table (`Classifier::entries`, `[r, g, b, la]`): one
    /// 16-byte load per lane and a 4x4 transpose per half, cheaper than four gathers on CPUs
    /// whose gathers are microcoded. `e` lies in the table (clamped by the caller).
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn lookup(e: __m256i, entries: &[[f32; 4]]) -> (__m256, __m256, __m256, __m256) {
        let mut idx = [0i32; 8];
        _mm256_storeu_si256(idx.as_mut_ptr() as *mut __m256i, e);
        let p = entries.as_ptr() as *const f32;
        let row = |a: usize, b: usize| {
            _mm256_insertf128_ps::<1>(
                _mm256_castps128_ps256(_mm_loadu_ps(p.add(idx[a] as usize * 4))),
                _mm_loadu_ps(p.add(idx[b] as usize * 4)),
            )
        };
        let (r0, r1, r2, r3) = (row(0, 4), row(1, 5), row(2, 6), row(3, 7));
        let t0 = _mm256_castps_pd(_mm256_unpacklo_ps(r0, r1));
        let t1 = _mm256_castps_pd(_mm256_unpackhi_ps(r0, r1));
        let t2 = _mm256_castps_pd(_mm256_unpacklo_ps(r2, r3));
        let t3 = _mm256_castps_pd(_mm256_unpackhi_ps(r2, r3));
        (
            _mm256_castpd_ps(_mm256_unpacklo_pd(t0, t2)),
            _mm256_castpd_ps(_mm256_unpackhi_pd(t0, t2)),
            _mm256_castpd_ps(_mm256_unpacklo_pd(t1, t3)),
            _mm256_castpd_ps(_mm256_unpackhi_pd(t1, t3)),
        )
    }

    /// Colour and opacity of eight values `s`, opacity exponents from `r_at`:
    /// `classify::Classifier::classify` lane by lane.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn classify(s: __m256, classifier: &Classifier, r_at: *const f32) -> Classified {
        let (t0, inv, last) = classifier.entry_params();
        // The table entry: min(max((s - t0) / h + 1/2, 0), n - 1).
        let x = _mm256_add_ps(
            _mm256_mul_ps(_mm256_sub_ps(s, _mm256_set1_ps(t0)), _mm256_set1_ps(inv)),
            _mm256_set1_ps(0.5),
        );
        let x = _mm256_min_ps(_mm256_max_ps(x, _mm256_setzero_ps()), _mm256_set1_ps(last));
        let e = _mm256_cvttps_epi32(x);
        let (red, green, blue, la) = lookup(e, &classifier.entries);
        let nonzero = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(la, _mm256_setzero_ps()));
        let alpha = if nonzero == 0 {
            _mm256_setzero_ps()
        } else {
            one_minus_exp2(_mm256_mul_ps(_mm256_loadu_ps(r_at), la))
        };
        Classified {
            red,
            green,
            blue,
            alpha,
        }
    }

    /// Compositing of the lanes `act` (eight bits) at span column `at`, if any of them is
    /// visible. Returns the lanes that turned opaque.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn composite(row: &mut SoaRow, at: usize, q: &Classified, act: u32) -> u32 {
        let alpha = q.alpha;
        let visible = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(alpha, _mm256_setzero_ps()))
            as u32
            & act;
        if visible == 0 {
            return 0;
        }
        let mask = lane_mask(act);
        let t_ptr = row.t.as_mut_ptr().add(at);
        let t = _mm256_loadu_ps(t_ptr);
        let ta = _mm256_mul_ps(t, alpha);
        for (plane, colour) in [
            (row.red.as_mut_ptr(), q.red),
            (row.green.as_mut_ptr(), q.green),
            (row.blue.as_mut_ptr(), q.blue),
        ] {
            let cp = plane.add(at);
            let old = _mm256_loadu_ps(cp);
            let sum = _mm256_add_ps(old, _mm256_mul_ps(ta, colour));
            _mm256_storeu_ps(cp, _mm256_blendv_ps(old, sum, mask));
        }
        let t_new = _mm256_mul_ps(t, _mm256_sub_ps(_mm256_set1_ps(1.0), alpha));
        _mm256_storeu_ps(t_ptr, _mm256_blendv_ps(t, t_new, mask));
        let dark = _mm256_cmp_ps::<_CMP_LT_OQ>(t_new, _mm256_set1_ps(OPAQUE_TRANSMITTANCE));
        _mm256_movemask_ps(dark) as u32 & act
    }

    /// `Lanes::composite_row` for AVX2: per chunk, two halves of eight lanes.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn composite_row(
        row: &mut SoaRow,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<super::Segments<'_>>,
        mut liveness: super::Liveness<'_>,
    ) -> (u64, u64) {
        let span = row.t.len();
        let k = liveness.k;
        let (mut composited, mut computed) = (0, 0);
        for (w, &word) in work.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if c * CHUNK >= span {
                    break;
                }
                let (in_range, active) = super::chunk_lanes(c, range, liveness.live);
                computed += in_range.count_ones() as u64;
                composited += active.count_ones() as u64;
                let mut opaque = 0u32;
                for half in 0..2 {
                    let at = c * CHUNK + 8 * half;
                    let act = (active >> (8 * half)) & 0xFF;
                    // The k pass.
                    let mut s = _mm256_setzero_ps();
                    for (n, plane) in planes.iter().enumerate() {
                        let b = _mm256_loadu_ps(plane.as_ptr().add(at));
                        s = _mm256_add_ps(s, _mm256_mul_ps(_mm256_set1_ps(wk.w[n]), b));
                    }
                    if let Some(seg) = segments {
                        // The values between the previous slice's samples and these.
                        let prev_at =
                            _mm256_loadu_si256(row.prev_at.as_ptr().add(at) as *const __m256i);
                        let same = _mm256_cmpeq_epi32(prev_at, _mm256_set1_epi32(k as i32 - 1));
                        let valid = if k > 0 {
                            _mm256_movemask_ps(_mm256_castsi256_ps(same)) as u32 & act
                        } else {
                            0
                        };
                        if valid != 0 {
                            let p = _mm256_loadu_ps(row.prev.as_ptr().add(at));
                            let d = _mm256_sub_ps(s, p);
                            let (lo, hi) = (_mm256_min_ps(p, s), _mm256_max_ps(p, s));
                            for &wj in seg.steps.weights() {
                                let v = _mm256_add_ps(p, _mm256_mul_ps(d, _mm256_set1_ps(wj)));
                                let v = _mm256_min_ps(_mm256_max_ps(v, lo), hi);
                                let q = classify(v, classifier, seg.r.as_ptr().add(at));
                                opaque |= composite(row, at, &q, valid) << (8 * half);
                            }
                        }
                        let mask = lane_mask(act);
                        let pp = row.prev.as_mut_ptr().add(at);
                        _mm256_storeu_ps(pp, _mm256_blendv_ps(_mm256_loadu_ps(pp), s, mask));
                        let pa = row.prev_at.as_mut_ptr().add(at) as *mut __m256i;
                        let now = _mm256_blendv_ps(
                            _mm256_castsi256_ps(_mm256_loadu_si256(pa)),
                            _mm256_castsi256_ps(_mm256_set1_epi32(k as i32)),
                            mask,
                        );
                        _mm256_storeu_si256(pa, _mm256_castps_si256(now));
                    }
                    let q = classify(s, classifier, r.as_ptr().add(at));
                    opaque |= composite(row, at, &q, act) << (8 * half);
                }
                liveness.turned_opaque(c, opaque);
            }
        }
        (composited, computed)
    }

    /// The shading of eight samples with gradient `g` seen along `l` (`shade::lit`, lane by
    /// lane in the same order): `(a, s)`, `(1, 0)` where `|g| <= flat` or is not finite.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn lit(
        g: [__m256; 3],
        l: [__m256; 3],
        flat: f32,
        shading: &crate::shade::Shading,
    ) -> (__m256, __m256) {
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
        let ga = g.map(|c| _mm256_and_ps(c, abs_mask));
        // max(|gx|, max(|gy|, |gz|)): as f32::max where every component is finite (the
        // other lanes are not shaded).
        let big = _mm256_max_ps(ga[0], _mm256_max_ps(ga[1], ga[2]));
        let h = g.map(|c| _mm256_div_ps(c, big));
        let m = _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(h[0], h[0]), _mm256_mul_ps(h[1], h[1])),
            _mm256_mul_ps(h[2], h[2]),
        );
        let len = _mm256_sqrt_ps(m);
        // Shaded where every component is finite and big len > flat (ordered: a zero gradient
        // gives NaN, not shaded).
        let inf = _mm256_set1_ps(f32::INFINITY);
        let finite = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LT_OQ>(ga[0], inf),
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LT_OQ>(ga[1], inf),
                _mm256_cmp_ps::<_CMP_LT_OQ>(ga[2], inf),
            ),
        );
        let shaded = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_mul_ps(big, len), _mm256_set1_ps(flat)),
            finite,
        );
        let n = h.map(|c| _mm256_div_ps(c, len));
        let dot = _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(n[0], l[0]), _mm256_mul_ps(n[1], l[1])),
            _mm256_mul_ps(n[2], l[2]),
        );
        let abs = _mm256_and_ps(dot, abs_mask);
        // min(|dot|, 1), 1 for NaN as f32::min gives.
        let d = _mm256_min_ps(abs, _mm256_set1_ps(1.0));
        let mut dp = d;
        for _ in 1..shading.power {
            dp = _mm256_mul_ps(dp, d);
        }
        let a = _mm256_add_ps(
            _mm256_set1_ps(shading.ambient),
            _mm256_mul_ps(_mm256_set1_ps(shading.diffuse), d),
        );
        let s = _mm256_mul_ps(_mm256_set1_ps(shading.specular), dp);
        (
            _mm256_blendv_ps(_mm256_set1_ps(1.0), a, shaded),
            _mm256_blendv_ps(_mm256_setzero_ps(), s, shaded),
        )
    }

    /// `c' = c a + s` of the classified colours.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn lighted(q: Classified, (a, s): (__m256, __m256)) -> Classified {
        let shade = |c| _mm256_add_ps(_mm256_mul_ps(c, a), s);
        Classified {
            red: shade(q.red),
            green: shade(q.green),
            blue: shade(q.blue),
            alpha: q.alpha,
        }
    }

    /// `Lanes::composite_row_shaded` for AVX2: `composite_row` with the gradient's k pass and
    /// sub-steps, and every classified colour lit (`shade::lit`), per chunk two halves of
    /// eight lanes.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn composite_row_shaded(
        row: &mut SoaRow,
        planes: &[&[f32]],
        gradient: [&[&[f32]]; 3],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        segments: Option<super::Segments<'_>>,
        mut liveness: super::Liveness<'_>,
        shade: super::ShadeRow<'_>,
    ) -> (u64, u64) {
        let span = row.t.len();
        let k = liveness.k;
        let (mut composited, mut computed) = (0, 0);
        let k_pass = |planes: &[&[f32]], at: usize| {
            let mut s = _mm256_setzero_ps();
            for (n, plane) in planes.iter().enumerate() {
                let b = _mm256_loadu_ps(plane.as_ptr().add(at));
                s = _mm256_add_ps(s, _mm256_mul_ps(_mm256_set1_ps(wk.w[n]), b));
            }
            s
        };
        for (w, &word) in work.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if c * CHUNK >= span {
                    break;
                }
                let (in_range, active) = super::chunk_lanes(c, range, liveness.live);
                computed += in_range.count_ones() as u64;
                composited += active.count_ones() as u64;
                let mut opaque = 0u32;
                for half in 0..2 {
                    let at = c * CHUNK + 8 * half;
                    let act = (active >> (8 * half)) & 0xFF;
                    if act == 0 {
                        continue;
                    }
                    // The k passes of the value and of the gradient, and the light.
                    let s = k_pass(planes, at);
                    let g = gradient.map(|p| k_pass(p, at));
                    let l = shade.lights.map(|c| _mm256_loadu_ps(c.as_ptr().add(at)));
                    if let Some(seg) = segments {
                        // The values and gradients between the previous slice's samples and
                        // these.
                        let prev_at =
                            _mm256_loadu_si256(row.prev_at.as_ptr().add(at) as *const __m256i);
                        let same = _mm256_cmpeq_epi32(prev_at, _mm256_set1_epi32(k as i32 - 1));
                        let valid = if k > 0 {
                            _mm256_movemask_ps(_mm256_castsi256_ps(same)) as u32 & act
                        } else {
                            0
                        };
                        let mask = lane_mask(act);
                        if valid != 0 {
                            let between = |p: __m256, s: __m256, wj: f32| {
                                let v = _mm256_add_ps(
                                    p,
                                    _mm256_mul_ps(_mm256_sub_ps(s, p), _mm256_set1_ps(wj)),
                                );
                                _mm256_min_ps(
                                    _mm256_max_ps(v, _mm256_min_ps(p, s)),
                                    _mm256_max_ps(p, s),
                                )
                            };
                            let p = _mm256_loadu_ps(row.prev.as_ptr().add(at));
                            let pg = [0, 1, 2]
                                .map(|a| _mm256_loadu_ps(row.prev_gradient[a].as_ptr().add(at)));
                            for &wj in seg.steps.weights() {
                                let v = between(p, s, wj);
                                let gj = [0, 1, 2].map(|a| between(pg[a], g[a], wj));
                                let q = classify(v, classifier, seg.r.as_ptr().add(at));
                                let q = lighted(q, lit(gj, l, shade.flat, shade.shading));
                                opaque |= composite(row, at, &q, valid) << (8 * half);
                            }
                        }
                        let pp = row.prev.as_mut_ptr().add(at);
                        _mm256_storeu_ps(pp, _mm256_blendv_ps(_mm256_loadu_ps(pp), s, mask));
                        for (a, ga) in g.iter().enumerate() {
                            let gp = row.prev_gradient[a].as_mut_ptr().add(at);
                            _mm256_storeu_ps(gp, _mm256_blendv_ps(_mm256_loadu_ps(gp), *ga, mask));
                        }
                        let pa = row.prev_at.as_mut_ptr().add(at) as *mut __m256i;
                        let now = _mm256_blendv_ps(
                            _mm256_castsi256_ps(_mm256_loadu_si256(pa)),
                            _mm256_castsi256_ps(_mm256_set1_epi32(k as i32)),
                            mask,
                        );
                        _mm256_storeu_si256(pa, _mm256_castps_si256(now));
                    }
                    let q = classify(s, classifier, r.as_ptr().add(at));
                    let q = lighted(q, lit(g, l, shade.flat, shade.shading));
                    opaque |= composite(row, at, &q, act) << (8 * half);
                }
                liveness.turned_opaque(c, opaque);
            }
        }
        (composited, computed)
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The AVX-512 kernels: the scalar datapath's operations, sixteen lanes at a time, in the
    //! same order (`classify.rs`, `kernel::dot1`).

    use std::arch::x86_64::*;

    use super::{RawRow, RowTaps, SoaRow, TAP_WINDOW};
    use crate::arith::WeightRow;
    use crate::classify::{Classifier, EXP2M1_COEFFS, OPAQUE_TRANSMITTANCE};
    use crate::shearwarp::CHUNK;

    /// The partial sums of the chunk at span column `at` from the converted rows; `base` and
    /// `top` are the least and greatest first-tap index of its lanes.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn partials(
        taps: &RowTaps<'_, f32, f32>,
        at: usize,
        (base, top): (i32, i32),
        out: &mut [f32],
    ) {
        let m = taps.rows.len();
        let first = _mm512_loadu_si512(taps.idx.as_ptr().add(at) as *const _);
        let reach = top + m as i32 - 1 - base;
        // Taps within 32 floats of the chunk's first: two loads and a permute per tap;
        // otherwise a gather.
        let window = reach < TAP_WINDOW as i32;
        let offset = _mm512_sub_epi32(first, _mm512_set1_epi32(base));
        let mut b = _mm512_setzero_ps();
        for (mm, row) in taps.rows.iter().enumerate() {
            let (lo, hi) = if window {
                let p = row.as_ptr().add(base as usize);
                (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)))
            } else {
                (_mm512_setzero_ps(), _mm512_setzero_ps())
            };
            // i pass: a = 0 + w_0 v_0 + w_1 v_1 + ..., as dot1.
            let mut a = _mm512_setzero_ps();
            for l in 0..m {
                let l_vec = _mm512_set1_epi32(l as i32);
                let v = if window {
                    _mm512_permutex2var_ps(lo, _mm512_add_epi32(offset, l_vec), hi)
                } else {
                    _mm512_i32gather_ps::<4>(_mm512_add_epi32(first, l_vec), row.as_ptr())
                };
                let wl = _mm512_loadu_ps(taps.w.as_ptr().add(l * taps.stride + at));
                a = _mm512_add_ps(a, _mm512_mul_ps(wl, v));
            }
            // j pass.
            b = _mm512_add_ps(b, _mm512_mul_ps(_mm512_set1_ps(taps.wj.w[mm]), a));
        }
        _mm512_storeu_ps(out.as_mut_ptr().add(at), b);
    }

    /// `Lanes::partials_row` for AVX-512: the chunk loop, each chunk's indices checked.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    pub(super) unsafe fn partials_row(
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64 {
        let m = taps.raw.len();
        let span = taps.stride;
        let converted = taps.rows.len() == m;
        let row_len = taps.rows.iter().map(|r| r.len()).min().unwrap_or(0);
        let raw_len = taps.raw.iter().map(|r| r.len()).min().unwrap_or(0);
        let pad = crate::shearwarp::ROW_PAD as i32;
        let mut n = 0;
        for w in 0..chunks.len() {
            let mut bits = chunks[w];
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if c * CHUNK >= span {
                    chunks[w] &= !(1u64 << (c % 64));
                    continue;
                }
                let (lo, hi) = taps.chunk_idx[c];
                // Direct: every tap inside the row (no clamp), 32 voxels readable from the
                // first.
                let direct = lo >= pad
                    && (hi - pad) as usize + m <= taps.ni
                    && ((lo - pad) as usize) + TAP_WINDOW <= raw_len
                    && hi - lo + m as i32 <= TAP_WINDOW as i32;
                if !direct && !converted {
                    continue;
                }
                assert!(direct || (lo >= 0 && hi as usize + TAP_WINDOW.max(m) <= row_len));
                chunks[w] &= !(1u64 << (c % 64));
                n += 1;
                if direct {
                    partials_direct(taps, c * CHUNK, (lo - pad) as usize, out)
                } else {
                    partials(taps, c * CHUNK, (lo, hi), out)
                }
            }
        }
        n
    }

    /// `Lanes::composite_row` for AVX-512, in two passes over the worked chunks: first the
    /// k pass, table entry and opacity of every chunk (independent iterations without
    /// branches, so they overlap), then compositing of the chunks with a visible active lane.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn composite_row(
        row: &mut SoaRow,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        mut liveness: super::Liveness<'_>,
    ) -> (u64, u64) {
        const BATCH: usize = 16;
        let span = row.t.len();
        let (mut composited, mut computed) = (0, 0);
        let mut chunk = [0usize; BATCH];
        let mut active = [0u16; BATCH];
        let mut entry = [_mm512_setzero_si512(); BATCH];
        let mut alpha = [_mm512_setzero_ps(); BATCH];
        let mut words = work.iter().enumerate();
        let mut bits = 0u64;
        let mut word = 0usize;
        loop {
            // Pass 1 over a batch of chunks.
            let mut n = 0;
            while n < BATCH {
                if bits == 0 {
                    match words.next() {
                        Some((w, &b)) => {
                            word = w;
                            bits = b;
                            continue;
                        }
                        None => break,
                    }
                }
                let c = word * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if c * CHUNK >= span {
                    bits = 0;
                    continue;
                }
                let (in_range, act) = super::chunk_lanes(c, range, liveness.live);
                computed += in_range.count_ones() as u64;
                composited += act.count_ones() as u64;
                let (e, a) = entry_and_opacity(c * CHUNK, planes, wk, classifier, r);
                chunk[n] = c;
                active[n] = act as u16;
                entry[n] = e;
                alpha[n] = a;
                n += 1;
            }
            // Pass 2: the visible ones.
            for q in 0..n {
                let visible = _mm512_cmpneq_ps_mask(alpha[q], _mm512_setzero_ps()) & active[q];
                if visible == 0 {
                    continue;
                }
                let opaque = composite(
                    row,
                    chunk[q] * CHUNK,
                    entry[q],
                    alpha[q],
                    classifier,
                    active[q],
                );
                liveness.turned_opaque(chunk[q], opaque as u32);
            }
            if n < BATCH {
                break;
            }
        }
        (composited, computed)
    }

    /// `Lanes::composite_row` for AVX-512 with [`super::Segments`]: per chunk, the k pass, the
    /// values between the previous slice's samples and these (lanes with a sample there), then
    /// the samples themselves, as the scalar loop orders them.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn composite_row_segments(
        row: &mut SoaRow,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        range: (usize, usize),
        work: &[u64],
        seg: super::Segments<'_>,
        mut liveness: super::Liveness<'_>,
    ) -> (u64, u64) {
        let span = row.t.len();
        let k = liveness.k;
        let (mut composited, mut computed) = (0, 0);
        let zero = _mm512_setzero_ps();
        for (w, &word) in work.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let c = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if c * CHUNK >= span {
                    break;
                }
                let (in_range, act) = super::chunk_lanes(c, range, liveness.live);
                computed += in_range.count_ones() as u64;
                composited += act.count_ones() as u64;
                let act = act as u16;
                if act == 0 {
                    continue;
                }
                let at = c * CHUNK;
                let s = k_pass(at, planes, wk);
                let mut opaque = 0u16;
                let prev_at_ptr = row.prev_at.as_mut_ptr().add(at);
                let valid = if k > 0 {
                    let prev_at = _mm512_loadu_si512(prev_at_ptr as *const _);
                    _mm512_cmpeq_epi32_mask(prev_at, _mm512_set1_epi32(k as i32 - 1)) & act
                } else {
                    0
                };
                if valid != 0 {
                    let p = _mm512_loadu_ps(row.prev.as_ptr().add(at));
                    let d = _mm512_sub_ps(s, p);
                    let (lo, hi) = (_mm512_min_ps(p, s), _mm512_max_ps(p, s));
                    for &wj in seg.steps.weights() {
                        let v = _mm512_add_ps(p, _mm512_mul_ps(d, _mm512_set1_ps(wj)));
                        let v = _mm512_min_ps(_mm512_max_ps(v, lo), hi);
                        let (e, alpha) = classify(v, classifier, seg.r.as_ptr().add(at));
                        if _mm512_cmpneq_ps_mask(alpha, zero) & valid != 0 {
                            opaque |= composite(row, at, e, alpha, classifier, valid);
                        }
                    }
                }
                _mm512_mask_storeu_ps(row.prev.as_mut_ptr().add(at), act, s);
                _mm512_mask_storeu_epi32(prev_at_ptr as *mut _, act, _mm512_set1_epi32(k as i32));
                let (e, alpha) = classify(s, classifier, r.as_ptr().add(at));
                if _mm512_cmpneq_ps_mask(alpha, zero) & act != 0 {
                    opaque |= composite(row, at, e, alpha, classifier, act);
                }
                liveness.turned_opaque(c, opaque as u32);
            }
        }
        (composited, computed)
    }

    /// 32 voxels of `row` from voxel `from`, as two vectors of `f32` (exact for every type).
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn load32(row: &RawRow<'_>, from: usize) -> (__m512, __m512) {
        match row {
            RawRow::U8(v) => {
                let p = v.as_ptr().add(from) as *const __m128i;
                (
                    _mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(p))),
                    _mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(p.add(1)))),
                )
            }
            RawRow::U16(v) => {
                let p = v.as_ptr().add(from) as *const __m256i;
                (
                    _mm512_cvtepi32_ps(_mm512_cvtepu16_epi32(_mm256_loadu_si256(p))),
                    _mm512_cvtepi32_ps(_mm512_cvtepu16_epi32(_mm256_loadu_si256(p.add(1)))),
                )
            }
            RawRow::I16(v) => {
                let p = v.as_ptr().add(from) as *const __m256i;
                (
                    _mm512_cvtepi32_ps(_mm512_cvtepi16_epi32(_mm256_loadu_si256(p))),
                    _mm512_cvtepi32_ps(_mm512_cvtepi16_epi32(_mm256_loadu_si256(p.add(1)))),
                )
            }
            RawRow::F32(v) => {
                let p = v.as_ptr().add(from);
                (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)))
            }
        }
    }

    /// The partial sums of the chunk at span column `at` from the voxels in their stored type:
    /// the chunk's taps lie inside the rows, within 32 voxels of voxel `from`.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn partials_direct(
        taps: &RowTaps<'_, f32, f32>,
        at: usize,
        from: usize,
        out: &mut [f32],
    ) {
        let m = taps.raw.len();
        let first = _mm512_loadu_si512(taps.idx.as_ptr().add(at) as *const _);
        let offset = _mm512_sub_epi32(
            first,
            _mm512_set1_epi32((from + crate::shearwarp::ROW_PAD) as i32),
        );
        let mut b = _mm512_setzero_ps();
        for (mm, row) in taps.raw.iter().enumerate() {
            let (lo, hi) = load32(row, from);
            let mut a = _mm512_setzero_ps();
            for l in 0..m {
                let l_vec = _mm512_set1_epi32(l as i32);
                let v = _mm512_permutex2var_ps(lo, _mm512_add_epi32(offset, l_vec), hi);
                let wl = _mm512_loadu_ps(taps.w.as_ptr().add(l * taps.stride + at));
                a = _mm512_add_ps(a, _mm512_mul_ps(wl, v));
            }
            b = _mm512_add_ps(b, _mm512_mul_ps(_mm512_set1_ps(taps.wj.w[mm]), a));
        }
        _mm512_storeu_ps(out.as_mut_ptr().add(at), b);
    }

    /// `1 - 2^x` lane by lane: `classify::one_minus_exp2`.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn one_minus_exp2(x: __m512) -> __m512 {
        let big = _mm512_cmp_ps_mask::<_CMP_NGE_UQ>(x, _mm512_set1_ps(-126.0));
        let y = _mm512_add_ps(x, _mm512_set1_ps(0.5));
        let t = _mm512_cvttps_epi32(y);
        let above = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(_mm512_cvtepi32_ps(t), y);
        let n = _mm512_mask_sub_epi32(t, above, t, _mm512_set1_epi32(1));
        let f = _mm512_sub_ps(x, _mm512_cvtepi32_ps(n));
        let c = EXP2M1_COEFFS;
        let mut p = _mm512_set1_ps(c[5]);
        for &ci in c[..5].iter().rev() {
            p = _mm512_add_ps(_mm512_mul_ps(p, f), _mm512_set1_ps(ci));
        }
        let e = _mm512_mul_ps(f, p);
        let near = _mm512_sub_ps(_mm512_setzero_ps(), e);
        let scale = _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_add_epi32(
            n,
            _mm512_set1_epi32(127),
        )));
        let one = _mm512_set1_ps(1.0);
        let far = _mm512_sub_ps(one, _mm512_mul_ps(scale, _mm512_add_ps(one, e)));
        let shifted = _mm512_cmpneq_epi32_mask(n, _mm512_setzero_si512());
        let alpha = _mm512_mask_blend_ps(shifted, near, far);
        _mm512_mask_blend_ps(big, alpha, one)
    }

    /// The k pass of the chunk at span column `at`, its table entries and its opacities.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn entry_and_opacity(
        at: usize,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
    ) -> (__m512i, __m512) {
        classify(k_pass(at, planes, wk), classifier, r.as_ptr().add(at))
    }

    /// The k pass of the chunk at span column `at`: its samples.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn k_pass(at: usize, planes: &[&[f32]], wk: &WeightRow<f32>) -> __m512 {
        let mut s = _mm512_setzero_ps();
        for (n, plane) in planes.iter().enumerate() {
            let b = _mm512_loadu_ps(plane.as_ptr().add(at));
            s = _mm512_add_ps(s, _mm512_mul_ps(_mm512_set1_ps(wk.w[n]), b));
        }
        s
    }

    /// The table entries and opacities of sixteen values `s`, opacity exponents from `r_at`.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn classify(s: __m512, classifier: &Classifier, r_at: *const f32) -> (__m512i, __m512) {
        // The table entry, clamped to the table: min(max((s - t0) / h + 1/2, 0), n - 1).
        let (t0, inv, last) = classifier.entry_params();
        let x = _mm512_add_ps(
            _mm512_mul_ps(_mm512_sub_ps(s, _mm512_set1_ps(t0)), _mm512_set1_ps(inv)),
            _mm512_set1_ps(0.5),
        );
        let x = _mm512_min_ps(_mm512_max_ps(x, _mm512_setzero_ps()), _mm512_set1_ps(last));
        let e = _mm512_cvttps_epi32(x);
        let la = _mm512_i32gather_ps::<4>(e, classifier.la.as_ptr());
        // la = 0 gives alpha = 1 - 2^(r 0) = 0 exactly: no polynomial needed when every lane
        // reads a zero-opacity entry.
        if _mm512_cmpneq_ps_mask(la, _mm512_setzero_ps()) == 0 {
            return (e, _mm512_setzero_ps());
        }
        let alpha = one_minus_exp2(_mm512_mul_ps(_mm512_loadu_ps(r_at), la));
        (e, alpha)
    }

    /// Compositing of the `active` lanes of the chunk at span column `at`, whose table entries
    /// and opacities are `e` and `alpha`. Returns the active lanes that turned opaque.
    #[target_feature(enable = "avx512f,popcnt,bmi1,bmi2")]
    #[inline]
    unsafe fn composite(
        row: &mut SoaRow,
        at: usize,
        e: __m512i,
        alpha: __m512,
        classifier: &Classifier,
        active: u16,
    ) -> u16 {
        let red = _mm512_i32gather_ps::<4>(e, classifier.red.as_ptr());
        let green = _mm512_i32gather_ps::<4>(e, classifier.green.as_ptr());
        let blue = _mm512_i32gather_ps::<4>(e, classifier.blue.as_ptr());
        let t_ptr = row.t.as_mut_ptr().add(at);
        let t = _mm512_loadu_ps(t_ptr);
        let ta = _mm512_mul_ps(t, alpha);
        for (plane, colour) in [
            (row.red.as_mut_ptr(), red),
            (row.green.as_mut_ptr(), green),
            (row.blue.as_mut_ptr(), blue),
        ] {
            let c = plane.add(at);
            let sum = _mm512_add_ps(_mm512_loadu_ps(c), _mm512_mul_ps(ta, colour));
            _mm512_mask_storeu_ps(c, active, sum);
        }
        let t_new = _mm512_mul_ps(t, _mm512_sub_ps(_mm512_set1_ps(1.0), alpha));
        _mm512_mask_storeu_ps(t_ptr, active, t_new);
        _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t_new, _mm512_set1_ps(OPAQUE_TRANSMITTANCE)) & active
    }
}
