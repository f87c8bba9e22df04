//! The speed/accuracy trade of every knob (`sampar-cli tradeoff`).
//!
//! [`grid`] lists the configurations: the shear-warp engine with each kernel, mip levels on and
//! off; the emulator (same bits as shear-warp, so its time is the cost of emulating the
//! hardware); the ray caster at three steps with one ray per pixel, and at the finest step with
//! 2x2 rays. [`run`] renders each once to warm up (that image is the one measured: every engine
//! is deterministic), then `runs` more times for the median time, and compares the image with
//! one supersampled ray-cast reference ([`reference_settings`], the same as the `paper`
//! command's). [`pareto_front`] marks the configurations no other one beats on both time and
//! error; [`write_outputs`] writes the CSV and the plot as PNG and SVG.
//!
//! The plots are drawn by plotters (`ChartBuilder`, log axes) with the font embedded from
//! `assets/fonts/`, so that no system font is needed on any machine (`plot`).

use std::path::Path;

use plotters::style::RGBColor;
use serde::Serialize;

use crate::experiments::{self, PaperConfig};
use crate::on_off;
use crate::plot::{self, Point, ScatterPlot, Series};
use sampar_core::data::pyramid::Pyramid;
use sampar_core::datapath::kernel::Kernel;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::geometry::camera::Camera;
use sampar_core::metrics::{max_abs_error, psnr, rmse};
use sampar_core::output::{write_bytes_atomically, write_png_rgb8, Image};
use sampar_core::render::{self, Engine, RenderSettings};
use sampar_core::settings::BaseScale;
use sampar_core::settings::RaycastSettings;
use sampar_core::settings::Shading;
use sampar_core::settings::ShearWarpSettings;
use sampar_core::settings::{Arith, FixedFormat};
use sampar_core::{Error, Result};

/// The emulator's pipelines in the grid (the paper's `N_p = 4` for 256^3 at 30 Hz).
pub const EMULATOR_PIPELINES: usize = 4;

/// The CSV header.
pub const CSV_HEADER: &str = "engine,kernel,mip,step,spp,pipelines,median_seconds,psnr_db,rmse,\
max_error,pareto,arith,base_scale,preintegrate,shade";

// ---------------------------------------------------------------------------------------------
// The grid
// ---------------------------------------------------------------------------------------------

fn shearwarp(kernel: Kernel, mip: bool, threads: Option<usize>) -> RenderSettings {
    fixed(kernel, mip, Arith::F32, threads)
}

/// Shear-warp lagrange2, mip on, with `scale` base-plane rays per voxel.
fn scaled(scale: BaseScale, threads: Option<usize>) -> RenderSettings {
    let mut s = shearwarp(Kernel::Lagrange2, true, threads);
    s.shearwarp.base_scale = scale;
    s
}

/// Shear-warp lagrange2, mip on, base scale `scale`, with `n` sub-steps per slice step.
fn preintegrated(scale: BaseScale, n: u32, threads: Option<usize>) -> RenderSettings {
    let mut s = scaled(scale, threads);
    s.shearwarp.preintegrate = n;
    s
}

fn fixed(kernel: Kernel, mip: bool, arith: Arith, threads: Option<usize>) -> RenderSettings {
    RenderSettings {
        engine: Engine::ShearWarp,
        shearwarp: ShearWarpSettings {
            kernel,
            mip,
            arith,
            // The other knobs are measured on the paper's base plane and slices.
            base_scale: BaseScale::Fixed(1),
            preintegrate: 1,
            ..Default::default()
        },
        threads,
        ..Default::default()
    }
}

fn emulator(threads: Option<usize>) -> RenderSettings {
    RenderSettings {
        engine: Engine::Emulator,
        shearwarp: ShearWarpSettings {
            kernel: Kernel::Lagrange2,
            mip: true,
            base_scale: BaseScale::Fixed(1),
            preintegrate: 1,
            ..Default::default()
        },
        pipelines: EMULATOR_PIPELINES,
        threads,
        ..Default::default()
    }
}

