//! Projection modes (`--mode composite|mip|minip|average`) in every engine,
//! and the mip-map option renamed `--pyramid`. Closed forms on volumes whose answer is known,
//! the same bits in every shear-warp lane, skip setting and thread count, the oracle and the
//! emulator, and the ray caster close to them.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/modes.rs`.

use glam::DVec3;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::output::Image;
use sampar::render::{self, Engine, RenderSettings};
use sampar::settings::ProjectionMode;
use sampar::{Pyramid, Volume};

use crate::common::*;

const MODES: [ProjectionMode; 3] = [
    ProjectionMode::Mip,
    ProjectionMode::Minip,
    ProjectionMode::Average,
];

fn settings(engine: Engine, mode: ProjectionMode) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.mode = mode;
    s.raycast.mode = mode;
    s
}

fn run(p: &Pyramid, camera: &Camera, tf: &TransferFunction, s: &RenderSettings) -> Image {
    render::render(p, camera, tf, s, &|_, _| {}).unwrap().0
}

/// Colour ramps with value (red up, blue down), opaque everywhere: compositing would stop at
/// the first sample, a projection mode must not.
fn opaque_ramp() -> TransferFunction {
    TransferFunction::new(
        vec![[0.0, 0.0, 0.2, 1.0, 1.0], [250.0, 1.0, 0.7, 0.0, 1.0]],
        1.0,
    )
    .unwrap()
}

/// The colour the transfer function gives `v`, as an opaque premultiplied pixel.
fn colour(tf: &TransferFunction, v: f32) -> [f32; 4] {
    let c = tf.evaluate(v as f64);
    [c[0] as f32, c[1] as f32, c[2] as f32, 1.0]
}

/// A parallel view down -z of a 9^3 volume whose image pixels sit on the voxel columns: pixel
/// (px, py) is the ray through voxel column (px, 8 - py).
fn column_camera() -> Camera {
    Camera::new(
        DVec3::new(4.0, 4.0, 40.0),
        DVec3::new(4.0, 4.0, 4.0),
        DVec3::Y,
        Projection::Parallel { scale: 4.5 },
        9,
        9,
    )
    .unwrap()
}

fn close(a: [f32; 4], b: [f32; 4], tol: f32) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn mip_and_minip_find_one_voxel_behind_opaque_ones() {
    let tf = opaque_ramp();
    for (mode, background, spot) in [
        (ProjectionMode::Mip, 0.0, 200.0),
        (ProjectionMode::Minip, 150.0, 10.0),
    ] {
        let v = Volume::from_fn_f32([9; 3], [1.0; 3], |i, j, k| {
            if (i, j, k) == (4, 4, 4) {
                spot
            } else {
                background
            }
        })
        .unwrap();
        let p = pyramid(v);
        let camera = column_camera();
        for engine in [Engine::ShearWarp, Engine::Emulator] {
            let image = run(&p, &camera, &tf, &settings(engine, mode));
            // The ray through the voxel takes its value exactly; the others the background's.
            let want = colour(&tf, spot);
            assert!(
                close(image.get(4, 4), want, 1e-3),
                "{engine:?} {mode:?}: {:?} vs {want:?}",
                image.get(4, 4)
            );
            for (x, y) in [(0, 0), (8, 8), (2, 6)] {
                assert!(
                    close(image.get(x, y), colour(&tf, background), 1e-3),
                    "{engine:?} {mode:?} ({x}, {y})"
                );
            }
        }
        // The ray caster with 9 equal steps over the 8 units: its fifth midpoint is the centre.
        let mut s = settings(Engine::Raycast, mode);
        s.raycast.step = 0.9;
        let image = run(&p, &camera, &tf, &s);
        assert!(
            close(image.get(4, 4), colour(&tf, spot), 1e-4),
            "raycast {mode:?}: {:?}",
            image.get(4, 4)
        );
        // Compositing the same opaque volume shows the front slice only.
        let front = run(
            &p,
            &camera,
            &tf,
            &settings(Engine::ShearWarp, ProjectionMode::Composite),
        );
        assert!(
            close(front.get(4, 4), colour(&tf, background), 1e-3),
            "composite {mode:?}"
        );
    }
}

#[test]
fn average_of_a_ramp_along_the_ray_is_its_middle() {
    // v = 10 k: the mean along a z ray over [0, 8] is 40 (trapezoid and midpoint rules alike).
    let v = Volume::from_fn_f32([9; 3], [1.0; 3], |_, _, k| 10.0 * k as f32).unwrap();
    let p = pyramid(v);
    let tf = opaque_ramp();
    let camera = column_camera();
    let want = colour(&tf, 40.0);
    for engine in [Engine::ShearWarp, Engine::Emulator, Engine::Raycast] {
        let image = run(&p, &camera, &tf, &settings(engine, ProjectionMode::Average));
        for (x, y) in [(4, 4), (0, 0), (8, 3)] {
            assert!(
                close(image.get(x, y), want, 1e-4),
                "{engine:?} ({x}, {y}): {:?} vs {want:?}",
                image.get(x, y)
            );
        }
    }
    // The maximum and minimum of the same ramp: its ends.
    for (mode, v) in [(ProjectionMode::Mip, 80.0), (ProjectionMode::Minip, 0.0)] {
        let image = run(&p, &camera, &tf, &settings(Engine::ShearWarp, mode));
        assert!(close(image.get(4, 4), colour(&tf, v), 1e-3), "{mode:?}");
    }
}

