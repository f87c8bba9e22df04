//! Writes a built-in scene as a NRRD file, for measurements that read a volume from disk
//! (`scripts/mpi_scaling.sh`):
//!
//! ```text
//! cargo run --release --example write_scene -- shell 512 shell-512.nrrd
//! ```

use std::path::PathBuf;

use sampar::data::procedural::Scene;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scene, size, path] = args.as_slice() else {
        eprintln!(
            "usage: write_scene SCENE SIZE OUT.nrrd (scenes: {})",
            Scene::NAMES.join(", ")
        );
        std::process::exit(2);
    };
    let result = (|| -> sampar::Result<()> {
        let scene = Scene::parse(scene)?;
        let n: usize = size.parse().map_err(|_| {
            sampar::Error::InvalidSetting(format!("size {size:?}: give a whole number of voxels"))
        })?;
        let volume = scene.generate([n, n, n])?;
        sampar::io::write_nrrd(&PathBuf::from(path), &volume, false, false)
    })();
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
}
