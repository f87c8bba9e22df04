//! A deterministic fuzz harness over the readers and `render --size 32,32`, run in a
//! child process under a 4 GiB address-space limit, and a property test of every reader on
//! arbitrary bytes.
//!
//! The seeds are small files in `tests/seeds/` (raw; NRRD raw, gzip, ascii and detached, and a
//! 4D one; NIfTI-1 `.nii` and `.nii.gz`, NIfTI-2 3D and 4D; DICOM explicit little endian with a
//! rescale, and RLE lossless). Every mutant (bit flips, truncations, inserted and deleted bytes,
//! header fields set to extreme values, corrupted gzip streams) must load as a valid volume or
//! fail with a one-line message that is not a Debug dump; every sixth also goes through
//! `sampar-cli render`, which must write a whole image or fail with status 2 and leave nothing.
//! No mutant may panic, hang, or take the process past its memory limit (the child would die
//! of an allocation failure, which the parent sees).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use proptest::prelude::*;
use sampar::io::{self, RawOptions};

use crate::common::{proptest_config, seeded_rng, TempDir};

/// The seeds and the name each mutant is written under.
const SEEDS: &[&str] = &[
    "seed_5x4x3_uint8.raw",
    "raw.nrrd",
    "gzip.nrrd",
    "ascii.nrrd",
    "detached.nhdr",
    "detached.dat",
    "seed.nii",
    "seed.nii.gz",
    "seed_u8.nii",
    "seed2.nii",
    "seed4d.nii",
    "time.nrrd",
    "seed.dcm",
    "seed_rle.dcm",
];

/// Seeds holding several volumes along a fourth axis: read with `--timepoint 1`.
fn timepoint_of(name: &str) -> Option<usize> {
    (name == "seed4d.nii" || name == "time.nrrd").then_some(1)
}

/// Mutants per seed (CI-sized; `SAMPAR_FUZZ_CASES` runs more).
const CASES: usize = 600;

fn seeds_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/seeds")
}

/// The mutations' numbers: the tests' seeded generator ([`seeded_rng`]).
struct Rng(proptest::test_runner::TestRng);

