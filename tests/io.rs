//! Tests of `sampar_core::io`: round trips of every type through every format, file-name
//! parsing, and the error (variant and message) for each kind of bad input.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::common::TempDir;

use sampar_core::io::{
    load, parse_raw_file_name, read_nifti, read_nrrd, read_raw, write_nifti, write_nrrd, write_raw,
    RawOptions,
};
use sampar_core::{Error, Volume, VoxelData, VoxelType};

const DIMS: [usize; 3] = [5, 4, 3];
const SPACING: [f64; 3] = [0.5, 1.25, 2.0];

/// A 5x4x3 volume of type `ty` whose voxels are all different.
fn sample(ty: VoxelType) -> Volume {
    let n = DIMS.iter().product::<usize>();
    let data = match ty {
        VoxelType::U8 => VoxelData::U8((0..n).map(|i| (i * 3 + 1) as u8).collect()),
        VoxelType::U16 => VoxelData::U16((0..n).map(|i| (1000 + i * 257) as u16).collect()),
        VoxelType::I16 => VoxelData::I16((0..n).map(|i| i as i16 * 311 - 9000).collect()),
        VoxelType::F32 => VoxelData::F32((0..n).map(|i| i as f32 * 0.37 - 5.0).collect()),
    };
    Volume::new(DIMS, SPACING, data).expect("sample volume")
}

fn raw_opts(ty: VoxelType, big_endian: bool) -> RawOptions {
    RawOptions {
        dims: Some(DIMS),
        dtype: Some(ty),
        spacing: Some(SPACING),
        big_endian,
        ..Default::default()
    }
}

fn assert_same(a: &Volume, b: &Volume) {
    assert_eq!(a.dims(), b.dims());
    assert_eq!(a.spacing(), b.spacing());
    assert_eq!(a.data(), b.data());
}

#[test]
fn raw_round_trip_every_type_both_endians() {
    let dir = TempDir::new("raw-rt");
    for ty in VoxelType::ALL {
        for big in [false, true] {
            let vol = sample(ty);
            let p = dir.path(&format!("v_{ty}_{big}.raw"));
            write_raw(&p, &vol, big).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            assert_eq!(bytes.len(), vol.len() * ty.size());
            assert_eq!(bytes, vol.data().to_bytes(big));
            let back = read_raw(&p, &raw_opts(ty, big)).unwrap();
            assert_same(&vol, &back);
        }
    }
    // Byte order really is the one asked for.
    let p = dir.path("order.raw");
    let vol = Volume::new([1, 1, 1], [1.0; 3], VoxelData::U16(vec![0x0102])).unwrap();
    write_raw(&p, &vol, true).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), [1, 2]);
    write_raw(&p, &vol, false).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), [2, 1]);
}

#[test]
fn raw_dims_and_type_from_file_name() {
    let dir = TempDir::new("raw-name");
    let vol = sample(VoxelType::U16);
    let p = dir.path("head_5x4x3_uint16.raw");
    write_raw(&p, &vol, false).unwrap();
    let back = read_raw(&p, &RawOptions::default()).unwrap();
    assert_eq!(back.dims(), DIMS);
    assert_eq!(back.spacing(), [1.0; 3]);
    assert_eq!(back.data(), vol.data());
    // Options override the name: 5x4x3 u16 is also 10x4x3 u8.
    let opts = RawOptions {
        dims: Some([10, 4, 3]),
        dtype: Some(VoxelType::U8),
        ..RawOptions::default()
    };
    let as_u8 = read_raw(&p, &opts).unwrap();
    assert_eq!(as_u8.dims(), [10, 4, 3]);
    assert_eq!(as_u8.voxel_type(), VoxelType::U8);
}

