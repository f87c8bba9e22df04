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
//! The plots use plotters for the drawing primitives only, without any font feature: the SVG
//! carries its text as `<text>` elements (the viewer's fonts draw them), and the PNG draws its
//! text with the small built-in bitmap font of this module, so that no font file is needed on
//! any machine. `docs/tradeoff.md` explains the choice.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::arith::{Arith, FixedFormat};
use crate::camera::Camera;
use crate::experiments::{self, max_abs_error, psnr, rmse, PaperConfig};
use crate::kernel::Kernel;
use crate::output::{write_atomically, Image};
use crate::pyramid::Pyramid;
use crate::raycast::RaycastSettings;
use crate::render::{self, Engine, RenderSettings};
use crate::shade::Shading;
use crate::shear::BaseScale;
use crate::shearwarp::ShearWarpSettings;
use crate::transfer::TransferFunction;
use crate::{Error, Result};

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
    ShearWarpMip,
    ShearWarpNoMip,
    ShearWarpFixed,
    /// Shear-warp with more than one base-plane ray per voxel (or `auto`).
    ShearWarpBaseScale,
    /// Shear-warp with sub-steps between slices (`--preintegrate`), at any base scale.
    ShearWarpPreintegrate,
    Emulator,
    /// The ray caster with one ray per pixel.
    Raycast,
    /// The ray caster with more than one ray per pixel.
    RaycastSupersampled,
}

impl Curve {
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

fn on_off(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

// ---------------------------------------------------------------------------------------------
// Measuring
// ---------------------------------------------------------------------------------------------

/// One measured configuration.
#[derive(Clone, Debug)]
pub struct Row {
    pub settings: RenderSettings,
    /// The timed renders (after the warm-up), in seconds.
    pub seconds: Vec<f64>,
    pub median_seconds: f64,
    pub psnr_db: f64,
    pub rmse: f64,
    pub max_error: f64,
    /// No other row is both faster and more accurate (lower RMSE).
    pub pareto: bool,
}

/// Every row, the reference and what it cost.
#[derive(Clone, Debug)]
pub struct Report {
    pub rows: Vec<Row>,
    pub reference: RenderSettings,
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

/// The rows as CSV: [`CSV_HEADER`], then one line per row. Fields that do not apply to an
/// engine (the ray caster's step and rays for shear-warp, `N_p` but for the emulator) are
/// empty; the ray caster's kernel is `trilinear`.
pub fn csv(report: &Report) -> String {
    let mut s = format!("{CSV_HEADER}\n");
    for r in &report.rows {
        let st = &r.settings;
        let (kernel, mip, step, spp) = match st.engine {
            Engine::Raycast => (
                "trilinear".to_string(),
                st.raycast.mip,
                format!("{}", st.raycast.step),
                st.raycast.spp.to_string(),
            ),
            _ => (
                st.shearwarp.kernel.to_string(),
                st.shearwarp.mip,
                String::new(),
                String::new(),
            ),
        };
        let pipelines = if st.engine == Engine::Emulator {
            st.pipelines.to_string()
        } else {
            String::new()
        };
        s.push_str(&format!(
            "{},{kernel},{},{step},{spp},{pipelines},{:.6},{:.4},{:.6},{:.6},{},{},{},{},{}\n",
            st.engine.name(),
            on_off(mip),
            r.median_seconds,
            r.psnr_db,
            r.rmse,
            r.max_error,
            r.pareto,
            if st.engine == Engine::Raycast {
                "f64".to_string()
            } else {
                // The fixed-point widths as key=value pairs, without the CSV's commas.
                st.shearwarp.arith.name().replace(',', ";")
            },
            if st.engine == Engine::Raycast {
                String::new()
            } else {
                st.shearwarp.base_scale.name()
            },
            if st.engine == Engine::Raycast {
                String::new()
            } else {
                st.shearwarp.preintegrate.to_string()
            },
            on_off(st.shearwarp.shading.or(st.raycast.shading).is_some())
        ));
    }
    s
}

// ---------------------------------------------------------------------------------------------
// Plot
// ---------------------------------------------------------------------------------------------

/// Plot size in pixels.
pub const PLOT_SIZE: (u32, u32) = (1040, 600);
const LEFT: i32 = 112;
const RIGHT: i32 = 320;
const TOP: i32 = 52;
const BOTTOM: i32 = 64;
/// The bitmap font's pixel size in image pixels.
const FONT_SCALE: i32 = 2;
/// Font size of the SVG's text, in pixels (about the bitmap font's cap height and gap).
const SVG_FONT_PX: f64 = 15.0;

/// How text is drawn: as the backend's own text (SVG `<text>`) or with the built-in bitmap font.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum TextMode {
    Native,
    Bitmap,
}

/// A log-10 axis from `lo` to `hi` (decades) onto pixels `p0` to `p1`.
#[derive(Clone, Copy, Debug)]
struct LogAxis {
    lo: f64,
    hi: f64,
    p0: i32,
    p1: i32,
}

impl LogAxis {
    /// An axis covering the positive `values`, padded by a tenth of a decade, at least half a
    /// decade wide.
    fn covering(values: impl Iterator<Item = f64>, p0: i32, p1: i32) -> LogAxis {
        let logs: Vec<f64> = values
            .filter(|v| v.is_finite() && *v > 0.0)
            .map(f64::log10)
            .collect();
        let (mut lo, mut hi) = logs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 0.0);
        }
        if hi - lo < 0.5 {
            let mid = 0.5 * (lo + hi);
            (lo, hi) = (mid - 0.25, mid + 0.25);
        }
        let pad = 0.1 * (hi - lo).max(0.5);
        LogAxis {
            lo: lo - pad,
            hi: hi + pad,
            p0,
            p1,
        }
    }

