//! Helpers shared by the crate's white-box tests: a copy of the few of `tests/common.rs` that
//! they use.

use std::sync::Arc;

use glam::DVec3;

use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::{Camera, Projection};
use crate::output::Image;
use crate::render::{self, Engine, RenderSettings};
use crate::{Pyramid, Volume};

/// The tests' one seeded generator: proptest's ChaCha, the same numbers for the same seed on
/// every machine (`next_u64` and the rest through `proptest::prelude::Rng`).
pub(crate) fn seeded_rng(seed: u64) -> proptest::test_runner::TestRng {
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    proptest::test_runner::TestRng::from_seed(proptest::test_runner::RngAlgorithm::ChaCha, &bytes)
}

/// A number in `[0, 1)` from `rng` (53 random bits).
pub(crate) fn unit_f64(rng: &mut proptest::test_runner::TestRng) -> f64 {
    use proptest::prelude::Rng;
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// PSNR in dB of `a` against reference `b` over all four channels, peak 1
/// (`crate::metrics::psnr`, which refuses images of different sizes).
pub(crate) fn psnr(a: &Image, b: &Image) -> f64 {
    crate::metrics::psnr(a, b).expect("images of one size")
}

/// Root-mean-square difference over all four channels (`crate::metrics::rmse`).
pub(crate) fn rmse(a: &Image, b: &Image) -> f64 {
    crate::metrics::rmse(a, b).expect("images of one size")
}

/// A frame's engine counters as the `--stats` file writes them (`docs/stats.md`), for tests
/// that walk its fields by name.
pub(crate) fn counters_json(stats: &crate::render::RenderStats) -> serde_json::Value {
    serde_json::to_value(&stats.engine_counters).expect("counters serialise")
}

/// True when both images have the same size and hold the same bits.
pub(crate) fn same_bits(a: &Image, b: &Image) -> bool {
    (a.width(), a.height()) == (b.width(), b.height())
        && a.pixels()
            .iter()
            .zip(b.pixels())
            .all(|(p, q)| p.iter().zip(q).all(|(x, y)| x.to_bits() == y.to_bits()))
}

/// The vector lane types to compare with the scalar lanes: the portable sixteen lanes on every
/// machine (the kernels of every vector type at AVX-512's width), and AVX2 and AVX-512 where
/// the CPU has them; a lane type it lacks is named in the test output as skipped.
pub(crate) fn vector_lanes() -> Vec<crate::settings::LaneChoice> {
    use crate::settings::LaneChoice;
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

/// A smooth asymmetric test volume: off-centre Gaussian blobs as f32 in [0, 1].
pub(crate) fn smooth_blobs(dims: [usize; 3], spacing: [f64; 3]) -> Volume {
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
pub(crate) fn smooth_tf() -> TransferFunction {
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
pub(crate) fn view(volume: &Volume, direction: DVec3, parallel: bool, size: usize) -> Camera {
    Camera::framing(volume, Some(direction), parallel, 30.0, size, size).unwrap()
}

/// A camera at an explicit eye with the given projection.
pub(crate) fn camera_at(eye: DVec3, target: DVec3, projection: Projection, size: usize) -> Camera {
    let up = if (target - eye).normalize().cross(DVec3::Y).length() < 1e-3 {
        DVec3::Z
    } else {
        DVec3::Y
    };
    Camera::new(eye, target, up, projection, size, size).unwrap()
}

/// Renders with `settings` (engine and knobs), returning the image.
pub(crate) fn render_with(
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
pub(crate) fn reference(pyramid: &Pyramid, camera: &Camera, tf: &TransferFunction) -> Image {
    let mut s = RenderSettings {
        engine: Engine::Raycast,
        ..Default::default()
    };
    s.raycast.step = 0.25;
    render_with(pyramid, camera, tf, &s)
}

pub(crate) fn pyramid(volume: Volume) -> Pyramid {
    Pyramid::new(Arc::new(volume))
}

/// A CI-sized proptest configuration: `default` cases, or `PROPTEST_CASES` when set (proptest
/// reads that variable only for its own default configuration).
pub(crate) fn proptest_config(default: u32) -> proptest::test_runner::Config {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default);
    proptest::test_runner::Config {
        cases,
        ..Default::default()
    }
}
