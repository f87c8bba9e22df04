//! The AVX2 kernels: the scalar datapath's operations, eight lanes at a time, in the same
//! order (`classify.rs`, `kernel::dot1`); a chunk of sixteen columns is two halves.

use std::arch::x86_64::*;

use super::{RowTaps, SoaRow};
use crate::arith::WeightRow;
use crate::classify::{Classifier, EXP2M1_COEFFS, OPAQUE_TRANSMITTANCE};
use crate::shearwarp::CHUNK;

/// The sixteen values of `row` from `lo`: where a chunk's taps lie in them, each tap is a
/// permute of these two vectors (the same values a gather reads, for fewer loads).
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn tap_window(row: &[f32], lo: i32) -> (__m256, __m256) {
    let base = row.as_ptr().add(lo as usize);
    (_mm256_loadu_ps(base), _mm256_loadu_ps(base.add(8)))
}

/// The i pass of the eight columns at `at` of one converted row, `dot(w_c, row[idx[c] ..])`
/// in ascending tap order from zero: each tap from `window` ([`tap_window`] of the chunk's
/// least index, `rel` the columns' first taps relative to it) or, without one, gathered at
/// `first`.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn i_pass_lanes(
    taps: &RowTaps<'_, f32, f32>,
    row: &[f32],
    window: Option<(__m256, __m256)>,
    (first, rel): (__m256i, __m256i),
    at: usize,
) -> __m256 {
    let mut a = _mm256_setzero_ps();
    for l in 0..taps.raw.len() {
        let v = match window {
            Some((low, high)) => {
                let i = _mm256_add_epi32(rel, _mm256_set1_epi32(l as i32));
                let upper = _mm256_cmpgt_epi32(i, _mm256_set1_epi32(7));
                _mm256_blendv_ps(
                    _mm256_permutevar8x32_ps(low, i),
                    _mm256_permutevar8x32_ps(high, i),
                    _mm256_castsi256_ps(upper),
                )
            }
            None => {
                let i = _mm256_add_epi32(first, _mm256_set1_epi32(l as i32));
                _mm256_i32gather_ps::<4>(row.as_ptr(), i)
            }
        };
        let wl = _mm256_loadu_ps(taps.w.as_ptr().add(l * taps.stride + at));
        a = _mm256_add_ps(a, _mm256_mul_ps(wl, v));
    }
    a
}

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
    for c in super::set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        let (lo, hi) = taps.chunk_idx[c];
        assert!(lo >= 0 && hi as usize + m <= row_len);
        n += 1;
        // The chunk's taps lie in `lo .. hi + m`: where that fits in two vectors, each tap is
        // a permute of them (the same values a gather reads, for fewer loads).
        let window = (hi - lo) as usize + m;
        let permute = window <= 16 && lo as usize + 16 <= row_len;
        for half in 0..2 {
            let at = c * CHUNK + 8 * half;
            let first = _mm256_loadu_si256(taps.idx.as_ptr().add(at) as *const __m256i);
            let rel = _mm256_sub_epi32(first, _mm256_set1_epi32(lo));
            let mut b = _mm256_setzero_ps();
            for (mm, row) in taps.rows.iter().enumerate() {
                let window = permute.then(|| tap_window(row, lo));
                let a = i_pass_lanes(taps, row, window, (first, rel), at);
                b = _mm256_add_ps(b, _mm256_mul_ps(_mm256_set1_ps(taps.wj.w[mm]), a));
            }
            _mm256_storeu_ps(out.as_mut_ptr().add(at), b);
        }
    }
    // The chunks are consumed.
    chunks.fill(0);
    n
}

/// `Lanes::i_pass_row` for AVX2: `partials_row`'s inner dot of one converted row, from the
/// row by permutes or gathers.
#[target_feature(enable = "avx2,popcnt,bmi1")]
pub(super) unsafe fn i_pass_row(taps: &RowTaps<'_, f32, f32>, chunks: &[u64], out: &mut [f32]) {
    let m = taps.raw.len();
    let span = taps.stride;
    let row = taps.rows[0];
    let row_len = row.len();
    for c in super::set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        let (lo, hi) = taps.chunk_idx[c];
        assert!(lo >= 0 && hi as usize + m <= row_len);
        // The chunk's taps lie in `lo .. hi + m`: where that fits in two vectors, each tap is
        // a permute of them (the same values a gather reads, for fewer loads).
        let window = (hi - lo) as usize + m;
        let permute = window <= 16 && lo as usize + 16 <= row_len;
        let window = permute.then(|| tap_window(row, lo));
        for half in 0..2 {
            let at = c * CHUNK + 8 * half;
            let first = _mm256_loadu_si256(taps.idx.as_ptr().add(at) as *const __m256i);
            let rel = _mm256_sub_epi32(first, _mm256_set1_epi32(lo));
            let a = i_pass_lanes(taps, row, window, (first, rel), at);
            _mm256_storeu_ps(out.as_mut_ptr().add(at), a);
        }
    }
}

