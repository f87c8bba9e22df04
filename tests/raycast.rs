//! The reference ray caster against closed forms.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/raycast.rs`.

use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::render::{self, RenderSettings};
use sampar::settings::RaycastSettings;

#[test]
fn centre_pixel_ray_hits_the_target() {
    let target = DVec3::new(3.0, -2.0, 7.5);
    for projection in [
        Projection::Perspective { fov_deg: 50.0 },
        Projection::Parallel { scale: 3.0 },
    ] {
        let camera = Camera::new(
            DVec3::new(-40.0, 25.0, 90.0),
            target,
            DVec3::new(0.1, 1.0, 0.0),
            projection,
            65,
            33,
        )
        .unwrap();
        let ray = camera.pixel_ray(32, 16);
        let to_target = target - ray.origin;
        let off_axis = to_target - ray.dir * to_target.dot(ray.dir);
        assert!(
            off_axis.length() < 1e-9,
            "{projection:?}: misses by {}",
            off_axis.length()
        );
        assert!(to_target.dot(ray.dir) > 0.0);
    }
}

#[test]
fn image_orientation_follows_the_camera_basis() {
    // Pixel (0, 0) is the top-left: its ray leans along -r and +u.
    let camera = Camera::new(
        DVec3::new(0.0, 0.0, 10.0),
        DVec3::ZERO,
        DVec3::Y,
        Projection::Perspective { fov_deg: 60.0 },
        40,
        20,
    )
    .unwrap();
    let ray = camera.pixel_ray(0, 0);
    // f = -z, r = f x up = +x... (-z) x y = +x.
    assert!(camera.right().abs_diff_eq(DVec3::X, 1e-12));
    assert!(ray.dir.x < 0.0 && ray.dir.y > 0.0);
    // Horizontal extent uses the aspect: tan(30) * 2 * (1 - 1/40) at the left edge centre.
    let expect_x = -(30f64.to_radians().tan() * 2.0 * (1.0 - 1.0 / 40.0));
    let d = ray.dir / -ray.dir.z;
    assert!((d.x - expect_x).abs() < 1e-12);
}

#[test]
fn same_bits_on_any_thread_count() {
    let volume = Scene::Blobs.generate([40, 40, 40]).unwrap();
    let camera = Camera::framing(&volume, None, false, 30.0, 48, 40).unwrap();
    let tf = TransferFunction::preset("blobs").unwrap();
    let run = |threads| {
        let settings = RenderSettings {
            engine: sampar::render::Engine::Raycast,
            threads: Some(threads),
            raycast: RaycastSettings {
                step: 0.5,
                spp: 2,
                mip: false,
                ..Default::default()
            },
            ..Default::default()
        };
        render::render(
            &sampar::Pyramid::new(std::sync::Arc::new(volume.clone())),
            &camera,
            &tf,
            &settings,
            &|_, _| {},
        )
        .unwrap()
    };
    let (one, s1) = run(1);
    for threads in [2, 3, 4] {
        let (other, s) = run(threads);
        assert_eq!(s.samples, s1.samples);
        let same = one
            .pixels()
            .iter()
            .zip(other.pixels())
            .all(|(a, b)| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(same, "{threads} threads changed the image");
    }
    assert!(
        one.pixels().iter().any(|p| p[3] > 0.1),
        "the scene is visible"
    );
}
