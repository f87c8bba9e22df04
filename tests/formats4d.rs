//! NIfTI-2 files read like NIfTI-1, and 4D NIfTI and NRRD files (fMRI, time
//! series) read one 3D volume at a time with `--timepoint N`; without it a file holding more
//! than one is refused with a message that names the flag and the count. Every file here is
//! made by the test itself.

use std::io::Write;
use std::path::PathBuf;

use sampar_core::io::{self, read_nifti, read_nrrd, write_nifti, RawOptions};
use sampar_core::{Error, Volume, VoxelData, VoxelType};

use crate::common::*;

const DIMS: [usize; 3] = [5, 4, 3];
const SPACING: [f64; 3] = [0.5, 1.25, 2.0];
const N: usize = 60;

/// Volume `t` of a series: every voxel different, and different from every other volume's.
fn frame(ty: VoxelType, t: usize) -> Volume {
    let data = match ty {
        VoxelType::U8 => VoxelData::U8((0..N).map(|i| (i * 3 + 1 + 61 * t) as u8).collect()),
        VoxelType::U16 => VoxelData::U16((0..N).map(|i| (1000 + i * 257 + 7 * t) as u16).collect()),
        VoxelType::I16 => {
            VoxelData::I16((0..N).map(|i| i as i16 * 311 - 9000 + t as i16).collect())
        }
        VoxelType::F32 => VoxelData::F32(
            (0..N)
                .map(|i| i as f32 * 0.37 - 5.0 + t as f32 * 100.0)
                .collect(),
        ),
    };
    Volume::new(DIMS, SPACING, data).unwrap()
}

fn datatype(ty: VoxelType) -> (i16, i16) {
    match ty {
        VoxelType::U8 => (2, 8),
        VoxelType::I16 => (4, 16),
        VoxelType::U16 => (512, 16),
        VoxelType::F32 => (16, 32),
    }
}

