//! Output paths, bounded memory, limits, messages that name the real problem, and
//! options that do not apply. Each test is named after its finding.

use std::path::Path;
use std::process::Output;

use sampar::output::Image;
use sampar_cli::run;

use crate::common::{args, fails, TempDir};

/// Limits this process's address space to `bytes` (soft and hard).
pub fn limit_address_space(bytes: u64) {
    #[cfg(unix)]
    {
        let limit = libc::rlimit {
            rlim_cur: bytes as libc::rlim_t,
            rlim_max: bytes as libc::rlim_t,
        };
        // SAFETY: setrlimit reads the struct; it only lowers this process's own limit.
        let rc = unsafe { libc::setrlimit(libc::RLIMIT_AS, &limit) };
        assert_eq!(rc, 0, "setrlimit");
    }
}

/// Runs test `name` of this binary in a child process with `env` set, and extra environment.
pub fn run_child(name: &str, env: &str, extra: &[(&str, &str)]) -> Output {
    let exe = std::env::current_exe().expect("the test binary");
    let mut cmd = std::process::Command::new(exe);
    cmd.args([name, "--exact", "--nocapture", "--test-threads=1"])
        .env(env, "1");
    for (k, v) in extra {
        cmd.env(k, v);
    }
    cmd.output().expect("the child runs")
}

/// The child of the memory tests: under a 4 GiB address-space limit, runs the `sampar-cli`
/// arguments in `SAMPAR_CLI_ARGS` (separated by `|`) and exits with their status.
#[test]
fn cli_child() {
    let Ok(list) = std::env::var("SAMPAR_CLI_ARGS") else {
        return;
    };
    limit_address_space(4 << 30);
    let code = sampar_cli::main_with_args(args(&list.split('|').collect::<Vec<_>>()));
    std::process::exit(code);
}

/// `sampar-cli` with `list` under the 4 GiB limit: the exit status and stderr.
fn limited(list: &[&str]) -> (Option<i32>, String) {
    let out = run_child(
        "hardening::cli_child",
        "SAMPAR_CHILD",
        &[("SAMPAR_CLI_ARGS", &list.join("|"))],
    );
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

// ---- 1. Output paths.

#[test]
fn output_to_dev_null_is_written_through_as_exr() {
    run(args(&[
        "render",
        "--scene-size",
        "12",
        "--size",
        "8,8",
        "-o",
        "/dev/null",
        "-q",
    ]))
    .unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = std::fs::metadata("/dev/null").unwrap().file_type();
        assert!(t.is_char_device(), "/dev/null is still a device");
    }
}

#[test]
fn output_through_a_symlink_replaces_the_target_and_keeps_the_link() {
    let dir = TempDir::new("symlink-out");
    let target = dir.path("real.exr");
    std::fs::write(&target, b"old").unwrap();
    let link = dir.path("link.exr");
    #[cfg(unix)]
    std::os::unix::fs::symlink("real.exr", &link).unwrap();
    run(args(&[
        "render",
        "--scene-size",
        "12",
        "--size",
        "8,8",
        "-o",
        link.to_str().unwrap(),
        "-q",
    ]))
    .unwrap();
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let image = Image::read_exr(&target).unwrap();
    assert_eq!((image.width(), image.height()), (8, 8));
    assert_eq!(dir.files(), vec!["link.exr", "real.exr"]);
}

#[test]
fn the_extension_decides_the_format_and_two_outputs_may_not_share_a_file() {
    let dir = TempDir::new("out-format");
    let png = dir.path("x.png");
    run(args(&[
        "render",
        "--scene-size",
        "12",
        "--size",
        "8,8",
        "-o",
        png.to_str().unwrap(),
        "-q",
    ]))
    .unwrap();
    assert_eq!(
        &std::fs::read(&png).unwrap()[1..4],
        b"PNG",
        "a PNG-only render"
    );
    let tif = dir.path("x.tif");
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "-o",
            tif.to_str().unwrap(),
            "-q",
        ],
        &[".tif", ".exr", ".png"],
    );
    let a = dir.path("a.exr");
    let a = a.to_str().unwrap();
    fails(
        &["render", "--scene-size", "8", "-o", a, "--png", a, "-q"],
        &["--png", ".png"],
    );
    fails(
        &["render", "--scene-size", "8", "-o", a, "--stats", a, "-q"],
        &["same file"],
    );
    let b = dir.path("b.png");
    let b = b.to_str().unwrap();
    fails(
        &["render", "--scene-size", "8", "-o", b, "--png", b, "-q"],
        &["same file"],
    );
    assert_eq!(
        dir.files(),
        vec!["x.png"],
        "nothing written by the refused renders"
    );
}

