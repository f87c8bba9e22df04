//! The base plane matched to the image, inside: the factorization at every scale, the position
//! walk, `auto`'s rule and the oracle's bits (the white-box part of `tests/base_scale.rs`).

use super::common::*;
use crate::geometry::camera::Projection;
use crate::geometry::shear::{
    auto_base_scale, BaseScale, Factorization, AUTO_BASE_PIXELS, AUTO_BASE_SCALE_CAP,
};
use crate::render::{Engine, RenderSettings};
use crate::Kernel;
use glam::DVec3;

fn settings(engine: Engine, scale: u32) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.base_scale = BaseScale::Fixed(scale);
    s
}

#[test]
fn emulator_and_oracle_keep_the_bits_at_every_scale() {
    let p = pyramid(smooth_blobs([20, 18, 22], [1.0, 1.2, 0.9]));
    let tf = smooth_tf();
    let centre = DVec3::from_array(p.base().centre());
    let cameras = [
        camera_at(
            centre + DVec3::new(6.0, -4.0, 26.0),
            centre,
            Projection::Perspective { fov_deg: 60.0 },
            40,
        ),
        view(p.base(), DVec3::new(0.5, 1.0, -0.2), true, 40),
    ];
    for camera in &cameras {
        for scale in [1, 2, 3, 4, 5, 8] {
            for kernel in [Kernel::Lagrange2, Kernel::Lagrange3] {
                let mut sw = settings(Engine::ShearWarp, scale);
                sw.shearwarp.kernel = kernel;
                let mut em = sw;
                em.engine = Engine::Emulator;
                let (a, sa) = crate::render::render(&p, camera, &tf, &sw, &|_, _| {}).unwrap();
                let (b, sb) = crate::render::render(&p, camera, &tf, &em, &|_, _| {}).unwrap();
                assert!(
                    same_bits(&a, &b),
                    "scale {scale} {kernel:?}: emulator differs"
                );
                assert_eq!(sa.samples, sb.samples);
                assert_eq!(sb.engine_counters.base_scale(), Some(scale));
                let classifier = sw.shearwarp.classifier(&tf, p.base().value_range());
                let oracle = crate::engine::shearwarp::oracle::render(
                    &p,
                    &classifier,
                    camera,
                    &sw.shearwarp,
                )
                .unwrap()
                .0;
                assert!(
                    same_bits(&a, &oracle),
                    "scale {scale} {kernel:?}: oracle differs"
                );
            }
        }
    }
}

#[test]
fn the_base_plane_and_the_mip_levels_follow_the_scale() {
    let volume = smooth_blobs([48, 40, 40], [1.0; 3]);
    let centre = DVec3::from_array(volume.centre());
    let camera = camera_at(
        centre + DVec3::new(3.0, -2.0, -32.0),
        centre,
        Projection::Perspective { fov_deg: 75.0 },
        96,
    );
    let f1 = Factorization::new(volume.dims(), volume.spacing(), &camera).unwrap();
    for s in 2..=4u32 {
        let f =
            Factorization::with_base_scale(volume.dims(), volume.spacing(), &camera, s).unwrap();
        // About S times the pixels per axis (each rounded out by a pixel or two of margin).
        for a in 0..2 {
            let (n1, n) = (f1.base_size[a] as i64, f.base_size[a] as i64);
            assert!(
                (n - s as i64 * n1).abs() <= 3 * s as i64,
                "axis {a}: {n} vs {s} x {n1}"
            );
        }
        // A base pixel spans M_k / S voxels: level L starts where M_k reaches S 2^L.
        for k in 0..f.dims[2] as i64 {
            let m = 1.0 + k as f64 / f.k0();
            let want = (m / s as f64).log2().floor().max(0.0) as u32;
            let got = f.level_of_slice(k, 8);
            // (Exact but at a power of two, where the fixed-point M_k decides.)
            let near = ((m / s as f64).log2() - (m / s as f64).log2().round()).abs() < 1e-6;
            assert!(got == want || near, "k {k}: level {got}, want {want}");
        }
        // The same ray at slice k (and at half depths): base position S u in the scaled
        // plane is u in the plain one, to the bit, on both axes.
        for k in [0i64, 7, 39] {
            for u in [-3i64, 0, 5, 17] {
                for axis in 0..2 {
                    let x1 = f1.axis_position(u, axis, k);
                    assert_eq!(f.axis_position(u * s as i64, axis, k), x1, "k {k} u {u}");
                    for depth2 in [2 * k, 2 * k + 1] {
                        assert_eq!(
                            f.ray_axis_position(u * s as i64, axis, depth2),
                            f1.ray_axis_position(u, axis, depth2),
                            "depth2 {depth2} u {u}"
                        );
                    }
                }
                // And the inside test, which skips the division, agrees with the positions.
                let inside = |f: &Factorization, u: i64, k: i64| {
                    let [x, y] = f.sample_position(u, u, k);
                    f.position_inside(0, x) && f.position_inside(1, y)
                };
                for du in 0..s as i64 {
                    let us = u * s as i64 + du;
                    assert_eq!(f.sample_inside(us, us, k), inside(&f, us, k), "{us} {k}");
                }
            }
        }
    }
}