    fn pixel(&self, value: f64) -> i32 {
        let v = value.max(1e-300).log10().clamp(self.lo, self.hi);
        let f = (v - self.lo) / (self.hi - self.lo);
        (self.p0 as f64 + f * (self.p1 - self.p0) as f64).round() as i32
    }

    /// Tick values: decades, or 1-2-5 steps when the axis spans under two decades (1-2-3-5 under
    /// one).
    fn ticks(&self) -> Vec<f64> {
        let mantissas: &[f64] = if self.hi - self.lo < 1.0 {
            &[1.0, 2.0, 3.0, 5.0]
        } else if self.hi - self.lo < 2.0 {
            &[1.0, 2.0, 5.0]
        } else {
            &[1.0]
        };
        let mut out = Vec::new();
        for e in (self.lo.floor() as i32)..=(self.hi.ceil() as i32) {
            for m in mantissas {
                let v = m * 10f64.powi(e);
                let l = v.log10();
                if l >= self.lo - 1e-9 && l <= self.hi + 1e-9 {
                    out.push(v);
                }
            }
        }
        out
    }
}

/// A tick value as short text: `0.05`, `2`, `1e-5`.
fn tick_text(v: f64) -> String {
    if (1e-4..1e4).contains(&v) {
        let decimals = (-v.log10().floor()).max(0.0) as usize;
        format!("{v:.decimals$}")
    } else {
        let e = v.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        if (m - 1.0).abs() < 1e-9 {
            format!("1e{e}")
        } else {
            format!("{m:.0}e{e}")
        }
    }
}

/// A label's height in pixels, with its descenders.
const LABEL_HEIGHT: i32 = (GLYPH_CAP + 2) * FONT_SCALE;

/// A pixel rectangle, `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Box2 {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl Box2 {
    fn around((x, y): (i32, i32), r: i32) -> Box2 {
        Box2 {
            x0: x - r,
            y0: y - r,
            x1: x + r + 1,
            y1: y + r + 1,
        }
    }

    fn overlaps(&self, o: &Box2) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }

    fn inside(&self, o: &Box2) -> bool {
        self.x0 >= o.x0 && self.x1 <= o.x1 && self.y0 >= o.y0 && self.y1 <= o.y1
    }
}

/// The top-left corner for the label `text` of the point `p`: the first of the places around
/// it (right above, right below, left above, left below, then further up and down) whose box
/// stays in `bounds` and covers nothing in `taken`; right above when none is free.
fn place_label(text: &str, (px, py): (i32, i32), taken: &[Box2], bounds: Box2) -> (i32, i32) {
    let (w, h) = (bitmap_text_width(text), LABEL_HEIGHT);
    let (right, left) = (px + 9, px - 9 - w);
    let (above, below) = (py - 7 - h, py + 7);
    let mut candidates = vec![
        (right, above),
        (right, below),
        (left, above),
        (left, below),
        (right, py - h / 2),
        (left, py - h / 2),
    ];
    for k in 1..=4 {
        for x in [right, left] {
            candidates.push((x, above - k * h));
            candidates.push((x, below + k * h));
        }
    }
    candidates
        .iter()
        .copied()
        .find(|&(x, y)| {
            let b = Box2 {
                x0: x,
                y0: y,
                x1: x + w,
                y1: y + h,
            };
            b.inside(&bounds) && !taken.iter().any(|t| t.overlaps(&b))
        })
        .unwrap_or(candidates[0])
}

