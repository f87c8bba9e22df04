//! Sort-last rendering over MPI (`mpirun -n N sampar-cli render ...`, built with the cargo
//! feature `mpi`): the volume cut into bricks (`sampar_core::data::brick`), each rank rendering its brick into
//! the view's base plane, the partial base planes composited front to back ([`composite`]),
//! one warp on rank 0. `docs/distributed.md` describes the method and its measurements.
//!
//! Without the feature nothing here talks to MPI; a build without it, started by `mpirun`
//! with more than one rank, refuses to run rather than have every rank render the whole image.

pub mod composite;
#[cfg(feature = "mpi")]
mod run;

use serde::{Deserialize, Serialize};

#[cfg(feature = "mpi")]
pub(crate) use run::render_command;

/// The rank count an MPI launcher gave this process, from its environment (Open MPI's
/// `OMPI_COMM_WORLD_SIZE`, PMI's `PMI_SIZE`, PMIx's `PMIX_SIZE`), or `None` when no launcher
/// started it.
pub fn launched() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE"]
        .iter()
        .find_map(|n| std::env::var(n).ok()?.trim().parse::<usize>().ok())
}

/// The error of a build without MPI started by an MPI launcher with several ranks.
pub fn without_mpi(size: usize) -> sampar_core::Error {
    sampar_core::Error::InvalidSetting(format!(
        "this sampar-cli was started by an MPI launcher with {size} ranks but built without MPI, \
         so every rank would render the whole image; build it with `cargo build --release -p \
         sampar-cli --features mpi` (Open MPI and libclang installed), or run it without mpirun"
    ))
}

/// What one rank did over the run (the `distributed` part of `--stats`, `docs/stats.md`).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RankStats {
    pub rank: usize,
    /// Its brick: voxel indices `[lo, hi)`.
    pub brick: [[usize; 3]; 2],
    /// The box of voxels it read (its brick and the ghost voxels its samples need).
    pub window: [[usize; 3]; 2],
    /// Reading its part of the file.
    pub read_seconds: f64,
    /// Bytes it read from the file (the voxels of its window, or the whole file where the
    /// format cannot be read in parts).
    pub bytes_read: u64,
    /// Rendering its brick into the base plane, every frame summed.
    pub render_seconds: f64,
    /// The exchange, compositing and gathering of the base planes, every frame summed.
    pub composite_seconds: f64,
    /// Bytes it sent in the exchange and the gathering, every frame summed.
    pub bytes_sent: u64,
    /// Samples it composited, every frame summed.
    pub samples: u64,
    /// Its peak resident memory (`VmHWM`) at the end, where known.
    pub peak_resident_bytes: Option<u64>,
}

/// The `distributed` part of `--stats`.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct RunStats {
    pub ranks: usize,
    /// How the partial base planes are composited.
    pub compositing: &'static str,
    /// The coarsest mip level any frame reads: the windows are aligned to `2^max_level`.
    pub max_level: u32,
    pub per_rank: Vec<RankStats>,
}
