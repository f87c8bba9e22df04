//! `sampar-cli trace`: Table 1 of the paper, recorded from the emulator's cycle loop.

use clap::Args;

use sampar_core::engine::emulator::trace::{format_table, trace, TraceSettings};
use sampar_core::Kernel;

use crate::CliError;

#[derive(Args, Debug)]
pub struct TraceArgs {
    /// The hardware pipelines N_p (1 to 64).
    #[arg(long, default_value_t = 4)]
    pipelines: usize,
    /// V: the traced volume is V^3, its voxels named by their indices (v_ijk).
    #[arg(long, default_value_t = 4)]
    scene_size: usize,
    /// Resampling kernel (its taps are the i-stage's stages): nearest, lagrange2, lagrange3,
    /// box3, sinc (with --kernel-size).
    #[arg(long, default_value = "lagrange3")]
    kernel: String,
    /// Taps per axis of the sinc kernel.
    #[arg(long)]
    kernel_size: Option<usize>,
    /// Level slices streamed through the lanes.
    #[arg(long, default_value_t = 2)]
    slices: usize,
    /// Print only the first N cycles.
    #[arg(long)]
    cycles: Option<usize>,
}

/// Prints the trace as Table 1: time, register, one column per pipe.
pub fn trace_command(a: &TraceArgs) -> Result<(), CliError> {
    let settings = TraceSettings {
        pipelines: a.pipelines,
        size: a.scene_size,
        kernel: Kernel::parse(&a.kernel, a.kernel_size)?,
        slices: a.slices,
    };
    let steps = trace(&settings)?;
    let shown = a.cycles.unwrap_or(steps.len()).min(steps.len());
    println!(
        "i-direction data flow (Table 1): V = {}, N_p = {}, {}, {} slice(s); the emulator's \
         registers at the start of each cycle (W0-D: the voxel read; W_l-c: the partial sum \
         (p, q, ...) = p w_0 + q w_1 + ... of the taps added so far, 0 for a tap not yet added \
         or a padding bubble, (-, ...) when no window is there; with the selectors off, as in \
         Table 1, taps past the row's end are whatever the ring holds)\n",
        a.scene_size, a.pipelines, a.kernel, a.slices
    );
    print!("{}", format_table(&steps[..shown]));
    Ok(())
}