/// A single-file NIfTI-2 (the 540-byte `nifti_2_header`, the extension flag, the data at 544)
/// of `frames`, in either byte order; `dim` is `dim[0..8]` (sizes past 3 as given).
fn nifti2(frames: &[Volume], dim: [i64; 8], big_endian: bool) -> Vec<u8> {
    let ty = frames[0].voxel_type();
    let (code, bitpix) = datatype(ty);
    let mut h = vec![0u8; 544];
    let mut put = |at: usize, b: &[u8]| {
        let mut b = b.to_vec();
        if big_endian {
            b.reverse();
        }
        h[at..at + b.len()].copy_from_slice(&b);
    };
    put(0, &540i32.to_le_bytes());
    put(12, &code.to_le_bytes());
    put(14, &bitpix.to_le_bytes());
    for (n, d) in dim.iter().enumerate() {
        put(16 + 8 * n, &d.to_le_bytes());
    }
    let pixdim = [1.0, SPACING[0], SPACING[1], SPACING[2], 2.5, 1.0, 1.0, 1.0];
    for (n, p) in pixdim.iter().enumerate() {
        put(104 + 8 * n, &p.to_le_bytes());
    }
    put(168, &544i64.to_le_bytes());
    put(176, &1.0f64.to_le_bytes());
    h[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
    for f in frames {
        h.extend(f.data().to_bytes(big_endian));
    }
    h
}

/// A NIfTI-1 of `frames` along the fourth dimension: sampar's own 3D writer, its dim[] edited.
fn nifti1_4d(dir: &TempDir, frames: &[Volume]) -> Vec<u8> {
    let p = dir.path("one.nii");
    write_nifti(&p, &frames[0]).unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[40..42].copy_from_slice(&4i16.to_le_bytes());
    bytes[48..50].copy_from_slice(&(frames.len() as i16).to_le_bytes());
    for f in &frames[1..] {
        bytes.extend(f.data().to_bytes(false));
    }
    bytes
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn write(dir: &TempDir, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.path(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn load(p: &std::path::Path, timepoint: Option<usize>) -> sampar_core::Result<Volume> {
    io::load(
        p,
        &RawOptions {
            timepoint,
            ..Default::default()
        },
    )
}

fn assert_same(a: &Volume, b: &Volume, what: &str) {
    assert_eq!(a.dims(), b.dims(), "{what}");
    assert_eq!(a.spacing(), b.spacing(), "{what}");
    assert_eq!(a.data(), b.data(), "{what}");
}

fn unsupported(e: &Error, needles: &[&str]) {
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    for n in needles {
        assert!(e.to_string().contains(n), "'{e}' lacks '{n}'");
    }
}

#[test]
fn nifti2_reads_like_nifti1_in_every_type_and_byte_order() {
    let dir = TempDir::new("nifti2");
    for ty in [
        VoxelType::U8,
        VoxelType::U16,
        VoxelType::I16,
        VoxelType::F32,
    ] {
        let v = frame(ty, 0);
        // The same volume through NIfTI-1, as the reference.
        let one = dir.path("v1.nii");
        write_nifti(&one, &v).unwrap();
        let via1 = read_nifti(&one).unwrap();
        assert_same(&via1, &v, "NIfTI-1");
        for big in [false, true] {
            let bytes = nifti2(std::slice::from_ref(&v), [3, 5, 4, 3, 1, 1, 1, 1], big);
            for (name, bytes) in [("v2.nii", bytes.clone()), ("v2.nii.gz", gzip(&bytes))] {
                let p = write(&dir, name, &bytes);
                let got = read_nifti(&p).unwrap();
                assert_same(&got, &v, &format!("{ty:?} big {big} {name}"));
                assert_eq!(got.time_point(), (0, 1));
            }
        }
    }
}

#[test]
fn bad_nifti2_headers_are_refused_clearly() {
    let dir = TempDir::new("nifti2-bad");
    let v = frame(VoxelType::U8, 0);
    let good = nifti2(&[v], [3, 5, 4, 3, 1, 1, 1, 1], false);
    // Truncated inside the wider header: it says NIfTI-2 and the sizes.
    let p = write(&dir, "short.nii", &good[..400]);
    let e = read_nifti(&p).unwrap_err();
    assert!(
        e.to_string()
            .contains("NIfTI-2 header has 540 bytes, this file has 400"),
        "{e}"
    );
    // A header/image pair, a corrupt magic, a bad size, a short data block.
    let mut pair = good.clone();
    pair[4..8].copy_from_slice(b"ni2\0");
    let e = read_nifti(&write(&dir, "pair.nii", &pair)).unwrap_err();
    unsupported(&e, &["magic ni2", "single .nii"]);
    let mut magic = good.clone();
    magic[5] = b'x';
    let e = read_nifti(&write(&dir, "magic.nii", &magic)).unwrap_err();
    assert!(
        matches!(e, Error::BadHeader { .. }) && e.to_string().contains("magic"),
        "{e}"
    );
    let mut size = good.clone();
    size[16 + 8..16 + 16].copy_from_slice(&(-5i64).to_le_bytes());
    let e = read_nifti(&write(&dir, "size.nii", &size)).unwrap_err();
    assert!(e.to_string().contains("dim[1] is -5"), "{e}");
    let e = read_nifti(&write(&dir, "data.nii", &good[..good.len() - 1])).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 60,
                actual: 59,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn a_4d_nifti_reads_the_volume_asked_for_and_refuses_without_timepoint() {
    let dir = TempDir::new("nifti-4d");
    for ty in [VoxelType::U8, VoxelType::F32] {
        let frames: Vec<Volume> = (0..3).map(|t| frame(ty, t)).collect();
        let files = [
            ("n1.nii", nifti1_4d(&dir, &frames)),
            ("n2.nii", nifti2(&frames, [4, 5, 4, 3, 3, 1, 1, 1], false)),
            (
                "n2be.nii.gz",
                gzip(&nifti2(&frames, [4, 5, 4, 3, 3, 1, 1, 1], true)),
            ),
        ];
        for (name, bytes) in files {
            let p = write(&dir, name, &bytes);
            let e = load(&p, None).unwrap_err();
            unsupported(
                &e,
                &["3 3D volumes", "choose one with --timepoint N (0 to 2)"],
            );
            for (t, want) in frames.iter().enumerate() {
                let got = load(&p, Some(t)).unwrap();
                assert_same(&got, want, &format!("{name} t {t}"));
                assert_eq!(got.time_point(), (t, 3));
            }
            let e = load(&p, Some(3)).unwrap_err();
            unsupported(&e, &["--timepoint 3", "3 volumes", "numbered 0 to 2"]);
        }
    }
    // The fourth size counts in the data size; a file one volume short says so.
    let frames: Vec<Volume> = (0..3).map(|t| frame(VoxelType::U8, t)).collect();
    let bytes = nifti2(&frames, [4, 5, 4, 3, 3, 1, 1, 1], false);
    let p = write(&dir, "short.nii", &bytes[..bytes.len() - N]);
    let e = load(&p, Some(0)).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 180,
                actual: 120,
                ..
            }
        ) && e.to_string().contains("3 volumes"),
        "{e}"
    );
    // A compressed file one volume short is caught after the volume asked for, too.
    let p = write(&dir, "short.nii.gz", &gzip(&bytes[..bytes.len() - N]));
    let e = load(&p, Some(0)).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 180,
                actual: 120,
                ..
            }
        ),
        "{e}"
    );
    // An offset past any file (NIfTI-1 stores it as f32) is refused, never wrapped.
    let mut far = nifti1_4d(&dir, &frames);
    far[108..112].copy_from_slice(&1.0e30f32.to_le_bytes());
    let p = write(&dir, "far.nii.gz", &gzip(&far));
    let e = load(&p, Some(2)).unwrap_err();
    assert!(
        matches!(e, Error::BadHeader { .. }) && e.to_string().contains("vox_offset"),
        "{e}"
    );
    // Beyond the fourth dimension every size must be 1.
    let p = write(
        &dir,
        "5d.nii",
        &nifti2(&frames, [5, 5, 4, 3, 1, 3, 1, 1], false),
    );
    unsupported(
        &load(&p, Some(0)).unwrap_err(),
        &["beyond the fourth", "[5, 4, 3, 1, 3]"],
    );
    // A 3D file takes --timepoint 0 and nothing else.
    let p = write(
        &dir,
        "3d.nii",
        &nifti2(&frames[..1], [3, 5, 4, 3, 1, 1, 1, 1], false),
    );
    assert_same(&load(&p, Some(0)).unwrap(), &frames[0], "3D, --timepoint 0");
    unsupported(
        &load(&p, Some(1)).unwrap_err(),
        &["--timepoint 1", "single 3D volume"],
    );
}