/// `Lanes::j_pass_row` for AVX2: `partials_row`'s outer dot over the tap rows' i passes.
#[target_feature(enable = "avx2,popcnt,bmi1")]
pub(super) unsafe fn j_pass_row(
    a: &[&[f32]],
    wj: &WeightRow<f32>,
    chunks: &mut [u64],
    out: &mut [f32],
) -> u64 {
    let span = out.len();
    let mut n = 0;
    for c in super::set_bits(chunks).take_while(|&c| c * CHUNK < span) {
        n += 1;
        for half in 0..2 {
            let at = c * CHUNK + 8 * half;
            let mut b = _mm256_setzero_ps();
            for (mm, row) in a.iter().enumerate() {
                let v = _mm256_loadu_ps(row.as_ptr().add(at));
                b = _mm256_add_ps(b, _mm256_mul_ps(_mm256_set1_ps(wj.w[mm]), v));
            }
            _mm256_storeu_ps(out.as_mut_ptr().add(at), b);
        }
    }
    // The chunks are consumed.
    chunks.fill(0);
    n
}

/// `1 - 2^x` lane by lane: `classify::one_minus_exp2`.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn one_minus_exp2(x: __m256) -> __m256 {
    let big = _mm256_cmp_ps::<_CMP_NGE_UQ>(x, _mm256_set1_ps(-126.0));
    // n = floor(x + 1/2), f = x - n: the scalar form's corrected truncation gives the same
    // integer, and `n as f32` is the floor itself (exact, |n| < 2^24).
    let nf = _mm256_floor_ps(_mm256_add_ps(x, _mm256_set1_ps(0.5)));
    let n = _mm256_cvttps_epi32(nf);
    let f = _mm256_sub_ps(x, nf);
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
    // Byte offsets (16 per entry; a table holds far fewer than 2^27 entries), read back as
    // scalars: cheaper than extracting each lane. The reads are volatile so that the compiler
    // does not turn them back into lane extracts.
    let mut offset = [0u32; 8];
    _mm256_storeu_si256(
        offset.as_mut_ptr() as *mut __m256i,
        _mm256_slli_epi32::<4>(e),
    );
    let p = entries.as_ptr() as *const u8;
    let row = |a: usize, b: usize| {
        let (a, b) = (
            std::ptr::read_volatile(&offset[a]),
            std::ptr::read_volatile(&offset[b]),
        );
        _mm256_insertf128_ps::<1>(
            _mm256_castps128_ps256(_mm_loadu_ps(p.add(a as usize) as *const f32)),
            _mm_loadu_ps(p.add(b as usize) as *const f32),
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

/// The table entries of eight values `s`: `Classifier::entry` lane by lane.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn entries_of(s: __m256, classifier: &Classifier) -> __m256i {
    let (t0, inv, last) = classifier.entry_params();
    // The table entry: min(max((s - t0) / h + 1/2, 0), n - 1).
    let x = _mm256_add_ps(
        _mm256_mul_ps(_mm256_sub_ps(s, _mm256_set1_ps(t0)), _mm256_set1_ps(inv)),
        _mm256_set1_ps(0.5),
    );
    let x = _mm256_min_ps(_mm256_max_ps(x, _mm256_setzero_ps()), _mm256_set1_ps(last));
    _mm256_cvttps_epi32(x)
}

/// The least and greatest of eight integers.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn min_max_epi32(x: __m256i, y: __m256i) -> (i32, i32) {
    let fold = |v: __m256i, f: unsafe fn(__m128i, __m128i) -> __m128i| {
        let v = f(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
        let v = f(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = f(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    };
    (
        fold(x, |a, b| _mm_min_epi32(a, b)),
        fold(y, |a, b| _mm_max_epi32(a, b)),
    )
}

/// True when some value of eight lanes in `[lo, hi]` (lane by lane) may read an entry of
/// non-zero opacity: the entries are monotone in the value, so every value between reads an
/// entry between the least entry of `lo` and the greatest of `hi`.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn may_be_visible(lo: __m256, hi: __m256, classifier: &Classifier) -> bool {
    let (a, b) = min_max_epi32(entries_of(lo, classifier), entries_of(hi, classifier));
    classifier.any_visible_entry(a as usize, b as usize)
}

/// Colour and opacity of eight values `s`, opacity exponents from `r_at`:
/// `classify::Classifier::classify` lane by lane.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn classify(s: __m256, classifier: &Classifier, r_at: *const f32) -> Classified {
    let e = entries_of(s, classifier);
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

/// Eight pixels' state held in registers across the compositing steps of one sample slice.
#[derive(Clone, Copy)]
struct Pixels {
    t: __m256,
    red: __m256,
    green: __m256,
    blue: __m256,
}

impl Pixels {
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn load(row: &SoaRow, at: usize) -> Pixels {
        Pixels {
            t: _mm256_loadu_ps(row.t.as_ptr().add(at)),
            red: _mm256_loadu_ps(row.red.as_ptr().add(at)),
            green: _mm256_loadu_ps(row.green.as_ptr().add(at)),
            blue: _mm256_loadu_ps(row.blue.as_ptr().add(at)),
        }
    }

    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn store(self, row: &mut SoaRow, at: usize) {
        _mm256_storeu_ps(row.t.as_mut_ptr().add(at), self.t);
        _mm256_storeu_ps(row.red.as_mut_ptr().add(at), self.red);
        _mm256_storeu_ps(row.green.as_mut_ptr().add(at), self.green);
        _mm256_storeu_ps(row.blue.as_mut_ptr().add(at), self.blue);
    }

    /// Compositing (`classify::Composite::add`) in the lanes of `mask`: `C += T a c` and
    /// `T *= 1 - a`. Without a branch or a blend: the lanes outside `mask` get opacity `+0`,
    /// and a lane of zero opacity keeps its bits (`T 0 c = +0`, `C + 0 = C` as `C` is never
    /// `-0`, and `T (1 - 0) = T`), so skipping it would give the same.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn over(&mut self, q: &Classified, mask: __m256) {
        let alpha = _mm256_and_ps(q.alpha, mask);
        let ta = _mm256_mul_ps(self.t, alpha);
        for (old, colour) in [
            (&mut self.red, q.red),
            (&mut self.green, q.green),
            (&mut self.blue, q.blue),
        ] {
            *old = _mm256_add_ps(*old, _mm256_mul_ps(ta, colour));
        }
        self.t = _mm256_mul_ps(self.t, _mm256_sub_ps(_mm256_set1_ps(1.0), alpha));
    }

    /// The lanes (eight bits) whose transmittance fell below the opaque threshold.
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    #[inline]
    unsafe fn dark(&self) -> u32 {
        let dark = _mm256_cmp_ps::<_CMP_LT_OQ>(self.t, _mm256_set1_ps(OPAQUE_TRANSMITTANCE));
        _mm256_movemask_ps(dark) as u32
    }
}

/// Of the lanes `act` at span column `at`, those whose previous sample was at slice `k - 1`
/// (with `segments`; none at `k = 0` or without) and that sample (`s` where there is none to
/// read).
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn previous_sample(
    row: &SoaRow,
    at: usize,
    act: u32,
    k: u32,
    segments: bool,
    s: __m256,
) -> (u32, __m256) {
    if !segments || k == 0 {
        return (0, s);
    }
    let prev_at = _mm256_loadu_si256(row.prev_at.as_ptr().add(at) as *const __m256i);
    let same = _mm256_cmpeq_epi32(prev_at, _mm256_set1_epi32(k as i32 - 1));
    let valid = _mm256_movemask_ps(_mm256_castsi256_ps(same)) as u32 & act;
    (valid, _mm256_loadu_ps(row.prev.as_ptr().add(at)))
}

/// Records the samples `s` of slice `k` in the lanes `act` as their next segments' starts.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn store_sample(row: &mut SoaRow, at: usize, act: u32, k: u32, s: __m256) {
    let mask = lane_mask(act);
    blend_store(row.prev.as_mut_ptr().add(at), s, mask);
    let now = _mm256_castsi256_ps(_mm256_set1_epi32(k as i32));
    blend_store(row.prev_at.as_mut_ptr().add(at) as *mut f32, now, mask);
}

