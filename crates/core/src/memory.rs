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
