//! The engine's inner loops, per chunk of [`CHUNK`] base columns (`shearwarp.rs`, Step 4):
//! the in-slice partial sums of a chunk, and the k pass, classification and compositing of a
//! chunk. [`Scalar`] runs them lane by lane through the [`Arithmetic`] trait, for every
//! arithmetic; [`Avx512`] runs the `f32` datapath sixteen lanes at a time. Both do the same
//! correctly rounded `f32` operations in the same order (no fused multiply-add), so their
//! images agree bit for bit; tests compare them.

use crate::arith::{Arithmetic, FloatArith, WeightRow};
use crate::classify::Classifier;
use crate::kernel::MAX_TAPS;
use crate::shearwarp::CHUNK;

/// The inner loops of the engine in arithmetic `A`.
pub trait Lanes<A: Arithmetic>: Sync {
    /// The pixel state of one band row (colour and transmittance of every span column).
    type Row: Send;
    /// Which loops these are (`--stats`).
    const NAME: &'static str;

    /// A row of `span` transparent pixels.
    fn new_row(&self, arith: &A, span: usize) -> Self::Row;

    /// The in-slice partial sums of the chunk at span column `at`: for lane `q`,
    /// `b = dot(wj, [dot(w_q, rows[m][idx[q] ..]) for m])`, where the column weights of lane
    /// `q` are `w[l * stride + at + q]` (`docs/datapath.md` §4).
    #[allow(clippy::too_many_arguments)]
    fn partials(
        &self,
        arith: &A,
        rows: &[&[A::V]],
        idx: &[i32],
        w: &[A::W],
        stride: usize,
        at: usize,
        wj: &WeightRow<A::W>,
        out: &mut [A::V],
    );

    /// The k pass `s = dot(wk, [planes[n][q] for n])` of the lanes in `computed`, then
    /// classification and compositing with opacity exponents `r` of the lanes in `active` (a
    /// subset). Returns the active lanes that turned opaque.
    #[allow(clippy::too_many_arguments)]
    fn composite(
        &self,
        arith: &A,
        row: &mut Self::Row,
        at: usize,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        computed: u32,
    ) -> u32;

    /// Premultiplied RGBA of span column `c`.
    fn rgba(&self, arith: &A, row: &Self::Row, c: usize) -> [f32; 4];
}

/// Lane by lane, through the [`Arithmetic`] trait: every arithmetic, any machine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scalar;

impl<A: Arithmetic> Lanes<A> for Scalar {
    type Row = Vec<A::Pixel>;
    const NAME: &'static str = "scalar";

    fn new_row(&self, arith: &A, span: usize) -> Vec<A::Pixel> {
        vec![arith.new_pixel(); span]
    }

    fn partials(
        &self,
        arith: &A,
        rows: &[&[A::V]],
        idx: &[i32],
        w: &[A::W],
        stride: usize,
        at: usize,
        wj: &WeightRow<A::W>,
        out: &mut [A::V],
    ) {
        let m = rows.len();
        for (q, o) in out.iter_mut().enumerate().take(CHUNK) {
            let mut wi = [A::W::default(); MAX_TAPS];
            for (l, x) in wi[..m].iter_mut().enumerate() {
                *x = w[l * stride + at + q];
            }
            let first = idx[q] as usize;
            let mut a = [A::V::default(); MAX_TAPS];
            for (am, row) in a[..m].iter_mut().zip(rows) {
                *am = arith.dot(&wi[..m], &row[first..first + m]);
            }
            *o = arith.dot(wj.as_slice(), &a[..m]);
        }
    }

    fn composite(
        &self,
        arith: &A,
        row: &mut Vec<A::Pixel>,
        at: usize,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        _computed: u32,
    ) -> u32 {
        let mut opaque = 0;
        let mut bits = active;
        while bits != 0 {
            let q = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let mut b = [A::V::default(); MAX_TAPS];
            for (bn, plane) in b.iter_mut().zip(planes) {
                *bn = plane[q];
            }
            let sample = arith.dot(wk.as_slice(), &b[..planes.len()]);
            let pixel = &mut row[at + q];
            arith.composite(pixel, classifier, sample, r[q]);
            if arith.is_opaque(pixel) {
                opaque |= 1 << q;
            }
        }
        opaque
    }

    fn rgba(&self, arith: &A, row: &Vec<A::Pixel>, c: usize) -> [f32; 4] {
        arith.rgba(&row[c])
    }
}

/// The AVX-512 loops, when this machine has them (and `SAMPAR_SIMD=off` is not set).
pub fn avx512() -> Option<Avx512> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("SAMPAR_SIMD").is_some_and(|v| v == "off") {
            return None;
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Some(Avx512 { _private: () });
        }
    }
    None
}

/// Sixteen `f32` lanes with AVX-512 (x86-64 only); made only by [`avx512`], on a machine that
/// has the instructions.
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
}

impl Lanes<FloatArith> for Avx512 {
    type Row = SoaRow;
    const NAME: &'static str = "avx512";

