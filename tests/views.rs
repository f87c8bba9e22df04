//! For any data: `--view +x|-x|+y|-y|+z|-z` puts the eye
//! on that side framing the volume, explicit camera flags win; `--window W,L` builds the grey
//! ramp of a radiology window. The anatomical views of oriented data: `orientation.rs`.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/views.rs`.

use sampar::datapath::transfer::TransferFunction;

use crate::common::*;

/// Renders the shell scene with `extra` flags and returns the camera `--stats` reports and
/// the image.
fn render(extra: &[&str]) -> (serde_json::Value, sampar::output::Image) {
    render_scene("shell", "32", extra)
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    [0, 1, 2].map(|i| v[i].as_f64().unwrap())
}

#[test]
fn axis_views_put_the_eye_on_that_side_and_frame_the_volume() {
    let centre = 15.5;
    for (view, axis, sign, up) in [
        ("+x", 0, 1.0, [0.0, 1.0, 0.0]),
        ("-x", 0, -1.0, [0.0, 1.0, 0.0]),
        ("+y", 1, 1.0, [0.0, 0.0, 1.0]),
        ("-y", 1, -1.0, [0.0, 0.0, 1.0]),
        ("+z", 2, 1.0, [0.0, 1.0, 0.0]),
        ("-z", 2, -1.0, [0.0, 1.0, 0.0]),
    ] {
        let (camera, image) = render(&["--view", view]);
        let eye = vec3(&camera["eye"]);
        for a in 0..3 {
            if a == axis {
                assert!(sign * (eye[a] - centre) > 40.0, "{view}: eye {eye:?}");
            } else {
                assert!(
                    (eye[a] - centre).abs() < 1e-9,
                    "{view}: eye {eye:?} off the axis"
                );
            }
        }
        assert_eq!(vec3(&camera["up"]), up, "{view}");
        // Framed: the volume covers the middle, and the border rows and columns stay empty.
        let (w, h) = (image.width(), image.height());
        assert!(
            image.get(w / 2, h / 2)[3] > 0.0,
            "{view}: nothing in the middle"
        );
        for x in 0..w {
            assert_eq!(image.get(x, 0)[3], 0.0, "{view}: the top row is not empty");
            assert_eq!(
                image.get(x, h - 1)[3],
                0.0,
                "{view}: the bottom row is not empty"
            );
        }
    }
    // Explicit flags win.
    let (camera, _) = render(&["--view", "+x", "--eye", "15.5,15.5,200", "--up", "1,0,0"]);
    assert_eq!(vec3(&camera["eye"]), [15.5, 15.5, 200.0]);
    assert_eq!(vec3(&camera["up"]), [1.0, 0.0, 0.0]);
    // Bad and not yet possible views.
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--view",
            "+w",
        ],
        &["--view \"+w\"", "+x, -x, +y, -y, +z or -z"],
    );
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--view",
            "anterior",
        ],
        &["anatomical views need a patient orientation", "--view +x"],
    );
}

#[test]
fn window_builds_the_grey_ramp_and_is_checked() {
    let tf = TransferFunction::window(400.0, 40.0).unwrap();
    assert_eq!(tf.evaluate(-160.0), [0.0; 4]);
    assert_eq!(tf.evaluate(-1000.0), [0.0; 4]);
    assert_eq!(tf.evaluate(240.0), [1.0; 4]);
    assert_eq!(tf.evaluate(3000.0), [1.0; 4]);
    let mid = tf.evaluate(40.0);
    assert!(mid.iter().all(|&c| (c - 0.5).abs() < 1e-12), "{mid:?}");
    for (w, l) in [
        (0.0, 40.0),
        (-5.0, 0.0),
        (f64::NAN, 0.0),
        (10.0, f64::INFINITY),
    ] {
        let e = TransferFunction::window(w, l).unwrap_err();
        assert!(e.to_string().contains("finite width above 0"), "{e}");
    }
    // Through the CLI: the window renders, its edges decide what shows; not with --tf.
    let (_, wide) = render(&["--window", "255,127.5"]);
    let (_, above) = render(&["--window", "10,400"]);
    assert!(
        wide.pixels().iter().any(|p| p[3] > 0.1),
        "a window over the data shows it"
    );
    assert!(
        above.pixels().iter().all(|p| p[3] == 0.0),
        "a window above the data shows nothing"
    );
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--window",
            "400,40",
            "--tf",
            "mri",
        ],
        &["--window builds the transfer function", "give one of them"],
    );
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--window",
            "0,40",
        ],
        &["--window 0,40", "finite width above 0"],
    );
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--window",
            "400",
        ],
        &["WIDTH,LEVEL"],
    );
}