fn raycast(step: f64, spp: usize, threads: Option<usize>) -> RenderSettings {
    RenderSettings {
        engine: Engine::Raycast,
        raycast: RaycastSettings {
            step,
            spp,
            mip: false,
            ..Default::default()
        },
        threads,
        ..Default::default()
    }
}

/// The configurations measured. Full: shear-warp with nearest, lagrange2, lagrange3, box3 and
/// sinc4, each with mip levels on and off; the emulator with lagrange2, mip on, `N_p = 4`; the
/// ray caster at steps 2, 1 and 0.5 with one ray per pixel and at step 0.5 with 2x2 rays;
/// shear-warp lagrange2 in fixed point with the default and with narrow widths; shear-warp
/// lagrange2 with 2, 3 and 4 base-plane rays per voxel and `auto`; shear-warp lagrange2 with
/// 2 and 4 sub-steps per slice step (`--preintegrate`) at base scale 1, 2, 3 and 4 at `auto`,
/// and 4 at scale 3 (27). Every
/// row but those uses the paper's base plane (scale 1) and its slices alone.
/// Quick: shear-warp nearest and lagrange3 (mip on), the emulator, the ray caster at steps 2
/// and 1, shear-warp at base scale 2, and at scale 1 with 4 sub-steps (7).
pub fn grid(quick: bool, threads: Option<usize>) -> Vec<RenderSettings> {
    if quick {
        return vec![
            shearwarp(Kernel::Nearest, true, threads),
            shearwarp(Kernel::Lagrange3, true, threads),
            emulator(threads),
            raycast(2.0, 1, threads),
            raycast(1.0, 1, threads),
            scaled(BaseScale::Fixed(2), threads),
            preintegrated(BaseScale::Fixed(1), 4, threads),
        ];
    }
    let kernels = [
        Kernel::Nearest,
        Kernel::Lagrange2,
        Kernel::Lagrange3,
        Kernel::Box3,
        Kernel::Sinc { taps: 4 },
    ];
    let mut out = Vec::new();
    for mip in [true, false] {
        for k in kernels {
            out.push(shearwarp(k, mip, threads));
        }
    }
    out.push(emulator(threads));
    // The arithmetic: the default fixed-point widths, and a narrow datapath.
    out.push(fixed(
        Kernel::Lagrange2,
        true,
        Arith::Fixed(FixedFormat::default()),
        threads,
    ));
    let narrow = FixedFormat {
        weight: 6,
        acc: 6,
        color: 8,
        trans: 10,
        ..FixedFormat::default()
    };
    out.push(fixed(
        Kernel::Lagrange2,
        true,
        Arith::Fixed(narrow),
        threads,
    ));
    for scale in [2, 3, 4] {
        out.push(scaled(BaseScale::Fixed(scale), threads));
    }
    out.push(scaled(BaseScale::Auto, threads));
    for (scale, sub_steps) in [
        (BaseScale::Fixed(1), &[2, 4][..]),
        (BaseScale::Auto, &[2, 3, 4][..]),
        (BaseScale::Fixed(3), &[4][..]),
    ] {
        for &n in sub_steps {
            out.push(preintegrated(scale, n, threads));
        }
    }
    for step in [2.0, 1.0, 0.5] {
        out.push(raycast(step, 1, threads));
    }
    out.push(raycast(0.5, 2, threads));
    out
}

/// `configs` and `reference` with gradient shading `shading` on (`--shade on`): every
/// configuration and the reference lit alike, the emulator's rows dropped (it does not shade).
pub fn shaded(
    configs: Vec<RenderSettings>,
    reference: RenderSettings,
    shading: Shading,
) -> (Vec<RenderSettings>, RenderSettings) {
    let light = |mut s: RenderSettings| {
        s.shearwarp.shading = Some(shading);
        s.raycast.shading = Some(shading);
        s
    };
    (
        configs
            .into_iter()
            .filter(|s| s.engine != Engine::Emulator)
            .map(light)
            .collect(),
        light(reference),
    )
}

