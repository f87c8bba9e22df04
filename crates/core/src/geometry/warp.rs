//! The warp (§3): the base-plane image to the final image, by a 2D projective map (affine for
//! parallel projection), sampled bilinearly.
//!
//! For an output pixel, take its ray (`docs/conventions.md`), carry it into normalized
//! coordinates and intersect it with the base plane `k = 0`. Numerator and denominator of the
//! hit are linear in the pixel position, so the map is a 3x3 homography `base_from_image`,
//! computed once per view ([`Warp::new`]); [`Warp::base_from_image_by_ray`] intersects per
//! pixel instead, and the two agree to rounding.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use crate::geometry::camera::{Camera, Projection};
use crate::geometry::shear::Factorization;
use crate::output::Image;

/// The base-plane image: premultiplied RGBA, `S x S` pixels per voxel of slice 0 (`S` the base
/// scale, 1 in the paper).
#[derive(Clone, Debug, PartialEq)]
pub struct BaseImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 4]>,
}

impl BaseImage {
    /// A transparent base plane.
    pub fn new(width: usize, height: usize) -> BaseImage {
        BaseImage {
            width,
            height,
            pixels: vec![[0.0; 4]; width * height],
        }
    }

    /// Bilinear sample at base-pixel coordinates `(a, b)` (pixel centres at integers);
    /// transparent outside.
    #[inline]
    pub fn sample(&self, a: f64, b: f64) -> [f32; 4] {
        // Far outside (or not a number: a ray parallel to the plane) is transparent; this also
        // keeps the tap arithmetic below within i64.
        let inside = |x: f64, n: usize| x > -2.0 && x < n as f64 + 1.0;
        if !(inside(a, self.width) && inside(b, self.height)) {
            return [0.0; 4];
        }
        let (a0, b0) = (floor(a), floor(b));
        let (fa, fb) = ((a - a0 as f64) as f32, (b - b0 as f64) as f32);
        let (w, h) = (self.width as i64, self.height as i64);
        let (p00, p10, p01, p11) = if a0 >= 0 && b0 >= 0 && a0 + 1 < w && b0 + 1 < h {
            // Interior: all four texels exist.
            let i = b0 as usize * self.width + a0 as usize;
            (
                self.pixels[i],
                self.pixels[i + 1],
                self.pixels[i + self.width],
                self.pixels[i + self.width + 1],
            )
        } else {
            let get = |x: i64, y: i64| -> [f32; 4] {
                if x < 0 || y < 0 || x >= w || y >= h {
                    [0.0; 4]
                } else {
                    self.pixels[y as usize * self.width + x as usize]
                }
            };
            (
                get(a0, b0),
                get(a0 + 1, b0),
                get(a0, b0 + 1),
                get(a0 + 1, b0 + 1),
            )
        };
        let mut out = [0.0f32; 4];
        for c in 0..4 {
            let top = p00[c] + (p10[c] - p00[c]) * fa;
            let bottom = p01[c] + (p11[c] - p01[c]) * fa;
            out[c] = top + (bottom - top) * fb;
        }
        out
    }
}

/// `floor(x)` as an integer, for `|x|` well within `i64` (no libm call: the baseline x86-64
/// target has no rounding instruction, and `f64::floor` would call `floor`).
#[inline]
fn floor(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t - 1
    } else {
        t
    }
}

/// The warp of one view: the homography from continuous image position `(x, y, 1)` to
/// base-plane pixel coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Warp {
    /// `base_from_image`: rows give `a * w`, `b * w`, `w`.
    pub base_from_image: DMat3,
    perspective: bool,
    width: usize,
    height: usize,
}

/// Normalized coordinates (as directions) from world: divide by spacing, permute, flip.
fn normalized_dir(f: &Factorization, world: DVec3) -> DVec3 {
    let sp = DVec3::from_array(f.permutation.inverse_permute(f.spacing));
    f.permutation.normalized_from_object_dir(world / sp)
}

