//! Numerical stability at the extremes: each case states what it expects. Every
//! engine must give finite pixels in [0, 1] and no panic, and either an error bound or a clear
//! refusal.

use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::output::Image;
use sampar::render::{self, Engine, RenderSettings};
use sampar::{Pyramid, Volume, VoxelData};

use crate::common::*;

const ENGINES: [Engine; 3] = [Engine::ShearWarp, Engine::Emulator, Engine::Raycast];

fn settings(engine: Engine) -> RenderSettings {
    RenderSettings {
        engine,
        ..Default::default()
    }
}

/// Every channel finite and premultiplied RGBA within [0, 1] (colour at most alpha).
fn assert_sane(image: &Image, what: &str) {
    for (n, p) in image.pixels().iter().enumerate() {
        for &c in p {
            assert!(
                c.is_finite() && (0.0..=1.0 + 1e-6).contains(&c),
                "{what}: pixel {n} = {p:?}"
            );
        }
        for &c in &p[..3] {
            assert!(
                c <= p[3] + 1e-5,
                "{what}: pixel {n} colour above alpha: {p:?}"
            );
        }
    }
}

fn render_all(p: &Pyramid, camera: &Camera, tf: &TransferFunction, what: &str) -> Vec<Image> {
    ENGINES
        .iter()
        .map(|&e| {
            let (image, _) = render::render(p, camera, tf, &settings(e), &|_, _| {})
                .unwrap_or_else(|err| panic!("{what} with {e:?}: {err}"));
            assert_sane(&image, &format!("{what} with {e:?}"));
            image
        })
        .collect()
}

fn grey(a: f64) -> TransferFunction {
    TransferFunction::new(
        vec![[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 0.8, 0.8, 0.8, a]],
        1.0,
    )
    .unwrap()
}

#[test]
fn eye_almost_touching_the_front_face() {
    // k0 -> 0+: M = 1 + k/k0 is huge, the level is capped at the pyramid's top. Slice k
    // shrinks by 1/(1 + k/k0) onto the base plane, so every slice behind the first lands within
    // a pixel of the eye's foot point, and a 90 degree view from 1e-3 away sees less than one
    // base-plane pixel: the image is that pixel magnified. Expected: finite, the two shear-warp
    // engines identical, and a large, bounded difference from the ray caster (which resolves
    // each ray): such views are the ray caster's.
    let p = pyramid(smooth_blobs([24, 24, 24], [1.0; 3]));
    let tf = smooth_tf();
    for gap in [1e-3, 1e-4] {
        let camera = camera_at(
            DVec3::new(11.5, 11.5, -gap),
            DVec3::new(11.5, 11.5, 12.0),
            Projection::Perspective { fov_deg: 90.0 },
            32,
        );
        let images = render_all(&p, &camera, &tf, &format!("gap {gap}"));
        // The two shear-warp engines agree exactly.
        assert!(same_bits(&images[0], &images[1]));
        let db = psnr(&images[0], &images[2]);
        eprintln!("FIG gap {gap}: {db:.2} dB");
        assert!(db > 8.0, "gap {gap}: {db:.1} dB");
    }
}

#[test]
fn eye_a_million_widths_away_matches_parallel() {
    let p = pyramid(smooth_blobs([24, 20, 16], [1.0; 3]));
    let tf = smooth_tf();
    let centre = DVec3::from_array(p.base().centre());
    let dir = DVec3::new(0.3, 0.2, 1.0).normalize();
    let scale: f64 = 16.0;
    let distance = 24.0 * 1e6;
    let fov = 2.0 * (scale / distance).atan().to_degrees();
    let far = camera_at(
        centre + dir * distance,
        centre,
        Projection::Perspective { fov_deg: fov },
        48,
    );
    let flat = camera_at(
        centre + dir * 50.0,
        centre,
        Projection::Parallel { scale },
        48,
    );
    let s = settings(Engine::ShearWarp);
    let a = render_with(&p, &far, &tf, &s);
    let b = render_with(&p, &flat, &tf, &s);
    assert_sane(&a, "far eye");
    eprintln!("FIG far eye vs parallel: {:.2} dB", psnr(&a, &b));
    assert!(
        psnr(&a, &b) > 60.0,
        "far perspective vs parallel: {:.1} dB",
        psnr(&a, &b)
    );
}

