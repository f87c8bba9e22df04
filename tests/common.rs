//! Helpers shared by the test modules.

use std::path::PathBuf;
use std::sync::Arc;

use glam::DVec3;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::output::Image;
use sampar::render::{self, Engine, RenderSettings};
use sampar::{Pyramid, Volume};

/// PSNR in dB of `a` against reference `b` over all four channels, peak 1
/// (`sampar::metrics::psnr`, which refuses images of different sizes).
/// The tests' one seeded generator: proptest's ChaCha, the same numbers for the same seed on
/// every machine (`next_u64` and the rest through `proptest::prelude::Rng`).
pub fn seeded_rng(seed: u64) -> proptest::test_runner::TestRng {
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    proptest::test_runner::TestRng::from_seed(proptest::test_runner::RngAlgorithm::ChaCha, &bytes)
}

/// A number in `[0, 1)` from `rng` (53 random bits).
pub fn unit_f64(rng: &mut proptest::test_runner::TestRng) -> f64 {
    use proptest::prelude::Rng;
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

pub fn psnr(a: &Image, b: &Image) -> f64 {
    sampar::metrics::psnr(a, b).expect("images of one size")
}

/// Root-mean-square difference over all four channels (`sampar::metrics::rmse`).
pub fn rmse(a: &Image, b: &Image) -> f64 {
    sampar::metrics::rmse(a, b).expect("images of one size")
}

/// A frame's engine counters as the `--stats` file writes them (`docs/stats.md`), for tests
/// that walk its fields by name.
pub fn counters_json(stats: &sampar::render::RenderStats) -> serde_json::Value {
    serde_json::to_value(&stats.engine_counters).expect("counters serialise")
}

/// True when both images have the same size and hold the same bits.
pub fn same_bits(a: &Image, b: &Image) -> bool {
    (a.width(), a.height()) == (b.width(), b.height())
        && a.pixels()
            .iter()
            .zip(b.pixels())
            .all(|(p, q)| p.iter().zip(q).all(|(x, y)| x.to_bits() == y.to_bits()))
}

/// A smooth asymmetric test volume: off-centre Gaussian blobs as f32 in [0, 1].
/// The vector lane types to compare with the scalar lanes: the portable sixteen lanes on every
/// machine (the kernels of every vector type at AVX-512's width), and AVX2 and AVX-512 where
/// the CPU has them; a lane type it lacks is named in the test output as skipped.
pub fn vector_lanes() -> Vec<sampar::settings::LaneChoice> {
    use sampar::settings::LaneChoice;
    let mut out = vec![LaneChoice::Portable];
    for (choice, name) in [(LaneChoice::Avx2, "AVX2"), (LaneChoice::Avx512, "AVX-512")] {
        if choice.available() {
            out.push(choice);
        } else {
            println!("skipped: the {name} lanes (this CPU lacks them); compared the others");
        }
    }
    out
}

pub fn smooth_blobs(dims: [usize; 3], spacing: [f64; 3]) -> Volume {
    let n = dims.map(|d| (d - 1).max(1) as f64);
    Volume::from_fn_f32(dims, spacing, |i, j, k| {
        let p = [i as f64 / n[0], j as f64 / n[1], k as f64 / n[2]];
        let g = |c: [f64; 3], r: f64| {
            let d2: f64 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
            (-d2 / (2.0 * r * r)).exp()
        };
        (g([0.35, 0.4, 0.6], 0.16)
            + 0.8 * g([0.7, 0.65, 0.3], 0.11)
            + 0.6 * g([0.6, 0.25, 0.25], 0.08)) as f32
    })
    .unwrap()
}

/// A transfer function for [`smooth_blobs`]: translucent, colour varying with value.
pub fn smooth_tf() -> TransferFunction {
    TransferFunction::new(
        vec![
            [0.05, 0.0, 0.0, 0.0, 0.0],
            [0.3, 0.2, 0.4, 0.9, 0.05],
            [0.6, 0.9, 0.6, 0.2, 0.2],
            [1.0, 1.0, 1.0, 0.8, 0.5],
        ],
        1.0,
    )
    .unwrap()
}

/// A camera looking at the volume's centre from `direction`, framing it.
pub fn view(volume: &Volume, direction: DVec3, parallel: bool, size: usize) -> Camera {
    Camera::framing(volume, Some(direction), parallel, 30.0, size, size).unwrap()
}

/// A camera at an explicit eye with the given projection.
pub fn camera_at(eye: DVec3, target: DVec3, projection: Projection, size: usize) -> Camera {
    let up = if (target - eye).normalize().cross(DVec3::Y).length() < 1e-3 {
        DVec3::Z
    } else {
        DVec3::Y
    };
    Camera::new(eye, target, up, projection, size, size).unwrap()
}

/// Renders with `settings` (engine and knobs), returning the image.
pub fn render_with(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &RenderSettings,
) -> Image {
    render::render(pyramid, camera, tf, settings, &|_, _| {})
        .unwrap()
        .0
}

/// The ray-cast reference with a fine step.
pub fn reference(pyramid: &Pyramid, camera: &Camera, tf: &TransferFunction) -> Image {
    let mut s = RenderSettings {
        engine: Engine::Raycast,
        ..Default::default()
    };
    s.raycast.step = 0.25;
    render_with(pyramid, camera, tf, &s)
}

pub fn pyramid(volume: Volume) -> Pyramid {
    Pyramid::new(Arc::new(volume))
}

/// A temporary directory, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("sampar-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        TempDir(dir)
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }

    /// The names of the files in the directory, sorted.
    pub fn files(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// 1024 slices of opacity 1e-4 each (3x3x1024), seen straight down the axis in parallel; the
/// exact alpha of the centre pixel is `1 - (1 - 1e-4)^1023` (1023 unit steps between the first
/// and last voxel centres).
pub struct FaintSlab {
    pub pyramid: Pyramid,
    pub tf: TransferFunction,
    pub camera: Camera,
    pub exact: f64,
}

pub fn faint_slab() -> FaintSlab {
    let v = Volume::from_fn_f32([3, 3, 1024], [1.0; 3], |_, _, _| 1.0).unwrap();
    FaintSlab {
        pyramid: pyramid(v),
        tf: TransferFunction::new(vec![[1.0, 1.0, 1.0, 1.0, 1e-4]], 1.0).unwrap(),
        camera: camera_at(
            DVec3::new(1.0, 1.0, -10.0),
            DVec3::new(1.0, 1.0, 500.0),
            Projection::Parallel { scale: 0.5 },
            3,
        ),
        exact: 1.0 - (1.0 - 1e-4f64).powi(1023),
    }
}

/// The image moved right by one pixel (the left column repeated): the control of the PSNR
/// floors, which a one-pixel shift must break.
pub fn shifted(image: &Image) -> Image {
    let (w, h) = (image.width(), image.height());
    let mut pixels = image.pixels().to_vec();
    for y in 0..h {
        for x in (1..w).rev() {
            pixels[y * w + x] = image.pixels()[y * w + x - 1];
        }
    }
    Image::from_pixels(w, h, pixels)
}

/// A CI-sized proptest configuration: `default` cases, or `PROPTEST_CASES` when set (proptest
/// reads that variable only for its own default configuration).
pub fn proptest_config(default: u32) -> proptest::test_runner::Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default);
    proptest::test_runner::Config {
        cases,
        ..Default::default()
    }
}

/// `sampar-cli` followed by `list`, as `run` takes its arguments.
pub fn args(list: &[&str]) -> Vec<String> {
    std::iter::once("sampar-cli")
        .chain(list.iter().copied())
        .map(String::from)
        .collect()
}

/// Runs `sampar-cli` with `list` and expects failure: status 2 (also from `main_with_args`), a
/// message containing every one of `needles`, and no debug dump of an error in it.
pub fn fails(list: &[&str], needles: &[&str]) -> String {
    let err = match sampar_cli::run(args(list)) {
        Ok(()) => panic!("{list:?} succeeded"),
        Err(e) => e,
    };
    assert_eq!(err.exit_code(), 2, "{list:?}: {err}");
    let message = err.to_string();
    for n in needles {
        assert!(
            message.contains(n),
            "{list:?}: message '{message}' lacks '{n}'"
        );
    }
    assert!(
        !message.contains("Error {") && !message.contains("kind:"),
        "{list:?}: a debug dump in '{message}'"
    );
    assert_eq!(sampar_cli::main_with_args(args(list)), 2);
    message
}
