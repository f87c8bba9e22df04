//! The vector primitives that the generic kernels (`kernels.rs`) are written in, and the
//! portable implementation of them on arrays.
//!
//! Each primitive is one correctly rounded IEEE operation per lane (or an integer, bit or
//! memory operation), so that a kernel written once gives the same bits on every
//! implementation: [`Portable`] (arrays of any width, plain Rust: any machine, and the tests'
//! stand-in for widths the CPU lacks), `x86_avx2` (8 lanes) and `x86_avx512` (16 lanes).
//! Nothing here fuses a multiply and an add, and comparisons follow the x86 rules (`min` and
//! `max` return their second operand when either is NaN; masks are "all ones" lanes), which
//! [`Portable`] copies.

/// One instruction set's lanes: `LANES` floats per vector.
///
/// # Safety
///
/// The methods are `unsafe` because the x86 implementations run instructions the CPU must
/// have; callers hold a value of the lane type only where it does (`super::avx2`,
/// `super::avx512`). Pointers must be valid for the `LANES` values read or written (and for
/// [`Simd::window`], `2 LANES`; for gathers and lookups, every indexed element).
pub(crate) trait Simd: Copy + Send + Sync + 'static {
    /// Floats per vector: a chunk of `CHUNK` columns is `CHUNK / LANES` vectors.
    const LANES: usize;
    /// What `--stats` calls these lanes.
    const NAME: &'static str;
    /// `LANES` floats.
    type F: Copy;
    /// `LANES` 32-bit integers.
    type I: Copy;
    /// A lane mask.
    type M: Copy;
    /// `2 LANES` consecutive floats, for taps by permutation ([`Simd::permute`]).
    type W: Copy;

    unsafe fn splat(x: f32) -> Self::F;
    unsafe fn load(p: *const f32) -> Self::F;
    unsafe fn store(p: *mut f32, v: Self::F);
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn sub(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn mul(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn div(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn sqrt(a: Self::F) -> Self::F;
    /// `a < b ? a : b` (the second operand where either is NaN).
    unsafe fn min(a: Self::F, b: Self::F) -> Self::F;
    /// `a > b ? a : b` (the second operand where either is NaN).
    unsafe fn max(a: Self::F, b: Self::F) -> Self::F;
    /// Rounding towards minus infinity (exact).
    unsafe fn floor(a: Self::F) -> Self::F;
    /// `|a|`: the sign bit cleared.
    unsafe fn abs(a: Self::F) -> Self::F;

    /// `a < b`, ordered (false where either is NaN).
    unsafe fn lt(a: Self::F, b: Self::F) -> Self::M;
    /// `a > b`, ordered.
    unsafe fn gt(a: Self::F, b: Self::F) -> Self::M;
    /// `!(a >= b)`: true where `a < b` or either is NaN.
    unsafe fn nge(a: Self::F, b: Self::F) -> Self::M;
    /// `a != b`, unordered (true where either is NaN).
    unsafe fn ne(a: Self::F, b: Self::F) -> Self::M;
    /// `m ? a : b` lane by lane.
    unsafe fn select(m: Self::M, a: Self::F, b: Self::F) -> Self::F;
    /// `a` in the lanes of `m`, `+0` in the others.
    unsafe fn keep(m: Self::M, a: Self::F) -> Self::F;
    unsafe fn and(a: Self::M, b: Self::M) -> Self::M;
    /// Bit `q` for lane `q`.
    unsafe fn bits(m: Self::M) -> u32;
    /// The lanes of `bits` (bit `q` for lane `q`).
    unsafe fn mask(bits: u32) -> Self::M;

    unsafe fn splat_i(x: i32) -> Self::I;
    unsafe fn load_i(p: *const i32) -> Self::I;
    unsafe fn add_i(a: Self::I, b: Self::I) -> Self::I;
    unsafe fn sub_i(a: Self::I, b: Self::I) -> Self::I;
    unsafe fn eq_i(a: Self::I, b: Self::I) -> Self::M;
    /// Truncation towards zero (the caller keeps lanes within `i32`, or ignores them).
    unsafe fn trunc_i(a: Self::F) -> Self::I;
    /// `2^n` from its exponent bits, `(n + 127) << 23` (for `-126 <= n <= 127`).
    unsafe fn exp2_i(n: Self::I) -> Self::F;
    /// `shade::unit_scale` lane by lane: the power of two `2^max(127 - e, -126)` for the
    /// biased exponent `e` of `x >= 0`.
    unsafe fn unit_scale(x: Self::F) -> Self::F;
    /// The least lane.
    unsafe fn min_lane_i(a: Self::I) -> i32;
    /// The greatest lane.
    unsafe fn max_lane_i(a: Self::I) -> i32;

    /// The four floats of entry `e[q]` of `table` for every lane `q`, as four vectors
    /// (entry component 0 of every lane, then 1, 2, 3).
    unsafe fn lookup4(table: *const [f32; 4], e: Self::I) -> [Self::F; 4];
    /// The `2 LANES` floats from `p`.
    unsafe fn window(p: *const f32) -> Self::W;
    /// Lane `q` is float `i[q]` of `w` (`0 <= i[q] < 2 LANES`).
    unsafe fn permute(w: Self::W, i: Self::I) -> Self::F;
    /// Lane `q` is `*p.offset(i[q])`.
    unsafe fn gather(p: *const f32, i: Self::I) -> Self::F;
    /// Writes the lanes of `m` of `v` to `p`, keeping the others: a load, a blend in
    /// registers and a full store (never a masked store, which some CPUs run many times
    /// slower).
    unsafe fn blend_store(p: *mut f32, v: Self::F, m: Self::M);
    /// [`Simd::blend_store`] of integers.
    unsafe fn blend_store_i(p: *mut i32, v: Self::I, m: Self::M);
}

/// [`Simd`] on arrays of `N` lanes in plain Rust: the kernels' operations lane by lane, for
/// machines without vector kernels and for testing the kernels at any width.
#[derive(Clone, Copy, Debug, Default)]
pub struct Portable<const N: usize>;

super::kernels::isa_entry_points!(Portable<16>);

/// `x < y ? x : y`, as x86's `min`.
#[inline(always)]
fn x86_min(x: f32, y: f32) -> f32 {
    if x < y {
        x
    } else {
        y
    }
}

/// `x > y ? x : y`, as x86's `max`.
#[inline(always)]
fn x86_max(x: f32, y: f32) -> f32 {
    if x > y {
        x
    } else {
        y
    }
}

/// Floor without libm: truncation, less one where that lies above; values of 2^23 and more
/// (and NaN and the infinities) are integers already.
#[inline(always)]
fn floor_f32(x: f32) -> f32 {
    // (Zeros keep their sign, as the x86 rounding does.)
    if x.is_nan() || x == 0.0 || x.abs() >= 8_388_608.0 {
        return x;
    }
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// x86's truncating conversion: `i32::MIN` for NaN and values beyond `i32`.
#[inline(always)]
fn trunc_i32(x: f32) -> i32 {
    if !(-2_147_483_648.0..2_147_483_648.0).contains(&x) {
        i32::MIN
    } else {
        x as i32
    }
}

impl<const N: usize> Simd for Portable<N> {
    const LANES: usize = N;
    const NAME: &'static str = "portable";
    type F = [f32; N];
    type I = [i32; N];
    type M = [bool; N];
    type W = ([f32; N], [f32; N]);

    #[inline(always)]
    unsafe fn splat(x: f32) -> [f32; N] {
        [x; N]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> [f32; N] {
        std::ptr::read_unaligned(p as *const [f32; N])
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: [f32; N]) {
        std::ptr::write_unaligned(p as *mut [f32; N], v)
    }
    #[inline(always)]
    unsafe fn add(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| a[q] + b[q])
    }
    #[inline(always)]
    unsafe fn sub(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| a[q] - b[q])
    }
    #[inline(always)]
    unsafe fn mul(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| a[q] * b[q])
    }
    #[inline(always)]
    unsafe fn div(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| a[q] / b[q])
    }
    #[inline(always)]
    unsafe fn sqrt(a: [f32; N]) -> [f32; N] {
        a.map(f32::sqrt)
    }
    #[inline(always)]
    unsafe fn min(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| x86_min(a[q], b[q]))
    }
    #[inline(always)]
    unsafe fn max(a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| x86_max(a[q], b[q]))
    }
    #[inline(always)]
    unsafe fn floor(a: [f32; N]) -> [f32; N] {
        a.map(floor_f32)
    }
    #[inline(always)]
    unsafe fn abs(a: [f32; N]) -> [f32; N] {
        a.map(|x| f32::from_bits(x.to_bits() & 0x7fff_ffff))
    }
    #[inline(always)]
    unsafe fn lt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|q| a[q] < b[q])
    }
    #[inline(always)]
    unsafe fn gt(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|q| a[q] > b[q])
    }
    #[inline(always)]
    unsafe fn nge(a: [f32; N], b: [f32; N]) -> [bool; N] {
        // (Not `a < b`: NaN must give true.)
        std::array::from_fn(|q| a[q].partial_cmp(&b[q]).is_none_or(|o| o.is_lt()))
    }
    #[inline(always)]
    unsafe fn ne(a: [f32; N], b: [f32; N]) -> [bool; N] {
        std::array::from_fn(|q| a[q] != b[q])
    }
    #[inline(always)]
    unsafe fn select(m: [bool; N], a: [f32; N], b: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| if m[q] { a[q] } else { b[q] })
    }
    #[inline(always)]
    unsafe fn keep(m: [bool; N], a: [f32; N]) -> [f32; N] {
        std::array::from_fn(|q| if m[q] { a[q] } else { 0.0 })
    }
    #[inline(always)]
    unsafe fn and(a: [bool; N], b: [bool; N]) -> [bool; N] {
        std::array::from_fn(|q| a[q] & b[q])
    }
    #[inline(always)]
    unsafe fn bits(m: [bool; N]) -> u32 {
        m.iter()
            .enumerate()
            .fold(0, |acc, (q, &b)| acc | (b as u32) << q)
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> [bool; N] {
        std::array::from_fn(|q| bits >> q & 1 == 1)
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> [i32; N] {
        [x; N]
    }
    #[inline(always)]
    unsafe fn load_i(p: *const i32) -> [i32; N] {
        std::ptr::read_unaligned(p as *const [i32; N])
    }
    #[inline(always)]
    unsafe fn add_i(a: [i32; N], b: [i32; N]) -> [i32; N] {
        std::array::from_fn(|q| a[q].wrapping_add(b[q]))
    }
    #[inline(always)]
    unsafe fn sub_i(a: [i32; N], b: [i32; N]) -> [i32; N] {
        std::array::from_fn(|q| a[q].wrapping_sub(b[q]))
    }
    #[inline(always)]
    unsafe fn eq_i(a: [i32; N], b: [i32; N]) -> [bool; N] {
        std::array::from_fn(|q| a[q] == b[q])
    }
    #[inline(always)]
    unsafe fn trunc_i(a: [f32; N]) -> [i32; N] {
        a.map(trunc_i32)
    }
    #[inline(always)]
    unsafe fn exp2_i(n: [i32; N]) -> [f32; N] {
        n.map(|n| f32::from_bits((n.wrapping_add(127) as u32) << 23))
    }
    #[inline(always)]
    unsafe fn unit_scale(x: [f32; N]) -> [f32; N] {
        x.map(crate::datapath::shade::unit_scale)
    }
    #[inline(always)]
    unsafe fn min_lane_i(a: [i32; N]) -> i32 {
        a.into_iter().min().unwrap_or(0)
    }
    #[inline(always)]
    unsafe fn max_lane_i(a: [i32; N]) -> i32 {
        a.into_iter().max().unwrap_or(0)
    }
    #[inline(always)]
    unsafe fn lookup4(table: *const [f32; 4], e: [i32; N]) -> [[f32; N]; 4] {
        let entries: [[f32; 4]; N] = e.map(|e| *table.offset(e as isize));
        std::array::from_fn(|c| std::array::from_fn(|q| entries[q][c]))
    }
    #[inline(always)]
    unsafe fn window(p: *const f32) -> ([f32; N], [f32; N]) {
        (Self::load(p), Self::load(p.add(N)))
    }
    #[inline(always)]
    unsafe fn permute(w: ([f32; N], [f32; N]), i: [i32; N]) -> [f32; N] {
        i.map(|i| {
            let i = i as usize;
            if i < N {
                w.0[i]
            } else {
                w.1[i - N]
            }
        })
    }
    #[inline(always)]
    unsafe fn gather(p: *const f32, i: [i32; N]) -> [f32; N] {
        i.map(|i| *p.offset(i as isize))
    }
    #[inline(always)]
    unsafe fn blend_store(p: *mut f32, v: [f32; N], m: [bool; N]) {
        let old = Self::load(p);
        Self::store(p, Self::select(m, v, old));
    }
    #[inline(always)]
    unsafe fn blend_store_i(p: *mut i32, v: [i32; N], m: [bool; N]) {
        let old = Self::load_i(p);
        let new: [i32; N] = std::array::from_fn(|q| if m[q] { v[q] } else { old[q] });
        std::ptr::write_unaligned(p as *mut [i32; N], new);
    }
}
