//! `sampar-cli paper`: the paper's Fig. 10 experiments on procedural stand-ins, with their
//! error table against supersampled ray-cast references (`sampar_lab::experiments`).

use std::path::PathBuf;

use clap::Args;

use sampar_lab::experiments::{self, PaperConfig};

/// Arguments of `sampar-cli paper`.
#[derive(Args, Debug)]
pub struct PaperArgs {
    /// Output directory (created if missing): fig10a..f .exr/.png, fig10X-ref.png, table.md,
    /// table.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// Image side in pixels (default 256, or 96 with --quick).
    #[arg(long)]
    pub size: Option<usize>,
    /// Small volumes (32^3, 64^3, 64^3), 96-pixel images and 2x2 reference rays: seconds, for
    /// tests.
    #[arg(long)]
    pub quick: bool,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Runs the six experiments, writes their images and tables into `--out`, and prints the table
/// and the anti-aliasing margin.
pub fn paper_command(a: &PaperArgs) -> Result<(), crate::CliError> {
    let mut config = if a.quick {
        PaperConfig::quick()
    } else {
        PaperConfig::full(256)
    };
    if let Some(size) = a.size {
        config.size = size;
    }
    config.threads = a.threads;
    if config.threads == Some(0) {
        return Err(sampar_core::Error::InvalidSetting(
            "--threads 0: give at least one thread".into(),
        )
        .into());
    }
    std::fs::create_dir_all(&a.out).map_err(|e| sampar_core::Error::io(&a.out, e))?;
    let report = experiments::run(&config, &|line| eprintln!("{line}"))?;
    experiments::write_report(&report, &a.out)?;
    print!("{}", experiments::table_markdown(&report));
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
