//! How much memory this process may use, and the volume size that follows from it
//! (`docs/formats.md`, "Limits").
//!
//! The limit is the smallest of the machine's memory (`MemTotal` in `/proc/meminfo`), the
//! cgroup's limit (`memory.max` of cgroup v2, `memory.limit_in_bytes` of v1) and the soft
//! address-space limit (`RLIMIT_AS`, "Max address space" in `/proc/self/limits`), whichever
//! exist; 16 GiB where none can be read. A render needs up to about 2.5 times its volume
//! (the volume, a slice-ordered copy, the mip levels, the image), so volumes are refused above
//! [`VOLUME_SHARE`] of the limit, unless the user sets a voxel limit of their own
//! (`--max-voxels N`, or the environment variable `SAMPAR_MAX_VOXELS`).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

/// The share of the memory limit a volume may take.
pub const VOLUME_SHARE: f64 = 0.4;

/// The limit used when no source can be read.
const FALLBACK_BYTES: u64 = 16 << 30;

/// The user's voxel limit (0: none set).
static MAX_VOXELS: AtomicU64 = AtomicU64::new(0);

/// The process's memory limit in bytes, and where it comes from.
pub fn limit() -> (u64, &'static str) {
    static LIMIT: OnceLock<(u64, &'static str)> = OnceLock::new();
    *LIMIT.get_or_init(|| {
        let mut best = (FALLBACK_BYTES, "no limit found: 16 GiB assumed");
        let mut consider = |bytes: Option<u64>, what: &'static str| {
            if let Some(b) = bytes.filter(|&b| b > 0) {
                if best.1.starts_with("no limit") || b < best.0 {
                    best = (b, what);
                }
            }
        };
        consider(mem_total(), "the machine's memory");
        consider(cgroup_limit(), "the cgroup's memory limit");
        consider(address_space_limit(), "the address-space limit (ulimit -v)");
        best
    })
}

/// Sets (or with `None` clears) the user's voxel limit; `SAMPAR_MAX_VOXELS` is read when
/// none is set.
pub fn set_max_voxels(n: Option<u64>) {
    MAX_VOXELS.store(n.unwrap_or(0), Ordering::Relaxed);
}

/// The voxel limit the user set, by [`set_max_voxels`] or `SAMPAR_MAX_VOXELS`.
pub fn user_max_voxels() -> Option<u64> {
    let n = MAX_VOXELS.load(Ordering::Relaxed);
    if n > 0 {
        return Some(n);
    }
    std::env::var("SAMPAR_MAX_VOXELS")
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .filter(|&n| n > 0)
}

/// The largest volume in bytes when the user set no voxel limit.
pub fn max_volume_bytes() -> u64 {
    (limit().0 as f64 * VOLUME_SHARE) as u64
}

fn mem_total() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

fn cgroup_limit() -> Option<u64> {
    [
        "/sys/fs/cgroup/memory.max",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes",
    ]
    .iter()
    .filter_map(|p| std::fs::read_to_string(p).ok())
    .filter_map(|t| t.trim().parse::<u64>().ok())
    // v1 reports "no limit" as a number near 2^63.
    .filter(|&b| b < 1 << 60)
    .min()
}

fn address_space_limit() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max address space"))?;
    let soft = line.split_whitespace().nth(3)?;
    soft.parse().ok()
}

// ---------------------------------------------------------------------------------------------
// The estimate of a command: every allocation that grows with what the user asks for, by part,
// checked against the limit before the work that makes it (`docs/reliability.md`).
// ---------------------------------------------------------------------------------------------

/// What the code, the thread stacks and the allocator's own bookkeeping take whatever is
/// asked: a fixed allowance, measured as the peak resident memory of a render of a 2-voxel
/// scene (about 12 MiB) with room to spare.
pub const RUNTIME_BYTES: u64 = 48 << 20;

