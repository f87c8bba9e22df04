//! `sampar-cli tradeoff`: the speed/accuracy trade of every knob, measured on one scene and
//! plotted (`sampar_lab::tradeoff`).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use sampar_core::geometry::camera::Camera;
use sampar_core::Pyramid;
use sampar_lab::tradeoff;

use crate::{camera_for, load_input, transfer_for, CliError, RenderArgs};

/// The image side of `--quick` runs, at most.
const QUICK_SIZE: usize = 128;

/// Arguments of `sampar-cli tradeoff`: the scene, camera and transfer function flags of
/// `render` (its engine and kernel flags are ignored: the grid sets them), with a 256x256
/// default image.
#[derive(Args, Debug)]
#[command(mut_arg("size", |a| a.default_value("256,256")))]
pub struct TradeoffArgs {
    /// Output directory (created if missing): tradeoff.csv, tradeoff.png, tradeoff.svg.
    #[arg(long, default_value = "tradeoff-out")]
    out: PathBuf,
    /// A small grid (5 configurations), images of at most 128x128, a 2x2-ray reference and one
    /// timed run: seconds, for tests.
    #[arg(long)]
    quick: bool,
    /// Timed runs per configuration after the warm-up; the median is reported (default 3, or 1
    /// with --quick).
    #[arg(long)]
    runs: Option<usize>,
    #[command(flatten)]
    render: RenderArgs,
}

/// Measures the grid, writes the CSV and the plots into `--out`, and prints the table.
pub fn tradeoff_command(a: &TradeoffArgs) -> Result<(), CliError> {
    let wall = Instant::now();
    let r = &a.render;
    let runs = a.runs.unwrap_or(if a.quick { 1 } else { 3 });
    if runs == 0 {
        return Err(sampar_core::Error::InvalidSetting(
            "--runs 0: give at least one timed run".into(),
        )
        .into());
    }
    if r.options.threads == Some(0) {
        return Err(sampar_core::Error::InvalidSetting(
            "--threads 0: give at least one thread".into(),
        )
        .into());
    }
    // The grid measures compositing of the whole volume, knob by knob: flags that would
    // change what every row renders are refused rather than silently ignored.
    for (flag, given) in [
        ("--mode", r.options.mode.is_some()),
        ("--crop", r.options.crop.is_some()),
        ("--preintegrate", r.options.preintegrate.is_some()),
        ("--base-scale", r.options.base_scale.is_some()),
    ] {
        if given {
            return Err(sampar_core::Error::InvalidSetting(format!(
                "{flag} does not apply to tradeoff: its grid sets the knobs row by row and \
                 composites the whole volume; drop {flag}"
            ))
            .into());
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| sampar_core::Error::io(&a.out, e))?;
    // The scene, exactly as `render` would set it up.
    let input = load_input(&r.input)?;
    let mut camera = camera_for(r, &input.volume)?;
    if a.quick && (camera.width() > QUICK_SIZE || camera.height() > QUICK_SIZE) {
        camera = Camera::new(
            camera.eye(),
            camera.target(),
            camera.up(),
            camera.projection(),
            camera.width().min(QUICK_SIZE),
            camera.height().min(QUICK_SIZE),
        )?;
    }
    let tf = transfer_for(r, &input)?;
    // Shading (`--shade on`, or the transfer function's "shade"): the whole grid and its
    // reference lit alike, so that its cost and error are measured knob by knob.
    let shading = crate::shading_for(r, &tf)?;
    let [nx, ny, nz] = input.volume.dims();
    let name = match (&r.input.volume, &r.input.scene) {
        (Some(path), _) => path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ),
        (None, Some(scene)) => scene.clone(),
        (None, None) => "blobs".into(),
    };
    let pyramid = Pyramid::new(Arc::new(input.volume));
    let configs = tradeoff::grid(a.quick, r.options.threads);
    let reference = tradeoff::reference_settings(a.quick, r.options.threads);
    let (configs, reference) = match shading {
        Some(s) => tradeoff::shaded(configs, reference, s),
        None => (configs, reference),
    };
    // Progress: one tick per render.
    let show = !r.quiet && std::io::stderr().is_terminal();
    let bar = ProgressBar::with_draw_target(
        Some(tradeoff::render_count(configs.len(), runs)),
        if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} renders, {elapsed}: {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let started = std::sync::atomic::AtomicBool::new(false);
    let before = |what: &str| {
        // Every call after the first means a render has finished.
        if started.swap(true, std::sync::atomic::Ordering::Relaxed) {
            bar.inc(1);
        }
        bar.set_message(what.to_string());
    };
    let report = tradeoff::run(&pyramid, &camera, &tf, &configs, &reference, runs, &before);
    bar.finish_and_clear();
    let report = report?;
    let title = format!(
        "{name} {nx}x{ny}x{nz}, {}x{} px{}: error against time",
        camera.width(),
        camera.height(),
        if shading.is_some() { ", shaded" } else { "" }
    );
    tradeoff::write_outputs(&report, &a.out, &title)?;
    print!("{}", tradeoff::csv(&report));
    if !r.quiet {
        eprintln!(
            "reference ({}) {:.2} s; {} configurations x (1 warm-up + {runs} run{}); wall time {:.1} s; wrote {}",
            tradeoff::label(&report.reference),
            report.reference_seconds,
            report.rows.len(),
            if runs == 1 { "" } else { "s" },
            wall.elapsed().as_secs_f64(),
            a.out.display()
        );
    }
    Ok(())
}