/// The reference: the `paper` command's (ray caster in `f64`, step 0.25 voxel, no mip levels,
/// 4x4 rays per pixel, or 2x2 when `quick`).
pub fn reference_settings(quick: bool, threads: Option<usize>) -> RenderSettings {
    experiments::reference_settings(&PaperConfig {
        size: 0,
        quick,
        threads,
    })
}

/// The family a configuration belongs to: one colour and one legend entry each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Curve {
    /// Shear-warp with mip levels, `f32`.
    ShearWarpMip,
    /// Shear-warp without mip levels, `f32`.
    ShearWarpNoMip,
    /// Shear-warp in fixed point.
    ShearWarpFixed,
    /// Shear-warp with more than one base-plane ray per voxel (or `auto`).
    ShearWarpBaseScale,
    /// Shear-warp with sub-steps between slices (`--preintegrate`), at any base scale.
    ShearWarpPreintegrate,
    /// The emulator with the grid's `N_p`.
    Emulator,
    /// The ray caster with one ray per pixel.
    Raycast,
    /// The ray caster with more than one ray per pixel.
    RaycastSupersampled,
}

impl Curve {
    /// Every family, in legend order.
    pub const ALL: [Curve; 8] = [
        Curve::ShearWarpMip,
        Curve::ShearWarpNoMip,
        Curve::ShearWarpFixed,
        Curve::ShearWarpBaseScale,
        Curve::ShearWarpPreintegrate,
        Curve::Emulator,
        Curve::Raycast,
        Curve::RaycastSupersampled,
    ];

    /// The family of `s`.
    pub fn of(s: &RenderSettings) -> Curve {
        match s.engine {
            Engine::ShearWarp if s.shearwarp.arith != Arith::F32 => Curve::ShearWarpFixed,
            Engine::ShearWarp if s.shearwarp.preintegrate > 1 => Curve::ShearWarpPreintegrate,
            Engine::ShearWarp if s.shearwarp.base_scale != BaseScale::Fixed(1) => {
                Curve::ShearWarpBaseScale
            }
            Engine::ShearWarp if s.shearwarp.mip => Curve::ShearWarpMip,
            Engine::ShearWarp => Curve::ShearWarpNoMip,
            Engine::Emulator => Curve::Emulator,
            Engine::Raycast if s.raycast.spp > 1 => Curve::RaycastSupersampled,
            Engine::Raycast => Curve::Raycast,
        }
    }

    /// The legend text.
    pub fn legend(self) -> &'static str {
        match self {
            Curve::ShearWarpMip => "shear-warp, mip on",
            Curve::ShearWarpNoMip => "shear-warp, mip off",
            Curve::ShearWarpFixed => "shear-warp, fixed point",
            Curve::ShearWarpBaseScale => "shear-warp, base scale",
            Curve::ShearWarpPreintegrate => "shear-warp, sub-steps",
            Curve::Emulator => "emulator, N_p 4",
            Curve::Raycast => "ray caster, 1 ray/px",
            Curve::RaycastSupersampled => "ray caster, 2x2 rays/px",
        }
    }

    fn colour(self) -> RGBColor {
        match self {
            Curve::ShearWarpMip => RGBColor(31, 119, 180),
            Curve::ShearWarpNoMip => RGBColor(255, 127, 14),
            Curve::ShearWarpFixed => RGBColor(140, 86, 75),
            Curve::ShearWarpBaseScale => RGBColor(23, 190, 207),
            Curve::ShearWarpPreintegrate => RGBColor(227, 119, 194),
            Curve::Emulator => RGBColor(44, 160, 44),
            Curve::Raycast => RGBColor(214, 39, 40),
            Curve::RaycastSupersampled => RGBColor(148, 103, 189),
        }
    }
}

