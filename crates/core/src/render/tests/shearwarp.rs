//! The shear-warp factorization and the warp: principal axes, the homography, the scale-up of
//! the levels, the columns the warp needs and its vector rows (the white-box part of
//! `tests/shearwarp.rs`).

use super::common::*;
use crate::geometry::shear::Factorization;
use crate::geometry::warp::Warp;
use crate::render::{Engine, RenderSettings};
use crate::Kernel;
use glam::DVec3;

fn sw(kernel: Kernel, mip: bool) -> RenderSettings {
    let mut s = RenderSettings {
        engine: Engine::ShearWarp,
        ..Default::default()
    };
    s.shearwarp.kernel = kernel;
    s.shearwarp.mip = mip;
    s
}

/// The six principal directions, each a little off-axis so the shear is non-trivial.
const DIRECTIONS: [[f64; 3]; 6] = [
    [1.0, 0.3, -0.2],
    [-1.0, -0.2, 0.35],
    [0.25, 1.0, 0.3],
    [-0.3, -1.0, -0.2],
    [0.3, -0.25, 1.0],
    [-0.2, 0.3, -1.0],
];

#[test]
fn agrees_with_the_ray_caster_on_every_principal_axis() {
    let volume = smooth_blobs([40, 36, 32], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    for parallel in [true, false] {
        for (n, d) in DIRECTIONS.iter().enumerate() {
            let camera = view(p.base(), DVec3::from_array(*d), parallel, 96);
            let f = Factorization::new(p.base().dims(), p.base().spacing(), &camera).unwrap();
            let expect_axis = (0..3)
                .max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()))
                .unwrap();
            assert_eq!(f.permutation.axes[2], expect_axis, "direction {n}");
            let reference = reference(&p, &camera, &tf);
            let image = render_with(&p, &camera, &tf, &sw(Kernel::Lagrange2, false));
            let db = psnr(&image, &reference);
            assert!(
                db > 45.0,
                "parallel={parallel} direction {n}: PSNR {db:.1} dB"
            );
        }
    }
}

