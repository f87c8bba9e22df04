//! The base plane matched to the image (`--base-scale S|auto`). More rays per voxel
//! buy accuracy against the ray caster; scale 1 is the image from before; both engines keep the
//! same bits at every scale; `auto` follows its rule.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/base_scale.rs`.

use glam::DVec3;
use sampar::geometry::camera::Projection;
use sampar::output::Image;
use sampar::render::{Engine, RenderSettings};
use sampar::settings::BaseScale;
use sampar::Kernel;

use crate::common::*;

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
fn base_scale_1_reproduces_the_golden_images_of_one_ray_per_voxel() {
    // tests/golden/*.exr were written by the renderer before it had base scales (one ray per voxel).
    let dir = TempDir::new("golden");
    for (name, extra) in [
        ("perspective", vec![]),
        ("parallel", vec!["--parallel"]),
        ("emulator", vec!["--engine", "emulator"]),
    ] {
        let out = dir.path(&format!("{name}.exr"));
        let mut list = vec![
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "40",
            "--size",
            "64,48",
            "--base-scale",
            "1",
            "--preintegrate",
            "1",
            "-o",
            out.to_str().unwrap(),
        ];
        list.extend(extra);
        sampar_cli::run(args(&list)).unwrap();
        let golden = Image::read_exr(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("tests/golden/base_scale_1_{name}.exr")),
        )
        .unwrap();
        let now = Image::read_exr(&out).unwrap();
        assert!(
            same_bits(&golden, &now),
            "{name}: rmse {}",
            rmse(&golden, &now)
        );
    }
}

#[test]
fn psnr_rises_with_the_base_scale_and_a_one_pixel_shift_breaks_the_floors() {
    // A magnified view: 40^3 blobs at 160^2, perspective and parallel.
    let p = pyramid(smooth_blobs([40, 36, 44], [1.0; 3]));
    let tf = smooth_tf();
    let centre = DVec3::from_array(p.base().centre());
    let cameras = [
        camera_at(
            centre + DVec3::new(20.0, 14.0, 95.0),
            centre,
            Projection::Perspective { fov_deg: 30.0 },
            160,
        ),
        view(p.base(), DVec3::new(-0.3, 0.2, 1.0), true, 160),
    ];
    // Floors (dB) per scale, about 2 dB under what was measured (47.8, 59.2, 64.5 perspective;
    // 56.0, 66.6, 69.8 parallel).
    let floors = [[45.5, 57.0, 62.0], [54.0, 64.5, 67.5]];
    for (camera, floor) in cameras.iter().zip(floors) {
        let reference = reference(&p, camera, &tf);
        let db: Vec<f64> = (1..=3)
            .map(|s| {
                psnr(
                    &render_with(&p, camera, &tf, &settings(Engine::ShearWarp, s)),
                    &reference,
                )
            })
            .collect();
        for (s, (&d, f)) in db.iter().zip(floor).enumerate() {
            assert!(
                d > f,
                "scale {}: {d:.1} dB under its floor {f}: {db:?}",
                s + 1
            );
        }
        assert!(db[1] > db[0] + 6.0 && db[2] > db[1] + 2.0, "gains: {db:?}");
        // The control: the scale-3 image shifted by one pixel falls below even scale 1's floor.
        let best = render_with(&p, camera, &tf, &settings(Engine::ShearWarp, 3));
        let moved = psnr(&shifted(&best), &reference);
        assert!(
            moved < db[0] - 1.0,
            "a one-pixel shift keeps {moved:.1} dB: {db:?}"
        );
    }
}

#[test]
fn bad_base_scales_are_refused_with_the_fix() {
    for bad in ["0", "9", "two", "2.5"] {
        let err = fails(
            &["render", "--base-scale", bad, "-o", "/dev/null"],
            &["--base-scale"],
        );
        assert!(err.contains("auto"), "{err}");
    }
    fails(
        &[
            "render",
            "--engine",
            "raycast",
            "--base-scale",
            "2",
            "-o",
            "/dev/null",
        ],
        &["--base-scale applies to --engine shearwarp and emulator"],
    );
}

#[test]
fn the_emulators_auto_takes_the_densest_scale_its_i_stage_holds() {
    // A near, very wide view of a small volume: auto asks for 4 rays per voxel, and the rays
    // that pile up in one window there pass the i-stage's 32.
    let p = pyramid(
        sampar::data::procedural::Scene::Blobs
            .generate([32; 3])
            .unwrap(),
    );
    let tf = sampar::datapath::transfer::TransferFunction::preset("blobs").unwrap();
    let camera = sampar::geometry::camera::Camera::new(
        DVec3::new(-3.0, 31.5, 31.5),
        DVec3::new(15.5, 15.5, 15.5),
        DVec3::Y,
        Projection::Perspective { fov_deg: 150.0 },
        256,
        256,
    )
    .unwrap();
    let mut auto = settings(Engine::ShearWarp, 1);
    auto.shearwarp.base_scale = BaseScale::Auto;
    auto.shearwarp.kernel = Kernel::Sinc { taps: 4 };
    let (_, sw) = sampar::render::render(&p, &camera, &tf, &auto, &|_, _| {}).unwrap();
    let mut em = auto;
    em.engine = Engine::Emulator;
    let (image, emulated) = sampar::render::render(&p, &camera, &tf, &em, &|_, _| {}).unwrap();
    let (s_sw, s_em) = (
        sw.engine_counters.base_scale().unwrap(),
        emulated.engine_counters.base_scale().unwrap(),
    );
    assert!(s_em < s_sw, "auto: shear-warp {s_sw}, emulator {s_em}");
    // The scale the emulator refuses is refused when asked for, and the one it took gives the
    // direct engine's bits.
    em.shearwarp.base_scale = BaseScale::Fixed(s_sw);
    let err = sampar::render::render(&p, &camera, &tf, &em, &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("lower --base-scale"), "{err}");
    let mut direct = auto;
    direct.shearwarp.base_scale = BaseScale::Fixed(s_em);
    assert!(same_bits(&image, &render_with(&p, &camera, &tf, &direct)));
}