fn normalized_point(f: &Factorization, world: DVec3) -> DVec3 {
    let sp = DVec3::from_array(f.permutation.inverse_permute(f.spacing));
    f.permutation.normalized_from_object(world / sp)
}

impl Warp {
    /// The homography of `camera`'s view factored as `f`.
    pub fn new(f: &Factorization, camera: &Camera) -> Warp {
        let (w, h) = (camera.width() as f64, camera.height() as f64);
        let aspect = w / h;
        let (r, u, fw) = (camera.right(), camera.true_up(), camera.forward());
        // Base pixel = S u - origin (S rays per voxel; S = 1 leaves the map as it was).
        let s = f.base_scale as f64;
        let shift = DMat3::from_cols(
            DVec3::new(s, 0.0, 0.0),
            DVec3::new(0.0, s, 0.0),
            DVec3::new(-(f.base_origin[0] as f64), -(f.base_origin[1] as f64), 1.0),
        );
        let perspective = matches!(camera.projection(), Projection::Perspective { .. });
        let uv_from_image = match camera.projection() {
            Projection::Perspective { fov_deg } => {
                // Ray direction = B (x, y, 1): screen position, then into normalized space.
                let t = (fov_deg.to_radians() * 0.5).tan();
                let ta = t * aspect;
                let b = DMat3::from_cols(
                    normalized_dir(f, r * (2.0 * ta / w)),
                    normalized_dir(f, u * (-2.0 * t / h)),
                    normalized_dir(f, fw - r * ta + u * t),
                );
                let o = normalized_point(f, camera.eye());
                let (bi, bj, bk) = (b.row(0), b.row(1), b.row(2));
                // u = (o_i d_k - o_k d_i) / d_k, and likewise v.
                DMat3::from_cols(o.x * bk - o.z * bi, o.y * bk - o.z * bj, bk).transpose()
            }
            Projection::Parallel { scale } => {
                // Ray origin = C (x, y, 1); direction constant.
                let c = DMat3::from_cols(
                    normalized_dir(f, r * (2.0 * scale * aspect / w)),
                    normalized_dir(f, u * (-2.0 * scale / h)),
                    normalized_point(f, camera.eye() - r * (scale * aspect) + u * scale),
                );
                let d = normalized_dir(f, fw);
                let (ci, cj, ck) = (c.row(0), c.row(1), c.row(2));
                DMat3::from_cols(ci - ck * (d.x / d.z), cj - ck * (d.y / d.z), DVec3::Z).transpose()
            }
        };
        Warp {
            base_from_image: shift * uv_from_image,
            perspective,
            width: camera.width(),
            height: camera.height(),
        }
    }

    /// Base-pixel coordinates seen at continuous image position `(x, y)`, or `None` when the
    /// ray does not reach the base plane in front of the eye.
    #[inline]
    pub fn base_from_image(&self, x: f64, y: f64) -> Option<[f64; 2]> {
        let p = self.base_from_image * DVec3::new(x, y, 1.0);
        if self.perspective && (p.z <= 0.0 || p.z.is_nan()) {
            return None;
        }
        Some([p.x / p.z, p.y / p.z])
    }

    /// The same map, by intersecting the pixel's ray with the base plane (for tests).
    #[cfg(test)]
    pub fn base_from_image_by_ray(
        f: &Factorization,
        camera: &Camera,
        x: f64,
        y: f64,
    ) -> Option<[f64; 2]> {
        let ray = camera.ray_at(x, y);
        let o = normalized_point(f, ray.origin);
        let d = normalized_dir(f, ray.dir);
        if d.z == 0.0 {
            return None;
        }
        let t = -o.z / d.z;
        if t < ray.t_min {
            return None;
        }
        let hit = o + d * t;
        let s = f.base_scale as f64;
        Some([
            hit.x * s - f.base_origin[0] as f64,
            hit.y * s - f.base_origin[1] as f64,
        ])
    }