#[test]
fn file_name_parsing() {
    use VoxelType::*;
    type Case = (&'static str, Option<[usize; 3]>, Option<VoxelType>);
    let cases: &[Case] = &[
        (
            "name_256x256x128_uint8.raw",
            Some([256, 256, 128]),
            Some(U8),
        ),
        ("skull_256x256x256_u8.raw", Some([256, 256, 256]), Some(U8)),
        (
            "CT_UINT16_512X512X100.raw",
            Some([512, 512, 100]),
            Some(U16),
        ),
        ("ct-int16-64x32x16.bin", Some([64, 32, 16]), Some(I16)),
        ("field_10x20x30_float32.dat", Some([10, 20, 30]), Some(F32)),
        ("field_float_10x20x30.vol", Some([10, 20, 30]), Some(F32)),
        ("/some/dir_9x9x9_u16/plain.raw", None, None),
        ("plain.raw", None, None),
        ("only_64x64x64.raw", Some([64, 64, 64]), None),
        ("only_i16.raw", None, Some(I16)),
        ("two_64x64_u8.raw", None, Some(U8)),
        ("bad_64xx64x64_u12.raw", None, None),
        ("huge_99999999999999999999x1x1_u8.raw", None, Some(U8)),
    ];
    for (name, dims, ty) in cases {
        assert_eq!(parse_raw_file_name(name), (*dims, *ty), "{name}");
    }
}

fn nrrd_round_trip(detached: bool, gzip: bool) {
    let dir = TempDir::new(&format!("nrrd-{detached}-{gzip}"));
    for ty in VoxelType::ALL {
        let vol = sample(ty);
        let name = if detached { "v.nhdr" } else { "v.nrrd" };
        let p = dir.path(&format!("{ty}{name}"));
        write_nrrd(&p, &vol, detached, gzip).unwrap();
        if detached {
            let data = dir.path(&format!("{ty}v.raw{}", if gzip { ".gz" } else { "" }));
            assert!(data.exists(), "{}", data.display());
        }
        let back = read_nrrd(&p).unwrap();
        assert_same(&vol, &back);
        let loaded = load(&p, &RawOptions::default()).unwrap();
        assert_same(&vol, &loaded);
    }
}

#[test]
fn nrrd_round_trip_attached_raw() {
    nrrd_round_trip(false, false);
}

#[test]
fn nrrd_round_trip_attached_gzip() {
    nrrd_round_trip(false, true);
}

#[test]
fn nrrd_round_trip_detached_raw() {
    nrrd_round_trip(true, false);
}

#[test]
fn nrrd_round_trip_detached_gzip() {
    nrrd_round_trip(true, true);
}

fn nifti_round_trip(ext: &str) {
    let dir = TempDir::new(&format!("nifti-{ext}"));
    for ty in VoxelType::ALL {
        let vol = sample(ty);
        let p = dir.path(&format!("v_{ty}{ext}"));
        write_nifti(&p, &vol).unwrap();
        let back = read_nifti(&p).unwrap();
        assert_same(&vol, &back);
        let loaded = load(&p, &RawOptions::default()).unwrap();
        assert_same(&vol, &loaded);
    }
}

#[test]
fn nifti_round_trip_nii() {
    nifti_round_trip(".nii");
}

#[test]
fn nifti_round_trip_nii_gz() {
    nifti_round_trip(".nii.gz");
    // A gzip .nii.gz really is compressed.
    let dir = TempDir::new("nifti-gz-magic");
    let p = dir.path("v.nii.gz");
    write_nifti(&p, &sample(VoxelType::U8)).unwrap();
    assert_eq!(&std::fs::read(&p).unwrap()[..2], &[0x1f, 0x8b]);
}

#[test]
fn load_dispatches_and_overrides_spacing() {
    let dir = TempDir::new("load");
    let vol = sample(VoxelType::I16);
    let p = dir.path("v_5x4x3_int16.dat");
    write_raw(&p, &vol, false).unwrap();
    let back = load(&p, &RawOptions::default()).unwrap();
    assert_eq!(back.data(), vol.data());
    let n = dir.path("v.nrrd");
    write_nrrd(&n, &vol, false, false).unwrap();
    let opts = RawOptions {
        spacing: Some([3.0, 3.0, 3.0]),
        ..RawOptions::default()
    };
    assert_eq!(load(&n, &opts).unwrap().spacing(), [3.0; 3]);

    let e = load(&dir.path("v.tiff"), &RawOptions::default()).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    let m = e.to_string();
    for ext in [".raw", ".nrrd", ".nhdr", ".nii", ".nii.gz"] {
        assert!(m.contains(ext), "{m}");
    }
}

// ---------------------------------------------------------------- raw errors

#[test]
fn raw_truncated_is_size_mismatch() {
    let dir = TempDir::new("raw-short");
    let p = dir.path("v.raw");
    std::fs::write(&p, vec![0u8; 59]).unwrap();
    let e = read_raw(&p, &raw_opts(VoxelType::U8, false)).unwrap_err();
    match &e {
        Error::SizeMismatch {
            expected, actual, ..
        } => assert_eq!((*expected, *actual), (60, 59)),
        other => panic!("{other}"),
    }
    assert!(e.to_string().contains("--dims"), "{e}");
}

#[test]
fn raw_oversized_is_size_mismatch() {
    let dir = TempDir::new("raw-long");
    let p = dir.path("v.raw");
    std::fs::write(&p, vec![0u8; 121]).unwrap();
    let e = read_raw(&p, &raw_opts(VoxelType::U16, false)).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 120,
                actual: 121,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn raw_zero_dims_rejected() {
    let dir = TempDir::new("raw-zero");
    let p = dir.path("v.raw");
    std::fs::write(&p, []).unwrap();
    let opts = RawOptions {
        dims: Some([5, 0, 3]),
        dtype: Some(VoxelType::U8),
        ..RawOptions::default()
    };
    let e = read_raw(&p, &opts).unwrap_err();
    assert!(matches!(e, Error::InvalidDims { .. }), "{e}");
    assert!(e.to_string().contains("at least 1"), "{e}");
}

#[test]
fn raw_dims_overflow_rejected() {
    let dir = TempDir::new("raw-overflow");
    let p = dir.path("v.raw");
    std::fs::write(&p, [0u8; 4]).unwrap();
    let opts = RawOptions {
        dims: Some([1 << 40, 1 << 40, 1 << 40]),
        dtype: Some(VoxelType::F32),
        ..RawOptions::default()
    };
    let e = read_raw(&p, &opts).unwrap_err();
    assert!(matches!(e, Error::InvalidDims { .. }), "{e}");
    assert!(e.to_string().contains("overflow"), "{e}");
    // Large but not overflowing: too large to allocate, refused before reading.
    let opts = RawOptions {
        dims: Some([1 << 20, 1 << 20, 1]),
        dtype: Some(VoxelType::U8),
        ..RawOptions::default()
    };
    let e = read_raw(&p, &opts).unwrap_err();
    assert!(matches!(e, Error::TooLarge { .. }), "{e}");
}

#[test]
fn unknown_dtype_string() {
    let e = "u12".parse::<VoxelType>().unwrap_err();
    assert!(matches!(e, Error::UnknownDtype(_)), "{e}");
    let m = e.to_string();
    assert!(m.contains("u12") && m.contains("u8, u16, i16, f32"), "{m}");
}

#[test]
fn raw_without_dims_or_type_says_how_to_give_them() {
    let dir = TempDir::new("raw-noshape");
    let p = dir.path("plain.raw");
    std::fs::write(&p, [0u8; 60]).unwrap();
    let e = read_raw(&p, &RawOptions::default()).unwrap_err();
    assert!(matches!(e, Error::RawShapeUnknown { .. }), "{e}");
    let m = e.to_string();
    assert!(m.contains("--dims NX,NY,NZ --dtype u8|u16|i16|f32"), "{m}");
    assert!(m.contains("name_256x256x128_uint8.raw"), "{m}");
    let p = dir.path("plain_5x4x3.raw");
    std::fs::write(&p, [0u8; 60]).unwrap();
    let e = read_raw(&p, &RawOptions::default()).unwrap_err();
    assert!(e.to_string().contains("voxel type"), "{e}");
}

#[test]
fn raw_nan_rejected() {
    let dir = TempDir::new("raw-nan");
    let p = dir.path("v_5x4x3_float32.raw");
    let mut v: Vec<f32> = (0..60).map(|i| i as f32).collect();
    v[7] = f32::NAN;
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(&p, bytes).unwrap();
    let e = read_raw(&p, &RawOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                i: 2,
                j: 1,
                k: 0,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("NaN"), "{e}");
    assert!(
        e.to_string().contains("--nan"),
        "the message names the fix: {e}"
    );
}

/// `--nan VALUE|min|max` maps NaN and infinities in every format.
#[test]
fn non_finite_voxels_are_mapped_by_nan_in_every_format() {
    use sampar_core::data::volume::NonFinite;
    let dir = TempDir::new("nan-map");
    let mut v: Vec<f32> = (0..60).map(|i| i as f32 - 10.0).collect();
    v[7] = f32::NAN;
    v[8] = f32::INFINITY;
    v[30] = f32::NEG_INFINITY;
    let raw = dir.path("v_5x4x3_float32.raw");
    std::fs::write(
        &raw,
        v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(),
    )
    .unwrap();
    let finite = Volume::new([5, 4, 3], [1.0; 3], VoxelData::F32(vec![0.0; 60])).unwrap();
    let nrrd = dir.path("v.nrrd");
    let nii = dir.path("v.nii");
    for (policy, to) in [
        (NonFinite::Value(-3.5), -3.5f32),
        (NonFinite::Min, -10.0),
        (NonFinite::Max, 49.0),
    ] {
        let opts = RawOptions {
            non_finite: policy,
            ..Default::default()
        };
        let vol = sampar_core::io::load(&raw, &opts).unwrap();
        let VoxelData::F32(got) = vol.data() else {
            panic!("f32 data")
        };
        for (n, (&a, &b)) in got.iter().zip(&v).enumerate() {
            let want = if b.is_finite() { b } else { to };
            assert_eq!(a, want, "{policy:?} voxel {n}");
        }
        // NRRD and NIfTI of the same data (written through a finite copy, then patched) map
        // alike.
        sampar_core::io::write_nrrd(&nrrd, &finite, false, false).unwrap();
        sampar_core::io::write_nifti(&nii, &finite).unwrap();
        for file in [&nrrd, &nii] {
            let mut bytes = std::fs::read(file).unwrap();
            let data_at = bytes.len() - 60 * 4;
            for (n, x) in v.iter().enumerate() {
                bytes[data_at + 4 * n..data_at + 4 * n + 4].copy_from_slice(&x.to_le_bytes());
            }
            std::fs::write(file, &bytes).unwrap();
            assert!(sampar_core::io::load(file, &RawOptions::default()).is_err());
            let vol = sampar_core::io::load(file, &opts).unwrap();
            let VoxelData::F32(got) = vol.data() else {
                panic!("f32 data")
            };
            assert_eq!(got[7], to, "{file:?} {policy:?}");
            assert_eq!(got[30], to, "{file:?} {policy:?}");
            assert_eq!(got[9], v[9], "{file:?}");
        }
    }
    // All non-finite: min and max have nothing to take, a value still works.
    std::fs::write(
        &raw,
        [f32::NAN; 60]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    let min = RawOptions {
        non_finite: NonFinite::Min,
        ..Default::default()
    };
    let e = sampar_core::io::load(&raw, &min).unwrap_err();
    assert!(e.to_string().contains("--nan VALUE"), "{e}");
    // Bad values are refused with the forms that work.
    for bad in ["nan", "inf", "lots"] {
        let e = NonFinite::parse(bad).unwrap_err();
        assert!(e.to_string().contains("min, max or a finite number"), "{e}");
    }
}

// ---------------------------------------------------------------- NRRD

/// Writes a NRRD with the given header lines (the magic and the blank line are added) and data.
fn nrrd_file(dir: &TempDir, name: &str, lines: &[&str], data: &[u8]) -> PathBuf {
    let p = dir.path(name);
    let mut f = std::fs::File::create(&p).unwrap();
    writeln!(f, "NRRD0004").unwrap();
    for l in lines {
        writeln!(f, "{l}").unwrap();
    }
    writeln!(f).unwrap();
    f.write_all(data).unwrap();
    p
}

fn bad_header(e: &Error, needle: &str) {
    assert!(matches!(e, Error::BadHeader { .. }), "{e}");
    assert!(e.to_string().contains(needle), "{e}");
}

#[test]
fn nrrd_missing_sizes() {
    let dir = TempDir::new("nrrd-nosizes");
    let p = nrrd_file(&dir, "v.nrrd", &["type: uchar", "dimension: 3"], &[0; 60]);
    let e = read_nrrd(&p).unwrap_err();
    bad_header(&e, "sizes");
}

#[test]
fn nrrd_missing_type() {
    let dir = TempDir::new("nrrd-notype");
    let p = nrrd_file(&dir, "v.nrrd", &["dimension: 3", "sizes: 5 4 3"], &[0; 60]);
    bad_header(&read_nrrd(&p).unwrap_err(), "type");
}

#[test]
fn nrrd_bad_sizes_count() {
    let dir = TempDir::new("nrrd-sizescount");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &["type: uchar", "dimension: 3", "sizes: 5 4"],
        &[0; 20],
    );
    let e = read_nrrd(&p).unwrap_err();
    bad_header(&e, "2 sizes are given but the dimension is 3");
    assert!(e.to_string().contains("line 4"), "{e}");
}

#[test]
fn nrrd_bad_number() {
    let dir = TempDir::new("nrrd-badnum");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &["type: uchar", "dimension: 3", "sizes: 5 four 3"],
        &[0; 60],
    );
    bad_header(&read_nrrd(&p).unwrap_err(), "sizes: 5 four 3");
    let p = nrrd_file(&dir, "w.nrrd", &["type: uchar", "dimension: three"], &[]);
    bad_header(&read_nrrd(&p).unwrap_err(), "dimension");
}

#[test]
fn nrrd_not_nrrd() {
    let dir = TempDir::new("nrrd-magic");
    let p = dir.path("v.nrrd");
    std::fs::write(&p, b"\x00\x01\x02 binary").unwrap();
    bad_header(&read_nrrd(&p).unwrap_err(), "NRRD000X");
}

#[test]
fn nrrd_unsupported_type_double() {
    let dir = TempDir::new("nrrd-double");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &[
            "type: double",
            "dimension: 3",
            "sizes: 5 4 3",
            "encoding: raw",
        ],
        &[0; 480],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    let m = e.to_string();
    assert!(
        m.contains("double") && m.contains("uint16") && m.contains("float"),
        "{m}"
    );
}

#[test]
fn nrrd_unsupported_encoding() {
    let dir = TempDir::new("nrrd-bzip2");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "encoding: bzip2",
        ],
        &[0; 60],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    let m = e.to_string();
    assert!(m.contains("bzip2") && m.contains("gzip"), "{m}");
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

#[test]
fn nrrd_gzip_data_short_or_long() {
    let dir = TempDir::new("nrrd-gzshort");
    let hdr = [
        "type: uint16",
        "dimension: 3",
        "sizes: 5 4 3",
        "encoding: gzip",
    ];
    let p = nrrd_file(&dir, "short.nrrd", &hdr, &gzip(&[7; 119]));
    let e = read_nrrd(&p).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 120,
                actual: 119,
                ..
            }
        ),
        "{e}"
    );
    // A "bomb": far more data than the header announces; refused after expected + 1 bytes.
    let p = nrrd_file(&dir, "long.nrrd", &hdr, &gzip(&vec![0; 10 << 20]));
    let e = read_nrrd(&p).unwrap_err();
    assert!(
        matches!(
            e,
            Error::SizeMismatch {
                expected: 120,
                actual: 121,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("past the expected end"), "{e}");
    let p = nrrd_file(&dir, "exact.nrrd", &hdr, &gzip(&[7; 120]));
    assert_eq!(read_nrrd(&p).unwrap().value(0, 0, 0), 0x0707 as f32);
}

#[test]
fn nrrd_raw_data_short() {
    let dir = TempDir::new("nrrd-rawshort");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "encoding: raw",
        ],
        &[0; 59],
    );
    let e = read_nrrd(&p).unwrap_err();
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
fn nrrd_data_file_missing() {
    let dir = TempDir::new("nrrd-nodata");
    let p = nrrd_file(
        &dir,
        "v.nhdr",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "encoding: raw",
            "data file: gone.raw",
        ],
        &[],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(matches!(e, Error::DataFile { .. }), "{e}");
    let m = e.to_string();
    assert!(m.contains("gone.raw") && m.contains("data file"), "{m}");
}