/// A short name of a configuration, for progress and logs.
pub fn label(s: &RenderSettings) -> String {
    match s.engine {
        Engine::Raycast => format!(
            "raycast step {} spp {}{}",
            s.raycast.step,
            s.raycast.spp,
            if s.raycast.mip { " mip on" } else { "" }
        ),
        Engine::ShearWarp => format!(
            "shearwarp {} mip {} {} base scale {} preintegrate {}",
            s.shearwarp.kernel,
            on_off(s.shearwarp.mip),
            s.shearwarp.arith.name(),
            s.shearwarp.base_scale.name(),
            s.shearwarp.preintegrate
        ),
        Engine::Emulator => format!(
            "emulator {} mip {} N_p {}",
            s.shearwarp.kernel,
            on_off(s.shearwarp.mip),
            s.pipelines
        ),
    }
}

/// The text next to a point in the plot: the kernel, or the ray caster's step.
fn point_label(s: &RenderSettings) -> String {
    match s.engine {
        Engine::Raycast => format!("step {}", s.raycast.step),
        _ if s.shearwarp.preintegrate > 1 => format!(
            "S {} N {}",
            s.shearwarp.base_scale.name(),
            s.shearwarp.preintegrate
        ),
        _ if s.shearwarp.base_scale != BaseScale::Fixed(1) => {
            format!("S {}", s.shearwarp.base_scale.name())
        }
        _ if s.shearwarp.arith != Arith::F32 => match s.shearwarp.arith {
            Arith::Fixed(f) => format!("fixed {},{}", f.weight, f.acc),
            Arith::F32 => unreachable!(),
        },
        _ => s.shearwarp.kernel.to_string(),
    }
}

// ---------------------------------------------------------------------------------------------
// Measuring
// ---------------------------------------------------------------------------------------------

/// One measured configuration.
#[derive(Clone, Debug)]
pub struct Row {
    /// The configuration.
    pub settings: RenderSettings,
    /// The timed renders (after the warm-up), in seconds.
    pub seconds: Vec<f64>,
    /// Their median.
    pub median_seconds: f64,
    /// PSNR against the reference, in dB.
    pub psnr_db: f64,
    /// RMSE against the reference.
    pub rmse: f64,
    /// The largest channel difference from the reference.
    pub max_error: f64,
    /// No other row is both faster and more accurate (lower RMSE).
    pub pareto: bool,
}

/// Every row, the reference and what it cost.
#[derive(Clone, Debug)]
pub struct Report {
    /// One per configuration, in the grid's order.
    pub rows: Vec<Row>,
    /// The reference's settings.
    pub reference: RenderSettings,
    /// The reference's frame time.
    pub reference_seconds: f64,
    /// Timed renders per configuration.
    pub runs: usize,
}

/// The median of `values` (the mean of the middle two for an even count); NaN when empty.
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Pareto flags of `(time, error)` points, lower better on both: a point is on the front when
/// no other point is both strictly faster and strictly more accurate. Points with a NaN
/// coordinate are never on the front and never dominate.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<bool> {
    points
        .iter()
        .map(|&(t, e)| {
            !t.is_nan() && !e.is_nan() && !points.iter().any(|&(t2, e2)| t2 < t && e2 < e)
        })
        .collect()
}

/// How many renders [`run`] does for `configs` configurations and `runs` timed runs: the
/// reference, and a warm-up plus `runs` per configuration.
pub fn render_count(configs: usize, runs: usize) -> u64 {
    1 + (configs * (1 + runs)) as u64
}

