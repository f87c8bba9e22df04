//! Gradient shading (`--shade`), post-classification Phong with a headlight,
//! in the shear-warp engine (`f32` datapath) and the ray caster (`f64`).
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/shading.rs`.

use glam::DVec3;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::render::{Engine, RenderSettings};
use sampar::settings::Shading;
use sampar::Volume;

use crate::common::*;
use sampar::settings::LaneChoice;

/// Shading on in both engines, the other settings as `engine`'s defaults.
fn shaded(engine: Engine, shading: Shading) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        ..Default::default()
    };
    s.shearwarp.shading = Some(shading);
    s.raycast.shading = Some(shading);
    s.raycast.step = 0.25;
    s
}

/// One colour at every value, faint: every sample has the colour `c` and the pixel's
/// `RGB / A` is the shaded colour itself.
fn flat_tf(lo: f64, hi: f64, c: f64) -> TransferFunction {
    TransferFunction::new(vec![[lo, c, c, c, 0.02], [hi, c, c, c, 0.02]], 1.0).unwrap()
}

#[test]
fn a_planar_ramp_is_shaded_by_its_known_constant_factor_from_every_side() {
    // v = 2x + 3y - z (world units) has the constant gradient (2, 3, -1) everywhere, faces
    // included: each sample's factor is a + s with d = |n . l|, l = -f in parallel.
    let spacing = [1.0, 0.8, 1.25];
    let dims = [24, 28, 20];
    let v = Volume::from_fn_f32(dims, spacing, |i, j, k| {
        (2.0 * i as f64 * spacing[0] + 3.0 * j as f64 * spacing[1] - k as f64 * spacing[2]) as f32
    })
    .unwrap();
    let (lo, hi) = v.value_range();
    let c = 0.5;
    let tf = flat_tf(lo, hi, c);
    let n = DVec3::new(2.0, 3.0, -1.0).normalize();
    let shading = Shading {
        power: 4,
        ..Default::default()
    };
    let pyramid = pyramid(v);
    let centre = DVec3::new(11.5, 10.8, 11.875);
    // Every principal axis, both sides, and an oblique view.
    for direction in [
        DVec3::X,
        -DVec3::Y,
        DVec3::Z,
        -DVec3::Z,
        DVec3::new(0.3, -0.4, 1.0),
    ] {
        let camera = camera_at(
            centre + direction.normalize() * 80.0,
            centre,
            Projection::Parallel { scale: 6.0 },
            16,
        );
        let d = n.dot(-camera.forward()).abs();
        let expected = c * (0.1 + 0.7 * d) + 0.2 * d.powi(4);
        for engine in [Engine::ShearWarp, Engine::Raycast] {
            let image = render_with(&pyramid, &camera, &tf, &shaded(engine, shading));
            let p = image.get(8, 8);
            assert!(p[3] > 0.1, "{engine:?} {direction}: nothing rendered");
            let got = p[0] as f64 / p[3] as f64;
            assert!(
                (got - expected).abs() < 2e-4,
                "{engine:?} from {direction}: RGB/A {got}, the closed form {expected} (d = {d})"
            );
        }
    }
}

#[test]
fn shading_holds_at_tiny_spacings_where_a_naive_gradient_square_overflows() {
    // v = 2i + 3j - k in index units at spacing 1e-20: the gradient is about 1e20 per world
    // unit, whose square overflows f32; the scaled datapath still gives the closed form.
    let s = 1e-20;
    let dims = [20, 22, 18];
    let v = Volume::from_fn_f32(dims, [s; 3], |i, j, k| (2 * i + 3 * j) as f32 - k as f32).unwrap();
    let (lo, hi) = v.value_range();
    // Opacity per voxel, not per world unit (the volume is 2e-19 units across).
    let tf = TransferFunction::new(
        vec![[lo, 0.5, 0.5, 0.5, 0.02], [hi, 0.5, 0.5, 0.5, 0.02]],
        s,
    )
    .unwrap();
    let pyramid = pyramid(v);
    let n = DVec3::new(2.0, 3.0, -1.0).normalize();
    let centre = DVec3::new(9.5, 10.5, 8.5) * s;
    for direction in [DVec3::Z, DVec3::new(-0.4, 1.0, 0.3)] {
        let camera = camera_at(
            centre + direction.normalize() * 80.0 * s,
            centre,
            Projection::Parallel { scale: 5.0 * s },
            16,
        );
        let d = n.dot(-camera.forward()).abs();
        let expected = 0.5 * (0.1 + 0.7 * d) + 0.2 * d.powi(10);
        for engine in [Engine::ShearWarp, Engine::Raycast] {
            let image = render_with(&pyramid, &camera, &tf, &shaded(engine, Shading::default()));
            let p = image.get(8, 8);
            assert!(p[3] > 0.0, "{engine:?}: nothing rendered");
            let got = p[0] as f64 / p[3] as f64;
            assert!(
                (got - expected).abs() < 2e-4,
                "{engine:?} {direction}: {got}, the closed form {expected}"
            );
        }
    }
}

#[test]
fn a_sphere_is_shaded_by_the_angle_to_the_headlight() {
    // An opaque sphere (a smooth distance field), seen in parallel: the centre faces the light
    // (d = 1); at a fraction x of the radius out, d = sqrt(1 - x^2).
    let n = 48;
    let centre = 23.5;
    let radius = 18.0;
    let v = Volume::from_fn_f32([n; 3], [1.0; 3], |i, j, k| {
        let r = DVec3::new(i as f64, j as f64, k as f64) - DVec3::splat(centre);
        (radius - r.length()) as f32
    })
    .unwrap();
    let tf = TransferFunction::new(
        vec![[-1.0, 0.6, 0.6, 0.6, 0.0], [0.0, 0.6, 0.6, 0.6, 1.0]],
        1.0,
    )
    .unwrap();
    let camera = Camera::new(
        DVec3::new(centre, centre, 200.0),
        DVec3::splat(centre),
        DVec3::Y,
        Projection::Parallel { scale: 24.0 },
        48,
        48,
    )
    .unwrap();
    let pyramid = pyramid(v);
    let shading = Shading::default();
    for engine in [Engine::ShearWarp, Engine::Raycast] {
        let image = render_with(&pyramid, &camera, &tf, &shaded(engine, shading));
        let mut last = f64::INFINITY;
        // Pixels along a radius to the right of the centre (one pixel is one world unit).
        for x in [0.0, 0.3, 0.5, 0.7, 0.85] {
            let px = 24 + (x * radius) as usize;
            let p = image.get(px, 24);
            let xr = (px as f64 - centre) / radius;
            let d = (1.0 - xr * xr).sqrt();
            let expected = 0.6 * (0.1 + 0.7 * d) + 0.2 * d.powi(10);
            let got = p[0] as f64 / p[3] as f64;
            assert!(
                (got - expected).abs() < 0.03,
                "{engine:?} at {x} of the radius: {got}, expected {expected}"
            );
            assert!(
                got < last,
                "{engine:?}: the shading does not fall with the angle"
            );
            last = got;
        }
    }
}

#[test]
fn shaded_shear_warp_agrees_with_the_shaded_ray_caster() {
    let v = smooth_blobs([40, 36, 44], [1.0, 1.1, 0.9]);
    let tf = smooth_tf();
    let pyramid = pyramid(v.clone());
    for (direction, parallel) in [
        (DVec3::new(0.3, 0.4, 1.0), false),
        (DVec3::new(-1.0, 0.2, 0.3), true),
    ] {
        let camera = view(&v, direction, parallel, 64);
        let mut fine = shaded(Engine::Raycast, Shading::default());
        fine.raycast.step = 0.1;
        let reference = render_with(&pyramid, &camera, &tf, &fine);
        let sw = render_with(
            &pyramid,
            &camera,
            &tf,
            &shaded(Engine::ShearWarp, Shading::default()),
        );
        let unshaded = render_with(&pyramid, &camera, &tf, &RenderSettings::default());
        let db = psnr(&sw, &reference);
        let control = psnr(&shifted(&reference), &reference);
        let off = psnr(&unshaded, &reference);
        // Measured: 65.8 and 56.6 dB; a one-pixel shift 33 dB; leaving the shading out 25 dB.
        let floor = 50.0;
        assert!(
            db > floor,
            "{direction}: {db:.1} dB against the shaded ray caster"
        );
        assert!(control < floor, "the shift control passes: {control:.1} dB");
        assert!(off < floor, "the unshaded image passes: {off:.1} dB");
        // Fixed point shades through the same steps (its gradient in the voxel format).
        let mut fixed = shaded(Engine::ShearWarp, Shading::default());
        fixed.shearwarp.arith = sampar::settings::Arith::parse("fixed").unwrap();
        let fx = render_with(&pyramid, &camera, &tf, &fixed);
        let db = psnr(&fx, &sw);
        assert!(db > 60.0, "{direction}: fixed point {db:.1} dB against f32");
    }
}

#[test]
fn shaded_renders_have_the_same_bits_in_every_lane_thread_count_and_skip_setting() {
    use sampar::Kernel;
    let v = smooth_blobs([30, 26, 34], [1.0, 1.2, 0.9]);
    let tf = smooth_tf();
    let pyramid = pyramid(v.clone());
    for (direction, parallel, kernel, preintegrate) in [
        (DVec3::new(0.2, -0.5, 1.0), false, Kernel::Lagrange2, 3),
        (DVec3::new(-1.0, 0.3, 0.2), true, Kernel::Lagrange3, 1),
        (DVec3::new(0.1, 1.0, -0.4), false, Kernel::Nearest, 4),
    ] {
        let camera = view(&v, direction, parallel, 40);
        let mut base = shaded(Engine::ShearWarp, Shading::default());
        base.shearwarp.kernel = kernel;
        base.shearwarp.preintegrate = preintegrate;
        // The portable scalar lanes are the reference.
        let mut scalar = base;
        scalar.shearwarp.lanes = LaneChoice::Scalar;
        let first = render_with(&pyramid, &camera, &tf, &scalar);
        let mut runs = vec![(None, false, LaneChoice::Scalar)];
        for (n, lanes) in vector_lanes().into_iter().enumerate() {
            runs.push((Some(1 + 2 * (n % 2)), n % 2 == 0, lanes));
        }
        for (threads, skip, lanes) in runs {
            let mut s = base;
            s.threads = threads;
            s.shearwarp.skip = skip;
            s.shearwarp.lanes = lanes;
            let image = render_with(&pyramid, &camera, &tf, &s);
            assert!(
                same_bits(&image, &first),
                "{direction} {kernel:?} N {preintegrate}: threads {threads:?}, skip {skip}, \
                 {lanes:?} lanes: other bits than the scalar lanes"
            );
        }
    }
    // Sub-steps shade too, and change the picture.
    let camera = view(&v, DVec3::new(0.2, -0.5, 1.0), false, 40);
    let three = render_with(
        &pyramid,
        &camera,
        &tf,
        &shaded(Engine::ShearWarp, Shading::default()),
    );
    let mut one = shaded(Engine::ShearWarp, Shading::default());
    one.shearwarp.preintegrate = 1;
    assert!(!same_bits(
        &render_with(&pyramid, &camera, &tf, &one),
        &three
    ));
}

#[test]
fn shading_flags_and_the_transfer_function_switch() {
    let dir = TempDir::new("shade-flags");
    let out = dir.path("o.exr");
    let stats = dir.path("s.json");
    let base = |extra: &[&str]| {
        let mut list = vec![
            "render",
            "--scene",
            "head",
            "--scene-size",
            "24",
            "--size",
            "24,24",
            "--quiet",
            "-o",
            out.to_str().unwrap(),
            "--stats",
            stats.to_str().unwrap(),
        ];
        list.extend_from_slice(extra);
        list.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        let list = base(extra);
        let list: Vec<&str> = list.iter().map(String::as_str).collect();
        sampar_cli::run(args(&list)).unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
        json["settings"]["shade"].clone()
    };
    // The head's preset turns shading on; --shade off wins; coefficients are reported.
    assert_eq!(run(&[])["specular_power"], 10);
    assert!(run(&["--shade", "off"]).is_null());
    let s = run(&[
        "--tf",
        "ct-bone",
        "--shade",
        "on",
        "--ambient",
        "0.3",
        "--specular-power",
        "32",
    ]);
    assert_eq!(s["specular_power"], 32);
    assert!((s["ambient"].as_f64().unwrap() - 0.3).abs() < 1e-6);
    assert!(run(&["--tf", "ct-bone"]).is_null());
    // Refusals, each naming the way out.
    let fail = |extra: &[&str], needles: &[&str]| {
        let list = base(extra);
        let list: Vec<&str> = list.iter().map(String::as_str).collect();
        fails(&list, needles);
    };
    fail(
        &["--engine", "emulator"],
        &["emulator has no gradient stages", "--shade off"],
    );
    fail(
        &["--tf", "ct-bone", "--diffuse", "0.5"],
        &["--diffuse", "--shade on"],
    );
    fail(
        &["--specular-power", "0"],
        &["--specular-power 0", "1 to 128"],
    );
    fail(&["--specular-power", "129"], &["1 to 128"]);
    fail(&["--ambient", "-1"], &["--ambient -1", "at least 0"]);
    fail(
        &["--mode", "mip"],
        &[
            "--shade on lights the composited colour",
            "--mode composite",
        ],
    );
    // A transfer function file says "shade" itself.
    let tf = dir.path("tf.json");
    std::fs::write(
        &tf,
        r#"{"points": [[-1000, 1, 1, 1, 0], [1000, 1, 1, 1, 0.5]], "shade": true}"#,
    )
    .unwrap();
    assert!(!run(&["--tf", tf.to_str().unwrap()]).is_null());
}
