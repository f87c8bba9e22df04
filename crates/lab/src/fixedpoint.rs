//! Error against bits: the fixed-point datapath's accuracy as the widths shrink (§7 of the
//! paper, "fixed-point arithmetic analysis is essential for hardware").
//!
//! For each reference scene, the ray caster renders an `f64` supersampled reference, the
//! shear-warp engine renders in `f32`, and then in fixed point with the weight fraction bits (all
//! else wide) and then the accumulator fraction bits (all else wide) swept from 4 to 24. Each
//! image's PSNR against the reference is recorded, together with the smallest widths that stay
//! within 0.5 dB of `f32`. Last, both smallest widths are rendered together, which checks that
//! they still hold when combined.

use std::sync::Arc;

use glam::DVec3;

use sampar_core::data::procedural::Scene;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::geometry::camera::Camera;
use sampar_core::metrics::psnr;
use sampar_core::output::Image;
use sampar_core::render::{self, Engine, RenderSettings};
use sampar_core::settings::{Arith, FixedFormat};
use sampar_core::{Pyramid, Result, Volume};

/// The widths that are not being swept: wide enough not to limit the result.
pub fn wide_format() -> FixedFormat {
    FixedFormat {
        voxel: 16,
        weight: 24,
        acc: 24,
        acc_bits: 62,
        color: 24,
        trans: 28,
    }
}

/// The tolerance of "as good as f32", in dB.
pub const TOLERANCE_DB: f64 = 0.5;

/// The sweep of one scene.
#[derive(Clone, Debug)]
pub struct SceneSweep {
    /// The scene's name.
    pub name: String,
    /// PSNR of the `f32` datapath against the reference.
    pub f32_db: f64,
    /// `(bits, PSNR against the reference, PSNR against the f32 image)` with the weight
    /// fraction bits swept.
    pub weight: Vec<(u32, f64, f64)>,
    /// The same with the accumulator fraction bits swept.
    pub acc: Vec<(u32, f64, f64)>,
    /// The smallest widths within [`TOLERANCE_DB`] of `f32` (or `None` if none is).
    pub min_weight: Option<u32>,
    /// The same for the accumulator fraction bits.
    pub min_acc: Option<u32>,
    /// The PSNR with both smallest widths at once.
    pub combined_db: Option<f64>,
}

/// The bit widths swept.
pub const BITS: [u32; 11] = [4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24];