    /// For every base-plane row, a range of columns that holds every column some image
    /// pixel's bilinear footprint reads (`None` for rows nobody sees): the renderer
    /// composites nothing else.
    ///
    /// The image rectangle maps to a convex quadrilateral `Q` of the base plane when the rays
    /// of its four corners all meet the plane in front of the eye (the map's denominator is
    /// affine, so it is then positive over the whole image). A pixel whose centre maps to
    /// `(a, b)` reads rows `floor(b)` and `floor(b) + 1` and columns `floor(a)` and
    /// `floor(a) + 1`, so row `r` needs at most the columns `floor(a)` to `floor(a) + 1` for
    /// `a` over `Q` within the strip `r - 1 <= b <= r + 1`. Otherwise every pixel is mapped
    /// ([`Warp::needed_columns_by_pixel`]).
    pub fn needed_columns(
        &self,
        base_width: usize,
        base_height: usize,
    ) -> Vec<Option<(usize, usize)>> {
        let (w, h) = (self.width as f64, self.height as f64);
        let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)].map(|(x, y)| {
            self.base_from_image(x, y).filter(|p| {
                p[0].is_finite() && p[1].is_finite() && p[0].abs() < 1e15 && p[1].abs() < 1e15
            })
        });
        let Some(q) = corners.iter().copied().collect::<Option<Vec<[f64; 2]>>>() else {
            return self.needed_columns_by_pixel(base_width, base_height);
        };
        (0..base_height)
            .map(|r| {
                let (y0, y1) = (r as f64 - 1.0, r as f64 + 1.0);
                let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                for e in 0..4 {
                    let (p, n) = (q[e], q[(e + 1) % 4]);
                    // The part of edge p-n inside the strip, by its ends.
                    let (pa, pb, na, nb) = (p[0], p[1], n[0], n[1]);
                    for y in [y0, y1] {
                        if (pb - y) * (nb - y) <= 0.0 && pb != nb {
                            let t = (y - pb) / (nb - pb);
                            let a = pa + (na - pa) * t;
                            lo = lo.min(a);
                            hi = hi.max(a);
                        }
                    }
                    if (y0..=y1).contains(&pb) {
                        lo = lo.min(pa);
                        hi = hi.max(pa);
                    }
                }
                if lo.partial_cmp(&hi).is_none_or(|o| o.is_gt())
                    || hi + 1.0 < 0.0
                    || lo >= base_width as f64
                {
                    return None;
                }
                let a0 = floor(lo).max(0) as usize;
                let a1 = ((floor(hi) + 1).max(0) as usize).min(base_width - 1);
                (a0 <= a1).then_some((a0, a1))
            })
            .collect()
    }

    /// The exact form of [`Warp::needed_columns`]: every image pixel mapped (rows in parallel,
    /// merged by min and max, so the result does not depend on the split). Used when some
    /// corner of the image sees no base plane.
    pub fn needed_columns_by_pixel(
        &self,
        base_width: usize,
        base_height: usize,
    ) -> Vec<Option<(usize, usize)>> {
        type Rows = Vec<Option<(usize, usize)>>;
        let merge = |mut a: Rows, b: Rows| -> Rows {
            for (x, y) in a.iter_mut().zip(b) {
                if let Some((l, h)) = y {
                    *x = Some(match *x {
                        None => (l, h),
                        Some((xl, xh)) => (xl.min(l), xh.max(h)),
                    });
                }
            }
            a
        };
        (0..self.height)
            .into_par_iter()
            .fold(
                || vec![None; base_height],
                |mut rows: Rows, py| {
                    for px in 0..self.width {
                        let Some([a, b]) = self.base_from_image(px as f64 + 0.5, py as f64 + 0.5)
                        else {
                            continue;
                        };
                        if !(a.is_finite() && b.is_finite())
                            || a + 1.0 < 0.0
                            || b + 1.0 < 0.0
                            || a >= base_width as f64
                            || b >= base_height as f64
                        {
                            continue;
                        }
                        let (a0, b0) = (floor(a), floor(b));
                        let lo_a = a0.max(0) as usize;
                        let hi_a = ((a0 + 1) as usize).min(base_width - 1);
                        for bb in [b0, b0 + 1] {
                            if bb < 0 || bb >= base_height as i64 {
                                continue;
                            }
                            let row = &mut rows[bb as usize];
                            *row = Some(match *row {
                                None => (lo_a, hi_a),
                                Some((l, h)) => (l.min(lo_a), h.max(hi_a)),
                            });
                        }
                    }
                    rows
                },
            )
            .reduce(|| vec![None; base_height], merge)
    }

    /// The final image: every pixel samples the base plane where its ray crosses it. Per image
    /// row the homography is affine in `x` (its `y` part is taken once per row), and each pixel
    /// takes one reciprocal of its denominator (none for parallel projection, where it is 1).
    /// With `simd`, rows run four pixels at a time on AVX2 where the CPU has it: the same
    /// operations in the same order, so the same bits.
    #[inline(never)]
    pub fn warp(&self, base: &BaseImage) -> Image {
        self.warp_with(base, true)
    }

    /// [`Warp::warp`], choosing the vector rows (`simd`) or the scalar ones.
    pub fn warp_with(&self, base: &BaseImage, simd: bool) -> Image {
        let w = self.width;
        let m = self.base_from_image;
        let (c0, c1, c2) = (m.x_axis, m.y_axis, m.z_axis);
        let small = base.pixels.len() < 1 << 28;
        // The AVX2 rows on every CPU that has AVX2, AVX-512 ones included: a pixel's four
        // texels are two 32-byte loads, and 16-lane gathers and scatters of single channels
        // (tried before) are slower than that, most of all on AMD's cores.
        let vector_avx2 = simd && crate::cpu::has_avx2() && small;
        #[cfg(not(target_arch = "x86_64"))]
        let _ = vector_avx2;
        let mut image = Image::new(w, self.height);
        image
            .pixels_mut()
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(py, row)| {
                let row_part = c1 * (py as f64 + 0.5) + c2;
                #[allow(unused_mut)]
                let mut done = 0;
                #[cfg(target_arch = "x86_64")]
                if vector_avx2 {
                    // SAFETY: `has_avx2()` found AVX2; texels are read only where the pixel's four
                    // lie in the base plane (checked per pixel), and the row within its length.
                    done = unsafe { simd_warp_avx2::row(self, base, c0, row_part, row) };
                }
                for (px, out) in row.iter_mut().enumerate().skip(done) {
                    let p = c0 * (px as f64 + 0.5) + row_part;
                    *out = if !self.perspective {
                        base.sample(p.x, p.y)
                    } else if p.z <= 0.0 || p.z.is_nan() {
                        [0.0; 4]
                    } else {
                        let inv = 1.0 / p.z;
                        base.sample(p.x * inv, p.y * inv)
                    };
                }
            });
        image
    }
}