#[test]
fn rays_that_miss_the_volume_stay_transparent_in_every_mode() {
    let p = pyramid(smooth_blobs([12, 10, 14], [1.0; 3]));
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.3, 0.2, 1.0), false, 32);
    for mode in MODES {
        for engine in [Engine::ShearWarp, Engine::Emulator, Engine::Raycast] {
            let image = run(&p, &camera, &tf, &settings(engine, mode));
            // The framing camera leaves the corners outside the box.
            assert_eq!(image.get(0, 0), [0.0; 4], "{engine:?} {mode:?}");
            let hit = image.pixels().iter().filter(|q| q[3] == 1.0).count();
            let other = image
                .pixels()
                .iter()
                .filter(|q| q[3] != 1.0 && q[3] != 0.0)
                .count();
            assert!(hit > 200, "{engine:?} {mode:?}: {hit} pixels hit");
            // Only the warp's edge pixels mix hit and miss.
            assert!(
                other < hit / 2,
                "{engine:?} {mode:?}: {other} partial pixels"
            );
        }
    }
}

/// PSNR (peak 1) of the colour over the pixels that both images hit fully (alpha 1): the
/// box's silhouette, where the warp blends hit and miss pixels, is left out. Also the count.
fn interior_psnr(a: &Image, b: &Image) -> (f64, usize) {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (p, q) in a.pixels().iter().zip(b.pixels()) {
        if p[3] == 1.0 && q[3] == 1.0 {
            for c in 0..3 {
                sum += ((p[c] - q[c]) as f64).powi(2);
            }
            n += 1;
        }
    }
    (10.0 * (3.0 * n as f64 / sum).log10(), n)
}

#[test]
fn shear_warp_modes_agree_with_the_ray_caster() {
    let blobs = smooth_blobs([40, 36, 44], [1.0; 3]);
    let inverted = pyramid(
        Volume::from_fn_f32([40, 36, 44], [1.0; 3], |i, j, k| 1.0 - blobs.value(i, j, k)).unwrap(),
    );
    let p = pyramid(blobs);
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.3, 0.25, 1.0), false, 72);
    // Floors about 1 dB under what was measured over the 2024 interior pixels (MIP 46.98,
    // MinIP of the inverted blobs 48.14, mean 60.55 dB); a one-pixel shift gives 24-33 dB.
    for (mode, floor) in [
        (ProjectionMode::Mip, 46.0),
        (ProjectionMode::Minip, 47.0),
        (ProjectionMode::Average, 59.5),
    ] {
        // MinIP of the blobs would be their background: it looks at them upside down.
        let p = if mode == ProjectionMode::Minip {
            &inverted
        } else {
            &p
        };
        let sw = run(p, &camera, &tf, &settings(Engine::ShearWarp, mode));
        let mut s = settings(Engine::Raycast, mode);
        s.raycast.step = 0.25;
        let rc = run(p, &camera, &tf, &s);
        let (db, n) = interior_psnr(&sw, &rc);
        let (shifted_db, _) = interior_psnr(&shifted(&sw), &rc);
        assert!(n > 1500, "{mode:?}: {n} interior pixels");
        assert!(db > floor, "{mode:?}: {db:.2} dB");
        assert!(
            shifted_db < floor,
            "{mode:?}: the shift control gives {shifted_db:.2} dB"
        );
    }
}

#[test]
fn mip_flag_is_renamed_and_mode_is_checked_and_reported() {
    let msg = fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--mip",
            "on",
        ],
        &[
            "renamed to --pyramid",
            "for maximum intensity projection use --mode mip",
        ],
    );
    assert!(!msg.contains("unexpected argument"), "{msg}");
    // Bare, as VTK users type it.
    fails(
        &["render", "--scene", "blobs", "--scene-size", "8", "--mip"],
        &["renamed to --pyramid", "--mode mip"],
    );
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--mode",
            "maximum",
        ],
        &["--mode \"maximum\"", "composite, mip, minip or average"],
    );
    let dir = TempDir::new("modes-cli");
    let stats = dir.path("s.json");
    let out = dir.path("m.exr");
    sampar_cli::run(args(&[
        "render",
        "--scene",
        "blobs",
        "--scene-size",
        "16",
        "--size",
        "24,24",
        "--mode",
        "mip",
        "--pyramid",
        "off",
        "--quiet",
        "-o",
        out.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ]))
    .unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(json["settings"]["mode"], "mip");
    assert_eq!(json["settings"]["pyramid"], false);
    assert!(json["settings"].get("mip").is_none());
    assert_eq!(json["engine_counters"]["mode"], "mip");
    assert_eq!(json["engine_counters"]["pyramid"], false);
    // A projection mode skips nothing, and its counters say so: what the engine did, not
    // what was asked (`settings` keeps that: skipping on, 3 sub-steps by default).
    assert_eq!(json["engine_counters"]["skipped_empty"], 0);
    assert_eq!(json["engine_counters"]["skip"], false);
    assert_eq!(json["engine_counters"]["preintegrate"], 1);
    assert_eq!(json["settings"]["skip"], true);
    assert_eq!(json["settings"]["preintegrate"], 3);
}
