//! [`Simd`] on AVX-512F: sixteen `f32` lanes per `__m512`, masks in mask registers. The
//! kernels themselves are `kernels.rs`, compiled for these features by
//! [`isa_entry_points!`]; the tests run the same kernels at sixteen lanes on
//! `simd::Portable<16>` on every machine, so that only these primitives are left to the
//! machines that have the instructions.

use std::arch::x86_64::*;

use super::kernels::isa_entry_points;
use super::simd::Simd;

/// The AVX-512 lanes (AVX-512F, with POPCNT and BMI1/2 for the chunk masks).
#[derive(Clone, Copy, Debug, Default)]
pub struct X86Avx512;

isa_entry_points!(X86Avx512, "avx512f,avx2,popcnt,bmi1,bmi2");

impl Simd for X86Avx512 {
    const LANES: usize = 16;
    const NAME: &'static str = "avx512";
    type F = __m512;
    type I = __m512i;
    type M = __mmask16;
    type W = (__m512, __m512);

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        _mm512_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        _mm512_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        _mm512_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        _mm512_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m512, b: __m512) -> __m512 {
        _mm512_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m512, b: __m512) -> __m512 {
        _mm512_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m512, b: __m512) -> __m512 {
        _mm512_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sqrt(a: __m512) -> __m512 {
        _mm512_sqrt_ps(a)
    }
    #[inline(always)]
    unsafe fn min(a: __m512, b: __m512) -> __m512 {
        _mm512_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: __m512, b: __m512) -> __m512 {
        _mm512_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn floor(a: __m512) -> __m512 {
        _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a)
    }
    #[inline(always)]
    unsafe fn abs(a: __m512) -> __m512 {
        _mm512_castsi512_ps(_mm512_and_si512(
            _mm512_castps_si512(a),
            _mm512_set1_epi32(0x7fff_ffff),
        ))
    }
    #[inline(always)]
    unsafe fn lt(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn gt(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn nge(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmp_ps_mask::<_CMP_NGE_UQ>(a, b)
    }
    #[inline(always)]
    unsafe fn ne(a: __m512, b: __m512) -> __mmask16 {
        _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(a, b)
    }
    #[inline(always)]
    unsafe fn select(m: __mmask16, a: __m512, b: __m512) -> __m512 {
        _mm512_mask_blend_ps(m, b, a)
    }
    #[inline(always)]
    unsafe fn keep(m: __mmask16, a: __m512) -> __m512 {
        _mm512_maskz_mov_ps(m, a)
    }
    #[inline(always)]
    unsafe fn and(a: __mmask16, b: __mmask16) -> __mmask16 {
        a & b
    }
    #[inline(always)]
    unsafe fn bits(m: __mmask16) -> u32 {
        m as u32
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> __mmask16 {
        bits as __mmask16
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> __m512i {
        _mm512_set1_epi32(x)
    }
    #[inline(always)]
    unsafe fn load_i(p: *const i32) -> __m512i {
        _mm512_loadu_si512(p as *const _)
    }
    #[inline(always)]
    unsafe fn add_i(a: __m512i, b: __m512i) -> __m512i {
        _mm512_add_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn sub_i(a: __m512i, b: __m512i) -> __m512i {
        _mm512_sub_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn eq_i(a: __m512i, b: __m512i) -> __mmask16 {
        _mm512_cmpeq_epi32_mask(a, b)
    }
    #[inline(always)]
    unsafe fn trunc_i(a: __m512) -> __m512i {
        _mm512_cvttps_epi32(a)
    }
    #[inline(always)]
    unsafe fn exp2_i(n: __m512i) -> __m512 {
        _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_add_epi32(
            n,
            _mm512_set1_epi32(127),
        )))
    }
    #[inline(always)]
    unsafe fn unit_scale(x: __m512) -> __m512 {
        let e = _mm512_and_si512(
            _mm512_srli_epi32::<23>(_mm512_castps_si512(x)),
            _mm512_set1_epi32(0xff),
        );
        let q = _mm512_max_epi32(
            _mm512_sub_epi32(_mm512_set1_epi32(254), e),
            _mm512_set1_epi32(1),
        );
        _mm512_castsi512_ps(_mm512_slli_epi32::<23>(q))
    }
    #[inline(always)]
    unsafe fn min_lane_i(a: __m512i) -> i32 {
        let v = _mm256_min_epi32(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
        let v = _mm_min_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
        let v = _mm_min_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = _mm_min_epi32(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    }
    #[inline(always)]
    unsafe fn max_lane_i(a: __m512i) -> i32 {
        let v = _mm256_max_epi32(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
        let v = _mm_max_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
        let v = _mm_max_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = _mm_max_epi32(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    }
    /// One 16-byte load per lane into the 128-bit blocks of four vectors, then a 4x4
    /// transpose per block: no gathers, which some CPUs run microcoded.
    #[inline(always)]
    unsafe fn lookup4(table: *const [f32; 4], e: __m512i) -> [__m512; 4] {
        let mut offset = [0u32; 16];
        _mm512_storeu_si512(offset.as_mut_ptr() as *mut _, _mm512_slli_epi32::<4>(e));
        let p = table as *const u8;
        // Vector `r` holds the entries of lanes r, r + 4, r + 8 and r + 12, one per block.
        let (r0, r1, r2, r3) = (
            blocks(p, &offset, 0),
            blocks(p, &offset, 1),
            blocks(p, &offset, 2),
            blocks(p, &offset, 3),
        );
        let t0 = _mm512_castps_pd(_mm512_unpacklo_ps(r0, r1));
        let t1 = _mm512_castps_pd(_mm512_unpackhi_ps(r0, r1));
        let t2 = _mm512_castps_pd(_mm512_unpacklo_ps(r2, r3));
        let t3 = _mm512_castps_pd(_mm512_unpackhi_ps(r2, r3));
        [
            _mm512_castpd_ps(_mm512_unpacklo_pd(t0, t2)),
            _mm512_castpd_ps(_mm512_unpackhi_pd(t0, t2)),
            _mm512_castpd_ps(_mm512_unpacklo_pd(t1, t3)),
            _mm512_castpd_ps(_mm512_unpackhi_pd(t1, t3)),
        ]
    }
    #[inline(always)]
    unsafe fn window(p: *const f32) -> (__m512, __m512) {
        (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)))
    }
    #[inline(always)]
    unsafe fn permute((low, high): (__m512, __m512), i: __m512i) -> __m512 {
        _mm512_permutex2var_ps(low, i, high)
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, i: __m512i) -> __m512 {
        _mm512_i32gather_ps::<4>(i, p)
    }
    /// As on AVX2: a load, a blend in registers and a full store, the empty `asm` keeping the
    /// compiler from making them a masked store.
    #[inline(always)]
    unsafe fn blend_store(p: *mut f32, v: __m512, m: __mmask16) {
        let old = opaque(_mm512_loadu_ps(p));
        _mm512_storeu_ps(p, _mm512_mask_blend_ps(m, old, v));
    }
    #[inline(always)]
    unsafe fn blend_store_i(p: *mut i32, v: __m512i, m: __mmask16) {
        Self::blend_store(p as *mut f32, _mm512_castsi512_ps(v), m)
    }
}

/// `v`, with where it came from hidden from the compiler (an empty `asm`), so that a load, a
/// blend and a store stay three instructions instead of becoming a masked store.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn opaque(mut v: __m512) -> __m512 {
    std::arch::asm!(
        "/* {0} */",
        inout(zmm_reg) v,
        options(pure, nomem, nostack, preserves_flags)
    );
    v
}

/// The 16-byte entries at byte offsets `offset[r]`, `offset[r + 4]`, `offset[r + 8]` and
/// `offset[r + 12]` of `p`, one per 128-bit block. The reads of the offsets are volatile so
/// that they stay scalar loads rather than lane extracts.
#[inline(always)]
unsafe fn blocks(p: *const u8, offset: &[u32; 16], r: usize) -> __m512 {
    let at = |q: usize| std::ptr::read_volatile(&offset[q]) as usize;
    let v = _mm512_castps128_ps512(_mm_loadu_ps(p.add(at(r)) as *const f32));
    let v = _mm512_insertf32x4::<1>(v, _mm_loadu_ps(p.add(at(r + 4)) as *const f32));
    let v = _mm512_insertf32x4::<2>(v, _mm_loadu_ps(p.add(at(r + 8)) as *const f32));
    _mm512_insertf32x4::<3>(v, _mm_loadu_ps(p.add(at(r + 12)) as *const f32))
}
