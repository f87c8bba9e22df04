//! The shear-warp engine against the ray caster, and the geometry checks of the factorisation (`docs/conventions.md`).
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/shearwarp.rs`.

use glam::DVec3;
use sampar::geometry::camera::Projection;
use sampar::render::{Engine, RenderSettings};
use sampar::Kernel;

use crate::common::*;

fn sw(kernel: Kernel, mip: bool) -> RenderSettings {
    let mut s = RenderSettings {
        engine: Engine::ShearWarp,
        ..Default::default()
    };
    s.shearwarp.kernel = kernel;
    s.shearwarp.mip = mip;
    s
}

#[test]
fn agrees_with_the_ray_caster_with_anisotropic_spacing() {
    for spacing in [[0.96, 0.96, 1.5], [2.0, 0.5, 1.0]] {
        let volume = smooth_blobs([32, 40, 24], spacing);
        let tf = smooth_tf();
        let p = pyramid(volume);
        for parallel in [true, false] {
            for d in [[0.4, 0.3, 1.0], [1.0, -0.4, 0.2]] {
                let camera = view(p.base(), DVec3::from_array(d), parallel, 96);
                let reference = reference(&p, &camera, &tf);
                let image = render_with(&p, &camera, &tf, &sw(Kernel::Lagrange2, false));
                let db = psnr(&image, &reference);
                assert!(
                    db > 45.0,
                    "spacing {spacing:?} parallel={parallel} {d:?}: {db:.1} dB"
                );
            }
        }
    }
}

#[test]
fn a_one_pixel_shift_breaks_the_psnr_floor() {
    // The floor used above must be able to fail: shift the reference by one pixel.
    let volume = smooth_blobs([40, 36, 32], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    let camera = view(p.base(), DVec3::new(0.3, -0.25, 1.0), false, 96);
    let reference = reference(&p, &camera, &tf);
    let image = render_with(&p, &camera, &tf, &sw(Kernel::Lagrange2, false));
    let mut shifted = image.clone();
    let w = image.width();
    for y in 0..image.height() {
        for x in 1..w {
            shifted.pixels_mut()[y * w + x] = image.get(x - 1, y);
        }
    }
    assert!(
        psnr(&shifted, &reference) < 45.0,
        "{}",
        psnr(&shifted, &reference)
    );
}

#[test]
fn perspective_converges_to_parallel_as_the_eye_recedes() {
    let volume = smooth_blobs([32, 28, 24], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    let centre = DVec3::from_array(p.base().centre());
    let dir = DVec3::new(0.3, 0.2, 1.0).normalize();
    let scale = 24.0;
    let parallel = camera_at(
        centre + dir * 100.0,
        centre,
        Projection::Parallel { scale },
        64,
    );
    let flat = render_with(&p, &parallel, &tf, &sw(Kernel::Lagrange2, false));
    let mut previous = 0.0;
    for distance in [200.0, 2000.0, 20000.0] {
        // Hold the framing: the half view height at the target stays `scale`.
        let fov = 2.0 * (scale / distance).atan().to_degrees();
        let camera = camera_at(
            centre + dir * distance,
            centre,
            Projection::Perspective { fov_deg: fov },
            64,
        );
        let image = render_with(&p, &camera, &tf, &sw(Kernel::Lagrange2, false));
        let db = psnr(&image, &flat);
        assert!(
            db > previous,
            "distance {distance}: {db:.1} dB did not improve on {previous:.1}"
        );
        previous = db;
    }
    assert!(
        previous > 50.0,
        "far perspective differs from parallel: {previous:.1} dB"
    );
}

#[test]
fn eye_inside_the_volume_is_refused_naming_the_ray_caster() {
    let volume = smooth_blobs([16, 16, 16], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    let camera = camera_at(
        DVec3::new(8.0, 8.0, 8.0),
        DVec3::new(8.0, 8.0, 30.0),
        Projection::Perspective { fov_deg: 60.0 },
        16,
    );
    let err = sampar::render::render(&p, &camera, &tf, &sw(Kernel::Lagrange2, true), &|_, _| {})
        .unwrap_err();
    assert!(err.to_string().contains("--engine raycast"), "{err}");
}

#[test]
fn same_bits_on_any_thread_count() {
    let volume = smooth_blobs([24, 24, 24], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    let camera = view(p.base(), DVec3::new(0.4, 0.3, 1.0), false, 48);
    let mut s = sw(Kernel::Lagrange3, true);
    s.threads = Some(1);
    let one = render_with(&p, &camera, &tf, &s);
    for t in [2, 3, 4] {
        s.threads = Some(t);
        assert!(
            same_bits(&one, &render_with(&p, &camera, &tf, &s)),
            "{t} threads"
        );
    }
}

#[test]
fn mip_levels_follow_the_depth_and_keep_the_image_close() {
    // A close eye: M = 1 + k/k0 passes 2 and 4, so deep slices read levels 1 and 2.
    let volume = smooth_blobs([48, 40, 40], [1.0; 3]);
    let tf = smooth_tf();
    let p = pyramid(volume);
    let centre = DVec3::from_array(p.base().centre());
    let camera = camera_at(
        centre + DVec3::new(3.0, -2.0, -(20.0 + 12.0)),
        centre,
        Projection::Perspective { fov_deg: 75.0 },
        96,
    );
    // (The paper's base plane: with S rays per voxel the levels start S times deeper.)
    let mut settings = sw(Kernel::Lagrange2, true);
    settings.shearwarp.base_scale = sampar::settings::BaseScale::Fixed(1);
    let (image, stats) = sampar::render::render(&p, &camera, &tf, &settings, &|_, _| {}).unwrap();
    let used = &stats.engine_counters.shear_warp().unwrap().levels_used;
    assert!(used.len() >= 3 && used[0] == 0, "levels used: {used:?}");
    let built = stats
        .engine_counters
        .shear_warp()
        .unwrap()
        .levels_built
        .len();
    assert_eq!(
        built as u32,
        *used.last().unwrap(),
        "only the levels the view needs are built"
    );
    let reference = reference(&p, &camera, &tf);
    let db = psnr(&image, &reference);
    // A wide, close view is the hardest case for one sample per slice (about 39 dB without
    // mip here); the coarse levels may cost a little of it on a smooth field, not more.
    settings.shearwarp.mip = false;
    let flat = render_with(&p, &camera, &tf, &settings);
    let db_flat = psnr(&flat, &reference);
    assert!(db > 35.0, "mip image {db:.1} dB from the reference");
    assert!(
        db > db_flat - 2.0,
        "mip {db:.1} dB vs {db_flat:.1} dB without"
    );
}
