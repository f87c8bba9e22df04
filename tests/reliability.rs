//! Nothing lost, nothing frozen (`docs/reliability.md`): the binary itself, run as a user runs
//! it, under a 4 GiB address space, with signals, a full disk, FIFOs, links to its inputs and
//! hostile names; and the memory estimate against the measured peak.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::TempDir;

/// The binary (`src/bin/sampar.rs`: `sampar-cli`'s `main`).
fn binary() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sampar"))
}

/// `prlimit`, where the machine has it.
fn prlimit() -> Option<PathBuf> {
    ["/usr/bin/prlimit", "/bin/prlimit"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
}

/// Runs the binary with `args` in `dir`, killed after `seconds`; its output.
fn run_in(dir: &Path, args: &[&str], seconds: u64) -> Output {
    let mut child = binary()
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(seconds) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{args:?} still ran after {seconds} s; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A failure as the project promises it: exit status 2 (not a signal, not a panic's 101), one
/// line naming the problem.
fn assert_clean_failure(args: &[&str], out: &Output, needle: &str) {
    let err = stderr(out);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?}: {:?}: {err}",
        out.status
    );
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: one line: {err}"
    );
    assert!(err.starts_with("error: "), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: '{needle}' not in {err}");
    assert!(
        !err.contains("panicked") && !err.contains("memory allocation"),
        "{args:?}: {err}"
    );
}

/// Every case that once aborted (allocations outside the size check) or panicked ("capacity
/// overflow"), run by the binary under `prlimit --as=4294967296`: each either renders or is
/// refused with one line before it allocates what does not fit.
#[test]
fn no_case_aborts_under_a_4_gib_address_space() {
    let Some(prlimit) = prlimit() else {
        println!("skipped: prlimit is not installed (util-linux)");
        return;
    };
    let dir = TempDir::new("reliability-abort");
    // A 1.69 GB u8 volume that the volume check lets through (40 % of 4 GiB), sparse: it reads
    // as zeros without taking the disk.
    let big = dir.path("big_1190x1190x1190_uint8.raw");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(1190u64.pow(3))
        .unwrap();
    let big = big.to_string_lossy().into_owned();
    let refused: Vec<Vec<&str>> = vec![
        vec!["--scene", "blobs", "--scene-size", "2100"],
        vec!["--repeat", "1000000000000", "--scene-size", "8"],
        vec!["--repeat", "18446744073709551615", "--scene-size", "8"],
        vec!["--orbit", "18446744073709551615", "--scene-size", "8"],
        vec!["--orbit", "100000000", "--scene-size", "8"],
        vec![&big, "--engine", "raycast"],
        vec![&big, "--view", "+x"],
        vec![&big, "--orbit", "3", "--up", "1,1,1"],
    ];
    for case in &refused {
        let mut args = vec!["--as=4294967296", env!("CARGO_BIN_EXE_sampar"), "render"];
        args.extend(case.iter().copied());
        args.extend(["--size", "64,64", "-q", "-o"]);
        let out_name = dir.path("out.exr").to_string_lossy().into_owned();
        args.push(&out_name);
        let out = Command::new(&prlimit).args(&args).output().unwrap();
        // Refused by the whole estimate, or by the volume limit before it.
        assert_clean_failure(case, &out, "more than the");
        assert!(!dir.path("out.exr").exists(), "{case:?}: no output");
    }
    // The scene that aborted at 1050 voxels a side now fits: it renders (generated in its
    // own type, without an f32 field beside it).
    let out = Command::new(&prlimit)
        .args(["--as=4294967296", env!("CARGO_BIN_EXE_sampar"), "render"])
        .args(["--scene-size", "1050", "--size", "32,32", "-q", "-o"])
        .arg(dir.path("scene.exr"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.path("scene.exr").exists());
}

/// The `--stats` memory estimate is checked before the work, so it must bound what the work
/// takes: several engines, views, an orbit and a file input, each render's measured peak
/// (resident, `VmHWM`) at most its estimate, and more than its volume (the measure sees it).
#[test]
fn the_measured_peak_never_exceeds_the_estimate() {
    let dir = TempDir::new("reliability-peak");
    let nrrd = dir.path("ramp.nrrd");
    let ramp = sampar::data::procedural::Scene::Phantom
        .generate([160, 150, 140])
        .unwrap();
    sampar::io::write_nrrd(&nrrd, &ramp, false, true).unwrap();
    let nrrd = nrrd.to_string_lossy().into_owned();
    let cases: Vec<Vec<&str>> = vec![
        vec!["--scene-size", "256"],
        vec!["--scene-size", "256", "--view", "+x"],
        vec!["--scene-size", "200", "--engine", "raycast"],
        vec![
            "--scene-size",
            "160",
            "--engine",
            "raycast",
            "--pyramid",
            "on",
        ],
        vec!["--scene-size", "96", "--engine", "emulator"],
        vec!["--scene-size", "160", "--orbit", "4", "--up", "1,1,1"],
        vec!["--scene", "ramp", "--scene-size", "160", "--view", "-y"],
        vec![&nrrd, "--view", "+x", "--png", "p.png"],
    ];
    for case in &cases {
        let mut args = vec!["render", "--size", "384,320", "-q", "-o", "o.exr"];
        args.extend(case.iter().copied());
        args.extend(["--stats", "s.json"]);
        let out = run_in(&dir.0, &args, 300);
        assert!(out.status.success(), "{case:?}: {}", stderr(&out));
        let stats: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path("s.json")).unwrap()).unwrap();
        let memory = &stats["memory"];
        let estimate = memory["estimate_bytes"].as_u64().unwrap();
        let Some(peak) = memory["peak_resident_bytes"].as_u64() else {
            println!("skipped: no VmHWM in /proc/self/status on this machine");
            return;
        };
        let volume = memory["estimate"]["volume_bytes"].as_u64().unwrap();
        println!(
            "{case:?}: peak {} MiB, estimate {} MiB",
            peak >> 20,
            estimate >> 20
        );
        assert!(
            peak <= estimate,
            "{case:?}: peak {peak} > estimate {estimate}: {memory}"
        );
        assert!(
            peak > volume,
            "{case:?}: the peak {peak} holds the volume {volume}"
        );
    }
}

