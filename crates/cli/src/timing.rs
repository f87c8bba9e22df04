//! `sampar-cli timing`: the paper's timing model (§5.2, Eq. 10-12, Table 3) and the cycles the
//! emulator counts for a scene.

use std::io::Write;
use std::sync::Arc;

use clap::Args;

use sampar_core::engine::emulator::timing::{
    format_table3, frame_rate_from_cycles, frame_time_seconds,
};
use sampar_core::render::{self, Engine};
use sampar_core::settings::BaseScale;
use sampar_core::Pyramid;

use crate::{camera_for, load_input, stdout_error, transfer_for, CliError, RenderArgs};

#[derive(Args, Debug)]
pub struct TimingArgs {
    /// Frame rates N_f of Table 3.
    #[arg(long, value_delimiter = ',', default_value = "30,20,10")]
    frame_rates: Vec<u32>,
    /// Pipeline counts N_p of Table 3.
    #[arg(long, value_delimiter = ',', default_value = "2,4,8,16,32,64")]
    table_pipelines: Vec<u32>,
    /// Memory cycle time T_m in nanoseconds (8 ns: 125 MHz SDRAM).
    #[arg(long, default_value_t = 8.0)]
    t_m_ns: f64,
    /// Also emulate the scene (the built-in one unless a file or --scene is given) and report
    /// its counted cycles.
    #[arg(long)]
    count: bool,
    #[command(flatten)]
    render: RenderArgs,
}

/// Prints Table 3, then (for a scene) the counted cycles and the frame rate they imply.
pub fn timing_command(a: &TimingArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let t_m = a.t_m_ns * 1e-9;
    if !(t_m > 0.0 && t_m.is_finite()) {
        return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
            "--t-m-ns {} must be a time > 0",
            a.t_m_ns
        ))));
    }
    writeln!(
        out,
        "Table 3: maximum volume edge V = cbrt(N_p / (N_f T_m)) (Eq. 12, T_m = {} ns, rounded \
         to nearest)\n",
        a.t_m_ns
    )
    .map_err(stdout_error)?;
    write!(
        out,
        "{}",
        format_table3(&a.frame_rates, &a.table_pipelines, t_m)
    )
    .map_err(stdout_error)?;
    let r = &a.render;
    if !(a.count || r.input.volume.is_some() || r.input.scene.is_some()) {
        return Ok(());
    }
    // The scene, exactly as `render` would set it up, on the emulator.
    let input = load_input(&r.input)?;
    let camera = camera_for(r, &input.volume)?;
    let tf = transfer_for(r, &input)?;
    // The emulator's options: a transfer function's "shade" is not followed here (the emulator
    // has no gradient stages; `--shade on` is, and refused by it with its reason).
    let mut options = r.options;
    options.engine = Some(Engine::Emulator);
    let mut settings = options.settings(input.volume.orientation(), None)?;
    // The paper's hardware: one ray per voxel of slice 0, unless asked otherwise.
    if r.options.base_scale.is_none() {
        settings.shearwarp.base_scale = BaseScale::Fixed(1);
    }
    if r.options.preintegrate.is_none() {
        settings.shearwarp.preintegrate = 1;
    }
    let pyramid = Pyramid::new(Arc::new(input.volume));
    let (_, stats) = render::render(&pyramid, &camera, &tf, &settings, &|_, _| {})?;
    let c = &stats
        .engine_counters
        .emulator()
        .expect("the emulator rendered")
        .counts;
    let (cycles, fill) = (c.cycles, c.fill_latency);
    let [nx, ny, nz] = stats.dims;
    writeln!(
        out,
        "\nScene: {nx}x{ny}x{nz} {}, {} view, kernel {}, pyramid {}, N_p = {}",
        stats.voxel_type,
        stats.camera.projection,
        settings.shearwarp.kernel,
        if settings.shearwarp.mip { "on" } else { "off" },
        settings.pipelines
    )
    .map_err(stdout_error)?;
    writeln!(
        out,
        "  cycles per frame     {cycles}, counted per emulated cycle (fill latency {fill}: last \
         read to last composite)"
    )
    .map_err(stdout_error)?;
    for l in &c.levels {
        let occ = &l.fifo_max_occupancy;
        writeln!(
            out,
            "    level {}: {} slices of {:?}, {} voxels read, {} cycles ({} draining); delay \
             length / most words held: j-delay {}/{}, k-delay {}/{}, left-folding {}/{}, \
             folding {}/{}; join {} rays",
            l.level,
            l.slices,
            l.dims,
            l.voxels_read,
            l.cycles,
            l.drain_cycles,
            l.j_delay,
            occ.j_delay,
            l.k_delay,
            occ.k_delay,
            l.left_folding_delay,
            occ.left_folding_delay,
            l.folding_delay,
            occ.folding_delay,
            l.k_join_max_rays
        )
        .map_err(stdout_error)?;
    }
    writeln!(out, "  memory conflicts     {}", c.conflicts).map_err(stdout_error)?;
    writeln!(out, "  samples composited   {}", c.samples_composited).map_err(stdout_error)?;
    let seconds = frame_time_seconds(cycles, t_m);
    writeln!(
        out,
        "  hardware frame time  {:.3} ms at T_m = {} ns: {:.1} frames/s",
        seconds * 1e3,
        a.t_m_ns,
        frame_rate_from_cycles(cycles, t_m)
    )
    .map_err(stdout_error)?;
    let bound = (nx * ny * nz) as f64 / settings.pipelines as f64;
    writeln!(
        out,
        "  Eq. 10 without mip   V^3/N_p = {bound:.0} cycles: {:.1} frames/s",
        1.0 / (bound * t_m)
    )
    .map_err(stdout_error)?;
    Ok(())
}