#[cfg(target_arch = "x86_64")]
mod simd_warp_avx2 {
    //! The warp's rows four pixels at a time on AVX2: the positions of four pixels in one
    //! vector of `f64`; pixels whose four texels lie outside the base plane are transparent
    //! (what `BaseImage::sample` gives them: every tap reads `+0`), pixels whose four texels
    //! lie in it are blended two at a time, their four channels in one half of a vector of
    //! `f32`; the few that straddle an edge, or whose ray misses the plane, go through
    //! `BaseImage::sample` itself. The same operations in the same order as `Warp::warp_with`,
    //! so the same bits.

    use std::arch::x86_64::*;

    use glam::DVec3;

    use super::{BaseImage, Warp};

    /// Pixels `0 .. 4 n` of image row `row` (whose homography part is `row_part`); returns
    /// `4 n`, the pixels done.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn row(
        warp: &Warp,
        base: &BaseImage,
        c0: DVec3,
        row_part: DVec3,
        row: &mut [[f32; 4]],
    ) -> usize {
        let chunks = row.len() / 4;
        let (w, h) = (base.width as f64, base.height as f64);
        let texels = base.pixels.as_ptr() as *const f32;
        let lane = _mm256_setr_pd(0.5, 1.5, 2.5, 3.5);
        let out = row.as_mut_ptr() as *mut f32;
        for chunk in 0..chunks {
            // p = c0 (x + 1/2) + row_part, then (a, b) = (p.x, p.y) / p.z in perspective.
            let x = _mm256_add_pd(_mm256_set1_pd((chunk * 4) as f64), lane);
            let at = |c: f64, r: f64| {
                _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(c), x), _mm256_set1_pd(r))
            };
            let (px, py) = (at(c0.x, row_part.x), at(c0.y, row_part.y));
            let (a, b, valid) = if warp.perspective {
                let pz = at(c0.z, row_part.z);
                let valid = _mm256_cmp_pd::<_CMP_GT_OQ>(pz, _mm256_setzero_pd());
                let inv = _mm256_div_pd(_mm256_set1_pd(1.0), pz);
                (_mm256_mul_pd(px, inv), _mm256_mul_pd(py, inv), valid)
            } else {
                (px, py, _mm256_castsi256_pd(_mm256_set1_epi64x(-1)))
            };
            let (a0, b0) = (_mm256_floor_pd(a), _mm256_floor_pd(b));
            let ge = |v, t| _mm256_cmp_pd::<_CMP_GE_OQ>(v, _mm256_set1_pd(t));
            let le = |v, t| _mm256_cmp_pd::<_CMP_LE_OQ>(v, _mm256_set1_pd(t));
            // Outside: floor(a) <= -2 or >= w (likewise b), so every tap lies off the plane
            // and the sample is +0; NaN is not outside (it goes to the scalar sample).
            let outside = _mm256_or_pd(
                _mm256_or_pd(le(a0, -2.0), ge(a0, w)),
                _mm256_or_pd(le(b0, -2.0), ge(b0, h)),
            );
            let outside = _mm256_movemask_pd(_mm256_and_pd(valid, outside));
            // Interior: floor(a) in [0, w - 2] and floor(b) in [0, h - 2] (NaN fails).
            let interior = _mm256_and_pd(
                _mm256_and_pd(valid, _mm256_and_pd(ge(a0, 0.0), le(a0, w - 2.0))),
                _mm256_and_pd(ge(b0, 0.0), le(b0, h - 2.0)),
            );
            let interior = _mm256_movemask_pd(interior);
            let dst = out.add(16 * chunk);
            if outside == 0b1111 {
                _mm256_storeu_ps(dst, _mm256_setzero_ps());
                _mm256_storeu_ps(dst.add(8), _mm256_setzero_ps());
                continue;
            }
            // The fractions as `f32` and the index of each pixel's first texel (zero where
            // not interior, not read there).
            let keep = _mm256_castsi256_pd(_mm256_cmpgt_epi64(
                _mm256_and_si256(
                    _mm256_set1_epi64x(interior as i64),
                    _mm256_setr_epi64x(1, 2, 4, 8),
                ),
                _mm256_setzero_si256(),
            ));
            let keep = |v| _mm256_and_pd(v, keep);
            let fa = _mm256_cvtpd_ps(keep(_mm256_sub_pd(a, a0)));
            let fb = _mm256_cvtpd_ps(keep(_mm256_sub_pd(b, b0)));
            let ia = _mm256_cvttpd_epi32(keep(a0));
            let ib = _mm256_cvttpd_epi32(keep(b0));
            let first = _mm_add_epi32(_mm_mullo_epi32(ib, _mm_set1_epi32(base.width as i32)), ia);
            let mut first_at = [0i32; 4];
            _mm_storeu_si128(first_at.as_mut_ptr() as *mut __m128i, first);
            // Each pixel's fractions broadcast over its channels, two pixels a vector.
            let spread = |f: __m128, q: i32| {
                let lo = _mm_permutevar_ps(f, _mm_set1_epi32(q));
                let hi = _mm_permutevar_ps(f, _mm_set1_epi32(q + 1));
                _mm256_insertf128_ps::<1>(_mm256_castps128_ps256(lo), hi)
            };
            for pair in 0..2 {
                let both = (interior >> (2 * pair)) & 0b11;
                let q = 2 * pair;
                if both == 0b11 {
                    // top = p00 + (p10 - p00) fa; bottom = p01 + (p11 - p01) fa;
                    // out = top + (bottom - top) fb, two pixels' four channels at once.
                    let (t0, t1) = (
                        texels.add(4 * first_at[q] as usize),
                        texels.add(4 * first_at[q + 1] as usize),
                    );
                    let row0 = |t: *const f32| _mm256_loadu_ps(t);
                    let (r0, r1) = (row0(t0), row0(t1));
                    let (s0, s1) = (row0(t0.add(4 * base.width)), row0(t1.add(4 * base.width)));
                    // p00 of both pixels, p10 of both, and likewise a row down.
                    let p00 = _mm256_permute2f128_ps::<0x20>(r0, r1);
                    let p10 = _mm256_permute2f128_ps::<0x31>(r0, r1);
                    let p01 = _mm256_permute2f128_ps::<0x20>(s0, s1);
                    let p11 = _mm256_permute2f128_ps::<0x31>(s0, s1);
                    let (fa, fb) = (spread(fa, q as i32), spread(fb, q as i32));
                    let top = _mm256_add_ps(p00, _mm256_mul_ps(_mm256_sub_ps(p10, p00), fa));
                    let bottom = _mm256_add_ps(p01, _mm256_mul_ps(_mm256_sub_ps(p11, p01), fa));
                    let v = _mm256_add_ps(top, _mm256_mul_ps(_mm256_sub_ps(bottom, top), fb));
                    _mm256_storeu_ps(dst.add(4 * q), v);
                    continue;
                }
                for q in [q, q + 1] {
                    let px = &mut row[chunk * 4 + q];
                    if outside >> q & 1 == 1 {
                        *px = [0.0; 4];
                    } else if interior >> q & 1 == 1 {
                        let t = texels.add(4 * first_at[q] as usize);
                        let (p00, p10) = (_mm_loadu_ps(t), _mm_loadu_ps(t.add(4)));
                        let t1 = t.add(4 * base.width);
                        let (p01, p11) = (_mm_loadu_ps(t1), _mm_loadu_ps(t1.add(4)));
                        let fa = _mm_permutevar_ps(fa, _mm_set1_epi32(q as i32));
                        let fb = _mm_permutevar_ps(fb, _mm_set1_epi32(q as i32));
                        let top = _mm_add_ps(p00, _mm_mul_ps(_mm_sub_ps(p10, p00), fa));
                        let bottom = _mm_add_ps(p01, _mm_mul_ps(_mm_sub_ps(p11, p01), fa));
                        let v = _mm_add_ps(top, _mm_mul_ps(_mm_sub_ps(bottom, top), fb));
                        _mm_storeu_ps(px.as_mut_ptr(), v);
                    } else {
                        // An edge, or a ray that misses the plane in front: the scalar sample
                        // (which gives 0 where the ray does not cross it).
                        *px = scalar(warp, base, a, b, valid, q);
                    }
                }
            }
        }
        chunks * 4
    }

    /// `BaseImage::sample` of lane `q` (transparent where `valid` is clear).
    #[target_feature(enable = "avx2")]
    unsafe fn scalar(
        _warp: &Warp,
        base: &BaseImage,
        a: __m256d,
        b: __m256d,
        valid: __m256d,
        q: usize,
    ) -> [f32; 4] {
        let (mut pa, mut pb, mut ok) = ([0f64; 4], [0f64; 4], [0f64; 4]);
        _mm256_storeu_pd(pa.as_mut_ptr(), a);
        _mm256_storeu_pd(pb.as_mut_ptr(), b);
        _mm256_storeu_pd(ok.as_mut_ptr(), valid);
        if ok[q].to_bits() == 0 {
            [0.0; 4]
        } else {
            base.sample(pa[q], pb[q])
        }
    }
}
