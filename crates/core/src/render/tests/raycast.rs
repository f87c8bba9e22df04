//! The ray caster's own entry and field: transmittance through a constant box, opaque and
//! missing rays, the trilinear field, supersampling (the white-box part of `tests/raycast.rs`).

use crate::data::procedural::Scene;
use crate::datapath::transfer::TransferFunction;
use crate::engine::raycast::{self, Field, RaycastSettings};
use crate::geometry::camera::{Camera, Projection};
use crate::{Pyramid, Volume};
use glam::DVec3;

fn pyr(v: &Volume) -> Pyramid {
    Pyramid::new(std::sync::Arc::new(v.clone()))
}

/// A transfer function of constant colour and opacity `a` per unit length.
fn constant_tf(a: f64, unit: f64) -> TransferFunction {
    TransferFunction::new(vec![[0.0, 1.0, 0.5, 0.25, a]], unit).unwrap()
}

/// The chord length of a line through an axis-aligned box, computed independently of the
/// library (slab method over parametric interval, with `t >= t_min`).
fn chord(origin: DVec3, dir: DVec3, hi: DVec3, t_min: f64) -> f64 {
    let dir = dir.normalize();
    let (mut t0, mut t1) = (t_min, f64::INFINITY);
    for a in 0..3 {
        if dir[a].abs() < 1e-300 {
            if origin[a] < 0.0 || origin[a] > hi[a] {
                return 0.0;
            }
            continue;
        }
        let ta = (0.0 - origin[a]) / dir[a];
        let tb = (hi[a] - origin[a]) / dir[a];
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    (t1 - t0).max(0.0)
}

fn check_constant_box(camera: &Camera, spacing: [f64; 3], a: f64, unit: f64) {
    let volume = Scene::Constant { value: 7.0 }
        .generate_as([9, 7, 5], spacing, crate::VoxelType::F32)
        .unwrap();
    let tf = constant_tf(a, unit);
    let (image, _) = raycast::render(
        &pyr(&volume),
        camera,
        &tf,
        &RaycastSettings::default(),
        &|_, _| {},
    )
    .unwrap();
    let hi = DVec3::from_array(volume.extent());
    let mut hits = 0;
    for py in 0..camera.height() {
        for px in 0..camera.width() {
            let ray = camera.pixel_ray(px, py);
            let l = chord(ray.origin, ray.dir, hi, ray.t_min);
            let t = (1.0 - a).powf(l / unit);
            let p = image.get(px, py);
            if l > 0.0 {
                hits += 1;
            }
            let expect = [1.0 - t, 0.5 * (1.0 - t), 0.25 * (1.0 - t), 1.0 - t];
            for c in 0..4 {
                assert!(
                    (p[c] as f64 - expect[c]).abs() < 2e-6,
                    "pixel ({px},{py}) channel {c}: {} vs {} (chord {l})",
                    p[c],
                    expect[c]
                );
            }
        }
    }
    assert!(
        hits > camera.width() * camera.height() / 8,
        "too few pixels hit the box: {hits}"
    );
}

#[test]
fn constant_box_transmittance_parallel_axis_aligned() {
    let volume = Scene::Constant { value: 1.0 }.generate([9, 7, 5]).unwrap();
    let c = DVec3::from_array(volume.centre());
    let camera = Camera::new(
        c + DVec3::new(0.0, 0.0, 50.0),
        c,
        DVec3::Y,
        Projection::Parallel { scale: 5.0 },
        24,
        20,
    )
    .unwrap();
    check_constant_box(&camera, [1.0; 3], 0.1, 1.0);
}

#[test]
fn constant_box_transmittance_parallel_oblique_anisotropic() {
    let spacing = [0.96, 0.96, 1.5];
    let volume = Scene::Constant { value: 1.0 }
        .generate_as([9, 7, 5], spacing, crate::VoxelType::F32)
        .unwrap();
    let c = DVec3::from_array(volume.centre());
    let camera = Camera::new(
        c + DVec3::new(30.0, -20.0, 40.0),
        c,
        DVec3::Y,
        Projection::Parallel { scale: 7.0 },
        31,
        27,
    )
    .unwrap();
    check_constant_box(&camera, spacing, 0.2, 2.5);
}

#[test]
fn constant_box_transmittance_perspective_axis_aligned_and_oblique() {
    let volume = Scene::Constant { value: 1.0 }.generate([9, 7, 5]).unwrap();
    let c = DVec3::from_array(volume.centre());
    for offset in [DVec3::new(0.0, 0.0, -30.0), DVec3::new(-17.0, 11.0, 23.0)] {
        let camera = Camera::new(
            c + offset,
            c,
            DVec3::Y,
            Projection::Perspective { fov_deg: 30.0 },
            33,
            25,
        )
        .unwrap();
        check_constant_box(&camera, [1.0; 3], 0.05, 1.0);
    }
}

#[test]
fn perspective_sees_only_what_lies_in_front_of_the_eye() {
    // Eye inside the box, looking along +x: the chord starts at the eye.
    let eye = DVec3::new(2.0, 3.0, 2.0);
    let camera = Camera::new(
        eye,
        eye + DVec3::X,
        DVec3::Y,
        Projection::Perspective { fov_deg: 40.0 },
        9,
        9,
    )
    .unwrap();
    check_constant_box(&camera, [1.0; 3], 0.1, 1.0);
}

#[test]
fn opacity_one_gives_exactly_opaque_pixels() {
    let volume = Scene::Constant { value: 1.0 }.generate([5, 5, 5]).unwrap();
    let camera = Camera::framing(&volume, Some(DVec3::Z), true, 30.0, 8, 8).unwrap();
    let tf = constant_tf(1.0, 1.0);
    let (image, _) = raycast::render(
        &pyr(&volume),
        &camera,
        &tf,
        &RaycastSettings::default(),
        &|_, _| {},
    )
    .unwrap();
    // The centre pixels look straight through the box: fully opaque, colour exactly rgb.
    assert_eq!(image.get(4, 4), [1.0, 0.5, 0.25, 1.0]);
}

#[test]
fn trilinear_reproduces_a_linear_field() {
    let volume = Scene::Ramp
        .generate_as([6, 5, 4], [0.5, 2.0, 1.25], crate::VoxelType::F32)
        .unwrap();
    let field = Field::new(&volume);
    let mut rng = super::common::seeded_rng(12345);
    let mut next = || super::common::unit_f64(&mut rng);
    for _ in 0..1000 {
        let idx = DVec3::new(next() * 5.0, next() * 4.0, next() * 3.0);
        let world = idx * DVec3::new(0.5, 2.0, 1.25);
        let expect = idx.x + 2.0 * idx.y + 3.0 * idx.z;
        assert!((field.sample(world) - expect).abs() < 1e-9);
    }
}

#[test]
fn missing_rays_are_transparent() {
    let volume = Scene::Constant { value: 1.0 }.generate([5, 5, 5]).unwrap();
    let camera = Camera::new(
        DVec3::new(100.0, 100.0, 100.0),
        DVec3::new(200.0, 100.0, 100.0),
        DVec3::Y,
        Projection::Perspective { fov_deg: 10.0 },
        8,
        8,
    )
    .unwrap();
    let (image, counts) = raycast::render(
        &pyr(&volume),
        &camera,
        &constant_tf(0.5, 1.0),
        &Default::default(),
        &|_, _| {},
    )
    .unwrap();
    assert!(image.pixels().iter().all(|p| *p == [0.0; 4]));
    assert_eq!(counts.samples, 0);
}

#[test]
fn supersampling_averages_sub_rays() {
    // spp 2 over a constant box equals the mean of the four sub-ray closed forms.
    let volume: Volume = Scene::Constant { value: 1.0 }.generate([9, 9, 9]).unwrap();
    let camera =
        Camera::framing(&volume, Some(DVec3::new(0.3, 0.2, 1.0)), false, 40.0, 6, 6).unwrap();
    let a = 0.15;
    let tf = constant_tf(a, 1.0);
    let settings = RaycastSettings {
        step: 0.5,
        spp: 2,
        mip: false,
        ..Default::default()
    };
    let (image, _) = raycast::render(&pyr(&volume), &camera, &tf, &settings, &|_, _| {}).unwrap();
    let hi = DVec3::from_array(volume.extent());
    for py in 0..6 {
        for px in 0..6 {
            let mut alpha = 0.0;
            for (dx, dy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                let ray = camera.ray_at(px as f64 + dx, py as f64 + dy);
                alpha += 0.25 * (1.0 - (1.0 - a).powf(chord(ray.origin, ray.dir, hi, 0.0)));
            }
            assert!((image.get(px, py)[3] as f64 - alpha).abs() < 2e-6);
        }
    }
}