#[test]
fn directories_and_fifos_are_refused_as_outputs() {
    let dir = TempDir::new("out-special");
    let sub = dir.path("sub.exr");
    std::fs::create_dir(&sub).unwrap();
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "-o",
            sub.to_str().unwrap(),
            "-q",
        ],
        &["directory"],
    );
    let fifo = dir.path("pipe.exr");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        fails(
            &[
                "render",
                "--scene-size",
                "8",
                "-o",
                fifo.to_str().unwrap(),
                "-q",
            ],
            &["FIFO"],
        );
    }
}

// ---- 2. Memory reserved before data exist, and 3. limits.

fn big_gzip_nrrd(dir: &TempDir, encoding: &str) -> String {
    let path = dir.path(&format!("big-{encoding}.nrrd"));
    let mut bytes = format!(
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2000 2000 2000\nencoding: {encoding}\n\n"
    )
    .into_bytes();
    if encoding == "gzip" {
        use std::io::Write;
        let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&[7u8; 300]).unwrap();
        bytes.extend(z.finish().unwrap());
    } else {
        bytes.extend_from_slice(b"1 2 3 4 5 6\n");
    }
    std::fs::write(&path, bytes).unwrap();
    path.to_str().unwrap().to_string()
}

fn big_nii_gz(dir: &TempDir) -> String {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (n, d) in [3i16, 2000, 2000, 1000, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * n..42 + 2 * n].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&4i16.to_le_bytes());
    h[72..74].copy_from_slice(&16i16.to_le_bytes());
    for n in 0..8 {
        h[76 + 4 * n..80 + 4 * n].copy_from_slice(&1f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend_from_slice(&[0u8; 400]);
    use std::io::Write;
    let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    z.write_all(&h).unwrap();
    let path = dir.path("big.nii.gz");
    std::fs::write(&path, z.finish().unwrap()).unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn declared_sizes_do_not_abort_under_a_4_gib_address_space_limit() {
    let dir = TempDir::new("mem-limit");
    let gz = big_gzip_nrrd(&dir, "gzip");
    let ascii = big_gzip_nrrd(&dir, "ascii");
    let nii = big_nii_gz(&dir);
    for file in [&gz, &ascii, &nii] {
        // Over the volume limit: refused before anything is read.
        let (code, err) = limited(&["info", file]);
        assert_eq!(code, Some(2), "{file}: {err}");
        assert!(
            err.contains("--max-voxels") && err.contains("address-space"),
            "{err}"
        );
        // The limit raised: the reader reserves only what arrives, and says the data is short.
        let (code, err) = limited(&["info", file, "--max-voxels", "9000000000"]);
        assert_eq!(code, Some(2), "{file}: {err}");
        assert!(
            err.contains("holds") && err.contains("were expected"),
            "{err}"
        );
        let (code, err) = limited(&["render", file, "--size", "32,32", "-q", "-o", "/dev/null"]);
        assert_eq!(code, Some(2), "{file}: {err}");
    }
    // An image that does not fit: refused with the estimate.
    let (code, err) = limited(&[
        "render",
        "--scene-size",
        "8",
        "--size",
        "16384,16384",
        "-q",
        "-o",
        "/dev/null",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("MiB") && err.contains("--size"), "{err}");
}

#[test]
fn threads_are_limited_to_a_multiple_of_the_cores() {
    fails(
        &["render", "--scene-size", "8", "--threads", "100000", "-q"],
        &["--threads 100000", "per core"],
    );
    run(args(&[
        "render",
        "--scene-size",
        "8",
        "--size",
        "4,4",
        "--threads",
        "3",
        "-q",
        "-o",
        "/dev/null",
    ]))
    .unwrap();
}

// ---- 4. Messages that name the real problem.

#[test]
fn a_missing_file_is_no_such_file() {
    fails(
        &["info", "nonexistent.raw"],
        &["nonexistent.raw", "no such file"],
    );
    fails(&["info", "nonexistent.nrrd"], &["no such file"]);
}

fn nifti_bytes(edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut b =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/seeds/seed.nii")).unwrap();
    edit(&mut b);
    b
}

#[test]
fn nifti_messages_name_the_corrupt_field() {
    let dir = TempDir::new("nifti-msg");
    let write = |name: &str, bytes: Vec<u8>| {
        let p = dir.path(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_string()
    };
    let rank9 = write(
        "rank9.nii",
        nifti_bytes(|b| b[40..42].copy_from_slice(&9i16.to_le_bytes())),
    );
    let m = fails(&["info", &rank9], &["dim[0] is 9"]);
    assert!(!m.contains("datatype"), "{m}");
    let neg = write(
        "neg.nii",
        nifti_bytes(|b| b[42..44].copy_from_slice(&(-16i16).to_le_bytes())),
    );
    let m = fails(&["info", &neg], &["dim[1] is -16"]);
    assert!(!m.contains("65520"), "{m}");
    let short = write("short.nii", nifti_bytes(|b| b.truncate(200)));
    fails(&["info", &short], &["truncated", "348"]);
    let fake_gz = write("plain.nii.gz", nifti_bytes(|_| {}));
    fails(&["info", &fake_gz], &["not gzip", ".nii"]);
}

#[test]
fn a_data_file_that_is_a_directory_or_a_device_says_so() {
    let dir = TempDir::new("data-file");
    std::fs::create_dir(dir.path("adir")).unwrap();
    let header = |data: &str| {
        format!("NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: {data}\n\n")
    };
    let h = dir.path("a.nhdr");
    std::fs::write(&h, header("adir")).unwrap();
    fails(&["info", h.to_str().unwrap()], &["adir", "directory"]);
    let z = dir.path("z.nhdr");
    std::fs::write(&z, header("/dev/zero")).unwrap();
    let m = fails(
        &["info", z.to_str().unwrap()],
        &["/dev/zero", "character device"],
    );
    assert!(!m.contains("holds 0 bytes"), "{m}");
    // A folder is a DICOM series: this one holds none.
    fails(
        &["info", dir.0.to_str().unwrap()],
        &["holds no DICOM image", "a volume file (.raw"],
    );
    let as_raw = dir.path("adir2_2x2x2_uint8.raw");
    std::fs::create_dir(&as_raw).unwrap();
    fails(&["info", as_raw.to_str().unwrap()], &["directory"]);
}

#[test]
fn a_transfer_function_directory_says_so() {
    let dir = TempDir::new("tf-dir");
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--tf",
            dir.0.to_str().unwrap(),
            "-q",
            "-o",
            "/dev/null",
        ],
        &["is a directory", "transfer function"],
    );
}

#[test]
fn a_huge_spacing_is_blamed_on_the_spacing() {
    let m = fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--spacing",
            "1e300,1,1",
            "-q",
        ],
        &["spacing"],
    );
    assert!(!m.contains("camera"), "{m}");
}