#[test]
fn views_at_and_near_45_degrees() {
    let p = pyramid(smooth_blobs([20, 20, 20], [1.0; 3]));
    let tf = smooth_tf();
    let r = |deg: f64| {
        let t = deg.to_radians();
        DVec3::new(t.sin(), 0.0, t.cos())
    };
    let dirs = [
        r(45.0 - 1e-6),
        r(45.0),
        r(45.0 + 1e-6),
        DVec3::new(1.0, 1.0, 0.0), // exact tie of two axes
        DVec3::new(1.0, 1.0, 1.0), // exact tie of three axes
        DVec3::new(-1.0, 1.0, -1.0),
    ];
    for parallel in [true, false] {
        let images: Vec<Image> = dirs
            .iter()
            .map(|&d| {
                let camera = view(p.base(), d, parallel, 40);
                let imgs = render_all(&p, &camera, &tf, &format!("{d:?} parallel={parallel}"));
                assert!(same_bits(&imgs[0], &imgs[1]));
                let db = psnr(&imgs[0], &imgs[2]);
                eprintln!("FIG 45-degree view {d:?} parallel={parallel}: {db:.2} dB vs ray caster");
                assert!(
                    db > 40.0,
                    "{d:?} parallel={parallel}: {db:.1} dB against the ray caster"
                );
                imgs[0].clone()
            })
            .collect();
        // Either side of 45 degrees within 1e-6 the principal axis changes, and with it the
        // resampling grid: the pictures agree as closely as at 45 +- 0.01 degrees.
        let db = psnr(&images[0], &images[2]);
        eprintln!("FIG 45 +- 1e-6 parallel={parallel}: {db:.2} dB between the two sides");
        assert!(
            db > 45.0,
            "45 +- 1e-6 degrees, parallel={parallel}: {db:.1} dB"
        );
    }
}

#[test]
fn rays_diverging_across_45_degrees_render_without_tears() {
    // A wide fov close to a corner: the rays' own principal axes differ across the image. One
    // factorization serves the whole view (the eye is outside the slab of the chosen axis), so
    // there is no seam; the cost is accuracy at grazing rays, measured here.
    let p = pyramid(smooth_blobs([24, 24, 24], [1.0; 3]));
    let tf = smooth_tf();
    let centre = DVec3::from_array(p.base().centre());
    let camera = camera_at(
        centre + DVec3::new(20.0, 3.0, 22.0),
        centre,
        Projection::Perspective { fov_deg: 100.0 },
        48,
    );
    let images = render_all(&p, &camera, &tf, "diverging rays");
    let db = psnr(&images[0], &images[2]);
    eprintln!("FIG diverging rays: {db:.2} dB vs ray caster");
    assert!(
        db > 30.0,
        "diverging rays: {db:.1} dB against the ray caster"
    );
}

#[test]
fn eye_inside_or_on_a_face_plane() {
    let p = pyramid(smooth_blobs([16, 16, 16], [1.0; 3]));
    let tf = smooth_tf();
    for eye in [
        DVec3::new(7.5, 7.5, 7.5),
        DVec3::new(7.5, 7.5, 0.0),
        DVec3::new(7.5, 7.5, 15.0),
    ] {
        let camera = camera_at(
            eye,
            eye + DVec3::new(0.1, 0.05, 1.0),
            Projection::Perspective { fov_deg: 60.0 },
            16,
        );
        for engine in [Engine::ShearWarp, Engine::Emulator] {
            let err = render::render(&p, &camera, &tf, &settings(engine), &|_, _| {}).unwrap_err();
            assert!(err.to_string().contains("--engine raycast"), "{err}");
        }
        let (image, _) =
            render::render(&p, &camera, &tf, &settings(Engine::Raycast), &|_, _| {}).unwrap();
        assert_sane(&image, "ray caster inside");
    }
    // On the face plane but outside the box along another axis: shear-warp factors it.
    let camera = camera_at(
        DVec3::new(-10.0, 7.5, 0.0),
        DVec3::new(7.5, 7.5, 7.5),
        Projection::Perspective { fov_deg: 60.0 },
        16,
    );
    render_all(&p, &camera, &tf, "eye in a face plane, outside the box");
}

