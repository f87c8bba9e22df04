//! `sampar-cli` end to end, in process: successful renders, and every kind of bad input giving
//! one clear message, exit status 2, no panic and no output file.

use std::path::Path;

use sampar::io::write_raw;
use sampar::output::Image;
use sampar::{Volume, VoxelData};
use sampar_cli::{run, run_to, CliError};

use crate::common::{args, fails, TempDir};

fn small_raw(dir: &TempDir) -> String {
    let v = Volume::new(
        [4, 4, 4],
        [1.0; 3],
        VoxelData::U8((0..64).map(|x| x as u8 * 4).collect()),
    )
    .unwrap();
    let path = dir.path("small_4x4x4_uint8.raw");
    write_raw(&path, &v, false).unwrap();
    path.to_string_lossy().into_owned()
}

fn out(dir: &TempDir, name: &str) -> String {
    dir.path(name).to_string_lossy().into_owned()
}

#[test]
fn renders_the_default_scene_with_png_and_stats() {
    let dir = TempDir::new("cli-default");
    let (exr, png, stats) = (out(&dir, "a.exr"), out(&dir, "a.png"), out(&dir, "a.json"));
    run(args(&[
        "render",
        "--scene-size",
        "24",
        "--size",
        "40,30",
        "-o",
        &exr,
        "--png",
        &png,
        "--stats",
        &stats,
        "--quiet",
    ]))
    .unwrap();
    let image = Image::read_exr(Path::new(&exr)).unwrap();
    assert_eq!((image.width(), image.height()), (40, 30));
    assert!(
        image.pixels().iter().any(|p| p[3] > 0.05),
        "the scene is visible"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(json["engine"], "shearwarp");
    assert_eq!(json["dims"], serde_json::json!([24, 24, 24]));
    assert!(json["samples"].as_u64().unwrap() > 0);
    assert!(json["timings"]["render_seconds"].as_f64().is_some());
    assert_eq!(json["camera"]["projection"], "perspective");
    assert!(std::fs::metadata(&png).unwrap().len() > 0);
    assert_eq!(
        dir.files(),
        vec!["a.exr", "a.json", "a.png"],
        "no temporary file left"
    );
}

#[test]
fn negative_vectors_parse_in_both_forms() {
    let dir = TempDir::new("cli-negative");
    let raw = small_raw(&dir);
    for form in [vec!["--eye=-20,5,-30"], vec!["--eye", "-20,5,-30"]] {
        let exr = out(&dir, "n.exr");
        let mut list = vec![
            "render",
            raw.as_str(),
            "--size",
            "8,8",
            "-o",
            exr.as_str(),
            "--quiet",
        ];
        list.extend(form.iter().copied());
        run(args(&list)).unwrap();
        std::fs::remove_file(&exr).unwrap();
    }
}

#[test]
fn renders_a_raw_file_with_each_engine() {
    let dir = TempDir::new("cli-engines");
    let raw = small_raw(&dir);
    for engine in ["raycast", "shearwarp"] {
        let exr = out(&dir, &format!("{engine}.exr"));
        run(args(&[
            "render",
            &raw,
            "--engine",
            engine,
            "--size",
            "16,16",
            "-o",
            &exr,
            "--quiet",
            "--parallel",
        ]))
        .unwrap();
        assert!(Path::new(&exr).exists());
    }
}

#[test]
fn bad_inputs_fail_cleanly_without_output() {
    let dir = TempDir::new("cli-bad");
    let raw = small_raw(&dir);
    let exr = out(&dir, "bad.exr");
    // Files with problems.
    let truncated = dir.path("t_4x4x4_uint8.raw");
    std::fs::write(&truncated, [0u8; 63]).unwrap();
    let oversized = dir.path("o_4x4x4_uint8.raw");
    std::fs::write(&oversized, [0u8; 65]).unwrap();
    let nan = dir.path("nan_2x1x1_float32.raw");
    std::fs::write(&nan, [1f32.to_le_bytes(), f32::NAN.to_le_bytes()].concat()).unwrap();
    let nrrd = dir.path("bad.nrrd");
    std::fs::write(
        &nrrd,
        b"NRRD0004\ntype: uchar\ndimension: 3\nencoding: raw\n\n\0\0",
    )
    .unwrap();
    let nifti = dir.path("bad.nii");
    let mut header = vec![0u8; 352];
    header[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (n, d) in [3i16, 2, 2, 2, 1, 1, 1, 1].iter().enumerate() {
        header[40 + 2 * n..42 + 2 * n].copy_from_slice(&d.to_le_bytes());
    }
    header[70..72].copy_from_slice(&64i16.to_le_bytes()); // float64: unsupported
    header[72..74].copy_from_slice(&64i16.to_le_bytes());
    for n in 0..8 {
        header[76 + 4 * n..80 + 4 * n].copy_from_slice(&1f32.to_le_bytes());
    }
    header[108..112].copy_from_slice(&352f32.to_le_bytes());
    header[344..348].copy_from_slice(b"n+1\0");
    header.extend_from_slice(&[0u8; 64]);
    std::fs::write(&nifti, &header).unwrap();
    let empty_tf = dir.path("empty.json");
    std::fs::write(&empty_tf, r#"{"points": []}"#).unwrap();
    let unsorted_tf = dir.path("unsorted.json");
    std::fs::write(&unsorted_tf, r#"{"points": [[9,0,0,0,0],[1,0,0,0,0]]}"#).unwrap();
    let p = |x: &Path| x.to_string_lossy().into_owned();
    let (truncated, oversized, nan, nrrd, nifti) =
        (p(&truncated), p(&oversized), p(&nan), p(&nrrd), p(&nifti));
    let (empty_tf, unsorted_tf) = (p(&empty_tf), p(&unsorted_tf));
    let missing_dir = out(&dir, "no/such/dir/x.exr");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["render", &truncated, "-o", &exr],
            vec!["63 bytes", "64 were expected"],
        ),
        (
            vec!["render", &oversized, "-o", &exr],
            vec!["65 bytes", "64 were expected"],
        ),
        (
            vec![
                "render",
                &raw,
                "--dims",
                "1099511627776,1099511627776,1099511627776",
                "-o",
                &exr,
            ],
            vec!["overflow"],
        ),
        (
            vec!["render", &raw, "--dims", "0,4,4", "-o", &exr],
            vec!["at least 1"],
        ),
        (
            vec!["render", &raw, "--dtype", "u12", "-o", &exr],
            vec!["unknown voxel type 'u12'"],
        ),
        (vec!["render", &nrrd, "-o", &exr], vec!["sizes"]),
        (vec!["render", &nifti, "-o", &exr], vec!["datatype"]),
        (vec!["render", &nan, "-o", &exr], vec!["non-finite"]),
        (
            vec!["render", &raw, "--tf", &empty_tf, "-o", &exr],
            vec!["no control points"],
        ),
        (
            vec!["render", &raw, "--tf", &unsorted_tf, "-o", &exr],
            vec!["not sorted"],
        ),
        (
            vec!["render", &raw, "--eye", "1.5,1.5,1.5", "-o", &exr],
            vec!["equals target"],
        ),
        (
            vec!["render", &raw, "--eye", "1.5,30,1.5", "-o", &exr],
            vec!["parallel to the view"],
        ),
        (
            vec!["render", &raw, "--fov", "0", "-o", &exr],
            vec!["outside (0, 180)"],
        ),
        (
            vec!["render", &raw, "--eye", "1e200,0,0", "-o", &exr],
            vec!["scale the scene down"],
        ),
        (
            vec!["render", &raw, "--fov", "180", "-o", &exr],
            vec!["outside (0, 180)"],
        ),
        (
            vec!["render", &raw, "--fov", "-10", "-o", &exr],
            vec!["outside (0, 180)"],
        ),
        (
            vec!["render", &raw, "--size", "0,10", "-o", &exr],
            vec!["zero side"],
        ),
        (
            vec!["render", &raw, "-o", &missing_dir],
            vec!["does not exist"],
        ),
        (
            vec!["render", &raw, "--engine", "magic", "-o", &exr],
            vec!["--engine \"magic\": say shearwarp, emulator or raycast"],
        ),
        (
            vec!["render", &raw, "--kernel", "cubic", "-o", &exr],
            vec!["cubic"],
        ),
        (
            vec!["render", "--scene", "teapot", "-o", &exr],
            vec!["unknown scene"],
        ),
        (
            vec![
                "render",
                &raw,
                "--eye",
                "1.5,1.5,1.6",
                "--target",
                "1.5,1.5,9",
                "-o",
                &exr,
            ],
            vec!["--engine raycast"],
        ),
        (
            vec![
                "render",
                "/no/such/file.raw",
                "--dims",
                "4,4,4",
                "--dtype",
                "u8",
                "-o",
                &exr,
            ],
            vec!["/no/such/file.raw"],
        ),
        (
            vec!["render", &raw, "--threads", "0", "-o", &exr],
            vec!["--threads"],
        ),
        (
            vec![
                "render", &raw, "--step", "0", "--engine", "raycast", "-o", &exr,
            ],
            vec!["--step"],
        ),
    ];
    for (list, needles) in &cases {
        fails(list, needles);
        assert!(!Path::new(&exr).exists(), "{list:?} left an output file");
    }
    // Nothing but the inputs remains: no partial or temporary files.
    assert_eq!(
        dir.files()
            .iter()
            .filter(|f| f.contains("bad.exr") || f.contains(".tmp"))
            .count(),
        0
    );
}

#[test]
fn usage_errors_exit_2_and_help_exits_0() {
    match run(args(&["render", "--size", "12"])) {
        Err(e @ CliError::Usage(_)) => assert_eq!(e.exit_code(), 2),
        other => panic!("expected a usage error, got {other:?}"),
    }
    match run(args(&["--help"])) {
        Err(e) => assert_eq!(e.exit_code(), 0),
        Ok(()) => panic!("--help returns its text as an error value"),
    }
}

#[test]
fn info_describes_a_volume() {
    let v = Volume::new(
        [4, 3, 2],
        [0.5, 1.0, 2.0],
        VoxelData::I16((0..24).map(|x| x * 10 - 100).collect()),
    )
    .unwrap();
    let text = sampar_cli::describe(&v);
    assert!(text.contains("4 x 3 x 2"), "{text}");
    assert!(text.contains("i16"));
    assert!(text.contains("-100 .. 130"), "{text}");
}

#[test]
fn a_ct_like_nrrd_renders_with_defaults() {
    // A CT-like phantom in Hounsfield units, as a gzip NRRD with anisotropic spacing: the
    // default camera and the histogram transfer function must show it.
    let dir = TempDir::new("cli-nrrd");
    let v = sampar::data::procedural::Scene::Phantom
        .generate_as([40, 36, 24], [0.96, 0.96, 1.5], sampar::VoxelType::I16)
        .unwrap();
    let nrrd = dir.path("ct.nrrd");
    sampar::io::write_nrrd(&nrrd, &v, false, true).unwrap();
    for engine in ["shearwarp", "emulator", "raycast"] {
        let exr = out(&dir, &format!("ct-{engine}.exr"));
        run(args(&[
            "render",
            &nrrd.to_string_lossy(),
            "--engine",
            engine,
            "--size",
            "48,40",
            "-o",
            &exr,
            "--quiet",
        ]))
        .unwrap();
        let image = Image::read_exr(Path::new(&exr)).unwrap();
        let covered = image.pixels().iter().filter(|p| p[3] > 0.5).count();
        assert!(
            covered > 48 * 40 / 10,
            "{engine}: only {covered} pixels show the phantom"
        );
    }
}

#[test]
fn timing_prints_table_3_and_counts_a_scene() {
    let printed = |a: &[&str]| {
        let mut out = Vec::new();
        run_to(args(a), &mut out).unwrap();
        String::from_utf8(out).unwrap()
    };
    let table = printed(&["timing"]);
    // Table 3 of the paper (T_m = 8 ns): V = cbrt(N_p / (N_f T_m)), rounded.
    for row in [
        "| N_f \\ N_p | 2 | 4 | 8 | 16 | 32 | 64 |",
        "| 30 | 203 | 255 | 322 | 405 | 511 | 644 |",
        "| 20 | 232 | 292 | 368 | 464 | 585 | 737 |",
        "| 10 | 292 | 368 | 464 | 585 | 737 | 928 |",
    ] {
        assert!(table.contains(row), "missing {row:?} in:\n{table}");
    }
    assert!(
        !table.contains("Scene:"),
        "no scene was asked for:\n{table}"
    );
    // Other frame rates and pipelines change the table's rows and columns.
    let other = printed(&["timing", "--frame-rates", "60", "--table-pipelines", "4,8"]);
    assert!(other.contains("| N_f \\ N_p | 4 | 8 |"), "{other}");
    assert!(other.contains("| 60 | 203 | 255 |"), "{other}");
    let scene = printed(&[
        "timing",
        "--scene",
        "blobs",
        "--scene-size",
        "16",
        "--size",
        "16,16",
        "--pipelines",
        "8",
    ]);
    assert!(
        scene.contains("Scene: 16x16x16 u8, perspective view"),
        "{scene}"
    );
    assert!(scene.contains("N_p = 8"), "{scene}");
    // Eq. 10 without mip: 16^3 / 8 cycles, at 8 ns a cycle.
    assert!(
        scene.contains("V^3/N_p = 512 cycles: 244140.6 frames/s"),
        "{scene}"
    );
    let cycles: u64 = scene
        .lines()
        .find_map(|l| l.trim().strip_prefix("cycles per frame"))
        .and_then(|rest| rest.split(',').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no cycle count in:\n{scene}"));
    assert!(
        cycles >= 512,
        "{cycles} cycles: fewer than the voxels over N_p"
    );
    fails(&["timing", "--t-m-ns", "0"], &["--t-m-ns"]);
}

#[test]
fn bits_prints_the_sweep() {
    let mut out = Vec::new();
    run_to(
        args(&["bits", "--scene-size", "12", "--size", "16"]),
        &mut out,
    )
    .unwrap();
    let text = String::from_utf8(out).unwrap();
    for scene in [
        "blobs u8 12^3",
        "phantom i16 12^3",
        "blobs f32 in [0,1] 12^3",
    ] {
        assert!(
            text.contains(&format!("{scene}: f32 gives ")),
            "no sweep of {scene} in:\n{text}"
        );
    }
    // One row per swept width (4 to 24 bits, even), each with four PSNRs, per scene.
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("| ") && l.as_bytes().get(2).is_some_and(u8::is_ascii_digit))
        .collect();
    assert_eq!(rows.len(), 3 * 11, "{text}");
    for (row, bits) in rows.iter().zip((4..=24).step_by(2).cycle()) {
        let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
        assert_eq!(cells[0], bits.to_string(), "{row}");
        assert_eq!(cells.len(), 5, "{row}");
        for db in &cells[1..] {
            let db: f64 = db.parse().unwrap_or_else(|_| panic!("{row}"));
            assert!(db.is_finite() && db > 0.0, "{row}");
        }
    }
    assert_eq!(
        text.matches("Smallest widths within 0.5 dB of f32").count(),
        3,
        "{text}"
    );
}

#[test]
fn orbit_numbers_its_frames_and_stats_time_each() {
    let dir = TempDir::new("cli-orbit");
    let (exr, png, stats) = (out(&dir, "o.exr"), out(&dir, "o.png"), out(&dir, "o.json"));
    run(args(&[
        "render",
        "--scene",
        "shell",
        "--scene-size",
        "20",
        "--size",
        "24,20",
        "--orbit",
        "4",
        "-o",
        &exr,
        "--png",
        &png,
        "--stats",
        &stats,
        "--quiet",
    ]))
    .unwrap();
    assert_eq!(
        dir.files(),
        vec![
            "o.json",
            "o_000.exr",
            "o_000.png",
            "o_001.exr",
            "o_001.png",
            "o_002.exr",
            "o_002.png",
            "o_003.exr",
            "o_003.png"
        ]
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let frames = json["frame_render_seconds"].as_array().unwrap();
    assert_eq!(frames.len(), 4);
    assert!(frames.iter().all(|s| s.as_f64().unwrap() > 0.0));
    assert!(json["prepare_seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(json["frames"].as_array().unwrap().len(), 4);
    // Frame 0 is the given camera; 90 degrees round the up vector turns the view.
    let eyes: Vec<[f64; 3]> = json["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| serde_json::from_value(f["camera"]["eye"].clone()).unwrap())
        .collect();
    assert_ne!(eyes[0], eyes[1]);
    assert!(
        (eyes[0][1] - eyes[2][1]).abs() < 1e-9,
        "the orbit keeps the height on the up axis"
    );
    let single = out(&dir, "single.exr");
    run(args(&[
        "render",
        "--scene",
        "shell",
        "--scene-size",
        "20",
        "--size",
        "24,20",
        "-o",
        &single,
        "--quiet",
    ]))
    .unwrap();
    let a = Image::read_exr(Path::new(&single)).unwrap();
    let b = Image::read_exr(&dir.0.join("o_000.exr")).unwrap();
    assert_eq!(a, b, "frame 0 is the single render");
}

#[test]
fn repeat_writes_once_and_times_every_frame() {
    let dir = TempDir::new("cli-repeat");
    let (exr, stats) = (out(&dir, "r.exr"), out(&dir, "r.json"));
    run(args(&[
        "render",
        "--scene-size",
        "16",
        "--size",
        "16,16",
        "--repeat",
        "3",
        "-o",
        &exr,
        "--stats",
        &stats,
        "--quiet",
        "--skip",
        "off",
        "--simd",
        "off",
    ]))
    .unwrap();
    assert_eq!(dir.files(), vec!["r.exr", "r.json"]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(json["frame_render_seconds"].as_array().unwrap().len(), 3);
    assert_eq!(json["engine_counters"]["skip"], false);
    assert_eq!(json["engine_counters"]["lanes"], "scalar");
    // One frame has the fields too.
    let one = out(&dir, "one.json");
    run(args(&[
        "render",
        "--scene-size",
        "16",
        "--size",
        "8,8",
        "-o",
        &exr,
        "--stats",
        &one,
        "-q",
    ]))
    .unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&one).unwrap()).unwrap();
    assert_eq!(json["frame_render_seconds"].as_array().unwrap().len(), 1);
    assert!(json["prepare_seconds"].as_f64().is_some());
}

#[test]
fn orbit_refuses_a_device_and_zero_frames() {
    fails(
        &[
            "render",
            "--scene-size",
            "8",
            "--orbit",
            "3",
            "-o",
            "/dev/null",
            "-q",
        ],
        &["--orbit", "file name"],
    );
    fails(
        &["render", "--scene-size", "8", "--orbit", "0", "-q"],
        &["--orbit 0"],
    );
    fails(
        &["render", "--scene-size", "8", "--repeat", "0", "-q"],
        &["--repeat 0"],
    );
    fails(
        &["render", "--scene-size", "8", "--skip", "maybe", "-q"],
        &["on or off"],
    );
}

#[test]
fn trace_prints_table_1_and_refuses_bad_sizes() {
    run(args(&["trace"])).unwrap();
    run(args(&[
        "trace",
        "--pipelines",
        "3",
        "--scene-size",
        "12",
        "--kernel",
        "lagrange2",
        "--slices",
        "1",
        "--cycles",
        "5",
    ]))
    .unwrap();
    fails(
        &["trace", "--pipelines", "0"],
        &["--pipelines 0", "between 1 and 64"],
    );
    fails(
        &["trace", "--scene-size", "65"],
        &["--scene-size 65", "1 to 64"],
    );
    fails(&["trace", "--slices", "5"], &["--slices 5", "4 slices"]);
    fails(&["trace", "--kernel", "cubic"], &["cubic"]);
}

/// A float volume with NaN marking "no data" renders with `--nan`, and
/// without it the refusal names the flag.
#[test]
fn nan_marked_volumes_render_with_the_nan_flag() {
    let dir = crate::common::TempDir::new("cli-nan");
    let raw = dir.path("v_16x16x16_float32.raw");
    let v: Vec<f32> = (0..4096)
        .map(|n| {
            if n % 16 < 3 {
                f32::NAN
            } else {
                (n % 97) as f32 / 97.0
            }
        })
        .collect();
    std::fs::write(
        &raw,
        v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(),
    )
    .unwrap();
    let out = dir.path("out.exr");
    let (raw_s, out_s) = (raw.to_str().unwrap(), out.to_str().unwrap());
    crate::common::fails(
        &["render", raw_s, "--size", "32,32", "-o", out_s],
        &["--nan"],
    );
    assert!(!out.exists(), "no output on refusal");
    for policy in ["min", "max", "0.25", "-1"] {
        run(crate::common::args(&[
            "render", raw_s, "--size", "32,32", "--nan", policy, "-o", out_s,
        ]))
        .unwrap();
        assert!(out.exists(), "--nan {policy}");
    }
    crate::common::fails(
        &["render", raw_s, "--nan", "lots", "-o", out_s],
        &["--nan", "min, max or a finite number"],
    );
    // info counts them (3 of every 16 voxels) instead of refusing the file.
    let v = sampar::io::load(
        &raw,
        &sampar::io::RawOptions {
            non_finite: sampar::data::volume::NonFinite::Min,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(v.non_finite_mapped(), 768);
    run(crate::common::args(&["info", raw_s])).unwrap();
}