#[test]
fn nan_errors_name_the_file_and_shape_messages_agree_in_number() {
    let dir = TempDir::new("nan-name");
    let nan = dir.path("nan_2x1x1_float32.raw");
    let mut bytes = 1.0f32.to_le_bytes().to_vec();
    bytes.extend_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&nan, bytes).unwrap();
    // (`render`: `info` describes such a file and counts its NaN voxels.)
    fails(
        &["render", nan.to_str().unwrap(), "-o", "/dev/null"],
        &["nan_2x1x1_float32.raw", "non-finite", "--nan"],
    );
    let no_type = dir.path("vol_2x1x1.raw");
    std::fs::write(&no_type, [0u8; 2]).unwrap();
    fails(
        &["info", no_type.to_str().unwrap()],
        &["voxel type of this raw file is unknown"],
    );
    let neither = dir.path("vol.raw");
    std::fs::write(&neither, [0u8; 2]).unwrap();
    fails(
        &["info", neither.to_str().unwrap()],
        &["dimensions and voxel type of this raw file are unknown"],
    );
}

// ---- 5. Options of another engine.

#[test]
fn options_of_another_engine_are_refused_naming_their_engine() {
    fails(
        &["render", "--scene-size", "8", "--pipelines", "8", "-q"],
        &["--pipelines", "emulator"],
    );
    fails(
        &["render", "--scene-size", "8", "--step", "0", "-q"],
        &["--step", "raycast"],
    );
    fails(
        &["render", "--scene-size", "8", "--spp", "2", "-q"],
        &["--spp", "raycast"],
    );
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--engine",
            "raycast",
            "--kernel",
            "box3",
            "-q",
        ],
        &["--kernel", "shearwarp"],
    );
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--engine",
            "emulator",
            "--skip",
            "off",
            "-q",
        ],
        &["--skip", "shearwarp"],
    );
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--engine",
            "raycast",
            "--arith",
            "fixed",
            "-q",
        ],
        &["--arith"],
    );
    // The options of the chosen engine are taken.
    run(args(&[
        "render",
        "--scene-size",
        "8",
        "--size",
        "4,4",
        "--engine",
        "emulator",
        "--pipelines",
        "8",
        "-q",
        "-o",
        "/dev/null",
    ]))
    .unwrap();
    run(args(&[
        "render",
        "--scene-size",
        "8",
        "--size",
        "4,4",
        "--engine",
        "raycast",
        "--step",
        "1",
        "-q",
        "-o",
        "/dev/null",
    ]))
    .unwrap();
}
