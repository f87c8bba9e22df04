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
unsafe fn partials_direct(taps: &RowTaps<'_, f32, f32>, at: usize, from: usize, out: &mut [f32]) {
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