/// Sweeps one scene: `pyramid` seen by `camera` with `tf`. `threads` as in [`RenderSettings`].
pub fn sweep(
    name: &str,
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    threads: Option<usize>,
) -> Result<SceneSweep> {
    let mut reference = RenderSettings {
        engine: Engine::Raycast,
        threads,
        ..Default::default()
    };
    reference.raycast.step = 0.25;
    reference.raycast.spp = 3;
    let (reference, _) = render::render(pyramid, camera, tf, &reference, &|_, _| {})?;
    let image_with = |arith: Arith| -> Result<Image> {
        let mut s = RenderSettings {
            engine: Engine::ShearWarp,
            threads,
            ..Default::default()
        };
        s.shearwarp.arith = arith;
        // The arithmetic on the paper's base plane, as the README's figures were measured.
        s.shearwarp.base_scale = sampar_core::settings::BaseScale::Fixed(1);
        s.shearwarp.preintegrate = 1;
        Ok(render::render(pyramid, camera, tf, &s, &|_, _| {})?.0)
    };
    let float = image_with(Arith::F32)?;
    let f32_db = psnr(&float, &reference)?;
    let point = |b: u32, f: FixedFormat| -> Result<(u32, f64, f64)> {
        let image = image_with(Arith::Fixed(f))?;
        Ok((b, psnr(&image, &reference)?, psnr(&image, &float)?))
    };
    let weight = BITS
        .iter()
        .map(|&b| {
            point(
                b,
                FixedFormat {
                    weight: b,
                    ..wide_format()
                },
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let acc = BITS
        .iter()
        .map(|&b| {
            point(
                b,
                FixedFormat {
                    acc: b,
                    ..wide_format()
                },
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let smallest = |curve: &[(u32, f64, f64)]| {
        curve
            .iter()
            .find(|p| p.1 >= f32_db - TOLERANCE_DB)
            .map(|p| p.0)
    };
    let (min_weight, min_acc) = (smallest(&weight), smallest(&acc));
    let combined_db = match (min_weight, min_acc) {
        (Some(w), Some(a)) => {
            let f = FixedFormat {
                weight: w,
                acc: a,
                ..wide_format()
            };
            Some(point(0, f)?.1)
        }
        _ => None,
    };
    Ok(SceneSweep {
        name: name.to_string(),
        f32_db,
        weight,
        acc,
        min_weight,
        min_acc,
        combined_db,
    })
}

/// The reference scenes, `n` voxels per axis, perspective, `size` pixels square: the built-in
/// blobs (u8, as CT and MRI data are integers), the CT-like phantom (i16, HU) and the blobs as
/// `f32` in `[0, 1]` (as simulation data often are), where fraction bits are all the precision
/// there is.
pub fn reference_scenes(n: usize, size: usize, threads: Option<usize>) -> Result<Vec<SceneSweep>> {
    let blobs_tf = TransferFunction::preset("blobs")?;
    let unit_tf = TransferFunction::new(
        blobs_tf
            .points()
            .iter()
            .map(|p| [p[0] / 255.0, p[1], p[2], p[3], p[4]])
            .collect(),
        blobs_tf.unit(),
    )?;
    let unit = Volume::from_fn_f32([n, n, n], [1.0; 3], |i, j, k| {
        Scene::Blobs.value([n, n, n], i, j, k) / 255.0
    })?;
    let scenes = [
        (
            format!("blobs u8 {n}^3"),
            Scene::Blobs.generate([n, n, n])?,
            blobs_tf,
        ),
        (
            format!("phantom i16 {n}^3"),
            Scene::Phantom.generate([n, n, n])?,
            TransferFunction::preset("ct-bone")?,
        ),
        (format!("blobs f32 in [0,1] {n}^3"), unit, unit_tf),
    ];
    let mut out = Vec::new();
    for (name, volume, tf) in scenes {
        let direction = Some(DVec3::new(0.45, 0.35, 1.0));
        let camera = Camera::framing(&volume, direction, false, 30.0, size, size)?;
        let pyramid = Pyramid::new(Arc::new(volume));
        out.push(sweep(&name, &pyramid, &camera, &tf, threads)?);
    }
    Ok(out)
}

/// The sweeps as Markdown tables, one per scene: PSNR against the reference and against the
/// `f32` image for each swept width.
pub fn format_table(sweeps: &[SceneSweep]) -> String {
    let mut s = String::new();
    for sw in sweeps {
        s += &format!(
            "{}: f32 gives {:.2} dB against the reference\n\n",
            sw.name, sw.f32_db
        );
        s += "| fraction bits | weights: dB vs reference | dB vs f32 | accumulators: dB vs reference | dB vs f32 |\n";
        s += "| --- | --- | --- | --- | --- |\n";
        for (w, a) in sw.weight.iter().zip(&sw.acc) {
            s += &format!(
                "| {} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                w.0, w.1, w.2, a.1, a.2
            );
        }
        let show = |b: Option<u32>| b.map_or("none".to_string(), |b| format!("{b} bits"));
        let both = sw
            .combined_db
            .map_or("n/a".into(), |db| format!("{db:.2} dB"));
        s += &format!(
            "\nSmallest widths within {TOLERANCE_DB} dB of f32: weights {}, accumulators {}; both together: {both}\n\n",
            show(sw.min_weight),
            show(sw.min_acc)
        );
    }
    s
}