    fn new_row(&self, _arith: &FloatArith, span: usize) -> SoaRow {
        SoaRow {
            red: vec![0.0; span],
            green: vec![0.0; span],
            blue: vec![0.0; span],
            t: vec![1.0; span],
        }
    }

    fn partials(
        &self,
        _arith: &FloatArith,
        rows: &[&[f32]],
        idx: &[i32],
        w: &[f32],
        stride: usize,
        at: usize,
        wj: &WeightRow<f32>,
        out: &mut [f32],
    ) {
        let m = rows.len();
        assert!(
            idx.len() >= CHUNK && out.len() >= CHUNK && w.len() >= (m - 1) * stride + at + CHUNK
        );
        for row in rows {
            // Every tap index lies in the converted row: idx <= n_i - 1 + PAD, l < M <= PAD.
            debug_assert!(idx[..CHUNK]
                .iter()
                .all(|&i| i >= 0 && (i as usize) + m <= row.len()));
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx512` exists only where the CPU has AVX-512F; the lengths are checked
        // above and the tap indices lie in their rows by construction (`shearwarp.rs`).
        unsafe {
            x86::partials(rows, idx, w, stride, at, wj, out)
        }
    }

    fn composite(
        &self,
        _arith: &FloatArith,
        row: &mut SoaRow,
        at: usize,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        _computed: u32,
    ) -> u32 {
        assert!(row.t.len() >= at + CHUNK && r.len() >= CHUNK);
        assert!(planes.iter().all(|p| p.len() >= CHUNK));
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as for `partials`; table indices are clamped to the table in the kernel.
        unsafe {
            x86::composite(row, at, planes, wk, classifier, r, active as u16) as u32
        }
    }

    fn rgba(&self, _arith: &FloatArith, row: &SoaRow, c: usize) -> [f32; 4] {
        [row.red[c], row.green[c], row.blue[c], 1.0 - row.t[c]]
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The AVX-512 kernels: the scalar datapath's operations, sixteen lanes at a time, in the
    //! same order (`classify.rs`, `kernel::dot1`).

    use std::arch::x86_64::*;

    use super::SoaRow;
    use crate::arith::WeightRow;
    use crate::classify::{Classifier, EXP2M1_COEFFS, OPAQUE_TRANSMITTANCE};
    use crate::shearwarp::CHUNK;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn partials(
        rows: &[&[f32]],
        idx: &[i32],
        w: &[f32],
        stride: usize,
        at: usize,
        wj: &WeightRow<f32>,
        out: &mut [f32],
    ) {
        let m = rows.len();
        let first = _mm512_loadu_si512(idx.as_ptr() as *const _);
        let mut b = _mm512_setzero_ps();
        for (mm, row) in rows.iter().enumerate() {
            // i pass: a = 0 + w_0 v_0 + w_1 v_1 + ..., as dot1.
            let mut a = _mm512_setzero_ps();
            for l in 0..m {
                let at_l = _mm512_add_epi32(first, _mm512_set1_epi32(l as i32));
                let v = _mm512_i32gather_ps::<4>(at_l, row.as_ptr());
                let wl = _mm512_loadu_ps(w.as_ptr().add(l * stride + at));
                a = _mm512_add_ps(a, _mm512_mul_ps(wl, v));
            }
            // j pass.
            b = _mm512_add_ps(b, _mm512_mul_ps(_mm512_set1_ps(wj.w[mm]), a));
        }
        debug_assert!(out.len() >= CHUNK);
        _mm512_storeu_ps(out.as_mut_ptr(), b);
    }

    /// `1 - 2^x` lane by lane: `classify::one_minus_exp2`.
    #[target_feature(enable = "avx512f")]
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

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn composite(
        row: &mut SoaRow,
        at: usize,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        active: u16,
    ) -> u16 {
        if active == 0 {
            return 0;
        }
        // The k pass.
        let mut s = _mm512_setzero_ps();
        for (n, plane) in planes.iter().enumerate() {
            let b = _mm512_loadu_ps(plane.as_ptr());
            s = _mm512_add_ps(s, _mm512_mul_ps(_mm512_set1_ps(wk.w[n]), b));
        }
        // The table entry, clamped to the table: min(max((s - t0) / h + 1/2, 0), n - 1).
        let (t0, inv, last) = classifier.entry_params();
        let x = _mm512_add_ps(
            _mm512_mul_ps(_mm512_sub_ps(s, _mm512_set1_ps(t0)), _mm512_set1_ps(inv)),
            _mm512_set1_ps(0.5),
        );
        let x = _mm512_min_ps(_mm512_max_ps(x, _mm512_setzero_ps()), _mm512_set1_ps(last));
        let e = _mm512_cvttps_epi32(x);
        let la = _mm512_i32gather_ps::<4>(e, classifier.la.as_ptr());
        let alpha = one_minus_exp2(_mm512_mul_ps(_mm512_loadu_ps(r.as_ptr()), la));
        // Lanes whose alpha is 0 would leave their pixel's bits as they are.
        let visible = _mm512_cmpneq_ps_mask(alpha, _mm512_setzero_ps()) & active;
        if visible == 0 {
            return 0;
        }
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