#[test]
fn head_phantom_has_its_ellipsoids_in_hounsfield_units() {
    use sampar::data::procedural::{head_value, Scene};
    // Unit-cube positions: q = 2 p - 1.
    let at = |q: [f64; 3]| head_value(q.map(|x| 0.5 * (x + 1.0)));
    assert_eq!(at([0.0, 0.0, 0.0]), 40.0, "brain at the centre");
    assert_eq!(at([0.0, 0.9, 0.0]), 1000.0, "skull in front (+y anterior)");
    assert_eq!(at([0.0, 0.0, 0.8]), 1000.0, "skull on top (+z superior)");
    assert_eq!(at([0.95, 0.95, 0.95]), -1000.0, "air in the corner");
    assert_eq!(at([0.22, 0.0, 0.0]), 10.0, "the right ventricle (+x)");
    assert_eq!(at([-0.22, 0.0, 0.0]), 10.0, "the left ventricle");
    assert_eq!(at([0.0, 0.35, -0.15]), 70.0, "the frontal ellipsoid");
    assert_eq!(at([0.0, -0.606, 0.0]), 60.0, "a small posterior spot");
    // The head is longer front to back than side to side: y semi-axis 0.92 against 0.69.
    assert_eq!(at([0.0, -0.9, 0.0]), 1000.0);
    assert_eq!(at([0.9, 0.0, 0.0]), -1000.0);
    // The voxels record partial volume: far from every surface the value, across one a ramp
    // one voxel wide (no staircase for shading to light).
    use sampar::data::procedural::head_value_partial;
    let partial = |q: [f64; 3], voxel: f64| head_value_partial(q.map(|x| 0.5 * (x + 1.0)), voxel);
    assert_eq!(partial([0.0, 0.0, 0.0], 0.05), 40.0);
    assert_eq!(partial([0.95, 0.95, 0.95], 0.05), -1000.0);
    // Across the skull's outer surface at x = 0.69: air, half, bone (+2000 over -1000).
    assert_eq!(partial([0.75, 0.0, 0.0], 0.05), -1000.0);
    assert_eq!(partial([0.69, 0.0, 0.0], 0.05), 0.0);
    assert_eq!(partial([0.67, 0.0, 0.0], 0.01), 1000.0);
    let v = Scene::parse("head").unwrap().generate([33; 3]).unwrap();
    assert_eq!(v.voxel_type(), sampar::VoxelType::I16);
    assert_eq!(v.value(16, 16, 16), 40.0);
    let (lo, hi) = v.value_range();
    assert!(
        // The skull is thinner than a voxel of 33: partial volume keeps it a little under 1000.
        lo == -1000.0 && (900.0..=1060.0).contains(&hi),
        "{lo} .. {hi}"
    );
    // Rendered from the front with its preset: the skull shows.
    let (_, image) = render_scene("head", "96", &["--view", "+y"]);
    let (w, h) = (image.width(), image.height());
    assert!(image.get(w / 2, h / 2)[3] > 0.5, "the skull from the front");
}

/// Renders built-in `scene` at `size` voxels with `extra` flags at 48x48; returns the camera
/// `--stats` reports and the image.
fn render_scene(
    scene: &str,
    size: &str,
    extra: &[&str],
) -> (serde_json::Value, sampar::output::Image) {
    // A directory of its own per call: the tests of this file run in parallel.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = TempDir::new(&format!("views-{n}"));
    let out = dir.path("v.exr");
    let stats = dir.path("s.json");
    let mut list = vec![
        "render",
        "--scene",
        scene,
        "--scene-size",
        size,
        "--size",
        "48,48",
        "--quiet",
        "-o",
        out.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ];
    list.extend_from_slice(extra);
    sampar_cli::run(args(&list)).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    (
        json["camera"].clone(),
        sampar::output::Image::read_exr(&out).unwrap(),
    )
}

/// The crop box (`--crop`): samples only inside it, in every engine.
mod crop {
    use glam::DVec3;

    use sampar::datapath::transfer::TransferFunction;

    use sampar::geometry::camera::{Camera, Projection};
    use sampar::render::{self, Engine, RenderSettings};
    use sampar::settings::Crop;
    use sampar::{Pyramid, Volume};

