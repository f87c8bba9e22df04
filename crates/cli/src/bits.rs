//! `sampar-cli bits`: the fixed-point datapath's error against its widths.

use std::io::Write;

use clap::Args;

use sampar_lab::fixedpoint::{format_table, reference_scenes};

use crate::{stdout_error, CliError};

#[derive(Args, Debug)]
pub struct BitsArgs {
    /// Voxels per axis of the reference scenes (blobs and the CT-like phantom).
    #[arg(long, default_value_t = 64)]
    scene_size: usize,
    /// Image side in pixels.
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Worker threads.
    #[arg(long)]
    threads: Option<usize>,
}

/// Prints the PSNR of each width against the supersampled ray-cast reference, and the smallest
/// widths within 0.5 dB of f32.
pub fn bits_command(a: &BitsArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let sweeps = reference_scenes(a.scene_size, a.size, a.threads)?;
    writeln!(
        out,
        "PSNR (dB) of shear-warp in fixed point against the f64 ray caster (3x3 rays per pixel, \
         step 0.25), {s}^3 scenes, {p}x{p} pixels; one width swept, the others wide \
         (voxel 16, weight 24, acc 24, accbits 62, color 24, trans 28)\n",
        s = a.scene_size,
        p = a.size
    )
    .map_err(stdout_error)?;
    write!(out, "{}", format_table(&sweeps)).map_err(stdout_error)?;
    Ok(())
}