/// The bytes a command holds at its peak, by part. Each part is an upper bound of what it
/// allocates; [`Estimate::total`] is the larger of the two phases (reading the volume, then
/// rendering it: what a reader holds beside the voxels is freed before the render starts).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Estimate {
    /// [`RUNTIME_BYTES`].
    pub runtime_bytes: u64,
    /// The voxels.
    pub volume_bytes: u64,
    /// What a reader holds beside the voxels while it decodes them (the file's bytes).
    pub loading_bytes: u64,
    /// The mip levels above level 0 the render reads.
    pub pyramid_bytes: u64,
    /// Slice-ordered copies of the levels for the principal axes the views need (x and y: the
    /// z axis is the storage order, borrowed).
    pub slice_copy_bytes: u64,
    /// The ray caster's `f32` fields: level 0, and every level with `--pyramid on`.
    pub raycast_field_bytes: u64,
    /// The emulator's skewed memory.
    pub emulator_bytes: u64,
    /// Empty-space occupancy bits kept across frames.
    pub occupancy_bytes: u64,
    /// The image being rendered and its encodings while it is written.
    pub image_bytes: u64,
    /// The base plane (shear-warp, emulator) of the largest view, and its warp.
    pub base_plane_bytes: u64,
    /// What is kept per frame of `--orbit` or `--repeat` (cameras, output names, timings and
    /// the `--stats` records).
    pub frames_bytes: u64,
}

impl Estimate {
    /// The peak while the volume is read.
    pub fn loading_peak(&self) -> u64 {
        self.runtime_bytes
            .saturating_add(self.volume_bytes)
            .saturating_add(self.loading_bytes)
            .saturating_add(self.frames_bytes)
    }

    /// The peak while it is rendered.
    pub fn render_peak(&self) -> u64 {
        [
            self.runtime_bytes,
            self.volume_bytes,
            self.pyramid_bytes,
            self.slice_copy_bytes,
            self.raycast_field_bytes,
            self.emulator_bytes,
            self.occupancy_bytes,
            self.image_bytes,
            self.base_plane_bytes,
            self.frames_bytes,
        ]
        .into_iter()
        .fold(0, u64::saturating_add)
    }

    /// The larger of the two peaks.
    pub fn total(&self) -> u64 {
        self.loading_peak().max(self.render_peak())
    }

    /// Refuses the estimate when its total exceeds [`limit`], naming the largest parts and the
    /// ways out (`hint`: what the command can change).
    pub fn check(&self, hint: &str) -> crate::Result<()> {
        let (limit, source) = limit();
        let total = self.total();
        if total <= limit {
            return Ok(());
        }
        let mut parts: Vec<(&str, u64)> = vec![
            ("volume", self.volume_bytes),
            ("reading it", self.loading_bytes),
            ("mip levels", self.pyramid_bytes),
            ("slice-ordered copies", self.slice_copy_bytes),
            ("ray caster's f32 copy", self.raycast_field_bytes),
            ("emulator memory", self.emulator_bytes),
            ("occupancy", self.occupancy_bytes),
            ("image", self.image_bytes),
            ("base plane", self.base_plane_bytes),
            ("per-frame records", self.frames_bytes),
        ];
        parts.retain(|p| p.1 > 0);
        parts.sort_by_key(|p| std::cmp::Reverse(p.1));
        let listed: Vec<String> = parts
            .iter()
            .take(4)
            .map(|(name, b)| format!("{name} {}", mib(*b)))
            .collect();
        Err(crate::Error::TooMuchMemory(format!(
            "this needs about {} ({}), more than the {} of {source}; {hint}",
            mib(total),
            listed.join(", "),
            mib(limit)
        )))
    }
}

/// `bytes` in MiB (or GiB, TiB) for messages.
pub fn mib(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= (1u64 << 40) as f64 {
        format!("{:.1} TiB", b / (1u64 << 40) as f64)
    } else if b >= (1u64 << 30) as f64 {
        format!("{:.1} GiB", b / (1u64 << 30) as f64)
    } else {
        format!("{:.0} MiB", (b / (1u64 << 20) as f64).ceil())
    }
}

/// The peak resident memory of this process so far (`VmHWM` of `/proc/self/status`), in
/// bytes; `None` where it cannot be read.
pub fn peak_resident_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}