#[test]
fn nrrd_data_file_list_unsupported() {
    let dir = TempDir::new("nrrd-list");
    let p = nrrd_file(
        &dir,
        "v.nhdr",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "data file: LIST",
        ],
        &[],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
}

#[test]
fn nrrd_hand_written_header_features() {
    // Comments, key/value pairs, spelled-out type, big endian, space directions with `none`,
    // a 4D volume with a leading size-1 axis, a detached file with line and byte skips.
    let dir = TempDir::new("nrrd-features");
    let vol = sample(VoxelType::U16);
    let mut data = b"a junk line\n".to_vec();
    data.extend_from_slice(&[9, 9, 9]);
    data.extend_from_slice(&vol.data().to_bytes(true));
    std::fs::write(dir.path("data.bin"), &data).unwrap();
    let p = nrrd_file(
        &dir,
        "v.nhdr",
        &[
            "# a comment",
            "content:=something",
            "type: unsigned short",
            "dimension: 4",
            "space: right-anterior-superior",
            "sizes: 1 5 4 3",
            "space directions: none (0.5,0,0) (0,-1.25,0) (0,0,2)",
            "kinds: scalar domain domain domain",
            "endian: big",
            "encoding: raw",
            "line skip: 1",
            "byte skip: 3",
            "data file: data.bin",
        ],
        &[],
    );
    // In storage order with the orientation ignored; placed by it (a reflection in y, taken
    // out by reversing x: a half turn about z) otherwise.
    let stored = sampar::io::nrrd::read_nrrd_with(&p, Default::default(), None, false).unwrap();
    assert_same(&vol, &stored);
    let placed = read_nrrd(&p).unwrap();
    let o = placed.orientation().expect("a space");
    assert_eq!(o.axis_codes(), "LPS");
    assert_eq!(placed.value(0, 0, 0), vol.value(4, 0, 0));

    // byte skip -1: the data are the last bytes of the file.
    let p2 = nrrd_file(
        &dir,
        "w.nhdr",
        &[
            "type: ushort",
            "dimension: 3",
            "sizes: 5 4 3",
            "spacings: 0.5 1.25 2",
            "endian: big",
            "encoding: raw",
            "byte skip: -1",
            "datafile: data.bin",
        ],
        &[],
    );
    assert_same(&vol, &read_nrrd(&p2).unwrap());
}