    use crate::common::*;

    fn settings(engine: Engine, crop: Option<Crop>) -> RenderSettings {
        let mut s = RenderSettings {
            engine,
            threads: Some(2),
            ..Default::default()
        };
        s.shearwarp.crop = crop;
        s.raycast.crop = crop;
        s
    }

    fn run(
        p: &Pyramid,
        c: &Camera,
        tf: &TransferFunction,
        s: &RenderSettings,
    ) -> sampar::output::Image {
        render::render(p, c, tf, s, &|_, _| {}).unwrap().0
    }

    #[test]
    fn crop_hides_what_lies_outside_and_a_box_around_everything_changes_nothing() {
        // An opaque constant volume seen down -z in parallel, cropped to x >= 12: the pixels
        // left of x = 12 see nothing.
        let v = Volume::from_fn_f32([25, 25, 25], [1.0; 3], |_, _, _| 100.0).unwrap();
        let p = pyramid(v);
        let tf = TransferFunction::new(vec![[0.0, 1.0, 1.0, 1.0, 1.0]], 1.0).unwrap();
        let camera = Camera::new(
            DVec3::new(12.0, 12.0, 80.0),
            DVec3::new(12.0, 12.0, 12.0),
            DVec3::Y,
            Projection::Parallel { scale: 12.5 },
            25,
            25,
        )
        .unwrap();
        let crop = Crop::new([12.0, 100.0, -100.0, 100.0, -100.0, 100.0]).unwrap();
        for engine in [Engine::ShearWarp, Engine::Emulator, Engine::Raycast] {
            let image = run(&p, &camera, &tf, &settings(engine, Some(crop)));
            // Pixel x sits on world x (a unit per pixel).
            for y in [3, 12, 20] {
                assert_eq!(image.get(5, y)[3], 0.0, "{engine:?}: left of the crop");
                assert!(image.get(18, y)[3] > 0.99, "{engine:?}: inside the crop");
            }
            // A crop box holding the whole volume is no crop at all.
            let all = Crop::new([-1.0, 30.0, -1.0, 30.0, -1.0, 30.0]).unwrap();
            let a = run(&p, &camera, &tf, &settings(engine, Some(all)));
            let b = run(&p, &camera, &tf, &settings(engine, None));
            assert!(same_bits(&a, &b), "{engine:?}: a crop around everything");
        }
    }

    #[test]
    fn cropped_shear_warp_agrees_with_the_cropped_ray_caster() {
        let p = pyramid(smooth_blobs([40, 36, 44], [1.0; 3]));
        let tf = smooth_tf();
        let camera = view(p.base(), DVec3::new(0.3, 0.25, 1.0), false, 72);
        let crop = Crop::new([5.0, 30.0, 0.0, 25.0, 10.0, 40.0]).unwrap();
        let sw = run(&p, &camera, &tf, &settings(Engine::ShearWarp, Some(crop)));
        let mut s = settings(Engine::Raycast, Some(crop));
        s.raycast.step = 0.25;
        let rc = run(&p, &camera, &tf, &s);
        let db = psnr(&sw, &rc);
        // The uncropped image is far from the cropped reference: the crop is what matches.
        let whole = run(&p, &camera, &tf, &settings(Engine::ShearWarp, None));
        let control = psnr(&whole, &rc);
        assert!(
            db > 40.0 && control < db - 10.0,
            "cropped {db:.2} dB, uncropped {control:.2} dB"
        );
    }

    #[test]
    fn bad_crop_boxes_are_refused() {
        fails(
            &[
                "render",
                "--scene",
                "blobs",
                "--scene-size",
                "8",
                "--crop",
                "5,1,0,7,0,7",
            ],
            &["X0 <= X1", "world units"],
        );
        fails(
            &[
                "render",
                "--scene",
                "blobs",
                "--scene-size",
                "8",
                "--crop",
                "100,200,0,7,0,7",
            ],
            &["leaves nothing of the volume", "overlaps it"],
        );
        fails(
            &[
                "render",
                "--scene",
                "blobs",
                "--scene-size",
                "8",
                "--engine",
                "raycast",
                "--crop",
                "100,200,0,7,0,7",
            ],
            &["leaves nothing of the volume"],
        );
        fails(
            &[
                "render",
                "--scene",
                "blobs",
                "--scene-size",
                "8",
                "--crop",
                "1,2,3",
            ],
            &["X0,X1,Y0,Y1,Z0,Z1"],
        );
    }
}
