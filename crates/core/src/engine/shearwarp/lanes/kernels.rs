//! The vector kernels of the `f32` datapath, written once over the primitives of [`Simd`] and
//! compiled for each instruction set by [`isa_entry_points!`]: the scalar datapath's
//! operations (`classify.rs`, `kernel::dot1`, `shade::lit`), `LANES` at a time, in the same
//! order, so every lane type gives the scalar lanes' bits. A chunk of [`CHUNK`] columns is
//! `CHUNK / LANES` vectors.

use super::simd::Simd;
use super::{set_bits, Liveness, RowTaps, Segments, ShadeRow, SoaRow};
use crate::datapath::arith::WeightRow;
use crate::datapath::classify::{Classifier, EXP2M1_COEFFS, OPAQUE_TRANSMITTANCE};
use crate::datapath::kernel::MAX_TAPS;
use crate::datapath::shade::Shading;
use crate::engine::shearwarp::layout::CHUNK;

/// The kernels' entry points for one instruction set, each compiled with its features (the
/// generic kernels are inlined into them).
///
/// # Safety
///
/// As [`Simd`]: only where the CPU has the instructions, with the lengths that
/// `super::check_partials`, `super::check_composite` and `super::check_segments` check.
pub(crate) trait Isa: Simd {
    unsafe fn partials_row(
        taps: &RowTaps<'_, f32, f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64;
    unsafe fn i_pass_row(taps: &RowTaps<'_, f32, f32>, chunks: &[u64], out: &mut [f32]);
    unsafe fn j_pass_row(
        a: &[&[f32]],
        wj: &WeightRow<f32>,
        chunks: &mut [u64],
        out: &mut [f32],
    ) -> u64;
    unsafe fn composite_row(args: CompositeArgs<'_, '_>) -> (u64, u64);
    unsafe fn composite_row_shaded(
        args: CompositeArgs<'_, '_>,
        gradient: [&[&[f32]]; 3],
        shade: ShadeRow<'_>,
    ) -> (u64, u64);
}

/// Implements [`Isa`] for a [`Simd`] type, every entry point compiled with `$features` (none
/// for the portable lanes).
macro_rules! isa_entry_points {
    ($simd:ty $(, $features:literal)?) => {
        impl $crate::engine::shearwarp::lanes::kernels::Isa for $simd {
            $(#[target_feature(enable = $features)])?
            unsafe fn partials_row(
                taps: &$crate::engine::shearwarp::lanes::RowTaps<'_, f32, f32>,
                chunks: &mut [u64],
                out: &mut [f32],
            ) -> u64 {
                $crate::engine::shearwarp::lanes::kernels::partials_row::<$simd>(taps, chunks, out)
            }
            $(#[target_feature(enable = $features)])?
            unsafe fn i_pass_row(
                taps: &$crate::engine::shearwarp::lanes::RowTaps<'_, f32, f32>,
                chunks: &[u64],
                out: &mut [f32],
            ) {
                $crate::engine::shearwarp::lanes::kernels::i_pass_row::<$simd>(taps, chunks, out)
            }
            $(#[target_feature(enable = $features)])?
            unsafe fn j_pass_row(
                a: &[&[f32]],
                wj: &$crate::datapath::arith::WeightRow<f32>,
                chunks: &mut [u64],
                out: &mut [f32],
            ) -> u64 {
                $crate::engine::shearwarp::lanes::kernels::j_pass_row::<$simd>(a, wj, chunks, out)
            }
            $(#[target_feature(enable = $features)])?
            unsafe fn composite_row(
                args: $crate::engine::shearwarp::lanes::kernels::CompositeArgs<'_, '_>,
            ) -> (u64, u64) {
                $crate::engine::shearwarp::lanes::kernels::composite_row::<$simd>(args)
            }
            $(#[target_feature(enable = $features)])?
            unsafe fn composite_row_shaded(
                args: $crate::engine::shearwarp::lanes::kernels::CompositeArgs<'_, '_>,
                gradient: [&[&[f32]]; 3],
                shade: $crate::engine::shearwarp::lanes::ShadeRow<'_>,
            ) -> (u64, u64) {
                $crate::engine::shearwarp::lanes::kernels::composite_row_shaded::<$simd>(args, gradient, shade)
            }
        }
    };
}
pub(crate) use isa_entry_points;

/// The arguments of a row's compositing (`Lanes::composite_row`).
pub(crate) struct CompositeArgs<'a, 'b> {
    pub row: &'a mut SoaRow,
    pub planes: &'a [&'b [f32]],
    pub wk: &'a WeightRow<f32>,
    pub classifier: &'a Classifier,
    pub r: &'a [f32],
    pub range: (usize, usize),
    pub work: &'a [u64],
    pub segments: Option<Segments<'a>>,
    pub liveness: Liveness<'a>,
}

// ---------------------------------------------------------------------------------------------
// The in-slice partial sums (`docs/datapath.md` §4).
// ---------------------------------------------------------------------------------------------

/// Where a chunk's taps come from: a window of `2 LANES` floats from its least first tap
/// (each tap a permutation of it), or gathers.
#[derive(Clone, Copy)]
struct ChunkTaps {
    lo: i32,
    permute: bool,
}

/// The tap source of chunk `c` of `taps`, its indices checked against rows of `row_len`.
#[inline(always)]
fn chunk_taps<S: Simd>(taps: &RowTaps<'_, f32, f32>, c: usize, row_len: usize) -> ChunkTaps {
    let m = taps.m;
    let (lo, hi) = taps.chunk_idx[c];
    assert!(lo >= 0 && hi as usize + m <= row_len);
    // The chunk's taps lie in `lo .. hi + m`: where that fits in the window, each tap is a
    // permutation of it (the same values a gather reads, for fewer loads).
    let reach = (hi - lo) as usize + m;
    let permute = reach <= 2 * S::LANES && lo as usize + 2 * S::LANES <= row_len;
    ChunkTaps { lo, permute }
}

/// The first taps of the `LANES` columns at `at`, and the same relative to the chunk's least.
#[inline(always)]
unsafe fn first_taps<S: Simd>(
    taps: &RowTaps<'_, f32, f32>,
    ct: ChunkTaps,
    at: usize,
) -> (S::I, S::I) {
    let first = S::load_i(taps.idx.as_ptr().add(at));
    (first, S::sub_i(first, S::splat_i(ct.lo)))
}

/// The i pass of the `LANES` columns at `at` of one converted row whose first taps are
/// `(first, rel)` ([`first_taps`]): `dot(w_c, row[idx[c] ..])` in ascending tap order from
/// zero.
#[inline(always)]
unsafe fn i_pass_lanes<S: Simd>(
    taps: &RowTaps<'_, f32, f32>,
    row: &[f32],
    ct: ChunkTaps,
    (first, rel): (S::I, S::I),
    at: usize,
) -> S::F {
    // (No closures here or below: a closure is a function of its own, without the target
    // features of the kernel, and where the compiler does not inline it every primitive in it
    // becomes a call.)
    let window = if ct.permute {
        Some(S::window(row.as_ptr().add(ct.lo as usize)))
    } else {
        None
    };
    let mut a = S::splat(0.0);
    for l in 0..taps.m {
        let v = match window {
            Some(w) => S::permute(w, S::add_i(rel, S::splat_i(l as i32))),
            None => S::gather(row.as_ptr(), S::add_i(first, S::splat_i(l as i32))),
        };
        let wl = S::load(taps.w.as_ptr().add(l * taps.stride + at));
        a = S::add(a, S::mul(wl, v));
    }
    a
}

/// `Lanes::partials_row`: for each chunk, the i pass of each tap row, then the j pass.
#[inline(always)]
pub(crate) unsafe fn partials_row<S: Simd>(
    taps: &RowTaps<'_, f32, f32>,
    chunks: &mut [u64],
    out: &mut [f32],
) -> u64 {
    let span = taps.stride;
    if taps.rows.len() < taps.m {
        return 0;
    }
    let row_len = taps.rows.iter().map(|r| r.len()).min().unwrap_or(0);
    let mut n = 0;
    for c in set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        let ct = chunk_taps::<S>(taps, c, row_len);
        n += 1;
        for at in (c * CHUNK..(c + 1) * CHUNK).step_by(S::LANES) {
            let first = first_taps::<S>(taps, ct, at);
            let mut b = S::splat(0.0);
            for (mm, row) in taps.rows.iter().enumerate() {
                let a = i_pass_lanes::<S>(taps, row, ct, first, at);
                b = S::add(b, S::mul(S::splat(taps.wj.w[mm]), a));
            }
            S::store(out.as_mut_ptr().add(at), b);
        }
    }
    // The chunks are consumed.
    chunks.fill(0);
    n
}

/// `Lanes::i_pass_row`: `partials_row`'s inner dot of one converted row.
#[inline(always)]
pub(crate) unsafe fn i_pass_row<S: Simd>(
    taps: &RowTaps<'_, f32, f32>,
    chunks: &[u64],
    out: &mut [f32],
) {
    let span = taps.stride;
    let row = taps.rows[0];
    for c in set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        let ct = chunk_taps::<S>(taps, c, row.len());
        for at in (c * CHUNK..(c + 1) * CHUNK).step_by(S::LANES) {
            let first = first_taps::<S>(taps, ct, at);
            let a = i_pass_lanes::<S>(taps, row, ct, first, at);
            S::store(out.as_mut_ptr().add(at), a);
        }
    }
}

/// `Lanes::j_pass_row`: `partials_row`'s outer dot over the tap rows' i passes.
#[inline(always)]
pub(crate) unsafe fn j_pass_row<S: Simd>(
    a: &[&[f32]],
    wj: &WeightRow<f32>,
    chunks: &mut [u64],
    out: &mut [f32],
) -> u64 {
    let span = out.len();
    let mut n = 0;
    for c in set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        n += 1;
        for at in (c * CHUNK..(c + 1) * CHUNK).step_by(S::LANES) {
            let mut b = S::splat(0.0);
            for (mm, row) in a.iter().enumerate() {
                let v = S::load(row.as_ptr().add(at));
                b = S::add(b, S::mul(S::splat(wj.w[mm]), v));
            }
            S::store(out.as_mut_ptr().add(at), b);
        }
    }
    // The chunks are consumed.
    chunks.fill(0);
    n
}

// ---------------------------------------------------------------------------------------------
// Classification and compositing (`docs/datapath.md` §5, §5b, §5d).
// ---------------------------------------------------------------------------------------------

/// `1 - 2^x` lane by lane: `classify::one_minus_exp2`.
#[inline(always)]
unsafe fn one_minus_exp2<S: Simd>(x: S::F) -> S::F {
    let big = S::nge(x, S::splat(-126.0));
    // n = floor(x + 1/2), f = x - n: the scalar form's corrected truncation gives the same
    // integer, and the floor is exact (|n| < 2^24).
    let nf = S::floor(S::add(x, S::splat(0.5)));
    let n = S::trunc_i(nf);
    let f = S::sub(x, nf);
    let c = EXP2M1_COEFFS;
    let mut p = S::splat(c[5]);
    for &ci in c[..5].iter().rev() {
        p = S::add(S::mul(p, f), S::splat(ci));
    }
    let e = S::mul(f, p);
    let one = S::splat(1.0);
    let near = S::sub(S::splat(0.0), e);
    let far = S::sub(one, S::mul(S::exp2_i(n), S::add(one, e)));
    let alpha = S::select(S::eq_i(n, S::splat_i(0)), near, far);
    S::select(big, one, alpha)
}

/// The table entries of `LANES` values `s`: `Classifier::entry` lane by lane,
/// `min(max((s - t0) / h + 1/2, 0), n - 1)` truncated.
#[inline(always)]
unsafe fn entries_of<S: Simd>(s: S::F, classifier: &Classifier) -> S::I {
    let (t0, inv, last) = classifier.entry_params();
    let x = S::add(
        S::mul(S::sub(s, S::splat(t0)), S::splat(inv)),
        S::splat(0.5),
    );
    S::trunc_i(S::min(S::max(x, S::splat(0.0)), S::splat(last)))
}

/// True when some value of the lanes in `[lo, hi]` (lane by lane) may read an entry of
/// non-zero opacity: entries are monotone in the value, so every value between reads an entry
/// between the least entry of `lo` and the greatest of `hi`.
#[inline(always)]
unsafe fn may_be_visible<S: Simd>(lo: S::F, hi: S::F, classifier: &Classifier) -> bool {
    let a = S::min_lane_i(entries_of::<S>(lo, classifier));
    let b = S::max_lane_i(entries_of::<S>(hi, classifier));
    classifier.any_visible_entry(a as usize, b as usize)
}

/// Colour and opacity of `LANES` samples, for compositing.
#[derive(Clone, Copy)]
struct Classified<F> {
    rgb: [F; 3],
    alpha: F,
}

/// Colour and opacity of `LANES` values `s`, opacity exponents from `r_at`:
/// `Classifier::classify` lane by lane.
#[inline(always)]
unsafe fn classify<S: Simd>(
    s: S::F,
    classifier: &Classifier,
    r_at: *const f32,
) -> Classified<S::F> {
    let [red, green, blue, la] =
        S::lookup4(classifier.entries.as_ptr(), entries_of::<S>(s, classifier));
    // la = 0 gives alpha = 1 - 2^(r 0) = +0 exactly: no polynomial where every lane reads a
    // zero-opacity entry.
    let alpha = if S::bits(S::ne(la, S::splat(0.0))) == 0 {
        S::splat(0.0)
    } else {
        one_minus_exp2::<S>(S::mul(S::load(r_at), la))
    };
    Classified {
        rgb: [red, green, blue],
        alpha,
    }
}

/// `LANES` pixels' state held in registers across the compositing steps of one sample slice.
#[derive(Clone, Copy)]
struct Pixels<F> {
    t: F,
    rgb: [F; 3],
}

/// The pointers of a row's arrays, read once per row: through `&mut SoaRow` the compiler
/// reloads each `Vec`'s pointer after every store, as a store might have changed it.
#[derive(Clone, Copy)]
struct RowPtrs {
    t: *mut f32,
    rgb: [*mut f32; 3],
    prev: *mut f32,
    prev_at: *mut i32,
    prev_gradient: [*mut f32; 3],
}

impl RowPtrs {
    #[inline(always)]
    fn of(row: &mut SoaRow) -> RowPtrs {
        let [g0, g1, g2] = &mut row.prev_gradient;
        RowPtrs {
            t: row.t.as_mut_ptr(),
            rgb: [
                row.red.as_mut_ptr(),
                row.green.as_mut_ptr(),
                row.blue.as_mut_ptr(),
            ],
            prev: row.prev.as_mut_ptr(),
            prev_at: row.prev_at.as_mut_ptr() as *mut i32,
            prev_gradient: [g0.as_mut_ptr(), g1.as_mut_ptr(), g2.as_mut_ptr()],
        }
    }
}

/// The k taps' planes of a row as pointers, read once per row.
#[derive(Clone, Copy)]
struct Planes {
    at: [*const f32; MAX_TAPS],
    len: usize,
}

impl Planes {
    #[inline(always)]
    fn of(planes: &[&[f32]]) -> Planes {
        let mut at = [std::ptr::null(); MAX_TAPS];
        for (a, p) in at.iter_mut().zip(planes) {
            *a = p.as_ptr();
        }
        Planes {
            at,
            len: planes.len(),
        }
    }
}

impl<F: Copy> Pixels<F> {
    #[inline(always)]
    unsafe fn load<S: Simd<F = F>>(row: &RowPtrs, at: usize) -> Pixels<F> {
        Pixels {
            t: S::load(row.t.add(at)),
            rgb: [
                S::load(row.rgb[0].add(at)),
                S::load(row.rgb[1].add(at)),
                S::load(row.rgb[2].add(at)),
            ],
        }
    }

    #[inline(always)]
    unsafe fn store<S: Simd<F = F>>(self, row: &RowPtrs, at: usize) {
        S::store(row.t.add(at), self.t);
        S::store(row.rgb[0].add(at), self.rgb[0]);
        S::store(row.rgb[1].add(at), self.rgb[1]);
        S::store(row.rgb[2].add(at), self.rgb[2]);
    }

    /// Compositing (`classify::Composite::add`) in the lanes of `mask`: `C += T a c` and
    /// `T *= 1 - a`. Without a branch or a blend: the lanes outside `mask` get opacity `+0`,
    /// and a lane of zero opacity keeps its bits (`T 0 c = +0`, `C + 0 = C` as `C` is never
    /// `-0`, and `T (1 - 0) = T`), so skipping it would give the same.
    #[inline(always)]
    unsafe fn over<S: Simd<F = F>>(&mut self, q: &Classified<F>, mask: S::M) {
        let alpha = S::keep(mask, q.alpha);
        let ta = S::mul(self.t, alpha);
        for (old, &colour) in self.rgb.iter_mut().zip(&q.rgb) {
            *old = S::add(*old, S::mul(ta, colour));
        }
        self.t = S::mul(self.t, S::sub(S::splat(1.0), alpha));
    }

    /// The lanes whose transmittance fell below the opaque threshold.
    #[inline(always)]
    unsafe fn dark<S: Simd<F = F>>(&self) -> u32 {
        S::bits(S::lt(self.t, S::splat(OPAQUE_TRANSMITTANCE)))
    }
}

/// Of the lanes `act` at span column `at`, those whose previous sample was at slice `k - 1`
/// (with `segments`; none at `k = 0` or without) and that sample (`s` where there is none to
/// read).
#[inline(always)]
unsafe fn previous_sample<S: Simd>(
    row: &RowPtrs,
    at: usize,
    act: u32,
    k: u32,
    segments: bool,
    s: S::F,
) -> (u32, S::F) {
    if !segments || k == 0 {
        return (0, s);
    }
    let prev_at = S::load_i(row.prev_at.add(at));
    let valid = S::bits(S::eq_i(prev_at, S::splat_i(k as i32 - 1))) & act;
    (valid, S::load(row.prev.add(at)))
}

/// Records the samples `s` of slice `k` in the lanes `act` as their next segments' starts.
#[inline(always)]
unsafe fn store_sample<S: Simd>(row: &RowPtrs, at: usize, act: u32, k: u32, s: S::F) {
    let mask = S::mask(act);
    S::blend_store(row.prev.add(at), s, mask);
    S::blend_store_i(row.prev_at.add(at), S::splat_i(k as i32), mask);
}

/// The k pass of the `LANES` columns at `at`: `dot(wk, [planes[n][c] for n])`.
#[inline(always)]
unsafe fn k_pass<S: Simd>(planes: &Planes, wk: &WeightRow<f32>, at: usize) -> S::F {
    let mut s = S::splat(0.0);
    for n in 0..planes.len {
        let b = S::load(planes.at[n].add(at));
        s = S::add(s, S::mul(S::splat(wk.w[n]), b));
    }
    s
}

/// `v_j` of `classify::SubSteps` lane by lane: `min(max(p + d w, lo), hi)`, `d = s - p` and
/// `lo`, `hi` the lesser and greater of `p` and `s`.
#[inline(always)]
unsafe fn between<S: Simd>(p: S::F, d: S::F, (lo, hi): (S::F, S::F), w: f32) -> S::F {
    let v = S::add(p, S::mul(d, S::splat(w)));
    S::min(S::max(v, lo), hi)
}

/// `Lanes::composite_row`: the common sub-step counts get loops of a known length, which the
/// compiler unrolls and schedules together (the same operations in the same order: the same
/// bits).
#[inline(always)]
pub(crate) unsafe fn composite_row<S: Simd>(args: CompositeArgs<'_, '_>) -> (u64, u64) {
    match args.segments.map(|seg| seg.steps.weights().len()) {
        None => composite_row_n::<S, 0>(args),
        Some(1) => composite_row_n::<S, 1>(args),
        Some(2) => composite_row_n::<S, 2>(args),
        Some(3) => composite_row_n::<S, 3>(args),
        Some(_) => composite_row_n::<S, ANY_STEPS>(args),
    }
}

/// [`composite_row_n`] for any number of values between slices.
const ANY_STEPS: usize = usize::MAX;

/// [`composite_row`] with `STEPS` values between slices per segment ([`ANY_STEPS`]: as many
/// as the segments' sub-steps have; 0 without segments): per chunk, `CHUNK / LANES` vectors.
#[inline(always)]
unsafe fn composite_row_n<S: Simd, const STEPS: usize>(args: CompositeArgs<'_, '_>) -> (u64, u64) {
    let CompositeArgs {
        row,
        planes,
        wk,
        classifier,
        r,
        range,
        work,
        segments,
        mut liveness,
    } = args;
    let span = row.t.len();
    let row = RowPtrs::of(row);
    let planes = Planes::of(planes);
    let k = liveness.k;
    let lane_bits = (1u32 << S::LANES) - 1;
    let (mut composited, mut computed) = (0, 0);
    for c in set_bits(work).take_while(|&c| c * CHUNK < span) {
        let (in_range, active) = super::chunk_lanes(c, range, liveness.live);
        computed += in_range.count_ones() as u64;
        composited += active.count_ones() as u64;
        let mut opaque = 0u32;
        for v in 0..CHUNK / S::LANES {
            let at = c * CHUNK + v * S::LANES;
            let act = (active >> (v * S::LANES)) & lane_bits;
            if act == 0 {
                continue;
            }
            let s = k_pass::<S>(&planes, wk, at);
            // The lanes with a sample at the previous slice, and that sample.
            let (valid, p) = previous_sample::<S>(&row, at, act, k, segments.is_some(), s);
            // Every value of the segments (or of the samples alone) lies in `lo ..= hi`
            // lane by lane: where all of them read transparent entries, nothing changes.
            let bounds = (S::min(p, s), S::max(p, s));
            if may_be_visible::<S>(bounds.0, bounds.1, classifier) {
                // The pixels stay in registers through the slice's compositing steps.
                let mut px = Pixels::load::<S>(&row, at);
                if let Some(seg) = segments.filter(|_| valid != 0) {
                    // The values between the previous slice's samples and these.
                    let d = S::sub(s, p);
                    let mask = S::mask(valid);
                    let weights = seg.steps.weights();
                    let n = if STEPS == ANY_STEPS {
                        weights.len()
                    } else {
                        STEPS
                    };
                    let r_seg = seg.r.as_ptr().add(at);
                    for &w in &weights[..n] {
                        let q = classify::<S>(between::<S>(p, d, bounds, w), classifier, r_seg);
                        px.over::<S>(&q, mask);
                    }
                }
                let q = classify::<S>(s, classifier, r.as_ptr().add(at));
                px.over::<S>(&q, S::mask(act));
                px.store::<S>(&row, at);
                opaque |= (px.dark::<S>() & act) << (v * S::LANES);
            }
            if segments.is_some() {
                // These samples are the next segments' starts.
                store_sample::<S>(&row, at, act, k, s);
            }
        }
        liveness.turned_opaque(c, opaque);
    }
    (composited, computed)
}

/// The shading of `LANES` samples with gradient `g` seen along `l` (`shade::lit`, lane by
/// lane in the same order): `(a, s)`, `(1, 0)` where `|g| <= flat` or is not finite.
#[inline(always)]
unsafe fn lit<S: Simd>(g: [S::F; 3], l: [S::F; 3], flat: f32, shading: &Shading) -> (S::F, S::F) {
    let ga = [S::abs(g[0]), S::abs(g[1]), S::abs(g[2])];
    // max(|gx|, max(|gy|, |gz|)): as f32::max where every component is finite (the other
    // lanes are not shaded).
    let big = S::max(ga[0], S::max(ga[1], ga[2]));
    let q = S::unit_scale(big);
    let h = [S::mul(g[0], q), S::mul(g[1], q), S::mul(g[2], q)];
    let m = S::add(
        S::add(S::mul(h[0], h[0]), S::mul(h[1], h[1])),
        S::mul(h[2], h[2]),
    );
    let len = S::sqrt(m);
    // Shaded where every component is finite and big len > flat (ordered).
    let inf = S::splat(f32::INFINITY);
    let finite = S::and(
        S::lt(ga[0], inf),
        S::and(S::lt(ga[1], inf), S::lt(ga[2], inf)),
    );
    let shaded = S::and(S::gt(S::mul(big, len), S::splat(flat)), finite);
    let dot = S::add(
        S::add(S::mul(h[0], l[0]), S::mul(h[1], l[1])),
        S::mul(h[2], l[2]),
    );
    // min(|dot / len|, 1), 1 for NaN as f32::min gives.
    let d = S::min(S::abs(S::div(dot, len)), S::splat(1.0));
    // d^p by squaring, the bits of p from the highest down (`shade::power`).
    let p = shading.power.max(1);
    let mut dp = d;
    for bit in (0..31 - p.leading_zeros()).rev() {
        dp = S::mul(dp, dp);
        if p >> bit & 1 == 1 {
            dp = S::mul(dp, d);
        }
    }
    let a = S::add(
        S::splat(shading.ambient),
        S::mul(S::splat(shading.diffuse), d),
    );
    let s = S::mul(S::splat(shading.specular), dp);
    (
        S::select(shaded, a, S::splat(1.0)),
        S::select(shaded, s, S::splat(0.0)),
    )
}

/// `c' = c a + s` of the classified colours.
#[inline(always)]
unsafe fn lighted<S: Simd>(q: Classified<S::F>, (a, s): (S::F, S::F)) -> Classified<S::F> {
    Classified {
        rgb: [
            S::add(S::mul(q.rgb[0], a), s),
            S::add(S::mul(q.rgb[1], a), s),
            S::add(S::mul(q.rgb[2], a), s),
        ],
        alpha: q.alpha,
    }
}

/// `Lanes::composite_row_shaded`: `composite_row` with the gradient's k pass and sub-steps,
/// and every classified colour lit (`shade::lit`).
#[inline(always)]
pub(crate) unsafe fn composite_row_shaded<S: Simd>(
    args: CompositeArgs<'_, '_>,
    gradient: [&[&[f32]]; 3],
    shade: ShadeRow<'_>,
) -> (u64, u64) {
    let CompositeArgs {
        row,
        planes,
        wk,
        classifier,
        r,
        range,
        work,
        segments,
        mut liveness,
    } = args;
    let span = row.t.len();
    let row = RowPtrs::of(row);
    let planes = Planes::of(planes);
    let gradient = [
        Planes::of(gradient[0]),
        Planes::of(gradient[1]),
        Planes::of(gradient[2]),
    ];
    let k = liveness.k;
    let lane_bits = (1u32 << S::LANES) - 1;
    let (mut composited, mut computed) = (0, 0);
    for c in set_bits(work).take_while(|&c| c * CHUNK < span) {
        let (in_range, active) = super::chunk_lanes(c, range, liveness.live);
        computed += in_range.count_ones() as u64;
        composited += active.count_ones() as u64;
        let mut opaque = 0u32;
        for v in 0..CHUNK / S::LANES {
            let at = c * CHUNK + v * S::LANES;
            let act = (active >> (v * S::LANES)) & lane_bits;
            if act == 0 {
                continue;
            }
            // The k passes of the value and of the gradient, and the light.
            let s = k_pass::<S>(&planes, wk, at);
            let g = [
                k_pass::<S>(&gradient[0], wk, at),
                k_pass::<S>(&gradient[1], wk, at),
                k_pass::<S>(&gradient[2], wk, at),
            ];
            let l = [
                S::load(shade.lights[0].as_ptr().add(at)),
                S::load(shade.lights[1].as_ptr().add(at)),
                S::load(shade.lights[2].as_ptr().add(at)),
            ];
            // The lanes with a sample at the previous slice, and that sample; whether
            // anything of the segments (or of the samples alone) may be visible (as in
            // `composite_row`: shading changes no opacity).
            let (valid, p) = previous_sample::<S>(&row, at, act, k, segments.is_some(), s);
            let bounds = (S::min(p, s), S::max(p, s));
            if may_be_visible::<S>(bounds.0, bounds.1, classifier) {
                // The pixels stay in registers through the slice's compositing steps.
                let mut px = Pixels::load::<S>(&row, at);
                if let Some(seg) = segments.filter(|_| valid != 0) {
                    // The values and gradients between the previous slice's samples and
                    // these.
                    let pg = [
                        S::load(row.prev_gradient[0].add(at)),
                        S::load(row.prev_gradient[1].add(at)),
                        S::load(row.prev_gradient[2].add(at)),
                    ];
                    let d = S::sub(s, p);
                    let dg = [
                        S::sub(g[0], pg[0]),
                        S::sub(g[1], pg[1]),
                        S::sub(g[2], pg[2]),
                    ];
                    let gb = [
                        (S::min(pg[0], g[0]), S::max(pg[0], g[0])),
                        (S::min(pg[1], g[1]), S::max(pg[1], g[1])),
                        (S::min(pg[2], g[2]), S::max(pg[2], g[2])),
                    ];
                    let mask = S::mask(valid);
                    for &w in seg.steps.weights() {
                        let value = between::<S>(p, d, bounds, w);
                        let gj = [
                            between::<S>(pg[0], dg[0], gb[0], w),
                            between::<S>(pg[1], dg[1], gb[1], w),
                            between::<S>(pg[2], dg[2], gb[2], w),
                        ];
                        let q = classify::<S>(value, classifier, seg.r.as_ptr().add(at));
                        let q = lighted::<S>(q, lit::<S>(gj, l, shade.flat, shade.shading));
                        px.over::<S>(&q, mask);
                    }
                }
                let q = classify::<S>(s, classifier, r.as_ptr().add(at));
                let q = lighted::<S>(q, lit::<S>(g, l, shade.flat, shade.shading));
                px.over::<S>(&q, S::mask(act));
                px.store::<S>(&row, at);
                opaque |= (px.dark::<S>() & act) << (v * S::LANES);
            }
            if segments.is_some() {
                // These samples and gradients are the next segments' starts.
                store_sample::<S>(&row, at, act, k, s);
                let mask = S::mask(act);
                for (a, ga) in g.iter().enumerate() {
                    S::blend_store(row.prev_gradient[a].add(at), *ga, mask);
                }
            }
        }
        liveness.turned_opaque(c, opaque);
    }
    (composited, computed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::datapath::classify;

    /// Runs `check::<S>()` for the portable sixteen lanes and for every vector lane type this
    /// CPU has, saying which it skipped.
    macro_rules! for_each_simd {
        ($check:ident) => {{
            $check::<crate::engine::shearwarp::lanes::simd::Portable<16>>();
            $check::<crate::engine::shearwarp::lanes::simd::Portable<8>>();
            #[cfg(target_arch = "x86_64")]
            {
                if crate::engine::shearwarp::lanes::avx2().is_some() {
                    $check::<crate::engine::shearwarp::lanes::x86_avx2::X86Avx2>();
                } else {
                    println!("skipped: AVX2 (this CPU lacks it)");
                }
                if crate::engine::shearwarp::lanes::avx512().is_some() {
                    $check::<crate::engine::shearwarp::lanes::x86_avx512::X86Avx512>();
                } else {
                    println!("skipped: AVX-512 (this CPU lacks it)");
                }
            }
        }};
    }

    /// The lanes' `1 - 2^x` gives the scalar datapath's bits: every 61st `f32` from `-0` down
    /// past the cut at -126 (about 18 M values), the ends and the specials.
    #[test]
    fn one_minus_exp2_lanes_give_the_scalar_bits() {
        fn check<S: Simd>() {
            let mut xs: Vec<f32> = (0x8000_0000u32..=0xC310_0000)
                .step_by(61)
                .map(f32::from_bits)
                .collect();
            xs.extend([0.0, -0.0, -0.5, 0.5, -126.0, -125.5, -126.5]);
            xs.extend([f32::NEG_INFINITY, f32::NAN, -f32::MIN_POSITIVE, f32::MIN]);
            xs.extend([-1.0e-30, -0.499_999_97, -0.500_000_06]);
            let mut lanes = vec![0.0f32; S::LANES];
            let mut got = vec![0.0f32; S::LANES];
            for chunk in xs.chunks(S::LANES) {
                lanes.fill(0.0);
                lanes[..chunk.len()].copy_from_slice(chunk);
                // SAFETY: `for_each_simd` runs only lane types the CPU has; the vectors are
                // `LANES` long.
                unsafe {
                    let v = one_minus_exp2::<S>(S::load(lanes.as_ptr()));
                    S::store(got.as_mut_ptr(), v);
                }
                for (x, g) in lanes.iter().zip(&got) {
                    let want = classify::one_minus_exp2(*x);
                    assert_eq!(g.to_bits(), want.to_bits(), "{}: 1 - 2^{x:e}", S::NAME);
                }
            }
        }
        for_each_simd!(check);
    }

    /// The lanes' lighting gives `shade::lit`'s bits for gradients of every size (down to
    /// subnormal and up to near overflow), zero, infinite and NaN ones, and every power.
    #[test]
    fn lit_lanes_give_the_scalar_bits() {
        fn check<S: Simd>() {
            let mut state = 0x9e37_79b9_7f4a_7c15u64;
            let mut next = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            };
            let scales = [1e-40f32, 1e-30, 1e-6, 1.0, 3e4, 1e30, 3e38];
            let specials = [0.0f32, -0.0, f32::INFINITY, f32::NAN];
            let lanes = S::LANES;
            for power in [1, 2, 10, 127] {
                let shading = Shading {
                    power,
                    ..Shading::default()
                };
                for round in 0..64 {
                    let scale = scales[round % scales.len()];
                    let mut g = vec![[0f32; 3]; lanes];
                    let mut l = vec![[0f32; 3]; lanes];
                    for q in 0..lanes {
                        g[q] = [next() * scale, next() * scale, next() * scale];
                        if (q + round) % 9 == 0 {
                            g[q][q % 3] = specials[(q + round) % 4];
                        }
                        let v = [next(), next(), next() + 0.6];
                        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                        l[q] = v.map(|x| x / n);
                    }
                    let flat = 1e-6 * scale;
                    let column = |m: &Vec<[f32; 3]>, a: usize| -> Vec<f32> {
                        m.iter().map(|x| x[a]).collect()
                    };
                    let (mut a, mut s) = (vec![0f32; lanes], vec![0f32; lanes]);
                    // SAFETY: `for_each_simd` runs only lane types the CPU has.
                    unsafe {
                        let gv = [0, 1, 2].map(|c| S::load(column(&g, c).as_ptr()));
                        let lv = [0, 1, 2].map(|c| S::load(column(&l, c).as_ptr()));
                        let (av, sv) = lit::<S>(gv, lv, flat, &shading);
                        S::store(a.as_mut_ptr(), av);
                        S::store(s.as_mut_ptr(), sv);
                    }
                    for q in 0..lanes {
                        let want = crate::datapath::shade::lit(g[q], l[q], flat, &shading);
                        assert_eq!(
                            (a[q].to_bits(), s[q].to_bits()),
                            (want.a.to_bits(), want.s.to_bits()),
                            "{}: g {:?}, p {power}",
                            S::NAME,
                            g[q]
                        );
                    }
                }
            }
        }
        for_each_simd!(check);
    }

    /// A group's visibility test is true whenever some lane's interval reads a visible entry,
    /// and false only when every value in every interval reads a transparent one.
    #[test]
    fn a_group_is_invisible_only_when_every_lane_interval_is() {
        fn check<S: Simd>() {
            let tf = crate::datapath::transfer::TransferFunction::new(
                vec![
                    [0.0, 0.0, 0.0, 0.0, 0.0],
                    [100.0, 0.0, 0.0, 0.0, 0.0],
                    [101.0, 1.0, 1.0, 1.0, 0.5],
                    [102.0, 0.0, 0.0, 0.0, 0.0],
                    [255.0, 0.0, 0.0, 0.0, 0.0],
                ],
                1.0,
            )
            .expect("a transfer function");
            let c = Classifier::new(&tf, (0.0, 255.0), 0.0);
            let mut seed = 12345u64;
            let mut next = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((seed >> 33) as f32 / (1u64 << 31) as f32) * 260.0 - 2.0
            };
            let (mut seen, mut unseen) = (0, 0);
            let (mut lo, mut hi) = (vec![0f32; S::LANES], vec![0f32; S::LANES]);
            for _ in 0..20_000 {
                let centre = next();
                for l in 0..S::LANES {
                    let (a, b) = (
                        centre + (next() - 128.0) * 0.01,
                        centre + (next() - 128.0) * 0.01,
                    );
                    (lo[l], hi[l]) = (a.min(b), a.max(b));
                }
                let want = (0..S::LANES).any(|l| c.any_visible(lo[l], hi[l]));
                // SAFETY: as above.
                let got =
                    unsafe { may_be_visible::<S>(S::load(lo.as_ptr()), S::load(hi.as_ptr()), &c) };
                assert!(
                    got || !want,
                    "{}: lanes {lo:?} .. {hi:?} read a visible entry",
                    S::NAME
                );
                if got {
                    seen += 1
                } else {
                    unseen += 1
                }
            }
            assert!(seen > 100 && unseen > 100, "{}: {seen} / {unseen}", S::NAME);
        }
        for_each_simd!(check);
    }
}
