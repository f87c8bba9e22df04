//! [`Simd`] on AVX2: eight `f32` lanes per `__m256`, masks as vectors of all-ones lanes.
//! The kernels themselves are `kernels.rs`, compiled for these features by
//! [`isa_entry_points!`].

use std::arch::x86_64::*;

use super::kernels::isa_entry_points;
use super::simd::Simd;

/// The AVX2 lanes (with POPCNT and BMI1 for the chunk masks).
#[derive(Clone, Copy, Debug, Default)]
pub struct X86Avx2;

isa_entry_points!(X86Avx2, "avx2,popcnt,bmi1");

impl Simd for X86Avx2 {
    const LANES: usize = 8;
    const NAME: &'static str = "avx2";
    type F = __m256;
    type I = __m256i;
    type M = __m256;
    type W = (__m256, __m256);

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        _mm256_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        _mm256_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        _mm256_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m256, b: __m256) -> __m256 {
        _mm256_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m256, b: __m256) -> __m256 {
        _mm256_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m256, b: __m256) -> __m256 {
        _mm256_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sqrt(a: __m256) -> __m256 {
        _mm256_sqrt_ps(a)
    }
    #[inline(always)]
    unsafe fn min(a: __m256, b: __m256) -> __m256 {
        _mm256_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: __m256, b: __m256) -> __m256 {
        _mm256_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn floor(a: __m256) -> __m256 {
        _mm256_floor_ps(a)
    }
    #[inline(always)]
    unsafe fn abs(a: __m256) -> __m256 {
        _mm256_and_ps(a, _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff)))
    }
    #[inline(always)]
    unsafe fn lt(a: __m256, b: __m256) -> __m256 {
        _mm256_cmp_ps::<_CMP_LT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn gt(a: __m256, b: __m256) -> __m256 {
        _mm256_cmp_ps::<_CMP_GT_OQ>(a, b)
    }
    #[inline(always)]
    unsafe fn nge(a: __m256, b: __m256) -> __m256 {
        _mm256_cmp_ps::<_CMP_NGE_UQ>(a, b)
    }
    #[inline(always)]
    unsafe fn ne(a: __m256, b: __m256) -> __m256 {
        _mm256_cmp_ps::<_CMP_NEQ_UQ>(a, b)
    }
    #[inline(always)]
    unsafe fn select(m: __m256, a: __m256, b: __m256) -> __m256 {
        _mm256_blendv_ps(b, a, m)
    }
    #[inline(always)]
    unsafe fn keep(m: __m256, a: __m256) -> __m256 {
        _mm256_and_ps(a, m)
    }
    #[inline(always)]
    unsafe fn and(a: __m256, b: __m256) -> __m256 {
        _mm256_and_ps(a, b)
    }
    #[inline(always)]
    unsafe fn bits(m: __m256) -> u32 {
        _mm256_movemask_ps(m) as u32
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> __m256 {
        let lanes = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let set = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lanes);
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lanes))
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> __m256i {
        _mm256_set1_epi32(x)
    }
    #[inline(always)]
    unsafe fn load_i(p: *const i32) -> __m256i {
        _mm256_loadu_si256(p as *const __m256i)
    }
    #[inline(always)]
    unsafe fn add_i(a: __m256i, b: __m256i) -> __m256i {
        _mm256_add_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn sub_i(a: __m256i, b: __m256i) -> __m256i {
        _mm256_sub_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn eq_i(a: __m256i, b: __m256i) -> __m256 {
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(a, b))
    }
    #[inline(always)]
    unsafe fn trunc_i(a: __m256) -> __m256i {
        _mm256_cvttps_epi32(a)
    }
    #[inline(always)]
    unsafe fn exp2_i(n: __m256i) -> __m256 {
        _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            n,
            _mm256_set1_epi32(127),
        )))
    }
    #[inline(always)]
    unsafe fn unit_scale(x: __m256) -> __m256 {
        let e = _mm256_and_si256(
            _mm256_srli_epi32::<23>(_mm256_castps_si256(x)),
            _mm256_set1_epi32(0xff),
        );
        let q = _mm256_max_epi32(
            _mm256_sub_epi32(_mm256_set1_epi32(254), e),
            _mm256_set1_epi32(1),
        );
        _mm256_castsi256_ps(_mm256_slli_epi32::<23>(q))
    }
    #[inline(always)]
    unsafe fn min_lane_i(a: __m256i) -> i32 {
        let v = _mm_min_epi32(_mm256_castsi256_si128(a), _mm256_extracti128_si256::<1>(a));
        let v = _mm_min_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = _mm_min_epi32(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    }
    #[inline(always)]
    unsafe fn max_lane_i(a: __m256i) -> i32 {
        let v = _mm_max_epi32(_mm256_castsi256_si128(a), _mm256_extracti128_si256::<1>(a));
        let v = _mm_max_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = _mm_max_epi32(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    }
    /// One 16-byte load per lane and a 4x4 transpose per half, cheaper than four gathers on
    /// CPUs whose gathers are microcoded.
    #[inline(always)]
    unsafe fn lookup4(table: *const [f32; 4], e: __m256i) -> [__m256; 4] {
        // Byte offsets (16 per entry; a table holds far fewer than 2^27 entries), read back as
        // scalars: cheaper than extracting each lane. The reads are volatile so that the
        // compiler does not turn them back into lane extracts.
        let mut offset = [0u32; 8];
        _mm256_storeu_si256(
            offset.as_mut_ptr() as *mut __m256i,
            _mm256_slli_epi32::<4>(e),
        );
        let p = table as *const u8;
        let (r0, r1, r2, r3) = (
            pair(p, &offset, 0, 4),
            pair(p, &offset, 1, 5),
            pair(p, &offset, 2, 6),
            pair(p, &offset, 3, 7),
        );
        let t0 = _mm256_castps_pd(_mm256_unpacklo_ps(r0, r1));
        let t1 = _mm256_castps_pd(_mm256_unpackhi_ps(r0, r1));
        let t2 = _mm256_castps_pd(_mm256_unpacklo_ps(r2, r3));
        let t3 = _mm256_castps_pd(_mm256_unpackhi_ps(r2, r3));
        [
            _mm256_castpd_ps(_mm256_unpacklo_pd(t0, t2)),
            _mm256_castpd_ps(_mm256_unpackhi_pd(t0, t2)),
            _mm256_castpd_ps(_mm256_unpacklo_pd(t1, t3)),
            _mm256_castpd_ps(_mm256_unpackhi_pd(t1, t3)),
        ]
    }
    #[inline(always)]
    unsafe fn window(p: *const f32) -> (__m256, __m256) {
        (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)))
    }
    #[inline(always)]
    unsafe fn permute((low, high): (__m256, __m256), i: __m256i) -> __m256 {
        let upper = _mm256_cmpgt_epi32(i, _mm256_set1_epi32(7));
        _mm256_blendv_ps(
            _mm256_permutevar8x32_ps(low, i),
            _mm256_permutevar8x32_ps(high, i),
            _mm256_castsi256_ps(upper),
        )
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, i: __m256i) -> __m256 {
        _mm256_i32gather_ps::<4>(p, i)
    }
    /// Seeing a load, a blend and a store of one place, the compiler would make them a
    /// masked store, several times slower on AMD's cores (a frame took 8 % longer): the empty
    /// `asm` hides where the loaded lanes came from.
    #[inline(always)]
    unsafe fn blend_store(p: *mut f32, v: __m256, m: __m256) {
        let old = opaque(_mm256_loadu_ps(p));
        _mm256_storeu_ps(p, _mm256_blendv_ps(old, v, m));
    }
    #[inline(always)]
    unsafe fn blend_store_i(p: *mut i32, v: __m256i, m: __m256) {
        Self::blend_store(p as *mut f32, _mm256_castsi256_ps(v), m)
    }
}

/// `v`, with where it came from hidden from the compiler (an empty `asm`), so that a load, a
/// blend and a store stay three instructions instead of becoming a masked store.
#[target_feature(enable = "avx")]
#[inline]
unsafe fn opaque(mut v: __m256) -> __m256 {
    std::arch::asm!(
        "/* {0} */",
        inout(ymm_reg) v,
        options(pure, nomem, nostack, preserves_flags)
    );
    v
}

/// The 16-byte entries at byte offsets `offset[a]` and `offset[b]` of `p`, in one vector.
/// The reads of the offsets are volatile so that the compiler does not turn them back into
/// lane extracts.
#[inline(always)]
unsafe fn pair(p: *const u8, offset: &[u32; 8], a: usize, b: usize) -> __m256 {
    let (a, b) = (
        std::ptr::read_volatile(&offset[a]),
        std::ptr::read_volatile(&offset[b]),
    );
    _mm256_insertf128_ps::<1>(
        _mm256_castps128_ps256(_mm_loadu_ps(p.add(a as usize) as *const f32)),
        _mm_loadu_ps(p.add(b as usize) as *const f32),
    )
}