/// The DDA of `ray_axis_positions` (the engine's per-slice tables walk rows and columns with
/// it) gives the division's integers, at every scale, for near and far eyes (the numerator's
/// step shrinks with depth behind a near eye) and on both sides of the plane's origin.
#[test]
fn the_position_walk_equals_one_division_per_position() {
    let volume = smooth_blobs([30, 26, 28], [1.0, 1.3, 0.8]);
    let centre = DVec3::from_array(volume.centre());
    for (eye, fov) in [
        (DVec3::new(4.0, -3.0, -22.0), 80.0),
        (DVec3::new(-60.0, 25.0, 140.0), 30.0),
    ] {
        let camera = camera_at(
            centre + eye,
            centre,
            Projection::Perspective { fov_deg: fov },
            64,
        );
        for s in [1u32, 2, 3, 5] {
            let f = Factorization::with_base_scale(volume.dims(), volume.spacing(), &camera, s)
                .unwrap();
            for depth2 in [0i64, 1, 17, 2 * f.dims[2] as i64 - 1] {
                for axis in 0..2 {
                    let p0 = -7 - s as i64;
                    let walked: Vec<i64> =
                        f.ray_axis_positions(p0, axis, depth2).take(300).collect();
                    let divided: Vec<i64> = (p0..p0 + 300)
                        .map(|p| f.ray_axis_position(p, axis, depth2))
                        .collect();
                    assert_eq!(walked, divided, "scale {s} depth2 {depth2} axis {axis}");
                }
            }
        }
    }
}

#[test]
fn auto_picks_the_smallest_scale_that_matches_the_image() {
    let volume = smooth_blobs([64, 64, 64], [1.0; 3]);
    let dims = volume.dims();
    let sp = volume.spacing();
    // Parallel, the view 64 voxels high: 32 px is 2 voxels a pixel (1), 64 px 1 (1), 100 px
    // 0.64 (2), 200 px 0.32 (4), 1000 px past the cap.
    for (px, want) in [
        (32, 1),
        (64, 1),
        (100, 2),
        (200, 4),
        (1000, AUTO_BASE_SCALE_CAP),
    ] {
        let camera = crate::geometry::camera::Camera::new(
            DVec3::new(31.5, 31.5, 200.0),
            DVec3::new(31.5, 31.5, 31.5),
            DVec3::Y,
            Projection::Parallel { scale: 32.0 },
            px,
            px,
        )
        .unwrap();
        assert_eq!(auto_base_scale(dims, sp, &camera).unwrap(), want, "{px} px");
    }
    // Perspective: the pixel at the centre's distance against M_c voxels.
    let eye = DVec3::new(31.5, 31.5, 31.5 + 160.0);
    for (px, picked) in [(64usize, 1), (128, 2), (160, 3), (256, 4), (512, 4)] {
        let camera = crate::geometry::camera::Camera::new(
            eye,
            DVec3::new(31.5, 31.5, 31.5),
            DVec3::Y,
            Projection::Perspective { fov_deg: 30.0 },
            px,
            px,
        )
        .unwrap();
        let pixel = 2.0 * 160.0 * 15f64.to_radians().tan() / px as f64;
        // k0: the eye to the face's voxel centres (z = 63), M_c at slice 31.5.
        let m = 1.0 + 31.5 / (191.5 - 63.0);
        let want = ((m / pixel).ceil() as u32).clamp(1, AUTO_BASE_SCALE_CAP);
        assert_eq!(want, picked, "the rule at {px} px");
        assert_eq!(auto_base_scale(dims, sp, &camera).unwrap(), want, "{px} px");
    }
}

#[test]
fn auto_keeps_the_base_plane_within_its_stated_size() {
    // A wide slab seen up close at 2048 px: the rule asks for the cap, the base plane allows
    // less. (Only the factorization runs: no volume is allocated.)
    let dims = [1500, 1400, 8];
    let sp = [1.0; 3];
    let camera = crate::geometry::camera::Camera::new(
        DVec3::new(749.5, 699.5, 1300.0),
        DVec3::new(749.5, 699.5, 3.5),
        DVec3::Y,
        Projection::Perspective { fov_deg: 60.0 },
        2048,
        2048,
    )
    .unwrap();
    let s = auto_base_scale(dims, sp, &camera).unwrap();
    let f1 = Factorization::new(dims, sp, &camera).unwrap();
    let pixels = |s: u32| f1.base_size[0] * f1.base_size[1] * (s * s) as usize;
    assert!(s > 1 && s < AUTO_BASE_SCALE_CAP, "picked {s}");
    assert!(pixels(s) <= AUTO_BASE_PIXELS && pixels(s + 1) > AUTO_BASE_PIXELS);
    // The image pixel is 1300 tan(30 deg) 2 / 2048 = 0.73 voxels: 4 is what it would want.
    let pixel = 2.0 * (1300.0 - 3.5) * 30f64.to_radians().tan() / 2048.0;
    assert!((1.0 / pixel).ceil() as u32 >= AUTO_BASE_SCALE_CAP - 2);
}