/// Writes a 4x4x4 u8 NRRD header `vol.nhdr` with its data in `vol.raw`, and a transfer
/// function file; returns their bytes.
fn inputs(dir: &TempDir) -> Vec<(PathBuf, Vec<u8>)> {
    let files = [
        (
            "vol.nhdr",
            b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: vol.raw\n\n"
                .to_vec(),
        ),
        ("vol.raw", (0..64u8).map(|v| v * 4).collect()),
        ("tf.json", b"[[0, 0, 0, 0, 0], [255, 1, 1, 1, 1]]".to_vec()),
    ];
    files
        .into_iter()
        .map(|(name, bytes)| {
            std::fs::write(dir.path(name), &bytes).unwrap();
            (dir.path(name), bytes)
        })
        .collect()
}

/// No output replaces an input: by its path, through a symlink, through a hard link (the same
/// device and inode), the volume, a NRRD header's data file and the transfer function file
/// alike. Each is refused before any work, the inputs unchanged and nothing written.
#[test]
fn an_output_never_replaces_an_input_by_path_or_by_file_identity() {
    let dir = TempDir::new("reliability-inputs");
    let before = inputs(&dir);
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink("vol.nhdr", dir.path("link.exr")).unwrap();
        std::os::unix::fs::symlink("vol.raw", dir.path("data-link.json")).unwrap();
    }
    std::fs::hard_link(dir.path("vol.raw"), dir.path("hard.json")).unwrap();
    std::fs::hard_link(dir.path("tf.json"), dir.path("tf-hard.png")).unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["-o", "a.exr", "--stats", "vol.nhdr"],
            "the input volume",
        ),
        (vec!["-o", "link.exr"], "the input volume"),
        (vec!["-o", "a.exr", "--stats", "vol.raw"], "data file"),
        (
            vec!["-o", "a.exr", "--stats", "data-link.json"],
            "data file",
        ),
        (vec!["-o", "a.exr", "--stats", "hard.json"], "data file"),
        (
            vec!["-o", "a.exr", "--tf", "tf.json", "--stats", "tf.json"],
            "transfer function",
        ),
        (
            vec!["-o", "a.exr", "--tf", "tf.json", "--png", "tf-hard.png"],
            "transfer function",
        ),
        (vec!["-o", "vol.nhdr", "--orbit", "2"], "-o"),
    ];
    for (flags, needle) in &cases {
        let mut args = vec!["render", "vol.nhdr", "--size", "8,8", "-q"];
        args.extend(flags.iter().copied());
        let out = run_in(&dir.0, &args, 60);
        assert_clean_failure(&args, &out, needle);
        for (path, bytes) in &before {
            assert_eq!(
                &std::fs::read(path).unwrap(),
                bytes,
                "{args:?}: {path:?} changed"
            );
        }
        assert!(!dir.path("a.exr").exists(), "{args:?}: nothing written");
    }
    // The control: the same volume renders when the outputs are its own.
    let out = run_in(
        &dir.0,
        &["render", "vol.nhdr", "--size", "8,8", "-q", "-o", "a.exr"],
        60,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

/// A FIFO is refused at once, never waited on, whatever its name says: `info`, `render` and
/// `view`, with every extension the readers know and with none.
#[cfg(unix)]
#[test]
fn a_fifo_input_is_refused_at_once_with_every_extension() {
    let dir = TempDir::new("reliability-fifo");
    for ext in [
        "raw", "bin", "dat", "vol", "nrrd", "nhdr", "nii", "nii.gz", "dcm", "dicom", "ima", "",
    ] {
        let name = if ext.is_empty() {
            "pipe".to_string()
        } else {
            format!("pipe.{ext}")
        };
        let status = Command::new("mkfifo")
            .arg(dir.path(&name))
            .status()
            .expect("mkfifo runs");
        assert!(status.success());
        for command in [
            vec!["info", &name],
            vec!["render", &name, "-q", "-o", "a.exr"],
            vec!["view", &name, "--port", "0"],
        ] {
            let out = run_in(&dir.0, &command, 20);
            assert_eq!(out.status.code(), Some(2), "{command:?}: {}", stderr(&out));
            let err = stderr(&out);
            assert!(
                err.contains("FIFO") || err.contains("unknown volume file extension"),
                "{command:?}: {err}"
            );
        }
        std::fs::remove_file(dir.path(&name)).unwrap();
    }
}

/// The names of the files left in `dir`, hidden temporary files too.
fn left(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Starts an orbit of `frames` frames into `dir` and waits for its first frame's temporary
/// file; the child and the seconds that took (the caller waits for the child; on a timeout it
/// is killed and waited for here).
#[allow(clippy::zombie_processes)]
fn start_orbit(dir: &Path, frames: &str) -> (std::process::Child, f64) {
    let start = Instant::now();
    let mut child = binary()
        .args([
            "render",
            "--orbit",
            frames,
            "--scene-size",
            "4",
            "--size",
            "4,4",
            "-q",
        ])
        .arg("-o")
        .arg(dir.join("o.exr"))
        .arg("--png")
        .arg(dir.join("o.png"))
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        if left(dir).iter().any(|n| n.starts_with(".o_000.exr.")) {
            return (child, start.elapsed().as_secs_f64());
        }
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("no first frame in 60 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// `--orbit 100000` checks its 100,000 output names (and 100,000 PNG names) in linear time:
/// its first frame is being written about a second after what a 2-frame orbit takes to start
/// (0.8 s on an idle 2-core machine; the names took minutes when each was compared with every
/// other). The bound is 3 s, for a machine loaded by the rest of the suite. Then SIGTERM and
/// SIGINT, while frames are being written, leave no temporary file and no output.
#[cfg(unix)]
#[test]
fn a_long_orbit_starts_at_once_and_a_signal_leaves_no_temporary_file() {
    for signal in [libc::SIGTERM, libc::SIGINT] {
        let dir = TempDir::new(&format!("reliability-signal-{signal}"));
        let (mut short, baseline) = start_orbit(&dir.0, "2");
        let _ = short.kill();
        let _ = short.wait();
        for f in left(&dir.0) {
            let _ = std::fs::remove_file(dir.path(&f));
        }
        let (mut child, seconds) = start_orbit(&dir.0, "100000");
        println!("signal {signal}: first frame after {seconds:.3} s ({baseline:.3} s for 2)");
        assert!(
            seconds - baseline < 3.0,
            "the first frame came after {seconds:.2} s ({baseline:.2} s for an orbit of 2)"
        );
        // Let it write a few more frames, then interrupt it mid-run.
        std::thread::sleep(Duration::from_millis(200));
        // SAFETY: kill sends a signal to the child this test started.
        assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
        let status = child.wait().unwrap();
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            status.signal(),
            Some(signal),
            "it ends by the signal: {status:?}"
        );
        assert_eq!(left(&dir.0), Vec::<String>::new(), "signal {signal}");
    }
}

/// A disk that fills part-way through a command's outputs leaves none of them: the EXR and PNG
/// written before the stats file failed are not put in place. On a small tmpfs, when this
/// process may mount one.
#[cfg(target_os = "linux")]
#[test]
fn a_full_disk_part_way_through_the_outputs_leaves_none() {
    let dir = TempDir::new("reliability-full-disk");
    // The outputs' sizes on a disk with room.
    let args = |d: &Path| -> Vec<String> {
        [
            "render",
            "--scene-size",
            "64",
            "--size",
            "160,160",
            "-q",
            "-o",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([
            d.join("a.exr").to_string_lossy().into_owned(),
            "--png".into(),
            d.join("a.png").to_string_lossy().into_owned(),
            "--stats".into(),
            d.join("a.json").to_string_lossy().into_owned(),
        ])
        .collect()
    };
    let room = dir.path("room");
    std::fs::create_dir(&room).unwrap();
    let out = binary().args(args(&room)).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let size = |n: &str| std::fs::metadata(room.join(n)).unwrap().len();
    let (exr, png) = (size("a.exr"), size("a.png"));
    // Room for the images (in whole pages) but not for the stats as well.
    let pages = |b: u64| b.div_ceil(4096) * 4096;
    let full = dir.path("full");
    std::fs::create_dir(&full).unwrap();
    let mount = Command::new("mount")
        .args(["-t", "tmpfs", "-o"])
        .arg(format!("size={}", pages(exr) + pages(png)))
        .arg("tmpfs")
        .arg(&full)
        .output();
    match mount {
        Ok(m) if m.status.success() => {}
        Ok(m) => {
            println!(
                "skipped: cannot mount a tmpfs here ({})",
                String::from_utf8_lossy(&m.stderr).trim()
            );
            return;
        }
        Err(e) => {
            println!("skipped: cannot run mount ({e})");
            return;
        }
    }
    let out = binary().args(args(&full)).output().unwrap();
    let listed = left(&full);
    let _ = Command::new("umount").arg(&full).status();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("cannot write"), "{}", stderr(&out));
    assert_eq!(
        listed,
        Vec::<String>::new(),
        "nothing is left on the full disk"
    );
}

/// Messages print file names and header text with control characters escaped: a crafted name
/// or header sends no escape code to the terminal.
#[test]
fn messages_escape_control_characters_of_names_and_headers() {
    let dir = TempDir::new("reliability-escape");
    let name = "evil\u{1b}[2J\u{7}.nrrd";
    std::fs::write(
        dir.path(name),
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: \x1b[31mzip\n\n",
    )
    .unwrap();
    for args in [
        vec!["info", name],
        vec!["render", name, "-q"],
        vec!["render", "missing\u{1b}]0;title\u{7}.raw", "-q"],
    ] {
        let out = run_in(&dir.0, &args, 30);
        assert_eq!(out.status.code(), Some(2));
        let err = stderr(&out);
        assert!(
            !err.bytes().any(|b| b == 0x1b || b == 0x07),
            "{args:?}: {err:?}"
        );
        assert!(err.contains("\\x1b"), "{args:?}: {err}");
    }
}

/// A usage error is one line and the `--help` hint of the subcommand.
#[test]
fn usage_errors_are_one_line_and_the_help_hint() {
    let dir = TempDir::new("reliability-usage");
    for (args, help) in [
        (vec!["render", "--no-such-flag"], "sampar-cli render --help"),
        (vec!["render", "--size", "3"], "sampar-cli render --help"),
        (vec!["info", "--dims"], "sampar-cli info --help"),
        (vec!["frobnicate"], "sampar-cli --help"),
        (vec![], "sampar-cli --help"),
    ] {
        let out = run_in(&dir.0, &args, 30);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = stderr(&out);
        let lines: Vec<&str> = err.trim_end().lines().collect();
        assert_eq!(lines.len(), 2, "{args:?}: {err}");
        assert!(lines[0].starts_with("error: "), "{args:?}: {err}");
        assert!(lines[1].contains(help), "{args:?}: {err}");
    }
}

/// `info` of a volume with no finite voxel says so in one clean line (no run of spaces) and
/// names the way that works (`--nan VALUE`), not `--nan min`, which has nothing to take.
#[test]
fn info_of_an_all_nan_volume_names_the_way_that_works() {
    let dir = TempDir::new("reliability-nan");
    let mut bytes =
        b"NRRD0004\ntype: float\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nendian: little\n\n"
            .to_vec();
    for _ in 0..8 {
        bytes.extend_from_slice(&f32::NAN.to_le_bytes());
    }
    std::fs::write(dir.path("nan.nrrd"), bytes).unwrap();
    let out = run_in(&dir.0, &["info", "nan.nrrd"], 30);
    assert_clean_failure(&["info"], &out, "--nan VALUE");
    let err = stderr(&out);
    assert!(!err.contains("  "), "{err:?}");
    assert!(!err.contains("give --nan min"), "{err}");
}

/// A NIfTI scaling that takes a stored value beyond `f32` is blamed on `scl_slope`, not on NaN
/// in the data.
#[test]
fn a_nifti_scaling_beyond_f32_is_blamed_on_the_scaling() {
    let dir = TempDir::new("reliability-slope");
    let path = dir.path("slope.nii");
    let v = sampar::data::procedural::Scene::Blobs
        .generate([4, 4, 4])
        .unwrap();
    sampar::io::write_nifti(&path, &v).unwrap();
    let mut b = std::fs::read(&path).unwrap();
    b[112..116].copy_from_slice(&1e38f32.to_le_bytes());
    b[116..120].copy_from_slice(&0f32.to_le_bytes());
    std::fs::write(&path, b).unwrap();
    let out = run_in(&dir.0, &["render", "slope.nii", "-q", "-o", "a.exr"], 30);
    assert_clean_failure(&["render"], &out, "scl_slope");
    assert!(!stderr(&out).contains("--nan"), "{}", stderr(&out));
}

/// `-o` does not replace a read-only file: refused, the file unchanged.
#[cfg(unix)]
#[test]
fn a_read_only_output_is_refused_and_kept() {
    use std::os::unix::fs::PermissionsExt;
    let dir = TempDir::new("reliability-read-only");
    std::fs::write(dir.path("keep.exr"), b"kept").unwrap();
    std::fs::set_permissions(dir.path("keep.exr"), std::fs::Permissions::from_mode(0o444)).unwrap();
    let out = run_in(
        &dir.0,
        &["render", "--scene-size", "8", "-q", "-o", "keep.exr"],
        30,
    );
    assert_clean_failure(&["render"], &out, "read-only");
    assert_eq!(std::fs::read(dir.path("keep.exr")).unwrap(), b"kept");
}

/// A gzip NRRD that declares far more than its stream holds is refused without holding what it
/// declares: the child's peak resident memory stays far below the declared size.
#[cfg(target_os = "linux")]
#[test]
fn a_gzip_nrrd_declaring_more_than_it_holds_is_refused_in_little_memory() {
    use std::io::Write;
    let dir = TempDir::new("reliability-gzip");
    // 96 MiB of zeros (about 100 KB compressed), declared as 1 GiB.
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..96 {
        gz.write_all(&zeros).unwrap();
    }
    let mut bytes =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 1024 1024 1024\nencoding: gzip\n\n".to_vec();
    bytes.extend(gz.finish().unwrap());
    std::fs::write(dir.path("bomb.nrrd"), bytes).unwrap();
    let child = binary()
        .args(["info", "bomb.nrrd"])
        .current_dir(&dir.0)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let (code, max_rss_kib) = wait_measured(child);
    assert_eq!(code, Some(2));
    println!("peak resident: {} KiB", max_rss_kib);
    assert!(
        max_rss_kib < 48 << 10,
        "{max_rss_kib} KiB held for a stream of 96 MiB"
    );
}

/// Waits for `child`: its exit code and the largest peak resident memory (`VmHWM` of its
/// `/proc/PID/status`, its own after exec: `wait4`'s figure would carry this big test
/// process's from before the exec) seen while it ran, in KiB.
#[cfg(target_os = "linux")]
fn wait_measured(mut child: std::process::Child) -> (Option<i32>, u64) {
    let status_file = format!("/proc/{}/status", child.id());
    let mut peak = 0;
    loop {
        if let Ok(text) = std::fs::read_to_string(&status_file) {
            if let Some(kb) = text
                .lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
            {
                peak = peak.max(kb);
            }
        }
        if let Some(status) = child.try_wait().unwrap() {
            return (status.code(), peak);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A preset's name names the preset even where the working directory holds a folder of that
/// name (a folder is never a transfer function); a folder that is no preset is refused.
#[test]
fn a_preset_name_beside_a_folder_of_that_name_is_the_preset() {
    let dir = TempDir::new("tf-preset-folder");
    std::fs::create_dir(dir.path("mri")).unwrap();
    std::fs::create_dir(dir.path("bone")).unwrap();
    let base = [
        "render",
        "--scene-size",
        "8",
        "--size",
        "16,16",
        "-q",
        "-o",
        "out.exr",
    ];
    let out = run_in(&dir.0, &[&base[..], &["--tf", "mri"]].concat(), 60);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.path("out.exr").exists());
    let out = run_in(&dir.0, &[&base[..], &["--tf", "bone"]].concat(), 60);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("is a directory"), "{}", stderr(&out));
}
