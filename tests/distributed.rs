//! Sort-last rendering over MPI (`docs/distributed.md`): `mpirun -n N` of the binary built with
//! the `mpi` feature gives the one-process image, for every kind of view, any rank count,
//! shading on; a rank that cannot read its part ends the run cleanly. Without the feature, or
//! without `mpirun`, each test says "skipped: ..." and passes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sampar::data::procedural::Scene;
use sampar::output::Image;

use crate::common::{psnr, same_bits, TempDir};

/// The binary under test (`src/bin/sampar.rs`).
const BINARY: &str = env!("CARGO_BIN_EXE_sampar");

/// `mpirun`, when the binary speaks MPI and the machine has a launcher; else why not.
fn mpirun() -> Result<PathBuf, String> {
    if !cfg!(feature = "mpi") {
        return Err("MPI (the tests were built without --features mpi)".into());
    }
    ["/usr/bin/mpirun", "/usr/local/bin/mpirun"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .ok_or_else(|| "MPI (no mpirun on this machine: apt-get install openmpi-bin)".into())
}

/// Runs the test body with `mpirun`, or says why it is skipped.
fn with_mpi(body: impl FnOnce(&Path)) {
    match mpirun() {
        Ok(m) => body(&m),
        Err(why) => println!("skipped: {why}"),
    }
}

fn run(program: &Path, args: &[String]) -> Output {
    Command::new(program)
        .args(args)
        .output()
        .expect("the command starts")
}

/// `mpirun -n ranks` of the binary with `args`.
fn run_ranks(mpirun: &Path, ranks: usize, args: &[String]) -> Output {
    let mut all: Vec<String> = [
        "--allow-run-as-root",
        "--oversubscribe",
        "-n",
        &ranks.to_string(),
        BINARY,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    all.extend_from_slice(args);
    run(mpirun, &all)
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "status {:?}; stderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A 64 x 48 x 40 volume of the asymmetric blobs scene, written as NRRD.
fn volume_file(dir: &TempDir) -> PathBuf {
    let path = dir.path("blobs.nrrd");
    let volume = Scene::Blobs.generate([64, 48, 40]).unwrap();
    sampar::io::write_nrrd(&path, &volume, false, false).unwrap();
    path
}

fn render_args(input: &Path, output: &Path, view: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = ["render", "--size", "96,80", "--threads", "1", "-q"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push(input.display().to_string());
    args.push("-o".into());
    args.push(output.display().to_string());
    args.extend(view.iter().map(|s| s.to_string()));
    args
}

/// The images of `view` in one process and over `ranks` ranks.
fn images(
    mpirun: &Path,
    dir: &TempDir,
    input: &Path,
    ranks: usize,
    view: &[&str],
) -> (Image, Image) {
    let (one, many) = (dir.path("one.exr"), dir.path("many.exr"));
    ok(&run(Path::new(BINARY), &render_args(input, &one, view)));
    ok(&run_ranks(mpirun, ranks, &render_args(input, &many, view)));
    (
        Image::read_exr(&one).unwrap(),
        Image::read_exr(&many).unwrap(),
    )
}

/// The PSNR of the image of `view` over `ranks` ranks against the one-process image.
fn compare(mpirun: &Path, dir: &TempDir, input: &Path, ranks: usize, view: &[&str]) -> f64 {
    let (one, many) = images(mpirun, dir, input, ranks, view);
    psnr(&many, &one)
}

/// Views along each principal axis, from either side, perspective and parallel.
const AXIS_VIEWS: &[&[&str]] = &[
    &[
        "--eye",
        "200,23.5,19.5",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,0,1",
    ],
    &[
        "--eye",
        "-150,20,25",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,0,1",
    ],
    &[
        "--eye",
        "31.5,200,19.5",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,0,1",
    ],
    &[
        "--eye",
        "35,-150,15",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,0,1",
    ],
    &[
        "--eye",
        "31.5,23.5,200",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,1,0",
    ],
    &[
        "--eye",
        "25,30,-150",
        "--target",
        "31.5,23.5,19.5",
        "--up",
        "0,1,0",
    ],
];

#[test]
fn four_ranks_give_the_one_process_image_along_every_axis_in_both_projections() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-axes");
        let input = volume_file(&dir);
        for view in AXIS_VIEWS {
            for parallel in [false, true] {
                let mut v = view.to_vec();
                if parallel {
                    v.push("--parallel");
                }
                let db = compare(mpirun, &dir, &input, 4, &v);
                assert!(db >= 100.0, "{v:?}: {db:.1} dB");
            }
        }
    });
}

#[test]
fn an_eye_between_the_splitting_planes_sees_the_one_process_image() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-between");
        let input = volume_file(&dir);
        // 4 ranks cut x at 32, then y at 24: this eye looks down z from above the brick
        // x >= 32, y < 24, so the bricks on both sides of both planes are in view.
        let view = [
            "--eye",
            "40,12,120",
            "--target",
            "31.5,23.5,19.5",
            "--up",
            "0,1,0",
        ];
        let db = compare(mpirun, &dir, &input, 4, &view);
        assert!(db >= 100.0, "{db:.1} dB");
    });
}