impl Rng {
    fn next(&mut self) -> u64 {
        use proptest::prelude::Rng;
        self.0.next_u64()
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Values a header field is set to.
const NASTY: &[&str] = &[
    "0",
    "-1",
    "1",
    "7",
    "65535",
    "2147483648",
    "99999999999999999999",
    "2000 2000 2000",
    "1000 1000 1000",
    "4 4",
    "5 4 3 2",
    "nan",
    "inf",
    "-0",
    "1e400",
    "",
    "  ",
    "x",
    "(1,0,0)",
    "gzip",
    "ascii",
    "raw",
    "bzip2",
    "big",
    "little",
    "double",
    "uchar",
    "../../etc/passwd",
    "/dev/zero",
    ".",
    "LIST",
];

/// One mutant of `seed` (its bytes), number `n`.
fn mutate(name: &str, seed: &[u8], n: usize) -> Vec<u8> {
    let mut rng = Rng(seeded_rng(n as u64));
    for _ in 0..name.len() {
        rng.next();
    }
    let mut b = seed.to_vec();
    let is_nrrd_text = name.ends_with(".nrrd") || name.ends_with(".nhdr");
    match n % 7 {
        // Bit flips.
        0 => {
            for _ in 0..1 + rng.below(4) {
                if !b.is_empty() {
                    let at = rng.below(b.len());
                    b[at] ^= 1 << rng.below(8);
                }
            }
        }
        // Truncation.
        1 => {
            let keep = rng.below(b.len() + 1);
            b.truncate(keep);
        }
        // Inserted or deleted bytes.
        2 => {
            let at = rng.below(b.len() + 1);
            if rng.below(2) == 0 && at < b.len() {
                let len = 1 + rng.below((b.len() - at).min(16));
                b.drain(at..at + len);
            } else {
                for _ in 0..1 + rng.below(16) {
                    b.insert(at, rng.next() as u8);
                }
            }
        }
        // Header fields: a NRRD line's value, or a NIfTI field.
        3 | 4 if is_nrrd_text => {
            let end = b
                .windows(2)
                .position(|w| w == b"\n\n")
                .map_or(b.len(), |p| p + 1);
            let head = String::from_utf8_lossy(&b[..end]).into_owned();
            let payload = b[end..].to_vec();
            let mut lines: Vec<String> = head.lines().map(String::from).collect();
            if lines.len() > 1 {
                let i = 1 + rng.below(lines.len() - 1);
                if let Some((key, _)) = lines[i].clone().split_once(':') {
                    lines[i] = format!("{key}: {}", NASTY[rng.below(NASTY.len())]);
                }
            }
            let mut out = lines.join("\n").into_bytes();
            out.push(b'\n');
            out.extend_from_slice(&payload);
            b = out;
        }
        3 | 4 if name == "seed2.nii" || name == "seed4d.nii" => {
            // NIfTI-2: dim[0..5], datatype, bitpix, pixdim[1], vox_offset.
            let fields: [(usize, usize); 9] = [
                (16, 8),
                (24, 8),
                (32, 8),
                (40, 8),
                (48, 8),
                (12, 2),
                (14, 2),
                (112, 8),
                (168, 8),
            ];
            let (at, len) = fields[rng.below(fields.len())];
            let values: [u64; 9] = [
                0,
                1,
                9,
                0x8000,
                u64::MAX,
                i64::MAX as u64,
                1 << 40,
                2000,
                0x7FF8_0000_0000_0000,
            ];
            let v = values[rng.below(values.len())].to_le_bytes();
            if at + len <= b.len() {
                b[at..at + len].copy_from_slice(&v[..len]);
            }
        }
        3 | 4 if name.ends_with(".nii") => {
            // dim[0..3], datatype, bitpix, pixdim[1], vox_offset.
            let fields: [(usize, usize); 7] = [
                (40, 2),
                (42, 2),
                (44, 2),
                (46, 2),
                (70, 2),
                (72, 2),
                (108, 4),
            ];
            let (at, len) = fields[rng.below(fields.len())];
            let values: [u32; 8] = [0, 1, 9, 0x8000, 0xFFF0, 0x7FFF, 0xFFFF_FFFF, 2000];
            let v = values[rng.below(values.len())].to_le_bytes();
            if at + len <= b.len() {
                b[at..at + len].copy_from_slice(&v[..len]);
            }
        }
        // Gzip: corrupt the compressed stream, or drop the gzip layer.
        5 if name.ends_with(".gz") || name == "gzip.nrrd" => {
            let start = if name.ends_with(".gz") {
                10
            } else {
                b.windows(2).position(|w| w == b"\n\n").map_or(0, |p| p + 2) + 10
            };
            if start < b.len() {
                let at = start + rng.below(b.len() - start);
                if rng.below(2) == 0 {
                    b[at] = rng.next() as u8;
                } else {
                    b.truncate(at);
                }
            }
        }
        // Random bytes over a stretch.
        _ => {
            let at = rng.below(b.len().max(1));
            for i in at..(at + 1 + rng.below(32)).min(b.len()) {
                b[i] = rng.next() as u8;
            }
        }
    }
    b
}

/// A library error's message: one clear line, never a Debug dump.
fn check_message(what: &str, message: &str) -> Result<(), String> {
    let dumps = ["Error {", "Custom {", "Os {", "kind:", "UnexpectedEof"];
    if message.trim().is_empty() {
        return Err(format!("{what}: an empty message"));
    }
    if let Some(d) = dumps.iter().find(|d| message.contains(**d)) {
        return Err(format!("{what}: a Debug dump ({d}) in '{message}'"));
    }
    Ok(())
}

/// Runs every mutant; returns the failures.
fn fuzz(cases: usize) -> Vec<String> {
    let dir = TempDir::new("fuzz");
    let seeds = seeds_dir();
    let mut failures = Vec::new();
    let mut rendered = 0;
    for name in SEEDS {
        let seed = std::fs::read(seeds.join(name)).expect("seed");
        for n in 0..cases {
            let case = dir.0.join(format!("case{n}"));
            std::fs::create_dir_all(&case).unwrap();
            // The detached pair: one of the two mutated, the other as it is.
            for other in ["detached.nhdr", "detached.dat"] {
                if name.starts_with("detached") && *name != other {
                    std::fs::copy(seeds.join(other), case.join(other)).unwrap();
                }
            }
            let target = if name.ends_with(".dat") {
                "detached.nhdr"
            } else {
                name
            };
            std::fs::write(case.join(name), mutate(name, &seed, n)).unwrap();
            let path = case.join(target);
            let what = format!("{name} mutant {n}");
            let opts = RawOptions {
                timepoint: timepoint_of(name),
                ..Default::default()
            };
            match catch_unwind(AssertUnwindSafe(|| io::load(&path, &opts))) {
                Err(_) => failures.push(format!("{what}: the reader panicked")),
                Ok(Ok(v)) => {
                    let dims = v.dims();
                    if dims.iter().product::<usize>() != v.len() {
                        failures.push(format!("{what}: dims {dims:?} but {} voxels", v.len()));
                    }
                }
                Ok(Err(e)) => {
                    if let Err(f) = check_message(&what, &e.to_string()) {
                        failures.push(f);
                    }
                }
            }
            if n % 6 == 0 {
                rendered += 1;
                let out = case.join("out.exr");
                let mut args = vec![
                    "sampar-cli",
                    "render",
                    path.to_str().unwrap(),
                    "--size",
                    "32,32",
                    "-o",
                    out.to_str().unwrap(),
                    "-q",
                ];
                if timepoint_of(name).is_some() {
                    args.extend(["--timepoint", "1"]);
                }
                match catch_unwind(AssertUnwindSafe(|| sampar_cli::run(args))) {
                    Err(_) => failures.push(format!("{what}: render panicked")),
                    Ok(Ok(())) => match sampar::output::Image::read_exr(&out) {
                        Ok(img) if (img.width(), img.height()) == (32, 32) => {}
                        _ => failures.push(format!("{what}: render wrote no whole image")),
                    },
                    Ok(Err(e)) => {
                        if e.exit_code() != 2 {
                            failures.push(format!("{what}: exit {}", e.exit_code()));
                        }
                        if out.exists() {
                            failures.push(format!("{what}: a failed render left its output"));
                        }
                        if let Err(f) = check_message(&what, &e.to_string()) {
                            failures.push(f);
                        }
                    }
                }
                let stray = std::fs::read_dir(&case)
                    .unwrap()
                    .filter_map(|e| e.ok())
                    .any(|e| e.file_name().to_string_lossy().ends_with(".tmp"));
                if stray {
                    failures.push(format!("{what}: a temporary file was left"));
                }
            }
            let _ = std::fs::remove_dir_all(&case);
        }
    }
    assert!(rendered > 0);
    println!(
        "fuzz: {} mutants, {rendered} renders, {} failures",
        SEEDS.len() * cases,
        failures.len()
    );
    failures
}

/// The child of [`fuzzed_readers_and_renders_fail_cleanly_in_bounded_memory`]: runs
/// the harness under a 4 GiB address-space limit when asked to (otherwise it does nothing).
#[test]
fn fuzz_child() {
    if std::env::var_os("SAMPAR_FUZZ_CHILD").is_none() {
        return;
    }
    crate::hardening::limit_address_space(4 << 30);
    let cases = std::env::var("SAMPAR_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(CASES);
    let failures = fuzz(cases);
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn fuzzed_readers_and_renders_fail_cleanly_in_bounded_memory() {
    let out = crate::hardening::run_child("fuzz::fuzz_child", "SAMPAR_FUZZ_CHILD", &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the fuzz child failed ({:?}):\n{}\n{}",
        out.status,
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    // The child really ran the corpus (and did not return early).
    assert!(
        stdout.contains(&format!("fuzz: {} mutants", SEEDS.len() * CASES)),
        "{stdout}"
    );
}

proptest! {
    #![proptest_config(proptest_config(64))]

    /// Every reader refuses or accepts arbitrary bytes without panicking.
    #[test]
    fn every_reader_survives_arbitrary_bytes(
        bytes in prop::collection::vec(any::<u8>(), 0..700),
        prefix in prop_oneof![
            Just(Vec::new()),
            Just(b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n".to_vec()),
            Just(b"NRRD0004\ntype: float\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\n\n".to_vec()),
            Just({ let mut h = vec![0u8; 4]; h[..4].copy_from_slice(&348i32.to_le_bytes()); h }),
            Just(vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 3]),
            // A DICOM preamble and magic, then a meta group element header.
            Just({ let mut h = vec![0u8; 128]; h.extend_from_slice(b"DICM\x02\x00\x10\x00UI"); h }),
        ],
        ext in prop_oneof![
            Just("x_2x2x2_uint8.raw"), Just("x.nrrd"), Just("x.nhdr"), Just("x.nii"),
            Just("x.nii.gz"), Just("x.dcm")
        ],
    ) {
        let dir = TempDir::new(&format!("arb-{}", ext.replace('.', "-")));
        let path = dir.path(ext);
        let mut content = prefix;
        content.extend_from_slice(&bytes);
        std::fs::write(&path, &content).unwrap();
        let result = catch_unwind(AssertUnwindSafe(|| io::load(&path, &RawOptions::default())));
        prop_assert!(result.is_ok(), "the reader panicked");
        if let Ok(Err(e)) = result {
            prop_assert!(check_message(ext, &e.to_string()).is_ok(), "{e}");
        }
    }
}