#[test]
fn degenerate_and_thin_volumes() {
    let tf = grey(0.3);
    for (dims, n_p) in [
        ([1, 1, 1], 4),
        ([1, 9, 9], 4),
        ([9, 1, 9], 3),
        ([2, 2, 2], 4),
        ([64, 4, 4], 16),
        ([5, 3, 2], 64), // N_p larger than every dimension
    ] {
        let v = Volume::from_fn_f32(dims, [1.0; 3], |i, j, k| ((i + j + k) % 2) as f32).unwrap();
        let p = pyramid(v);
        for parallel in [true, false] {
            let camera = view(p.base(), DVec3::new(0.3, 0.4, 1.0), parallel, 12);
            let mut s = settings(Engine::Emulator);
            s.pipelines = n_p;
            let (em, stats) = render::render(&p, &camera, &tf, &s, &|_, _| {}).unwrap();
            let (sw, _) =
                render::render(&p, &camera, &tf, &settings(Engine::ShearWarp), &|_, _| {}).unwrap();
            assert_sane(&em, &format!("{dims:?}"));
            assert!(same_bits(&em, &sw), "{dims:?} N_p={n_p}");
            assert_eq!(
                stats.engine_counters.emulator().unwrap().counts.conflicts,
                0
            );
            if dims.contains(&1) {
                // A flat box has no thickness along that axis: the ray caster sees nothing.
                let (rc, _) =
                    render::render(&p, &camera, &tf, &settings(Engine::Raycast), &|_, _| {})
                        .unwrap();
                assert!(rc.pixels().iter().all(|q| q[3] == 0.0), "{dims:?}");
            }
        }
    }
}

#[test]
fn a_long_thin_volume_4096_by_4_by_4() {
    let v = Volume::from_fn_f32([4096, 4, 4], [1.0; 3], |i, _, _| (i % 64) as f32 / 64.0).unwrap();
    let p = pyramid(v);
    let tf = grey(0.05);
    for d in [DVec3::new(0.1, 0.3, 1.0), DVec3::new(1.0, 0.2, 0.1)] {
        let camera = view(p.base(), d, true, 64);
        let images = render_all(&p, &camera, &tf, &format!("4096x4x4 from {d:?}"));
        assert!(same_bits(&images[0], &images[1]));
    }
}

#[test]
fn many_faint_slices_accumulate_without_drift() {
    // 1024 slices of opacity 1e-4 each, looked at straight down the axis in parallel: the
    // exact transmittance is (1 - 1e-4)^1023 (1023 unit steps between the first and last
    // voxel centres).
    let FaintSlab {
        pyramid: p,
        tf,
        camera,
        exact,
    } = faint_slab();
    // Shear-warp's `T *= 1 - alpha` rounds `1 - alpha` to a step of 2^-24 at every sample,
    // the same way for equal opacities: the drift grows with the samples, and `--preintegrate
    // N` makes N times as many, each N times fainter.
    for (engine, n) in ENGINES
        .iter()
        .map(|&e| (e, 1))
        .chain([(Engine::ShearWarp, 3), (Engine::ShearWarp, 8)])
    {
        let mut s = settings(engine);
        s.shearwarp.preintegrate = n;
        let (image, _) = render::render(&p, &camera, &tf, &s, &|_, _| {}).unwrap();
        let a = image.get(1, 1)[3] as f64;
        eprintln!(
            "FIG 1024 faint slices {engine:?} preintegrate {n}: alpha error {:.3e}",
            a - exact
        );
        let tolerance = if engine == Engine::Raycast {
            1e-6
        } else {
            2e-5 * n as f64
        };
        assert!(
            (a - exact).abs() < tolerance,
            "{engine:?} preintegrate {n}: alpha {a} vs {exact}"
        );
    }
}

#[test]
fn opacity_exactly_zero_and_one_and_a_step() {
    let p = pyramid(smooth_blobs([16, 16, 16], [1.0; 3]));
    let camera = view(p.base(), DVec3::new(0.2, 0.3, 1.0), false, 24);
    let clear = TransferFunction::new(vec![[0.0, 1.0, 1.0, 1.0, 0.0]], 1.0).unwrap();
    for image in render_all(&p, &camera, &clear, "opacity 0") {
        assert!(image.pixels().iter().all(|q| *q == [0.0; 4]));
    }
    let opaque = TransferFunction::new(vec![[0.0, 0.25, 0.5, 1.0, 1.0]], 1.0).unwrap();
    for image in render_all(&p, &camera, &opaque, "opacity 1") {
        // Every pixel that sees the volume is exactly the colour, fully opaque.
        assert!(
            image.get(12, 12) == [0.25, 0.5, 1.0, 1.0],
            "{:?}",
            image.get(12, 12)
        );
    }
    let step = TransferFunction::new(
        vec![
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [0.5, 0.0, 0.0, 0.0, 0.0],
            [0.5, 1.0, 0.2, 0.1, 0.4],
            [1.0, 1.0, 0.2, 0.1, 0.4],
        ],
        1.0,
    )
    .unwrap();
    render_all(&p, &camera, &step, "a step in the transfer function");
}