#[test]
fn homography_equals_per_pixel_intersection() {
    let volume = smooth_blobs([20, 24, 16], [0.9, 1.1, 1.6]);
    for parallel in [true, false] {
        for d in DIRECTIONS {
            let camera = view(&volume, DVec3::from_array(d), parallel, 31);
            // (At every base scale, the map goes through S.)
            for scale in 1..=3 {
                let f =
                    Factorization::with_base_scale(volume.dims(), volume.spacing(), &camera, scale)
                        .unwrap();
                let warp = Warp::new(&f, &camera);
                for (x, y) in [(0.5, 0.5), (15.5, 15.5), (30.5, 3.5), (7.25, 29.75)] {
                    let a = warp.base_from_image(x, y).unwrap();
                    let b = Warp::base_from_image_by_ray(&f, &camera, x, y).unwrap();
                    let tol = 1e-7 * scale as f64;
                    assert!(
                        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol,
                        "{a:?} {b:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn views_either_side_of_45_degrees_match() {
    let volume = smooth_blobs([32, 32, 32], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    for parallel in [true, false] {
        let at = |deg: f64| {
            let r = deg.to_radians();
            let camera = view(p.base(), DVec3::new(r.sin(), 0.2, r.cos()), parallel, 80);
            let f = Factorization::new(p.base().dims(), p.base().spacing(), &camera).unwrap();
            (
                render_with(&p, &camera, &tf, &sw(Kernel::Lagrange2, false)),
                f.permutation.axes[2],
            )
        };
        let (a, axis_a) = at(45.0 - 0.01);
        let (b, axis_b) = at(45.0 + 0.01);
        assert_ne!(axis_a, axis_b, "the views must straddle the axis change");
        let db = psnr(&a, &b);
        assert!(
            db > 45.0,
            "parallel={parallel}: {db:.1} dB across 45 degrees"
        );
    }
}

#[test]
fn scale_up_maps_level_voxel_centres_to_their_index() {
    // A level-L voxel i' averages level-0 voxels D i' .. D i' + D - 1: its centre is at
    // D i' + (D - 1)/2, and the scale-up of that position must be exactly i'.
    use crate::datapath::sample::LevelGeometry;
    use crate::geometry::shear::POS_ONE;
    let volume = smooth_blobs([33, 20, 17], [1.0; 3]);
    let camera = view(&volume, DVec3::new(0.2, 0.1, 1.0), false, 16);
    let f = Factorization::new(volume.dims(), volume.spacing(), &camera).unwrap();
    for level in 0..4u32 {
        let d = 1i64 << level;
        let dims = [33usize, 20, 17].map(|n| n.div_ceil(d as usize));
        let g = LevelGeometry::new(&f, level, dims);
        for i in 0..dims[0] as i64 {
            let centre = (d * i) * POS_ONE + (d - 1) * POS_ONE / 2;
            assert_eq!(
                g.scale_up(centre, 0),
                i * POS_ONE,
                "level {level} voxel {i}"
            );
        }
    }
}

/// The needed columns from the image's footprint quadrilateral hold every column
/// that some image pixel's bilinear footprint reads (the per-pixel form), and not much more.
#[test]
fn needed_columns_cover_every_pixel_footprint() {
    let volume = smooth_blobs([30, 26, 34], [1.0, 1.3, 0.8]);
    for parallel in [false, true] {
        for (n, d) in DIRECTIONS.iter().enumerate() {
            for size in [(17usize, 23usize), (64, 40)] {
                let mut camera = view(&volume, DVec3::from_array(*d), parallel, 8);
                camera = crate::geometry::camera::Camera::new(
                    camera.eye(),
                    camera.target() + DVec3::new(3.0, -2.0, 1.0),
                    camera.up(),
                    camera.projection(),
                    size.0,
                    size.1,
                )
                .unwrap();
                let scale = 1 + (n % 3) as u32; // (base scales 1 to 3)
                let f =
                    Factorization::with_base_scale(volume.dims(), volume.spacing(), &camera, scale)
                        .unwrap();
                let warp = Warp::new(&f, &camera);
                let [bw, bh] = f.base_size;
                let fast = warp.needed_columns(bw, bh);
                let exact = warp.needed_columns_by_pixel(bw, bh);
                let (mut extra, mut total) = (0usize, 0usize);
                for (row, (a, b)) in fast.iter().zip(&exact).enumerate() {
                    if let Some((lo, hi)) = b {
                        let (flo, fhi) = a.unwrap_or_else(|| panic!("dir {n} row {row}: none"));
                        assert!(flo <= *lo && fhi >= *hi, "dir {n} row {row}: {a:?} {b:?}");
                        extra += (lo - flo) + (fhi - hi);
                        total += hi - lo + 1;
                    }
                }
                // The outline's margin is half an image pixel and the strip's slope, which at
                // S > 1 is more base pixels: on the 17x23 image at S = 2, 965 extra columns of
                // 1565. The bound holds the paper's base plane; above it, coverage only.
                if scale == 1 {
                    assert!(
                        extra <= total / 10 + 4 * bh,
                        "dir {n}: {extra} extra of {total}"
                    );
                }
            }
        }
    }
}

/// The vector warp (AVX2 rows where the CPU has them) does the scalar warp's
/// operations in the same order: the same bits, for perspective and parallel views, with parts
/// of the image off the base plane and behind the eye, and image widths that are not multiples
/// of 16 (or of 4).
#[test]
fn warp_vector_rows_equal_the_scalar_rows() {
    let volume = smooth_blobs([21, 17, 19], [1.0, 1.2, 0.9]);
    let mut state = 0x1234_5678_9abc_def1u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    for (n, d) in DIRECTIONS.iter().enumerate() {
        for parallel in [false, true] {
            for size in [(37usize, 29usize), (64, 48)] {
                let framed = view(&volume, DVec3::from_array(*d), parallel, 8);
                let camera = crate::geometry::camera::Camera::new(
                    framed.eye() * 0.8,
                    framed.target() + DVec3::new(9.0, -6.0, 4.0),
                    framed.up(),
                    framed.projection(),
                    size.0,
                    size.1,
                )
                .unwrap();
                let f = Factorization::new(volume.dims(), volume.spacing(), &camera).unwrap();
                let warp = Warp::new(&f, &camera);
                let [bw, bh] = f.base_size;
                let mut base = crate::geometry::warp::BaseImage::new(bw, bh);
                for p in &mut base.pixels {
                    *p = [next(), next(), next(), next()];
                }
                let a = warp.warp_with(&base, true);
                let b = warp.warp_with(&base, false);
                assert!(
                    same_bits(&a, &b),
                    "direction {n} parallel={parallel} {size:?}"
                );
                assert!(a.pixels().iter().any(|p| p[3] > 0.0));
            }
        }
    }
}
