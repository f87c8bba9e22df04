//! Table 1 from the emulator itself: an observer in the cycle loop records every lane's
//! registers (`W0-D`, the voxel read, and the partial sums `W_l-c`) while a `V^3` volume whose
//! voxels are named by their indices streams through the lanes.
//!
//! The run is Fig. 5's special case as Table 1 shows it: an axis-aligned view, one window per
//! lane starting at the lane's own voxel (the shear block of `shear_block::paper_slice`),
//! and no selectors, so a window that runs off the row's end shows the raw ring wrapping round
//! (`(v210, v310, v010)` for pipe 3 at time 5). The values are symbolic: a partial sum is the list
//! of voxels added so far, `(v310, v010, 0)`. Everything else is the emulator's own code: the
//! skewed memory, its read schedule, the delays and the ring.
//!
//! ```
//! use sampar_core::engine::emulator::trace::{format_table, trace, TraceSettings};
//! let steps = trace(&TraceSettings::default()).unwrap();
//! // Time 5, W2-c, pipe 0 (Table 1).
//! assert_eq!(steps[4].lanes[0].stage_name(2), "(v310, v010, v110)");
//! assert!(format_table(&steps[..5]).contains("v310"));
//! ```

use super::k_stage::SampleSink;
use super::memory_read::{LevelMemory, Read};
use super::shear_block::{paper_slice, Ring};
use super::{run_slab, Datapath, JContext, Lanes, Observer, SlabJob};
use crate::datapath::arith::FloatArith;
use crate::datapath::kernel::{Kernel, MAX_TAPS};
use crate::datapath::sample::{LevelGeometry, WeightTable};
use crate::engine::emulator::delay::delay_lengths;
use crate::engine::emulator::i_stage::IStage;
use crate::engine::emulator::skew::{padded_row, SkewedMemory, MAX_PIPELINES};
use crate::geometry::camera::{Camera, Projection};
use crate::geometry::shear::Factorization;
use crate::{Error, Result};

/// A voxel's logical address `(i, j, k)` (`v_ijk` in Table 1).
pub type VoxelLabel = [usize; 3];

/// What to trace.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceSettings {
    /// `N_p`.
    pub pipelines: usize,
    /// `V`: the volume is `V^3`.
    pub size: usize,
    /// The convolution kernel (its taps are the `M` of the windows).
    pub kernel: Kernel,
    /// Level slices streamed.
    pub slices: usize,
}

impl Default for TraceSettings {
    /// Table 1: `V = N_p = 4`, the 3-tap kernel, two slices.
    fn default() -> Self {
        TraceSettings {
            pipelines: 4,
            size: 4,
            kernel: Kernel::Lagrange3,
            slices: 2,
        }
    }
}

/// One lane's registers at one time.
#[derive(Clone, Debug, PartialEq)]
pub struct LaneRegisters {
    /// `W0-D`: the voxel read this cycle (`None` for a bubble).
    pub w0_d: Option<VoxelLabel>,
    /// `W_l-c`: `None` while no window is there (`(-, -, -)`), else the `M` taps, `Some` for
    /// those added, `None` for those not yet added (`0`).
    pub stages: Vec<Option<Vec<Option<VoxelLabel>>>>,
}

impl LaneRegisters {
    /// `W_l-c` in the paper's notation.
    pub fn stage_name(&self, l: usize) -> String {
        stage_name(&self.stages[l], self.stages.len())
    }
    /// `W0-D` in the paper's notation.
    pub fn w0_d_name(&self) -> String {
        self.w0_d.as_ref().map_or("-".into(), label_name)
    }
}

/// Every lane's registers at time `time` (1-based, as the paper counts).
#[derive(Clone, Debug, PartialEq)]
pub struct TraceStep {
    /// The time, 1-based.
    pub time: usize,
    /// The registers of lane 0, 1, ...
    pub lanes: Vec<LaneRegisters>,
}

/// A symbolic datapath value: the voxels added so far (index + 1; 0 is a bubble).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Symbol {
    n: u8,
    taps: [u32; MAX_TAPS],
}

/// The arithmetic of the trace: a multiply-add appends the voxel's name.
struct Symbolic;

impl Datapath for Symbolic {
    type V = Symbol;
    type W = f32;
    fn mac(&self, mut acc: Symbol, _w: f32, v: Symbol) -> Symbol {
        if (acc.n as usize) < MAX_TAPS {
            acc.taps[acc.n as usize] = v.taps[0];
            acc.n += 1;
        }
        acc
    }
}

/// Records the registers of every cycle.
struct Recorder {
    size: usize,
    taps: usize,
    steps: Vec<TraceStep>,
}

impl Recorder {
    fn name(&self, code: u32) -> Option<VoxelLabel> {
        let v = self.size;
        (code > 0).then(|| {
            let c = code as usize - 1;
            [c % v, c / v % v, c / (v * v)]
        })
    }
}

impl Observer<Symbol> for Recorder {
    fn cycle(&mut self, u: usize, reads: &[Read<Symbol>], i_stage: &IStage<Symbol>) {
        let lanes = reads
            .iter()
            .enumerate()
            .map(|(p, read)| LaneRegisters {
                w0_d: read.valid.then(|| self.name(read.value.taps[0])).flatten(),
                stages: (0..self.taps)
                    .map(|l| {
                        i_stage.register(p, l, u).map(|s| {
                            (0..self.taps)
                                .map(|q| (q < s.n as usize).then(|| self.name(s.taps[q])).flatten())
                                .collect()
                        })
                    })
                    .collect(),
            })
            .collect();
        self.steps.push(TraceStep { time: u + 1, lanes });
    }
}