/// Renders the reference once, then each configuration once to warm up (the image measured)
/// and `runs` more times for the median time. `before(label)` is called before every render.
pub fn run(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    configs: &[RenderSettings],
    reference: &RenderSettings,
    runs: usize,
    before: &dyn Fn(&str),
) -> Result<Report> {
    if runs == 0 {
        return Err(Error::InvalidSetting(
            "--runs 0: give at least one timed run".into(),
        ));
    }
    let quiet = |_: u64, _: u64| {};
    before(&format!("reference: {}", label(reference)));
    let (reference_image, stats) = render::render(pyramid, camera, tf, reference, &quiet)?;
    let reference_seconds = stats.render_seconds;
    let mut rows = Vec::with_capacity(configs.len());
    for settings in configs {
        let name = label(settings);
        before(&format!("{name} (warm-up)"));
        // One renderer per configuration: its one-time work is done before the timed frames.
        let renderer = render::Renderer::new(pyramid, tf, settings)?;
        renderer.prepare(camera)?;
        let (image, _) = renderer.render(camera, &quiet)?;
        let mut seconds = Vec::with_capacity(runs);
        for r in 0..runs {
            before(&format!("{name} (run {} of {runs})", r + 1));
            let (_, stats) = renderer.render(camera, &quiet)?;
            seconds.push(stats.render_seconds);
        }
        rows.push(measure(settings, seconds, &image, &reference_image)?);
    }
    mark_pareto(&mut rows);
    Ok(Report {
        rows,
        reference: *reference,
        reference_seconds,
        runs,
    })
}

fn measure(
    settings: &RenderSettings,
    seconds: Vec<f64>,
    image: &Image,
    reference: &Image,
) -> Result<Row> {
    Ok(Row {
        settings: *settings,
        median_seconds: median(&seconds),
        seconds,
        psnr_db: psnr(image, reference)?,
        rmse: rmse(image, reference)?,
        max_error: max_abs_error(image, reference)?,
        pareto: false,
    })
}

/// Sets every row's `pareto` flag from its median time and RMSE.
pub fn mark_pareto(rows: &mut [Row]) {
    let points: Vec<(f64, f64)> = rows.iter().map(|r| (r.median_seconds, r.rmse)).collect();
    for (row, on) in rows.iter_mut().zip(pareto_front(&points)) {
        row.pareto = on;
    }
}

// ---------------------------------------------------------------------------------------------
// CSV
// ---------------------------------------------------------------------------------------------

/// One line of the CSV, in [`CSV_HEADER`]'s order. Fields that do not apply to an engine are
/// empty (`None`).
#[derive(Serialize)]
struct CsvRow {
    engine: &'static str,
    kernel: String,
    mip: &'static str,
    /// As written by `Display` (`2`, not ryu's `2.0`), as the flags take it.
    step: Option<String>,
    spp: Option<usize>,
    pipelines: Option<usize>,
    median_seconds: f64,
    psnr_db: f64,
    rmse: f64,
    max_error: f64,
    pareto: bool,
    arith: String,
    base_scale: Option<String>,
    preintegrate: Option<u32>,
    shade: &'static str,
}

impl CsvRow {
    fn of(r: &Row) -> CsvRow {
        let st = &r.settings;
        let ray = st.engine == Engine::Raycast;
        CsvRow {
            engine: st.engine.name(),
            kernel: if ray {
                "trilinear".into()
            } else {
                st.shearwarp.kernel.to_string()
            },
            mip: on_off(if ray {
                st.raycast.mip
            } else {
                st.shearwarp.mip
            }),
            step: ray.then(|| st.raycast.step.to_string()),
            spp: ray.then_some(st.raycast.spp),
            pipelines: (st.engine == Engine::Emulator).then_some(st.pipelines),
            median_seconds: decimals(r.median_seconds, 6),
            psnr_db: decimals(r.psnr_db, 4),
            rmse: decimals(r.rmse, 6),
            max_error: decimals(r.max_error, 6),
            pareto: r.pareto,
            arith: if ray {
                "f64".into()
            } else {
                st.shearwarp.arith.name()
            },
            base_scale: (!ray).then(|| st.shearwarp.base_scale.name()),
            preintegrate: (!ray).then_some(st.shearwarp.preintegrate),
            shade: on_off(st.shearwarp.shading.or(st.raycast.shading).is_some()),
        }
    }
}

/// `x` rounded to `places` decimals, so that the CSV prints (shortest round trip) no more
/// digits than the measurement holds; infinities stay.
fn decimals(x: f64, places: i32) -> f64 {
    let scale = 10f64.powi(places);
    if x.is_finite() {
        (x * scale).round() / scale
    } else {
        x
    }
}