type DrawResult<E> = std::result::Result<(), DrawingAreaErrorKind<E>>;

struct Canvas<'a, DB: DrawingBackend> {
    area: &'a DrawingArea<DB, Shift>,
    mode: TextMode,
}

impl<DB: DrawingBackend> Canvas<'_, DB> {
    fn line(
        &self,
        a: (i32, i32),
        b: (i32, i32),
        colour: RGBColor,
        width: u32,
    ) -> DrawResult<DB::ErrorType> {
        self.area
            .draw(&PathElement::new(vec![a, b], colour.stroke_width(width)))
    }

    fn rect(&self, a: (i32, i32), b: (i32, i32), colour: RGBColor) -> DrawResult<DB::ErrorType> {
        self.area.draw(&Rectangle::new([a, b], colour.filled()))
    }

    /// The point marker of `curve`: a filled disc, or a ring for shear-warp without mip levels
    /// (so that it shows around a coincident mip-on disc).
    fn marker(&self, curve: Curve, p: (i32, i32)) -> DrawResult<DB::ErrorType> {
        match curve {
            Curve::ShearWarpNoMip => {
                self.area
                    .draw(&Circle::new(p, 7, curve.colour().stroke_width(2)))
            }
            _ => self.area.draw(&Circle::new(p, 5, curve.colour().filled())),
        }
    }

    /// Text at `(x, y)` aligned by `h` and `v`; `vertical` turns it a quarter left (bottom to
    /// top), anchored at its centre.
    fn text(
        &self,
        text: &str,
        (x, y): (i32, i32),
        h: HPos,
        v: VPos,
        vertical: bool,
        colour: RGBColor,
    ) -> DrawResult<DB::ErrorType> {
        match self.mode {
            TextMode::Native => {
                let mut style = ("sans-serif", SVG_FONT_PX * 1.24)
                    .into_font()
                    .color(&colour)
                    .pos(Pos::new(h, v));
                if vertical {
                    style = style.transform(FontTransform::Rotate270);
                }
                self.area.draw_text(text, &style, (x, y))
            }
            TextMode::Bitmap => {
                let w = bitmap_text_width(text);
                let hgt = GLYPH_CAP * FONT_SCALE;
                let along = match h {
                    HPos::Left => 0,
                    HPos::Center => -w / 2,
                    HPos::Right => -w,
                };
                let across = match v {
                    VPos::Top => 0,
                    VPos::Center => -hgt / 2,
                    VPos::Bottom => -hgt,
                };
                // Font pixel (gx, gy) of a horizontal run goes to (x0 + gx, y0 + gy); turned a
                // quarter left, to (x0 + gy, y0 - gx).
                let mut pen = along;
                for c in text.chars() {
                    for (gy, row) in glyph(c).iter().enumerate() {
                        for (gx, b) in row.bytes().enumerate() {
                            if b != b'#' {
                                continue;
                            }
                            let (dx, dy) = (
                                pen + gx as i32 * FONT_SCALE,
                                across + gy as i32 * FONT_SCALE,
                            );
                            let (px, py) = if vertical {
                                (x + dy, y - dx - FONT_SCALE)
                            } else {
                                (x + dx, y + dy)
                            };
                            self.rect((px, py), (px + FONT_SCALE, py + FONT_SCALE), colour)?;
                        }
                    }
                    pen += GLYPH_ADVANCE * FONT_SCALE;
                }
                Ok(())
            }
        }
    }
}