/// A NRRD with the header `lines` (magic and blank line added) and `data`.
fn nrrd(dir: &TempDir, name: &str, lines: &[&str], data: &[u8]) -> PathBuf {
    let mut bytes = b"NRRD0004\n".to_vec();
    for l in lines {
        bytes.extend_from_slice(l.as_bytes());
        bytes.push(b'\n');
    }
    bytes.push(b'\n');
    bytes.extend_from_slice(data);
    write(dir, name, &bytes)
}

#[test]
fn a_4d_nrrd_picks_along_the_axis_its_kinds_call_non_spatial() {
    let dir = TempDir::new("nrrd-4d");
    let frames: Vec<Volume> = (0..3).map(|t| frame(VoxelType::I16, t)).collect();
    // Time last (slowest): the frames one after another.
    let last: Vec<u8> = frames
        .iter()
        .flat_map(|f| f.data().to_bytes(false))
        .collect();
    // A list axis first (fastest): the frames interleaved voxel by voxel.
    let bytes: Vec<Vec<u8>> = frames.iter().map(|f| f.data().to_bytes(false)).collect();
    let mut first = Vec::new();
    for i in 0..N {
        for b in &bytes {
            first.extend_from_slice(&b[2 * i..2 * i + 2]);
        }
    }
    let ascii_last: String = frames
        .iter()
        .flat_map(|f| (0..N).map(move |i| f.value(i % 5, (i / 5) % 4, i / 20).to_string()))
        .collect::<Vec<_>>()
        .join(" ");
    let cases: Vec<(&str, Vec<&str>, Vec<u8>)> = vec![
        (
            "time.nrrd",
            vec![
                "kinds: domain domain domain time",
                "encoding: raw",
                "sizes: 5 4 3 3",
                "spacings: 0.5 1.25 2 1",
            ],
            last.clone(),
        ),
        (
            "gzip.nrrd",
            vec![
                "kinds: space space space time",
                "encoding: gzip",
                "sizes: 5 4 3 3",
                "spacings: 0.5 1.25 2 nan",
            ],
            gzip(&last),
        ),
        (
            "ascii.nrrd",
            vec![
                "kinds: domain domain domain list",
                "encoding: ascii",
                "sizes: 5 4 3 3",
                "spacings: 0.5 1.25 2 1",
            ],
            ascii_last.into_bytes(),
        ),
        (
            "list.nrrd",
            vec![
                "kinds: list domain domain domain",
                "encoding: raw",
                "sizes: 3 5 4 3",
                "spacings: nan 0.5 1.25 2",
            ],
            first,
        ),
        // No kinds: the axis whose space direction is none.
        (
            "dirs.nrrd",
            vec![
                "space dimension: 3",
                "encoding: raw",
                "sizes: 5 4 3 3",
                "space directions: (0.5,0,0) (0,1.25,0) (0,0,2) none",
            ],
            last.clone(),
        ),
    ];
    for (name, mut lines, data) in cases {
        let mut header = vec!["type: short", "dimension: 4", "endian: little"];
        header.append(&mut lines);
        let p = nrrd(&dir, name, &header, &data);
        unsupported(
            &load(&p, None).unwrap_err(),
            &["3 3D volumes", "--timepoint N", "0 to 2"],
        );
        for (t, want) in frames.iter().enumerate() {
            let got = load(&p, Some(t)).unwrap();
            assert_same(&got, want, &format!("{name} t {t}"));
            assert_eq!(got.time_point(), (t, 3), "{name}");
        }
        unsupported(
            &load(&p, Some(5)).unwrap_err(),
            &["--timepoint 5", "numbered 0 to 2"],
        );
    }
    // Which axis is not spatial must be said, and only one may be.
    let p = nrrd(
        &dir,
        "unsaid.nrrd",
        &[
            "type: short",
            "dimension: 4",
            "endian: little",
            "encoding: raw",
            "sizes: 5 4 3 3",
        ],
        &last,
    );
    unsupported(
        &read_nrrd(&p).unwrap_err(),
        &["exactly one non-spatial axis", "kinds:"],
    );
    let p = nrrd(
        &dir,
        "two.nrrd",
        &[
            "type: short",
            "dimension: 4",
            "endian: little",
            "encoding: raw",
            "sizes: 5 4 3 3",
            "kinds: domain domain time time",
        ],
        &last,
    );
    unsupported(
        &read_nrrd(&p).unwrap_err(),
        &["2 of its axes are non-spatial"],
    );
    // A non-spatial axis of size 0 holds nothing.
    let p = nrrd(
        &dir,
        "zero.nrrd",
        &[
            "type: short",
            "dimension: 4",
            "endian: little",
            "encoding: raw",
            "sizes: 5 4 3 0",
            "kinds: domain domain domain time",
        ],
        &[],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(
        matches!(e, Error::BadHeader { .. }) && e.to_string().contains("at least 1"),
        "{e}"
    );
    // A leading size-1 axis without kinds is still one volume, as before.
    let one = frames[0].data().to_bytes(false);
    let p = nrrd(
        &dir,
        "lead.nrrd",
        &[
            "type: short",
            "dimension: 4",
            "endian: little",
            "encoding: raw",
            "sizes: 1 5 4 3",
            "spacings: 1 0.5 1.25 2",
        ],
        &one,
    );
    assert_same(&read_nrrd(&p).unwrap(), &frames[0], "leading size-1 axis");
}

#[test]
fn cli_renders_a_timepoint_and_info_counts_them() {
    let dir = TempDir::new("cli-4d");
    let frames: Vec<Volume> = (0..4).map(|t| frame(VoxelType::U8, t)).collect();
    let p = write(
        &dir,
        "fmri.nii.gz",
        &gzip(&nifti2(&frames, [4, 5, 4, 3, 4, 1, 1, 1], false)),
    );
    let ps = p.to_str().unwrap();
    let out = dir.path("t2.exr");
    fails(
        &[
            "render",
            ps,
            "--size",
            "16,16",
            "--quiet",
            "-o",
            out.to_str().unwrap(),
        ],
        &["4 3D volumes", "--timepoint N", "0 to 3"],
    );
    assert!(!out.exists(), "nothing written on refusal");
    sampar_cli::run(args(&[
        "render",
        ps,
        "--timepoint",
        "2",
        "--size",
        "16,16",
        "--quiet",
        "-o",
        out.to_str().unwrap(),
    ]))
    .unwrap();
    assert!(out.exists());
    fails(
        &[
            "render",
            ps,
            "--timepoint",
            "4",
            "--size",
            "16,16",
            "--quiet",
            "-o",
            out.to_str().unwrap(),
        ],
        &["--timepoint 4", "numbered 0 to 3"],
    );
    // The built-in scenes and raw files are 3D.
    fails(
        &[
            "render",
            "--scene",
            "blobs",
            "--scene-size",
            "8",
            "--timepoint",
            "1",
            "-o",
            out.to_str().unwrap(),
        ],
        &["--timepoint 1", "scenes are 3D"],
    );
    let raw = dir.path("v_5x4x3_uint8.raw");
    std::fs::write(&raw, frames[0].data().to_bytes(false)).unwrap();
    fails(
        &["info", raw.to_str().unwrap(), "--timepoint", "1"],
        &["--timepoint 1", "single 3D volume"],
    );
}

#[test]
fn nifti_rescale_slope_and_intercept_are_applied() {
    let dir = TempDir::new("scl");
    let v = frame(VoxelType::I16, 0);
    let expect = |slope: f64, inter: f64| -> Vec<f32> {
        (0..N)
            .map(|n| (v.data().get_f32(n) as f64 * slope + inter) as f32)
            .collect()
    };
    // NIfTI-1: scl_slope at 112, scl_inter at 116 (f32).
    let one = dir.path("ct.nii");
    write_nifti(&one, &v).unwrap();
    let mut b1 = std::fs::read(&one).unwrap();
    b1[112..116].copy_from_slice(&2.0f32.to_le_bytes());
    b1[116..120].copy_from_slice(&(-1024.0f32).to_le_bytes());
    let got = read_nifti(&write(&dir, "ct1.nii", &b1)).unwrap();
    assert_eq!(got.voxel_type(), VoxelType::F32);
    assert_eq!(got.data(), &VoxelData::F32(expect(2.0, -1024.0)));
    // NIfTI-2: at 176 and 184 (f64), big-endian, gzip.
    let mut b2 = nifti2(std::slice::from_ref(&v), [3, 5, 4, 3, 1, 1, 1, 1], true);
    let mut put = |at: usize, x: f64| {
        let mut b = x.to_le_bytes();
        b.reverse();
        b2[at..at + 8].copy_from_slice(&b);
    };
    put(176, 0.5);
    put(184, 3.25);
    let got = read_nifti(&write(&dir, "ct2.nii.gz", &gzip(&b2))).unwrap();
    assert_eq!(got.data(), &VoxelData::F32(expect(0.5, 3.25)));
    // Slope 0 (unset) and slope 1 with intercept 0 leave the stored type and values.
    for (slope, inter) in [(0.0f32, 5.0f32), (1.0, 0.0)] {
        b1[112..116].copy_from_slice(&slope.to_le_bytes());
        b1[116..120].copy_from_slice(&inter.to_le_bytes());
        let got = read_nifti(&write(&dir, "raw.nii", &b1)).unwrap();
        assert_same(&got, &v, &format!("slope {slope} inter {inter}"));
    }
}