#[test]
fn nrrd_ascii_encoding() {
    let dir = TempDir::new("nrrd-ascii");
    let vol = sample(VoxelType::I16);
    let text: String = match vol.data() {
        VoxelData::I16(v) => v.iter().map(|x| format!("{x}\n")).collect(),
        _ => unreachable!(),
    };
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &[
            "type: short",
            "dimension: 3",
            "sizes: 5 4 3",
            "spacings: 0.5 1.25 2.0",
            "encoding: ascii",
        ],
        text.as_bytes(),
    );
    assert_same(&vol, &read_nrrd(&p).unwrap());
    let p = nrrd_file(
        &dir,
        "w.nrrd",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 2 1 1",
            "encoding: ascii",
        ],
        b"1 300",
    );
    bad_header(&read_nrrd(&p).unwrap_err(), "300");
}

// ---------------------------------------------------------------- NIfTI

/// A hand-made little-endian single-file NIfTI-1 header (352 bytes with the extension flag).
fn nifti_header(dim: [i16; 8], datatype: i16, bitpix: i16) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (n, d) in dim.iter().enumerate() {
        h[40 + 2 * n..42 + 2 * n].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    for n in 0..8 {
        h[76 + 4 * n..80 + 4 * n].copy_from_slice(&1.0f32.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352.0f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

#[test]
fn nifti_unsupported_datatype() {
    let dir = TempDir::new("nifti-f64");
    let p = dir.path("v.nii");
    let mut bytes = nifti_header([3, 5, 4, 3, 1, 1, 1, 1], 64, 64);
    bytes.extend_from_slice(&[0u8; 480]);
    std::fs::write(&p, bytes).unwrap();
    let e = read_nifti(&p).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    let m = e.to_string();
    assert!(
        m.contains("float64") && m.contains("uint16") && m.contains("float32"),
        "{m}"
    );
}

#[test]
fn nifti_4d_with_one_frame_accepted_and_more_refused() {
    let dir = TempDir::new("nifti-4d");
    let p = dir.path("v.nii");
    let mut bytes = nifti_header([4, 5, 4, 3, 1, 1, 1, 1], 2, 8);
    bytes.extend((0..60u8).collect::<Vec<_>>());
    std::fs::write(&p, &bytes).unwrap();
    let vol = read_nifti(&p).unwrap();
    assert_eq!(vol.dims(), DIMS);
    assert_eq!(vol.value(4, 3, 2), 59.0);

    let mut bytes = nifti_header([4, 5, 4, 3, 2, 1, 1, 1], 2, 8);
    bytes.extend([0u8; 120]);
    std::fs::write(&p, &bytes).unwrap();
    let e = read_nifti(&p).unwrap_err();
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("3D"), "{e}");
}

#[test]
fn nifti_truncated_data_and_header() {
    let dir = TempDir::new("nifti-short");
    let p = dir.path("v.nii");
    let mut bytes = nifti_header([3, 5, 4, 3, 1, 1, 1, 1], 2, 8);
    bytes.extend([0u8; 59]);
    std::fs::write(&p, &bytes).unwrap();
    let e = read_nifti(&p).unwrap_err();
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
    let gz = dir.path("v.nii.gz");
    std::fs::write(&gz, gzip(&bytes)).unwrap();
    let e = read_nifti(&gz).unwrap_err();
    assert!(matches!(e, Error::SizeMismatch { .. }), "{e}");

    std::fs::write(&p, &bytes[..100]).unwrap();
    let e = read_nifti(&p).unwrap_err();
    assert!(matches!(e, Error::BadHeader { .. }), "{e}");
}

#[test]
fn nifti_zero_and_nan_pixdim_become_one() {
    let dir = TempDir::new("nifti-pixdim");
    let p = dir.path("v.nii");
    let mut bytes = nifti_header([3, 5, 4, 3, 1, 1, 1, 1], 2, 8);
    bytes[80..84].copy_from_slice(&0.0f32.to_le_bytes());
    bytes[84..88].copy_from_slice(&f32::NAN.to_le_bytes());
    bytes[88..92].copy_from_slice(&(-3.0f32).to_le_bytes());
    bytes.extend([0u8; 60]);
    std::fs::write(&p, &bytes).unwrap();
    assert_eq!(read_nifti(&p).unwrap().spacing(), [1.0, 1.0, 3.0]);
}

#[test]
fn writers_leave_no_temporary_files() {
    let dir = TempDir::new("atomic");
    let vol = sample(VoxelType::F32);
    write_raw(&dir.path("a.raw"), &vol, false).unwrap();
    write_nrrd(&dir.path("b.nhdr"), &vol, true, true).unwrap();
    write_nifti(&dir.path("c.nii.gz"), &vol).unwrap();
    let mut names: Vec<String> = std::fs::read_dir(&dir.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["a.raw", "b.nhdr", "b.raw.gz", "c.nii.gz"]);
    // Writing into a directory that does not exist fails with an Output error.
    let e = write_raw(Path::new("/nonexistent-sampar-dir/x.raw"), &vol, false).unwrap_err();
    assert!(matches!(e, Error::Output { .. }), "{e}");
}

#[test]
fn nrrd_huge_sizes_and_bad_skips() {
    let dir = TempDir::new("nrrd-huge");
    let p = nrrd_file(
        &dir,
        "v.nrrd",
        &[
            "type: float",
            "dimension: 3",
            "sizes: 1099511627776 1099511627776 1099511627776",
        ],
        &[],
    );
    let e = read_nrrd(&p).unwrap_err();
    assert!(matches!(e, Error::InvalidDims { .. }), "{e}");
    let p = nrrd_file(
        &dir,
        "w.nrrd",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "encoding: gzip",
            "byte skip: -1",
        ],
        &[],
    );
    bad_header(&read_nrrd(&p).unwrap_err(), "byte skip");
    let p = nrrd_file(
        &dir,
        "x.nrrd",
        &[
            "type: uchar",
            "dimension: 3",
            "sizes: 5 4 3",
            "byte skip: -2",
        ],
        &[],
    );
    bad_header(&read_nrrd(&p).unwrap_err(), "byte skip");
}

#[test]
fn truncated_and_corrupted_files_never_panic() {
    let dir = TempDir::new("fuzz");
    let vol = sample(VoxelType::F32);
    let cases = [
        ("a.nrrd", false),
        ("g.nrrd", true),
        ("n.nii", false),
        ("z.nii.gz", false),
    ];
    for (name, gz) in cases {
        let p = dir.path(name);
        if name.ends_with(".nrrd") {
            write_nrrd(&p, &vol, false, gz).unwrap();
        } else {
            write_nifti(&p, &vol).unwrap();
        }
        let good = std::fs::read(&p).unwrap();
        let q = dir.path(&format!("t{name}"));
        for len in 0..good.len() {
            std::fs::write(&q, &good[..len]).unwrap();
            assert!(
                load(&q, &RawOptions::default()).is_err(),
                "{name} cut at {len}"
            );
        }
        for at in (0..good.len()).step_by(7) {
            let mut bad = good.clone();
            bad[at] ^= 0xa5;
            std::fs::write(&q, &bad).unwrap();
            let _ = load(&q, &RawOptions::default());
        }
    }
}