/// Draws the plot: RMSE (log) against median time (log), every row a point in its family's
/// colour labelled with its kernel or step, the ray caster's steps joined, the Pareto front a
/// black line through ringed points, a legend by colour on the right.
fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    report: &Report,
    title: &str,
    mode: TextMode,
) -> DrawResult<DB::ErrorType> {
    let c = Canvas { area, mode };
    let (w, h) = (PLOT_SIZE.0 as i32, PLOT_SIZE.1 as i32);
    let (x0, x1, y0, y1) = (LEFT, w - RIGHT, TOP, h - BOTTOM);
    let grey = RGBColor(225, 225, 225);
    let ink = RGBColor(30, 30, 30);
    area.fill(&WHITE)?;
    let xa = LogAxis::covering(report.rows.iter().map(|r| r.median_seconds), x0, x1);
    let ya = LogAxis::covering(report.rows.iter().map(|r| r.rmse), y1, y0);
    // Grid and ticks.
    for t in xa.ticks() {
        let x = xa.pixel(t);
        c.line((x, y0), (x, y1), grey, 1)?;
        c.line((x, y1), (x, y1 + 6), ink, 1)?;
        c.text(
            &tick_text(t),
            (x, y1 + 10),
            HPos::Center,
            VPos::Top,
            false,
            ink,
        )?;
    }
    for t in ya.ticks() {
        let y = ya.pixel(t);
        c.line((x0, y), (x1, y), grey, 1)?;
        c.line((x0 - 6, y), (x0, y), ink, 1)?;
        c.text(
            &tick_text(t),
            (x0 - 10, y),
            HPos::Right,
            VPos::Center,
            false,
            ink,
        )?;
    }
    // Frame and titles.
    for (a, b) in [
        ((x0, y0), (x1, y0)),
        ((x1, y0), (x1, y1)),
        ((x1, y1), (x0, y1)),
        ((x0, y1), (x0, y0)),
    ] {
        c.line(a, b, ink, 1)?;
    }
    c.text(title, (x0, 18), HPos::Left, VPos::Center, false, ink)?;
    c.text(
        "median time per frame (s), log scale",
        ((x0 + x1) / 2, h - 18),
        HPos::Center,
        VPos::Center,
        false,
        ink,
    )?;
    c.text(
        "RMSE vs reference, log scale",
        (16, (y0 + y1) / 2),
        HPos::Center,
        VPos::Center,
        true,
        ink,
    )?;
    let at = |r: &Row| (xa.pixel(r.median_seconds), ya.pixel(r.rmse.max(1e-300)));
    // The ray caster's curves, joined in order of cost.
    for curve in [Curve::Raycast, Curve::RaycastSupersampled] {
        let mut pts: Vec<&Row> = report
            .rows
            .iter()
            .filter(|r| Curve::of(&r.settings) == curve)
            .collect();
        pts.sort_by(|a, b| a.median_seconds.total_cmp(&b.median_seconds));
        for pair in pts.windows(2) {
            c.line(at(pair[0]), at(pair[1]), curve.colour(), 2)?;
        }
    }
    // The Pareto front, fastest first.
    let mut front: Vec<&Row> = report.rows.iter().filter(|r| r.pareto).collect();
    front.sort_by(|a, b| a.median_seconds.total_cmp(&b.median_seconds));
    for pair in front.windows(2) {
        c.line(at(pair[0]), at(pair[1]), BLACK, 2)?;
    }
    for r in &front {
        area.draw(&Circle::new(at(r), 9, BLACK.stroke_width(2)))?;
    }
    // The points, then their labels where they do not cover another label or point.
    let pts: Vec<(i32, i32)> = report.rows.iter().map(at).collect();
    for (r, &p) in report.rows.iter().zip(&pts) {
        c.marker(Curve::of(&r.settings), p)?;
    }
    let mut taken: Vec<Box2> = pts.iter().map(|&(x, y)| Box2::around((x, y), 7)).collect();
    let mut placed: Vec<(String, (i32, i32))> = Vec::new();
    for (r, &p) in report.rows.iter().zip(&pts) {
        let text = point_label(&r.settings);
        // One label for coincident points of the same name (mip on and off, for example).
        if placed
            .iter()
            .any(|(t, q)| *t == text && (q.0 - p.0).abs() <= 12 && (q.1 - p.1).abs() <= 12)
        {
            continue;
        }
        let bounds = Box2 { x0, y0, x1, y1 };
        let at = place_label(&text, p, &taken, bounds);
        taken.push(Box2 {
            x0: at.0,
            y0: at.1,
            x1: at.0 + bitmap_text_width(&text),
            y1: at.1 + LABEL_HEIGHT,
        });
        placed.push((text.clone(), p));
        let colour = Curve::of(&r.settings).colour();
        c.text(&text, at, HPos::Left, VPos::Top, false, colour)?;
    }
    // Legend.
    let mut curves: Vec<Curve> = report.rows.iter().map(|r| Curve::of(&r.settings)).collect();
    curves.sort();
    curves.dedup();
    let lx = x1 + 18;
    let mut ly = y0 + 12;
    for curve in curves {
        c.marker(curve, (lx + 5, ly))?;
        c.text(
            curve.legend(),
            (lx + 22, ly),
            HPos::Left,
            VPos::Center,
            false,
            ink,
        )?;
        ly += 26;
    }
    area.draw(&Circle::new((lx + 5, ly), 9, BLACK.stroke_width(2)))?;
    c.text(
        "Pareto front",
        (lx + 22, ly),
        HPos::Left,
        VPos::Center,
        false,
        ink,
    )?;
    ly += 34;
    let notes = [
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
    ];
    for n in notes {
        c.text(
            &n,
            (lx, ly),
            HPos::Left,
            VPos::Center,
            false,
            RGBColor(90, 90, 90),
        )?;
        ly += 22;
    }
    area.present()
}