/// Writes the lanes of `v` in `mask` to the eight floats at `p`, by a blend in registers and a
/// full store. Seeing a load, a blend and a store of one place, the compiler would make them a
/// masked store, several times slower on AMD's cores (the frame took 8 % longer): the empty
/// `asm` hides where the loaded lanes came from.
#[target_feature(enable = "avx2,popcnt,bmi1")]
#[inline]
unsafe fn blend_store(p: *mut f32, v: __m256, mask: __m256) {
    let mut old = _mm256_loadu_ps(p);
    std::arch::asm!(
        "/* {0} */",
        inout(ymm_reg) old,
        options(pure, nomem, nostack, preserves_flags)
    );
    _mm256_storeu_ps(p, _mm256_blendv_ps(old, v, mask));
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
    liveness: super::Liveness<'_>,
) -> (u64, u64) {
    // The common sub-step counts get loops of a known length, which the compiler unrolls and
    // schedules together (the same operations in the same order: the same bits).
    let args = (
        row, planes, wk, classifier, r, range, work, segments, liveness,
    );
    match segments.map(|seg| seg.steps.weights().len()) {
        None => composite_row_n::<0>(args),
        Some(1) => composite_row_n::<1>(args),
        Some(2) => composite_row_n::<2>(args),
        Some(3) => composite_row_n::<3>(args),
        Some(_) => composite_row_n::<ANY_STEPS>(args),
    }
}

