//! `--preintegrate N`, the value taken linear along each ray between its
//! samples at consecutive slices and every segment composited in `N` sub-steps. Every engine,
//! lane type and thread count gives the same bits; skipping stays exact where a segment crosses
//! a visible range between two transparent samples; sub-steps buy accuracy where the slices are
//! the error; `N = 1` is the plain slice sampling.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/preintegrate.rs`.

use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::output::Image;
use sampar::render::{self, Engine, RenderSettings, RenderStats};
use sampar::settings::BaseScale;
use sampar::{Kernel, Pyramid, Volume};

use crate::common::*;
use sampar::settings::LaneChoice;

fn settings(engine: Engine, n: u32, scale: u32) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.preintegrate = n;
    s.shearwarp.base_scale = BaseScale::Fixed(scale);
    s
}

fn run(
    p: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    s: &RenderSettings,
) -> (Image, RenderStats) {
    render::render(p, camera, tf, s, &|_, _| {}).unwrap()
}

/// The control case of exact skipping with sub-steps: slices alternating between the two
/// transparent ends of a transfer function whose middle is visible, sampled on the slices
/// (nearest and lagrange2 read each slice alone in a parallel view down z). Every sample is
/// transparent and in a core, but the segments between them cross the visible middle: a skip
/// that looked at a slice's own samples only, not its neighbours', would lose them.
#[test]
fn segments_between_transparent_samples_of_different_ends_are_not_skipped() {
    let v = Volume::from_fn_f32(
        [16, 16, 16],
        [1.0; 3],
        |_, _, k| if k % 4 < 2 { 0.0 } else { 250.0 },
    )
    .unwrap();
    let p = pyramid(v);
    // Transparent below 50 and above 200, visible in between.
    let tf = TransferFunction::new(
        vec![
            [50.0, 0.0, 0.0, 0.0, 0.0],
            [125.0, 1.0, 1.0, 1.0, 0.5],
            [200.0, 0.0, 0.0, 0.0, 0.0],
        ],
        1.0,
    )
    .unwrap();
    let camera = camera_at(
        DVec3::new(7.5, 7.5, -40.0),
        DVec3::new(7.5, 7.5, 7.5),
        Projection::Parallel { scale: 10.0 },
        24,
    );
    for kernel in [Kernel::Nearest, Kernel::Lagrange2] {
        let alpha = |image: &Image| image.pixels().iter().map(|q| q[3]).fold(0.0f32, f32::max);
        let mut plain = settings(Engine::ShearWarp, 1, 1);
        plain.shearwarp.kernel = kernel;
        assert_eq!(
            alpha(&run(&p, &camera, &tf, &plain).0),
            0.0,
            "{kernel:?}: the slices alone are transparent"
        );
        let mut s = plain;
        s.shearwarp.preintegrate = 4;
        let (on, stats) = run(&p, &camera, &tf, &s);
        assert!(
            alpha(&on) > 0.5,
            "{kernel:?}: the segments are visible: alpha {}",
            alpha(&on)
        );
        let mut off = s;
        off.shearwarp.skip = false;
        assert!(
            same_bits(&on, &run(&p, &camera, &tf, &off).0),
            "{kernel:?}: skipping changed the image"
        );
        let mut scalar = s;
        scalar.shearwarp.lanes = LaneChoice::Scalar;
        assert!(
            same_bits(&on, &run(&p, &camera, &tf, &scalar).0),
            "{kernel:?}: scalar lanes"
        );
        // Slices 0 and 15 alone are skipped: each and its one neighbour lie in one core (0
        // in the low one, 250 in the high one: skipping tests every core, not only the one
        // that holds the data's minimum). Every other slice has a neighbour of the other end.
        assert_eq!(
            stats.engine_counters.shear_warp().unwrap().skipped_empty,
            2 * stats.samples / 16,
            "{kernel:?}"
        );
    }
}