fn plot_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    format!("cannot draw the plot: {e}")
}

/// The plot as SVG text (text as `<text>` elements).
pub fn plot_svg(report: &Report, title: &str) -> Result<String> {
    let mut s = String::new();
    {
        let area = SVGBackend::with_string(&mut s, PLOT_SIZE).into_drawing_area();
        draw(&area, report, title, TextMode::Native)
            .map_err(|e| Error::InvalidSetting(plot_error(e)))?;
    }
    Ok(s)
}

/// The plot as 8-bit RGB pixels, row-major, [`PLOT_SIZE`] (text in the built-in bitmap font).
pub fn plot_rgb(report: &Report, title: &str) -> Result<Vec<u8>> {
    let (w, h) = PLOT_SIZE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let area = BitMapBackend::with_buffer(&mut buf, PLOT_SIZE).into_drawing_area();
        draw(&area, report, title, TextMode::Bitmap)
            .map_err(|e| Error::InvalidSetting(plot_error(e)))?;
    }
    Ok(buf)
}

/// Writes `tradeoff.csv`, `tradeoff.png` and `tradeoff.svg` into `dir` (which must exist),
/// each whole or not at all.
pub fn write_outputs(report: &Report, dir: &Path, title: &str) -> Result<()> {
    use std::io::Write;
    let text = csv(report);
    write_atomically(&dir.join("tradeoff.csv"), |f| {
        f.write_all(text.as_bytes()).map_err(|e| e.to_string())
    })?;
    let svg = plot_svg(report, title)?;
    write_atomically(&dir.join("tradeoff.svg"), |f| {
        f.write_all(svg.as_bytes()).map_err(|e| e.to_string())
    })?;
    let rgb = plot_rgb(report, title)?;
    write_atomically(&dir.join("tradeoff.png"), |f| {
        use image::ImageEncoder;
        let (w, h) = PLOT_SIZE;
        image::codecs::png::PngEncoder::new_with_quality(
            f,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| e.to_string())
    })
}

// ---------------------------------------------------------------------------------------------
// The bitmap font
// ---------------------------------------------------------------------------------------------

/// Rows from the top of a glyph to its baseline (the cap height).
const GLYPH_CAP: i32 = 7;
/// Horizontal advance per character, in font pixels (5 wide and a gap).
const GLYPH_ADVANCE: i32 = 6;

/// The width of `text` in the bitmap font, in image pixels.
fn bitmap_text_width(text: &str) -> i32 {
    let n = text.chars().count() as i32;
    (n * GLYPH_ADVANCE - 1).max(0) * FONT_SCALE
}