/// [`composite_row_n`] for any number of values between slices.
const ANY_STEPS: usize = usize::MAX;

/// The arguments of [`composite_row`].
type CompositeArgs<'a, 'b> = (
    &'a mut SoaRow,
    &'a [&'b [f32]],
    &'a WeightRow<f32>,
    &'a Classifier,
    &'a [f32],
    (usize, usize),
    &'a [u64],
    Option<super::Segments<'a>>,
    super::Liveness<'a>,
);

/// [`composite_row`] with `STEPS` values between slices per segment ([`ANY_STEPS`]: as many
/// as the segments' sub-steps have; 0 without segments).
#[target_feature(enable = "avx2,popcnt,bmi1")]
unsafe fn composite_row_n<const STEPS: usize>(
    (row, planes, wk, classifier, r, range, work, segments, mut liveness): CompositeArgs<'_, '_>,
) -> (u64, u64) {
    let span = row.t.len();
    let k = liveness.k;
    let (mut composited, mut computed) = (0, 0);
    for c in super::set_bits(work).take_while(|&c| c * CHUNK < span) {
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
            // The k pass.
            let mut s = _mm256_setzero_ps();
            for (n, plane) in planes.iter().enumerate() {
                let b = _mm256_loadu_ps(plane.as_ptr().add(at));
                s = _mm256_add_ps(s, _mm256_mul_ps(_mm256_set1_ps(wk.w[n]), b));
            }
            // The lanes with a sample at the previous slice, and that sample.
            let (valid, p) = previous_sample(row, at, act, k, segments.is_some(), s);
            // Every value of the segments (or of the samples alone) lies in `lo ..= hi`
            // lane by lane: where all of them read transparent entries, nothing changes.
            let (lo, hi) = (_mm256_min_ps(p, s), _mm256_max_ps(p, s));
            if may_be_visible(lo, hi, classifier) {
                // The pixels stay in registers through the slice's compositing steps.
                let mut px = Pixels::load(row, at);
                if let Some(seg) = segments.filter(|_| valid != 0) {
                    // The values between the previous slice's samples and these.
                    let d = _mm256_sub_ps(s, p);
                    let mask = lane_mask(valid);
                    let weights = seg.steps.weights();
                    let n = if STEPS == ANY_STEPS {
                        weights.len()
                    } else {
                        STEPS
                    };
                    let r_seg = seg.r.as_ptr().add(at);
                    for &wj in &weights[..n] {
                        let v = _mm256_add_ps(p, _mm256_mul_ps(d, _mm256_set1_ps(wj)));
                        let v = _mm256_min_ps(_mm256_max_ps(v, lo), hi);
                        let q = classify(v, classifier, r_seg);
                        px.over(&q, mask);
                    }
                }
                let q = classify(s, classifier, r.as_ptr().add(at));
                px.over(&q, lane_mask(act));
                px.store(row, at);
                opaque |= (px.dark() & act) << (8 * half);
            }
            if segments.is_some() {
                // These samples are the next segments' starts.
                store_sample(row, at, act, k, s);
            }
        }
        liveness.turned_opaque(c, opaque);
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
    for c in super::set_bits(work).take_while(|&c| c * CHUNK < span) {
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
            // The lanes with a sample at the previous slice, and that sample; whether
            // anything of the segments (or of the samples alone) may be visible (as in
            // `composite_row`: shading changes no opacity).
            let (valid, p) = previous_sample(row, at, act, k, segments.is_some(), s);
            if may_be_visible(_mm256_min_ps(p, s), _mm256_max_ps(p, s), classifier) {
                // The pixels stay in registers through the slice's compositing steps.
                let mut px = Pixels::load(row, at);
                if let Some(seg) = segments.filter(|_| valid != 0) {
                    // The values and gradients between the previous slice's samples and
                    // these.
                    let between = |p: __m256, s: __m256, wj: f32| {
                        let v = _mm256_add_ps(
                            p,
                            _mm256_mul_ps(_mm256_sub_ps(s, p), _mm256_set1_ps(wj)),
                        );
                        _mm256_min_ps(_mm256_max_ps(v, _mm256_min_ps(p, s)), _mm256_max_ps(p, s))
                    };
                    let pg =
                        [0, 1, 2].map(|a| _mm256_loadu_ps(row.prev_gradient[a].as_ptr().add(at)));
                    let valid_mask = lane_mask(valid);
                    for &wj in seg.steps.weights() {
                        let v = between(p, s, wj);
                        let gj = [0, 1, 2].map(|a| between(pg[a], g[a], wj));
                        let q = classify(v, classifier, seg.r.as_ptr().add(at));
                        let q = lighted(q, lit(gj, l, shade.flat, shade.shading));
                        px.over(&q, valid_mask);
                    }
                }
                let q = classify(s, classifier, r.as_ptr().add(at));
                let q = lighted(q, lit(g, l, shade.flat, shade.shading));
                px.over(&q, lane_mask(act));
                px.store(row, at);
                opaque |= (px.dark() & act) << (8 * half);
            }
            if segments.is_some() {
                // These samples and gradients are the next segments' starts.
                store_sample(row, at, act, k, s);
                let mask = lane_mask(act);
                for (a, ga) in g.iter().enumerate() {
                    blend_store(row.prev_gradient[a].as_mut_ptr().add(at), *ga, mask);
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
    use crate::classify;

    /// The lanes' `1 - 2^x` gives the scalar datapath's bits: every 61st `f32` from `-0` down
    /// past the cut at -126 (about 18 M values), the ends and the specials.
    #[test]
    fn one_minus_exp2_lanes_give_the_scalar_bits() {
        if !is_x86_feature_detected!("avx2") {
            return;
        }
        let mut xs: Vec<f32> = (0x8000_0000u32..=0xC310_0000)
            .step_by(61)
            .map(f32::from_bits)
            .collect();
        xs.extend([
            0.0,
            -0.0,
            -0.5,
            0.5,
            -126.0,
            -125.5,
            -126.5,
            f32::NEG_INFINITY,
            f32::NAN,
        ]);
        xs.extend([
            -f32::MIN_POSITIVE,
            f32::MIN,
            -1.0e-30,
            -0.499_999_97,
            -0.500_000_06,
        ]);
        for chunk in xs.chunks(8) {
            let mut lanes = [0.0f32; 8];
            lanes[..chunk.len()].copy_from_slice(chunk);
            let mut got = [0.0f32; 8];
            // SAFETY: AVX2 is present (checked above).
            unsafe {
                let v = one_minus_exp2(_mm256_loadu_ps(lanes.as_ptr()));
                _mm256_storeu_ps(got.as_mut_ptr(), v);
            }
            for (x, g) in lanes.iter().zip(got) {
                let want = classify::one_minus_exp2(*x);
                assert_eq!(g.to_bits(), want.to_bits(), "1 - 2^{x:e}");
            }
        }
    }

    /// The eight lanes' visibility test is true whenever some lane's interval reads a visible
    /// entry, and false only when every value in every interval reads a transparent one.
    #[test]
    fn a_group_is_invisible_only_when_every_lane_interval_is() {
        if !is_x86_feature_detected!("avx2") {
            return;
        }
        let tf = crate::transfer::TransferFunction::new(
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
        for _ in 0..20_000 {
            let (mut lo, mut hi) = ([0f32; 8], [0f32; 8]);
            let centre = next();
            for l in 0..8 {
                let (a, b) = (
                    centre + (next() - 128.0) * 0.01,
                    centre + (next() - 128.0) * 0.01,
                );
                (lo[l], hi[l]) = (a.min(b), a.max(b));
            }
            let want = (0..8).any(|l| c.any_visible(lo[l], hi[l]));
            // SAFETY: AVX2 is present (checked above).
            let got = unsafe {
                may_be_visible(
                    _mm256_loadu_ps(lo.as_ptr()),
                    _mm256_loadu_ps(hi.as_ptr()),
                    &c,
                )
            };
            assert!(got || !want, "lanes {lo:?} .. {hi:?} read a visible entry");
            if got {
                seen += 1
            } else {
                unseen += 1
            }
        }
        assert!(seen > 100 && unseen > 100, "{seen} / {unseen}");
    }
}
