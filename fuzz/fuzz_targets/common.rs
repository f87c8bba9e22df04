//! What every reader's target does: the bytes written as a file of the reader's name, read by
//! `io::load` under a small voxel limit; any volume or any error is fine, a panic, an abort or
//! a hang is a finding. Each message must be one line.

use std::path::PathBuf;

use sampar_core::io::{self, RawOptions};

/// A file of this process named `name` holding `data`, read with `options`.
pub fn load_bytes(name: &str, data: &[u8], options: &RawOptions) {
    // Volumes up to 2^22 voxels: larger ones are refused before they are allocated, so the
    // fuzzer explores the headers rather than the allocator.
    sampar_core::memory::set_max_voxels(Some(1 << 22));
    let dir = std::env::temp_dir().join(format!("sampar-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path: PathBuf = dir.join(name);
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Err(e) = io::load(&path, options) {
        let message = e.to_string();
        assert!(!message.contains('\n'), "a message of several lines: {message}");
    }
}