/// The rows of `c` (5 columns, `#` set; 7 rows to the baseline, 2 more for descenders). An
/// unknown character is an empty box.
#[rustfmt::skip]
fn glyph(c: char) -> &'static [&'static str] {
    match c {
        ' ' => &[],
        '0' => &[".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."],
        '1' => &["..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."],
        '2' => &[".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"],
        '3' => &["#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###."],
        '4' => &["...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."],
        '5' => &["#####", "#....", "####.", "....#", "....#", "#...#", ".###."],
        '6' => &["..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###."],
        '7' => &["#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."],
        '8' => &[".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."],
        '9' => &[".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##.."],
        'a' => &[".....", ".....", ".###.", "....#", ".####", "#...#", ".####"],
        'b' => &["#....", "#....", "####.", "#...#", "#...#", "#...#", "####."],
        'c' => &[".....", ".....", ".###.", "#....", "#....", "#...#", ".###."],
        'd' => &["....#", "....#", ".####", "#...#", "#...#", "#...#", ".####"],
        'e' => &[".....", ".....", ".###.", "#...#", "#####", "#....", ".###."],
        'f' => &["..##.", ".#..#", ".#...", "###..", ".#...", ".#...", ".#..."],
        'g' => &[".....", ".....", ".####", "#...#", "#...#", ".####", "....#", "....#", ".###."],
        'h' => &["#....", "#....", "#.##.", "##..#", "#...#", "#...#", "#...#"],
        'i' => &["..#..", ".....", ".##..", "..#..", "..#..", "..#..", ".###."],
        'j' => &["...#.", ".....", "..##.", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##.."],
        'k' => &["#....", "#....", "#..#.", "#.#..", "##...", "#.#..", "#..#."],
        'l' => &[".##..", "..#..", "..#..", "..#..", "..#..", "..#..", ".###."],
        'm' => &[".....", ".....", "##.#.", "#.#.#", "#.#.#", "#.#.#", "#.#.#"],
        'n' => &[".....", ".....", "#.##.", "##..#", "#...#", "#...#", "#...#"],
        'o' => &[".....", ".....", ".###.", "#...#", "#...#", "#...#", ".###."],
        'p' => &[".....", ".....", "####.", "#...#", "#...#", "#...#", "####.", "#....", "#...."],
        'q' => &[".....", ".....", ".####", "#...#", "#...#", "#...#", ".####", "....#", "....#"],
        'r' => &[".....", ".....", "#.##.", "##..#", "#....", "#....", "#...."],
        's' => &[".....", ".....", ".####", "#....", ".###.", "....#", "####."],
        't' => &[".#...", ".#...", "###..", ".#...", ".#...", ".#..#", "..##."],
        'u' => &[".....", ".....", "#...#", "#...#", "#...#", "#..##", ".##.#"],
        'v' => &[".....", ".....", "#...#", "#...#", "#...#", ".#.#.", "..#.."],
        'w' => &[".....", ".....", "#...#", "#...#", "#.#.#", "#.#.#", ".#.#."],
        'x' => &[".....", ".....", "#...#", ".#.#.", "..#..", ".#.#.", "#...#"],
        'y' => &[".....", ".....", "#...#", "#...#", "#...#", ".####", "....#", "...#.", ".##.."],
        'z' => &[".....", ".....", "#####", "...#.", "..#..", ".#...", "#####"],
        'A' => &[".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"],
        'E' => &["#####", "#....", "#....", "####.", "#....", "#....", "#####"],
        'M' => &["#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#"],
        'N' => &["#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#"],
        'P' => &["####.", "#...#", "#...#", "####.", "#....", "#....", "#...."],
        'R' => &["####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#"],
        'S' => &[".####", "#....", "#....", ".###.", "....#", "....#", "####."],
        'T' => &["#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#.."],
        '.' => &[".....", ".....", ".....", ".....", ".....", ".##..", ".##.."],
        ',' => &[".....", ".....", ".....", ".....", ".....", ".##..", "..#..", ".#..."],
        '-' => &[".....", ".....", ".....", ".###.", "....."],
        '+' => &[".....", "..#..", "..#..", "#####", "..#..", "..#.."],
        '=' => &[".....", ".....", "#####", ".....", "#####"],
        '_' => &[".....", ".....", ".....", ".....", ".....", ".....", ".....", "#####"],
        '^' => &["..#..", ".#.#.", "#...#"],
        ':' => &[".....", ".##..", ".##..", ".....", ".##..", ".##.."],
        '/' => &["....#", "...#.", "...#.", "..#..", ".#...", ".#...", "#...."],
        '(' => &["...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#."],
        ')' => &[".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#..."],
        _ => &["#####", "#...#", "#...#", "#...#", "#...#", "#...#", "#####"],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_five_wide() {
        for c in (' '..='~').chain(['?']) {
            for row in glyph(c) {
                assert_eq!(row.len(), 5, "{c:?}");
            }
            assert!(glyph(c).len() <= 9, "{c:?}");
        }
    }

    #[test]
    fn ticks_and_their_text() {
        assert_eq!(tick_text(0.05), "0.05");
        assert_eq!(tick_text(2.0), "2");
        assert_eq!(tick_text(1e-5), "1e-5");
        assert_eq!(tick_text(5e-4), "0.0005");
        assert_eq!(tick_text(2e-5), "2e-5");
        let a = LogAxis {
            lo: -2.1,
            hi: -0.9,
            p0: 0,
            p1: 100,
        };
        let ticks = a.ticks();
        let want = [0.01, 0.02, 0.05, 0.1];
        assert_eq!(ticks.len(), want.len(), "{ticks:?}");
        for (t, w) in ticks.iter().zip(want) {
            assert!((t / w - 1.0).abs() < 1e-12, "{ticks:?}");
        }
    }

    #[test]
    fn median_odd_and_even() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