/// The rows as CSV ([`CSV_HEADER`], then one line per row), written by the `csv` crate, which
/// quotes what needs it (the fixed-point widths, `voxel=16,weight=12,...`). Fields that do not
/// apply to an engine (the ray caster's step and rays for shear-warp, `N_p` but for the
/// emulator) are empty; the ray caster's kernel is `trilinear`.
pub fn csv(report: &Report) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in &report.rows {
        w.serialize(CsvRow::of(r)).expect("CSV into memory");
    }
    String::from_utf8(w.into_inner().expect("CSV into memory")).expect("CSV is UTF-8")
}

// ---------------------------------------------------------------------------------------------
// Plot
// ---------------------------------------------------------------------------------------------

pub use crate::plot::PLOT_SIZE;

/// The plot's content: RMSE (log) against median time (log), every row a point in its family's
/// colour labelled with its kernel or step, the ray caster's steps joined, the Pareto front a
/// black line through ringed points, a legend by colour on the right.
fn scatter(report: &Report, title: &str) -> ScatterPlot {
    let curves = Curve::ALL;
    // A row equal to its reference (RMSE 0) sits at the floor of the axis, half the least
    // positive RMSE, rather than stretching a log axis over hundreds of decades.
    let floor = report
        .rows
        .iter()
        .map(|r| r.rmse)
        .filter(|&e| e > 0.0)
        .fold(f64::INFINITY, f64::min)
        / 2.0;
    ScatterPlot {
        title: title.to_string(),
        x_desc: "median time per frame (s), log scale".into(),
        y_desc: "RMSE vs reference, log scale".into(),
        series: curves
            .iter()
            .map(|&c| Series {
                name: c.legend().into(),
                colour: c.colour(),
                joined: matches!(c, Curve::Raycast | Curve::RaycastSupersampled),
                hollow: c == Curve::ShearWarpNoMip,
            })
            .collect(),
        points: report
            .rows
            .iter()
            .map(|r| Point {
                x: r.median_seconds,
                y: if r.rmse > 0.0 { r.rmse } else { floor },
                series: curves
                    .iter()
                    .position(|&c| c == Curve::of(&r.settings))
                    .expect("every curve is listed"),
                label: point_label(&r.settings),
                ringed: r.pareto,
            })
            .collect(),
        ring_name: "Pareto front".into(),
        notes: vec![
            "reference: ray caster".to_string(),
            format!(
                "step {}, {}x{} rays/px",
                report.reference.raycast.step,
                report.reference.raycast.spp,
                report.reference.raycast.spp
            ),
            format!(
                "median of {} run{}",
                report.runs,
                if report.runs == 1 { "" } else { "s" }
            ),
            "lower left is better".to_string(),
        ],
    }
}

/// The plot as SVG text (text as `<text>` elements).
pub fn plot_svg(report: &Report, title: &str) -> Result<String> {
    plot::svg(&scatter(report, title))
}

/// The plot as 8-bit RGB pixels, row-major, [`PLOT_SIZE`], its text drawn from the embedded
/// font.
pub fn plot_rgb(report: &Report, title: &str) -> Result<Vec<u8>> {
    plot::rgb(&scatter(report, title))
}

/// Writes `tradeoff.csv`, `tradeoff.png` and `tradeoff.svg` into `dir` (which must exist),
/// each whole or not at all.
pub fn write_outputs(report: &Report, dir: &Path, title: &str) -> Result<()> {
    let svg = plot_svg(report, title)?;
    let rgb = plot_rgb(report, title)?;
    write_bytes_atomically(&dir.join("tradeoff.csv"), csv(report).as_bytes())?;
    write_bytes_atomically(&dir.join("tradeoff.svg"), svg.as_bytes())?;
    let (w, h) = PLOT_SIZE;
    write_png_rgb8(&dir.join("tradeoff.png"), &rgb, w, h)
}