/// Where the whole volume is empty but a few slices, skipping with sub-steps still skips the
/// empty runs (a slice is worked only where it or a neighbour may be visible).
#[test]
fn skipping_with_sub_steps_still_skips_empty_space() {
    let v = Volume::from_fn_f32(
        [32, 32, 32],
        [1.0; 3],
        |_, _, k| if k == 16 { 125.0 } else { 0.0 },
    )
    .unwrap();
    let p = pyramid(v);
    let tf = TransferFunction::new(
        vec![
            [50.0, 0.0, 0.0, 0.0, 0.0],
            [125.0, 1.0, 1.0, 1.0, 0.5],
            [200.0, 0.0, 0.0, 0.0, 0.0],
        ],
        1.0,
    )
    .unwrap();
    let camera = view(p.base(), DVec3::new(0.1, 0.2, -1.0), false, 32);
    let (on, stats) = run(&p, &camera, &tf, &settings(Engine::ShearWarp, 4, 1));
    let mut off = settings(Engine::ShearWarp, 4, 1);
    off.shearwarp.skip = false;
    assert!(same_bits(&on, &run(&p, &camera, &tf, &off).0));
    let samples = stats.samples as f64;
    let skipped = stats.engine_counters.shear_warp().unwrap().skipped_empty as f64;
    assert!(skipped > 0.7 * samples, "skipped {skipped} of {samples}");
}

#[test]
fn sub_steps_raise_the_psnr_against_the_ray_caster() {
    // The shell's surfaces cut by the slices, magnified: the slice spacing is the error.
    let p = pyramid(Scene::Shell.generate([48; 3]).unwrap());
    let tf = TransferFunction::preset("shell").unwrap();
    let centre = DVec3::from_array(p.base().centre());
    let camera = camera_at(
        centre + DVec3::new(40.0, 35.0, 100.0),
        centre,
        Projection::Perspective { fov_deg: 30.0 },
        96,
    );
    let reference = reference(&p, &camera, &tf);
    let db = |n: u32| {
        psnr(
            &run(&p, &camera, &tf, &settings(Engine::ShearWarp, n, 2)).0,
            &reference,
        )
    };
    let (one, two, four) = (db(1), db(2), db(4));
    // Floors 0.5 dB under the measured 35.81, 38.89, 39.72 dB; a one-pixel shift breaks them.
    let msg = format!("PSNR at N 1, 2, 4: {one:.2}, {two:.2}, {four:.2} dB");
    assert!(
        one > 35.3 && two > 38.4 && four > 39.2 && four > two,
        "{msg}"
    );
    let shifted_db = psnr(
        &shifted(&run(&p, &camera, &tf, &settings(Engine::ShearWarp, 4, 2)).0),
        &reference,
    );
    assert!(
        shifted_db < 35.0,
        "the control: a one-pixel shift gives {shifted_db:.2} dB; {msg}"
    );
}

#[test]
fn preintegrate_flag_is_checked_and_reported() {
    for bad in ["0", "17", "two", "2.5"] {
        fails(
            &[
                "render",
                "--scene",
                "blobs",
                "--scene-size",
                "8",
                "--preintegrate",
                bad,
            ],
            &["--preintegrate", "1 (off) to 16"],
        );
    }
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--engine",
            "raycast",
            "--preintegrate",
            "2",
        ],
        &["--preintegrate applies to --engine shearwarp and emulator"],
    );
    let dir = TempDir::new("preintegrate-stats");
    let stats = dir.path("s.json");
    let out = dir.path("a.exr");
    sampar_cli::run(args(&[
        "render",
        "--scene",
        "blobs",
        "--scene-size",
        "16",
        "--size",
        "24,24",
        "--preintegrate",
        "3",
        "--quiet",
        "-o",
        out.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ]))
    .unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(json["settings"]["preintegrate"], 3);
    assert_eq!(json["engine_counters"]["preintegrate"], 3);
}