#[test]
fn three_ranks_and_shading_give_the_one_process_image() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-three");
        let input = volume_file(&dir);
        let view = [
            "--eye",
            "150,-90,110",
            "--target",
            "31.5,23.5,19.5",
            "--up",
            "0,0,1",
        ];
        let db = compare(mpirun, &dir, &input, 3, &view);
        assert!(db >= 100.0, "3 ranks: {db:.1} dB");
        let shaded = [&view[..], &["--shade", "on"]].concat();
        let db = compare(mpirun, &dir, &input, 3, &shaded);
        assert!(db >= 100.0, "3 ranks, shaded: {db:.1} dB");
    });
}

#[test]
fn one_rank_under_mpirun_gives_the_same_bits_as_no_mpirun() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-one");
        let input = volume_file(&dir);
        let view = [
            "--eye",
            "150,-90,110",
            "--target",
            "31.5,23.5,19.5",
            "--up",
            "0,0,1",
        ];
        let (one, many) = images(mpirun, &dir, &input, 1, &view);
        assert!(same_bits(&one, &many));
    });
}

#[test]
fn the_stats_of_a_distributed_orbit_hold_every_rank() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-stats");
        let input = volume_file(&dir);
        let (out, stats) = (dir.path("orbit.exr"), dir.path("stats.json"));
        let mut args = render_args(&input, &out, &["--orbit", "3"]);
        args.extend(["--stats".to_string(), stats.display().to_string()]);
        ok(&run_ranks(mpirun, 3, &args));
        let files = dir.files();
        for n in 0..3 {
            assert!(files.contains(&format!("orbit_{n:03}.exr")), "{files:?}");
        }
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
        let d = &json["distributed"];
        assert_eq!(d["ranks"], 3);
        let ranks = d["per_rank"].as_array().unwrap();
        assert_eq!(ranks.len(), 3);
        let voxels: u64 = ranks
            .iter()
            .map(|r| {
                let b = &r["brick"];
                (0..3)
                    .map(|a| b[1][a].as_u64().unwrap() - b[0][a].as_u64().unwrap())
                    .product::<u64>()
            })
            .sum();
        assert_eq!(voxels, 64 * 48 * 40, "the bricks tile the volume");
        // Every `distributed` field is documented in docs/stats.md, and every one documented
        // is written.
        let mut written = std::collections::BTreeSet::new();
        crate::stats::paths(&json, "", &mut written);
        let written: Vec<String> = written
            .into_iter()
            .filter(|p| p.starts_with("distributed"))
            .collect();
        let documented: Vec<String> = crate::stats::documented()
            .into_iter()
            .filter(|p| p.starts_with("distributed"))
            .collect();
        assert_eq!(written, documented);
        let samples: u64 = ranks.iter().map(|r| r["samples"].as_u64().unwrap()).sum();
        assert!(samples > 0);
        assert!(ranks.iter().all(|r| r["bytes_sent"].as_u64().unwrap() > 0));
    });
}

#[test]
fn a_rank_that_cannot_read_its_part_ends_the_run_without_output() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-truncated");
        let input = volume_file(&dir);
        // Cut the voxels short: the last slices are missing.
        let bytes = std::fs::read(&input).unwrap();
        let cut = dir.path("cut.nrrd");
        std::fs::write(&cut, &bytes[..bytes.len() - 64 * 48 * 5]).unwrap();
        let out = dir.path("cut.exr");
        let result = run_ranks(mpirun, 4, &render_args(&cut, &out, &[]));
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "stderr: {stderr}");
        assert!(
            stderr.contains("rank"),
            "the failing rank is named: {stderr}"
        );
        assert!(stderr.contains("cut.nrrd"), "the file is named: {stderr}");
        assert!(!out.exists(), "no output");
        assert_eq!(
            dir.files(),
            ["blobs.nrrd", "cut.nrrd"],
            "nothing left behind"
        );
    });
}

#[test]
fn the_emulator_and_the_projection_modes_are_refused_over_several_ranks() {
    with_mpi(|mpirun| {
        let dir = TempDir::new("mpi-refused");
        let input = volume_file(&dir);
        let out = dir.path("x.exr");
        for (flags, needle) in [
            (&["--engine", "emulator"][..], "--engine emulator"),
            (&["--mode", "mip"][..], "--mode mip"),
        ] {
            let result = run_ranks(mpirun, 2, &render_args(&input, &out, flags));
            let stderr = String::from_utf8_lossy(&result.stderr);
            assert!(!result.status.success());
            assert!(stderr.contains(needle), "{stderr}");
            assert!(!out.exists());
        }
    });
}

#[test]
fn the_histograms_of_bricks_add_up_to_the_volumes() {
    // What the ranks of a distributed render add up to make the default transfer function.
    let volume = Scene::Phantom.generate([30, 22, 17]).unwrap();
    let whole = volume.histogram(256);
    let range = (whole.lo, whole.hi);
    let mut sum = vec![0u64; 256];
    for (lo, hi) in [
        ([0, 0, 0], [13, 22, 17]),
        ([13, 0, 0], [30, 9, 17]),
        ([13, 9, 0], [30, 22, 17]),
    ] {
        for (s, c) in sum
            .iter_mut()
            .zip(volume.histogram_of_box(256, range, lo, hi).counts)
        {
            *s += c;
        }
    }
    assert_eq!(sum, whole.counts);
}