#[test]
fn extreme_voxel_values() {
    let dims = [8, 8, 8];
    let cases: Vec<(VoxelData, f64)> = vec![
        (VoxelData::U16(vec![65535; 512]), 65535.0),
        (VoxelData::I16(vec![-32768; 512]), -32768.0),
        (VoxelData::F32(vec![1e30; 512]), 1e30),
        (VoxelData::F32(vec![1e-40; 512]), 1e-40), // denormal
    ];
    for (data, value) in cases {
        let p = pyramid(Volume::new(dims, [1.0; 3], data).unwrap());
        // Every level keeps the value exactly (constant volume).
        let top = p.top_level();
        assert_eq!(p.level(top).data().get_f32(0) as f64, value as f32 as f64);
        let tf = TransferFunction::new(vec![[value, 0.5, 0.5, 0.5, 0.2]], 1.0).unwrap();
        let camera = view(p.base(), DVec3::new(0.3, 0.2, 1.0), false, 16);
        let images = render_all(&p, &camera, &tf, &format!("value {value}"));
        assert!(same_bits(&images[0], &images[1]));
        assert!(
            images[0].pixels().iter().any(|q| q[3] > 0.5),
            "value {value} is visible"
        );
    }
    // NaN is refused at load.
    let err = Volume::new([2, 1, 1], [1.0; 3], VoxelData::F32(vec![0.0, f32::NAN])).unwrap_err();
    assert!(err.to_string().contains("non-finite"));
}

#[test]
fn extreme_spacing_ratios() {
    let tf = smooth_tf();
    for spacing in [[1.0, 1.0, 100.0], [100.0, 1.0, 1.0]] {
        let p = pyramid(smooth_blobs([12, 12, 12], spacing));
        for parallel in [true, false] {
            let camera = view(p.base(), DVec3::new(0.5, 0.4, 1.0), parallel, 32);
            let images = render_all(&p, &camera, &tf, &format!("spacing {spacing:?}"));
            assert!(same_bits(&images[0], &images[1]));
            let db = psnr(&images[0], &images[2]);
            eprintln!("FIG spacing {spacing:?} parallel={parallel}: {db:.2} dB vs ray caster");
            assert!(
                db > 30.0,
                "spacing {spacing:?} parallel={parallel}: {db:.1} dB"
            );
        }
    }
}

#[test]
fn extreme_image_sizes() {
    let p = pyramid(smooth_blobs([16, 16, 16], [1.0; 3]));
    let tf = smooth_tf();
    for (w, h) in [(1, 1), (8192, 16)] {
        let camera =
            Camera::framing(p.base(), Some(DVec3::new(0.2, 0.3, 1.0)), false, 30.0, w, h).unwrap();
        let images = render_all(&p, &camera, &tf, &format!("{w}x{h}"));
        assert!(same_bits(&images[0], &images[1]));
    }
}

#[test]
fn review_warp_of_a_grazing_view_is_transparent_not_a_panic() {
    // A ray almost parallel to the base plane maps to base coordinates near 1e19: the warp must
    // treat them as outside (it overflowed i64 in a debug build).
    let p = pyramid(Scene::Blobs.generate([16, 16, 16]).unwrap());
    let tf = TransferFunction::preset("blobs").unwrap();
    let camera = Camera::new(
        DVec3::new(7.5, 7.1, -5000.0),
        DVec3::new(8.5, 7.47, -5000.0),
        DVec3::Z,
        Projection::Perspective { fov_deg: 4.3 },
        53,
        53,
    )
    .unwrap();
    render_all(&p, &camera, &tf, "grazing view");
}

#[test]
fn review_one_slice_thick_volume_is_transparent() {
    // n_k = 1: the box of voxel centres is flat, so nothing accumulates, as in the ray caster.
    let v = Volume::from_fn_f32([8, 8, 1], [1.0; 3], |_, _, _| 1.0).unwrap();
    let p = pyramid(v);
    let tf = TransferFunction::new(vec![[1.0, 1.0, 1.0, 1.0, 0.5]], 1.0).unwrap();
    let camera = camera_at(
        DVec3::new(3.5, 3.5, 20.0),
        DVec3::new(3.5, 3.5, 0.0),
        Projection::Parallel { scale: 4.0 },
        8,
    );
    for image in render_all(&p, &camera, &tf, "one slice thick") {
        assert!(image.pixels().iter().all(|q| q[3] == 0.0));
    }
}

#[test]
fn a_vanishing_ray_caster_step_is_refused() {
    let p = pyramid(smooth_blobs([8, 8, 8], [1.0; 3]));
    let camera = view(p.base(), DVec3::new(0.2, 0.1, 1.0), false, 8);
    let mut s = settings(Engine::Raycast);
    s.raycast.step = 1e-300;
    let err = render::render(&p, &camera, &smooth_tf(), &s, &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("--step"), "{err}");
}