/// Streams `settings.slices` slices of the named `V^3` volume through the emulator's lanes and
/// returns the registers of every cycle until the last window is through the i-stage.
pub fn trace(settings: &TraceSettings) -> Result<Vec<TraceStep>> {
    let TraceSettings {
        pipelines: n_p,
        size: v,
        kernel,
        slices,
    } = *settings;
    if n_p == 0 || n_p > MAX_PIPELINES {
        return Err(Error::InvalidSetting(format!(
            "--pipelines {n_p} must be between 1 and {MAX_PIPELINES}"
        )));
    }
    if !(1..=64).contains(&v) {
        return Err(Error::InvalidSetting(format!(
            "--scene-size {v}: the trace prints every cycle; use 1 to 64"
        )));
    }
    if !(1..=v).contains(&slices) {
        return Err(Error::InvalidSetting(format!(
            "--slices {slices} must be between 1 and the volume's {v} slices"
        )));
    }
    let dims = [v, v, v];
    // An axis-aligned parallel view down k, so that (i, j, k) are the object axes.
    let centre = glam::DVec3::splat((v as f64 - 1.0) / 2.0);
    let eye = centre - glam::DVec3::new(0.0, 0.0, 4.0 * v as f64);
    let camera = Camera::new(
        eye,
        centre,
        glam::DVec3::Y,
        Projection::Parallel { scale: v as f64 },
        v,
        v,
    )?;
    let f = Factorization::new(dims, [1.0; 3], &camera)?;
    let skew = SkewedMemory::new(n_p, &[dims])?;
    let names: Vec<Symbol> = (0..v * v * v)
        .map(|c| {
            let mut taps = [0; MAX_TAPS];
            taps[0] = c as u32 + 1;
            Symbol { n: 1, taps }
        })
        .collect();
    let memory = LevelMemory::new(
        &skew,
        LevelGeometry::new(&f, 0, dims),
        dims,
        f.permutation.axes,
        f.permutation.flip,
        0,
        &names,
    );
    let table = WeightTable::new(kernel, &FloatArith);
    let m = table.taps();
    let lengths = delay_lengths(dims, n_p, m);
    let px = padded_row(v, n_p);
    let ring = Ring {
        n_p,
        ni: v,
        px,
        fold: px / n_p,
        taps: m,
        folding: lengths.folding,
        selectors: false,
    };
    let weights = &table.rows()[0];
    let job = SlabJob {
        d: &Symbolic,
        memory: &memory,
        skew: &skew,
        ring,
        lengths,
        blocks: (0..slices)
            .map(|s| paper_slice(ring, s, v, weights))
            .collect(),
        own_from: 0,
        j: JContext {
            nj: v,
            bw: 1,
            needed: &[],
            opaque: &[],
        },
        k: None,
        cycle0: 0,
        count_drain: true,
        faults: Default::default(),
    };
    let mut recorder = Recorder {
        size: v,
        taps: m,
        steps: Vec::new(),
    };
    run_slab(
        &job,
        &mut Lanes::new(),
        &mut recorder,
        &mut SampleSink::new(1, 1),
    );
    Ok(recorder.steps)
}

/// The paper's notation for a voxel: `v310`, or `v(10,3,0)` where an index has two digits.
pub fn label_name(v: &VoxelLabel) -> String {
    if v.iter().all(|&x| x < 10) {
        format!("v{}{}{}", v[0], v[1], v[2])
    } else {
        format!("v({},{},{})", v[0], v[1], v[2])
    }
}

/// The paper's notation for a partial sum: `(v000, v100, 0)`, or `(-, -, -)` when empty.
pub fn stage_name(stage: &Option<Vec<Option<VoxelLabel>>>, taps: usize) -> String {
    match stage {
        None => format!("({})", vec!["-"; taps].join(", ")),
        Some(t) => format!(
            "({})",
            t.iter()
                .map(|x| x.as_ref().map_or("0".to_string(), label_name))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The trace as Table 1: a Markdown table, one row per register and time, one column per pipe.
pub fn format_table(steps: &[TraceStep]) -> String {
    let n_p = steps.first().map_or(0, |s| s.lanes.len());
    let mut out = String::from("| Time | Location |");
    for p in 0..n_p {
        out += &format!(" Pipe {p} |");
    }
    out += "\n| --- | --- |";
    out += &" --- |".repeat(n_p);
    out += "\n";
    for step in steps {
        let taps = step.lanes.first().map_or(0, |l| l.stages.len());
        let locations =
            std::iter::once("W0-D".to_string()).chain((0..taps).map(|l| format!("W{l}-c")));
        for (row, location) in locations.enumerate() {
            let time = if row == 0 {
                step.time.to_string()
            } else {
                String::new()
            };
            out += &format!("| {time} | {location} |");
            for lane in &step.lanes {
                let cell = if row == 0 {
                    lane.w0_d_name()
                } else {
                    lane.stage_name(row - 1)
                };
                out += &format!(" {cell} |");
            }
            out += "\n";
        }
    }
    out
}
