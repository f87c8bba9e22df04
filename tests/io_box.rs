//! Tests of reading part of a volume file (`sampar_core::io::{read_info, load_box}`): for
//! every format, a box read alone holds what the whole volume holds there (same dims, voxels,
//! spacing, orientation, `--nan` mapping), the header alone says what `load` gives, an
//! uncompressed file is read only where the box is, and bad boxes are refused clearly.

use std::path::{Path, PathBuf};

use proptest::prelude::Rng;
use sampar_core::data::orientation::Orientation;
use sampar_core::data::volume::NonFinite;
use sampar_core::io::{
    load, load_box, load_box_counted, read_info, write_nifti, write_nrrd, write_raw, RawOptions,
    VoxelBox,
};
use sampar_core::{Error, Volume, VoxelData, VoxelType};

use crate::common::{seeded_rng, TempDir};

const DIMS: [usize; 3] = [13, 7, 6];
const SPACING: [f64; 3] = [0.5, 1.25, 2.0];

/// A volume of type `ty` whose voxels are all different (within the type's range), seeded.
fn sample(ty: VoxelType, dims: [usize; 3], seed: u64) -> Volume {
    let n: usize = dims.iter().product();
    let mut rng = seeded_rng(seed);
    let mut next = || rng.next_u32();
    let data = match ty {
        VoxelType::U8 => VoxelData::U8((0..n).map(|_| next() as u8).collect()),
        VoxelType::U16 => VoxelData::U16((0..n).map(|_| next() as u16).collect()),
        VoxelType::I16 => VoxelData::I16((0..n).map(|_| next() as i16).collect()),
        VoxelType::F32 => {
            VoxelData::F32((0..n).map(|_| (next() as i32) as f32 / 65536.0).collect())
        }
    };
    Volume::new(dims, SPACING, data).expect("sample volume")
}

/// The box `b` of `whole`, cropped voxel by voxel (the reference `load_box` must equal).
fn crop(whole: &Volume, b: VoxelBox) -> Volume {
    let dims = whole.dims();
    let size = whole.voxel_type().size();
    let bytes = whole.data().to_bytes(false);
    let mut out = Vec::new();
    for k in b.lo[2]..b.hi[2] {
        for j in b.lo[1]..b.hi[1] {
            for i in b.lo[0]..b.hi[0] {
                let at = ((k * dims[1] + j) * dims[0] + i) * size;
                out.extend_from_slice(&bytes[at..at + size]);
            }
        }
    }
    let box_dims = [0, 1, 2].map(|a| b.hi[a] - b.lo[a]);
    let data = VoxelData::from_bytes(whole.voxel_type(), &out, false);
    Volume::new(box_dims, whole.spacing(), data).expect("the crop of a volume")
}

/// A random non-empty box inside `dims`.
fn random_box(rng: &mut proptest::test_runner::TestRng, dims: [usize; 3]) -> VoxelBox {
    let mut lo = [0; 3];
    let mut hi = [0; 3];
    for a in 0..3 {
        // Now and then the whole axis, so that runs of whole rows and slices are read too.
        if rng.next_u32().is_multiple_of(4) {
            (lo[a], hi[a]) = (0, dims[a]);
        } else {
            lo[a] = rng.next_u32() as usize % dims[a];
            hi[a] = lo[a] + 1 + rng.next_u32() as usize % (dims[a] - lo[a]);
        }
    }
    VoxelBox { lo, hi }
}

/// Bitwise equality of the voxels (NaN-safe), and of dims, type and spacing.
fn assert_same_voxels(a: &Volume, b: &Volume, what: &str) {
    assert_eq!(a.dims(), b.dims(), "{what}: dims");
    assert_eq!(a.voxel_type(), b.voxel_type(), "{what}: type");
    assert_eq!(a.spacing(), b.spacing(), "{what}: spacing");
    assert!(
        a.data().to_bytes(false) == b.data().to_bytes(false),
        "{what}: voxels differ"
    );
}

/// For `count` random boxes (and the whole volume, and single voxels at its corners):
/// `load_box` equals the crop of `load`, with the whole volume's orientation and time point;
/// and `read_info` says what `load` gives.
fn check_boxes(path: &Path, opts: &RawOptions, count: usize, seed: u64) {
    let what = path.display().to_string();
    let whole = load(path, opts).unwrap_or_else(|e| panic!("{what}: {e}"));
    let dims = whole.dims();
    let info = read_info(path, opts).unwrap_or_else(|e| panic!("{what}: {e}"));
    assert_eq!(info.dims, dims, "{what}: info dims");
    assert_eq!(info.voxel_type, whole.voxel_type(), "{what}: info type");
    assert_eq!(info.spacing, whole.spacing(), "{what}: info spacing");
    assert_eq!(
        info.orientation.as_ref(),
        whole.orientation(),
        "{what}: info orientation"
    );
    assert_eq!(info.time_point, whole.time_point(), "{what}: time point");
    let mut rng = seeded_rng(seed);
    let last = dims.map(|d| d - 1);
    let mut boxes = vec![
        VoxelBox {
            lo: [0; 3],
            hi: dims,
        },
        VoxelBox {
            lo: [0; 3],
            hi: [1; 3],
        },
        VoxelBox { lo: last, hi: dims },
    ];
    boxes.extend((0..count).map(|_| random_box(&mut rng, dims)));
    for b in boxes {
        let part = load_box(path, opts, b).unwrap_or_else(|e| panic!("{what} {b:?}: {e}"));
        assert_same_voxels(&part, &crop(&whole, b), &format!("{what} {b:?}"));
        assert_eq!(part.orientation(), whole.orientation(), "{what} {b:?}");
        assert_eq!(part.time_point(), whole.time_point(), "{what} {b:?}");
    }
}

fn raw_opts(ty: VoxelType, dims: [usize; 3], big_endian: bool) -> RawOptions {
    RawOptions {
        dims: Some(dims),
        dtype: Some(ty),
        spacing: Some(SPACING),
        big_endian,
        ..Default::default()
    }
}

#[test]
fn a_box_of_a_raw_file_is_the_crop_of_the_whole_in_every_type_and_byte_order() {
    let dir = TempDir::new("box-raw");
    for (n, ty) in VoxelType::ALL.into_iter().enumerate() {
        for big in [false, true] {
            let p = dir.path(&format!("v_{ty}_{big}.raw"));
            write_raw(&p, &sample(ty, DIMS, n as u64), big).unwrap();
            check_boxes(&p, &raw_opts(ty, DIMS, big), 40, 7 + n as u64);
        }
    }
    // Dims and type from the file name.
    let p = dir.path("head_13x7x6_uint16.raw");
    write_raw(&p, &sample(VoxelType::U16, DIMS, 5), false).unwrap();
    check_boxes(&p, &RawOptions::default(), 20, 3);
}

#[test]
fn a_box_of_a_nrrd_is_the_crop_of_the_whole_attached_detached_raw_and_gzip() {
    let dir = TempDir::new("box-nrrd");
    for (n, ty) in VoxelType::ALL.into_iter().enumerate() {
        let vol = sample(ty, DIMS, 20 + n as u64);
        for (detached, gzip) in [(false, false), (true, false), (false, true), (true, true)] {
            let name = format!(
                "v_{ty}_{detached}_{gzip}.{}",
                if detached { "nhdr" } else { "nrrd" }
            );
            let p = dir.path(&name);
            write_nrrd(&p, &vol, detached, gzip).unwrap();
            check_boxes(&p, &RawOptions::default(), 30, 40 + n as u64);
        }
    }
}

#[test]
fn a_box_of_a_nifti_is_the_crop_of_the_whole_plain_and_gzip() {
    let dir = TempDir::new("box-nifti");
    for (n, ty) in VoxelType::ALL.into_iter().enumerate() {
        let vol = sample(ty, DIMS, 60 + n as u64);
        for name in [format!("v_{ty}.nii"), format!("v_{ty}.nii.gz")] {
            let p = dir.path(&name);
            write_nifti(&p, &vol).unwrap();
            check_boxes(&p, &RawOptions::default(), 30, 80 + n as u64);
        }
    }
}

/// A NRRD header (attached) of `lines` followed by `data`.
fn nrrd_file(dir: &TempDir, name: &str, lines: &[&str], data: &[u8]) -> PathBuf {
    let mut bytes = format!("NRRD0004\n{}\n\n", lines.join("\n")).into_bytes();
    bytes.extend_from_slice(data);
    let p = dir.path(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn a_box_of_an_oriented_file_keeps_the_whole_volumes_place_and_reflection() {
    let dir = TempDir::new("box-oriented");
    let vol = sample(VoxelType::I16, DIMS, 90);
    let data = vol.data().to_bytes(true);
    let sizes = format!("sizes: {} {} {}", DIMS[0], DIMS[1], DIMS[2]);
    // Left-anterior-superior with positive steps: a reflection, which `load` removes by
    // reversing x (the box is then taken from the other end of the file's rows).
    for (space, name) in [
        ("left-anterior-superior", "las.nrrd"),
        ("left-posterior-superior", "lps.nrrd"),
        ("right-anterior-superior", "ras.nrrd"),
    ] {
        let space = format!("space: {space}");
        let p = nrrd_file(
            &dir,
            name,
            &[
                "type: int16",
                "dimension: 3",
                &sizes,
                &space,
                "space directions: (0.5,0,0) (0,1.25,0) (0,0,2)",
                "space origin: (10,-20,30)",
                "endian: big",
                "encoding: raw",
            ],
            &data,
        );
        check_boxes(&p, &RawOptions::default(), 30, 91);
        let ignore = RawOptions {
            ignore_orientation: true,
            ..Default::default()
        };
        check_boxes(&p, &ignore, 10, 92);
        let respaced = RawOptions {
            spacing: Some([3.0, 2.0, 1.0]),
            ..Default::default()
        };
        check_boxes(&p, &respaced, 10, 93);
    }
    let las = load(&dir.path("las.nrrd"), &RawOptions::default()).unwrap();
    assert_eq!(las.value(0, 0, 0), vol.value(DIMS[0] - 1, 0, 0));

    // A NIfTI sform whose x step is negative: reflected too.
    let p = dir.path("reflected.nii");
    let oriented = vol
        .clone()
        .with_orientation(Some(Orientation::identity_ras("test")));
    write_nifti(&p, &oriented).unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[280..284].copy_from_slice(&(-0.5f32).to_le_bytes()); // srow_x[0]
    std::fs::write(&p, &bytes).unwrap();
    let whole = load(&p, &RawOptions::default()).unwrap();
    assert_eq!(whole.value(0, 0, 0), vol.value(DIMS[0] - 1, 0, 0));
    check_boxes(&p, &RawOptions::default(), 30, 94);
    let gz = dir.path("reflected.nii.gz");
    write_nifti(&gz, &whole).unwrap();
    check_boxes(&gz, &RawOptions::default(), 30, 95);
}

/// A 4D NIfTI-1 of `frames` (little-endian), as `.nii` or `.nii.gz` by the name.
fn nifti_4d(dir: &TempDir, name: &str, frames: &[Volume]) -> PathBuf {
    let [nx, ny, nz] = frames[0].dims();
    let mut data = Vec::new();
    for f in frames {
        data.extend(f.data().to_bytes(false));
    }
    let ty = frames[0].voxel_type();
    let deep = Volume::new(
        [nx, ny, nz * frames.len()],
        frames[0].spacing(),
        VoxelData::from_bytes(ty, &data, false),
    )
    .unwrap();
    let plain = dir.path("deep.nii");
    write_nifti(&plain, &deep).unwrap();
    let mut bytes = std::fs::read(&plain).unwrap();
    // dim[0] = 4, dim[3] = nz, dim[4] = the frames.
    bytes[40..42].copy_from_slice(&4i16.to_le_bytes());
    bytes[46..48].copy_from_slice(&(nz as i16).to_le_bytes());
    bytes[48..50].copy_from_slice(&(frames.len() as i16).to_le_bytes());
    let p = dir.path(name);
    if name.ends_with(".gz") {
        use std::io::Write;
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&bytes).unwrap();
        std::fs::write(&p, enc.finish().unwrap()).unwrap();
    } else {
        std::fs::write(&p, bytes).unwrap();
    }
    p
}

/// Of the 4D file `p` holding `frames`: `boxes` random boxes of each timepoint are its crops
/// (seeds from `seed`), and the whole box is that timepoint's volume.
fn check_timepoints(p: &Path, frames: &[Volume], boxes: usize, seed: u64, what: &str) {
    for (t, frame) in frames.iter().enumerate() {
        let opts = RawOptions {
            timepoint: Some(t),
            ..Default::default()
        };
        check_boxes(p, &opts, boxes, seed + t as u64);
        let whole = VoxelBox {
            lo: [0; 3],
            hi: DIMS,
        };
        let part = load_box(p, &opts, whole).unwrap();
        assert_eq!(part.data(), frame.data(), "{what} t {t}");
    }
}

#[test]
fn a_box_of_a_4d_file_is_the_crop_of_the_timepoint_asked_for() {
    let dir = TempDir::new("box-4d");
    let frames: Vec<Volume> = (0..3)
        .map(|t| sample(VoxelType::U16, DIMS, 100 + t))
        .collect();
    for name in ["t.nii", "t.nii.gz"] {
        let p = nifti_4d(&dir, name, &frames);
        check_timepoints(&p, &frames, 20, 110, name);
        // Without --timepoint: refused as `load` refuses it.
        let e = load_box(
            &p,
            &RawOptions::default(),
            VoxelBox {
                lo: [0; 3],
                hi: DIMS,
            },
        );
        let l = load(&p, &RawOptions::default());
        assert_eq!(e.unwrap_err().to_string(), l.unwrap_err().to_string());
    }

    // NRRD, with the non-spatial axis first (interleaved), second and last; raw and gzip.
    let n = DIMS;
    for axis in 0..4 {
        let mut sizes = vec![n[0], n[1], n[2]];
        sizes.insert(axis, 3);
        let mut kinds = vec!["domain"; 3];
        kinds.insert(axis, "list");
        // Element (i0, i1, i2, i3) of the file: frame t at the spatial index.
        let mut data = Vec::new();
        for i3 in 0..sizes[3] {
            for i2 in 0..sizes[2] {
                for i1 in 0..sizes[1] {
                    for i0 in 0..sizes[0] {
                        let idx = [i0, i1, i2, i3];
                        let t = idx[axis];
                        let s: Vec<usize> = (0..4).filter(|&a| a != axis).map(|a| idx[a]).collect();
                        let v = frames[t].data().get_f32(frames[t].index(s[0], s[1], s[2]));
                        data.extend_from_slice(&(v as u16).to_le_bytes());
                    }
                }
            }
        }
        let sizes_line = format!(
            "sizes: {}",
            sizes
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(" ")
        );
        let kinds_line = format!("kinds: {}", kinds.join(" "));
        for gzip in [false, true] {
            let (encoding, bytes) = if gzip {
                use std::io::Write;
                let mut enc =
                    flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
                enc.write_all(&data).unwrap();
                ("encoding: gzip", enc.finish().unwrap())
            } else {
                ("encoding: raw", data.clone())
            };
            let p = nrrd_file(
                &dir,
                &format!("t{axis}_{gzip}.nrrd"),
                &[
                    "type: uint16",
                    "dimension: 4",
                    &sizes_line,
                    &kinds_line,
                    "endian: little",
                    encoding,
                ],
                &bytes,
            );
            check_timepoints(&p, &frames, 15, 120, &format!("axis {axis}"));
        }
    }
}

#[test]
fn a_box_of_float_data_with_nan_maps_it_as_the_whole_volume_does() {
    let dir = TempDir::new("box-nan");
    // The file's bytes, NaN included (a Volume cannot hold them, so the bytes are made here).
    let n: usize = DIMS.iter().product();
    let mut rng = seeded_rng(200);
    let mut v: Vec<f32> = (0..n)
        .map(|_| (rng.next_u32() as i32) as f32 / 65536.0)
        .collect();
    for _ in 0..n / 6 {
        let at = rng.next_u32() as usize % n;
        v[at] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][at % 3];
    }
    // The extremes of the finite voxels lie in corners outside most boxes: a box must take
    // them from the whole volume.
    v[1] = 1.0e6;
    v[n - 2] = -1.0e6;
    let le: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    let be: Vec<u8> = v.iter().flat_map(|x| x.to_be_bytes()).collect();
    let raw = dir.path("nan.raw");
    std::fs::write(&raw, &be).unwrap();
    let sizes = format!("sizes: {} {} {}", DIMS[0], DIMS[1], DIMS[2]);
    let header = ["type: float", "dimension: 3", &sizes, "endian: little"];
    let nrrd_raw = nrrd_file(
        &dir,
        "nan.nrrd",
        &[&header[..], &["encoding: raw"]].concat(),
        &le,
    );
    let gz = {
        use std::io::Write;
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&le).unwrap();
        enc.finish().unwrap()
    };
    let nrrd_gz = nrrd_file(
        &dir,
        "nan_gz.nrrd",
        &[&header[..], &["encoding: gzip"]].concat(),
        &gz,
    );
    let ascii: String = v.iter().map(|x| format!("{x} ")).collect();
    let nrrd_ascii = nrrd_file(
        &dir,
        "nan_ascii.nrrd",
        &[&header[..], &["encoding: ascii"]].concat(),
        ascii.as_bytes(),
    );
    // A NIfTI of the same bytes: a finite volume written, its data replaced.
    let nii = dir.path("nan.nii");
    write_nifti(&nii, &sample(VoxelType::F32, DIMS, 1)).unwrap();
    let mut bytes = std::fs::read(&nii).unwrap();
    let at = bytes.len() - le.len();
    bytes[at..].copy_from_slice(&le);
    std::fs::write(&nii, &bytes).unwrap();

    for rule in [NonFinite::Min, NonFinite::Max, NonFinite::Value(-7.5)] {
        for (p, big) in [
            (&raw, true),
            (&nrrd_raw, false),
            (&nrrd_gz, false),
            (&nrrd_ascii, false),
            (&nii, false),
        ] {
            let mut opts = if p == &raw {
                raw_opts(VoxelType::F32, DIMS, big)
            } else {
                RawOptions::default()
            };
            opts.non_finite = rule;
            check_boxes(p, &opts, 25, 210);
        }
    }
    // Refused by default: a box holding a NaN names it at its index in the whole volume, as
    // `load` does; a box without one reads.
    let first = v.iter().position(|x| !x.is_finite()).unwrap();
    let (i, j, k) = (
        first % DIMS[0],
        first / DIMS[0] % DIMS[1],
        first / (DIMS[0] * DIMS[1]),
    );
    let whole = load(&nrrd_raw, &RawOptions::default())
        .unwrap_err()
        .to_string();
    let b = VoxelBox {
        lo: [i, j, k],
        hi: [i + 1, j + 1, k + 1],
    };
    let part = load_box(&nrrd_raw, &RawOptions::default(), b).unwrap_err();
    assert!(matches!(part, Error::BadHeader { .. }), "{part}");
    assert_eq!(part.to_string(), whole);
    let finite = v.iter().position(|x| x.is_finite()).unwrap();
    let (i, j, k) = (
        finite % DIMS[0],
        finite / DIMS[0] % DIMS[1],
        finite / (DIMS[0] * DIMS[1]),
    );
    let b = VoxelBox {
        lo: [i, j, k],
        hi: [i + 1, j + 1, k + 1],
    };
    let one = load_box(&nrrd_raw, &RawOptions::default(), b).unwrap();
    assert_eq!(one.value(0, 0, 0), v[finite]);

    // No finite voxel at all: `--nan min` is refused as `load` refuses it.
    let all_nan = dir.path("all_nan_2x2x2_float32.raw");
    std::fs::write(&all_nan, f32::NAN.to_le_bytes().repeat(8)).unwrap();
    let opts = RawOptions {
        non_finite: NonFinite::Min,
        ..Default::default()
    };
    let b = VoxelBox {
        lo: [0; 3],
        hi: [1; 3],
    };
    assert_eq!(
        load_box(&all_nan, &opts, b).unwrap_err().to_string(),
        load(&all_nan, &opts).unwrap_err().to_string()
    );
}

#[test]
fn a_box_of_a_rescaled_nifti_is_rescaled_as_the_whole() {
    let dir = TempDir::new("box-rescale");
    for name in ["r.nii", "r.nii.gz"] {
        let p = dir.path("plain.nii");
        write_nifti(&p, &sample(VoxelType::I16, DIMS, 300)).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[112..116].copy_from_slice(&0.25f32.to_le_bytes()); // scl_slope
        bytes[116..120].copy_from_slice(&(-1024.0f32).to_le_bytes()); // scl_inter
        let out = dir.path(name);
        if name.ends_with(".gz") {
            use std::io::Write;
            let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            enc.write_all(&bytes).unwrap();
            std::fs::write(&out, enc.finish().unwrap()).unwrap();
        } else {
            std::fs::write(&out, &bytes).unwrap();
        }
        assert_eq!(
            read_info(&out, &RawOptions::default()).unwrap().voxel_type,
            VoxelType::F32
        );
        check_boxes(&out, &RawOptions::default(), 30, 301);
    }
}

#[test]
fn a_box_of_nrrd_ascii_data_is_read_whole_and_cropped() {
    let dir = TempDir::new("box-ascii");
    let vol = sample(VoxelType::I16, DIMS, 400);
    let VoxelData::I16(v) = vol.data() else {
        unreachable!()
    };
    let text: String = v.iter().map(|x| format!("{x}\n")).collect();
    let sizes = format!("sizes: {} {} {}", DIMS[0], DIMS[1], DIMS[2]);
    let p = nrrd_file(
        &dir,
        "a.nrrd",
        &["type: short", "dimension: 3", &sizes, "encoding: ascii"],
        text.as_bytes(),
    );
    check_boxes(&p, &RawOptions::default(), 20, 401);
    let b = VoxelBox {
        lo: [1, 1, 1],
        hi: [2, 2, 2],
    };
    let read = load_box_counted(&p, &RawOptions::default(), b).unwrap();
    assert_eq!(read.bytes_read, std::fs::metadata(&p).unwrap().len());
}

#[test]
fn an_uncompressed_file_is_read_only_where_the_box_is() {
    let dir = TempDir::new("box-bytes");
    let dims = [96, 80, 64];
    let vol = sample(VoxelType::U16, dims, 500);
    let raw = dir.path("big.raw");
    write_raw(&raw, &vol, false).unwrap();
    let nii = dir.path("big.nii");
    write_nifti(&nii, &vol).unwrap();
    let nhdr = dir.path("big.nhdr");
    write_nrrd(&nhdr, &vol, true, false).unwrap();
    let nrrd = dir.path("big.nrrd");
    write_nrrd(&nrrd, &vol, false, false).unwrap();
    let boxes = [
        // A brick: rows of 20 voxels, each sought.
        VoxelBox {
            lo: [30, 10, 5],
            hi: [50, 40, 25],
        },
        // Whole rows: runs of slices' rows at once.
        VoxelBox {
            lo: [0, 20, 3],
            hi: [96, 60, 9],
        },
        // Whole slices: one run.
        VoxelBox {
            lo: [0, 0, 40],
            hi: [96, 80, 64],
        },
        // One voxel.
        VoxelBox {
            lo: [95, 79, 63],
            hi: [96, 80, 64],
        },
    ];
    for p in [&raw, &nii, &nhdr, &nrrd] {
        let opts = if p == &raw {
            raw_opts(VoxelType::U16, dims, false)
        } else {
            RawOptions::default()
        };
        let whole = load(p, &opts).unwrap();
        for b in boxes {
            let read = load_box_counted(p, &opts, b).unwrap();
            let box_bytes: usize = (0..3).map(|a| b.hi[a] - b.lo[a]).product::<usize>() * 2;
            assert_eq!(read.bytes_read, box_bytes as u64, "{} {b:?}", p.display());
            assert_same_voxels(&read.volume, &crop(&whole, b), &format!("{b:?}"));
        }
    }

    // gzip: inflated from the start up to the box's end, and no further.
    let gz = dir.path("big.nii.gz");
    write_nifti(&gz, &vol).unwrap();
    let len = std::fs::metadata(&gz).unwrap().len();
    let early = VoxelBox {
        lo: [10, 10, 0],
        hi: [20, 20, 4],
    };
    let read = load_box_counted(&gz, &RawOptions::default(), early).unwrap();
    assert!(
        read.bytes_read < len / 8,
        "{} of {len} compressed bytes read for the first 4 of 64 slices",
        read.bytes_read
    );
    let late = VoxelBox {
        lo: [10, 10, 60],
        hi: [20, 20, 64],
    };
    let read = load_box_counted(&gz, &RawOptions::default(), late).unwrap();
    assert!(read.bytes_read <= len, "{} of {len}", read.bytes_read);
}

#[test]
fn empty_boxes_and_boxes_beyond_the_volume_are_refused_naming_box_and_dims() {
    let dir = TempDir::new("box-errors");
    let p = dir.path("v.nrrd");
    write_nrrd(&p, &sample(VoxelType::U8, DIMS, 600), false, true).unwrap();
    let bad = [
        (
            VoxelBox {
                lo: [3, 0, 0],
                hi: [3, 7, 6],
            },
            "empty along x",
        ),
        (
            VoxelBox {
                lo: [0, 5, 0],
                hi: [13, 2, 6],
            },
            "empty along y",
        ),
        (
            VoxelBox {
                lo: [0, 0, 0],
                hi: [13, 7, 7],
            },
            "beyond the volume along z (7 > 6)",
        ),
        (
            VoxelBox {
                lo: [20, 0, 0],
                hi: [30, 7, 6],
            },
            "beyond the volume along x (30 > 13)",
        ),
    ];
    for (b, needle) in bad {
        let e = load_box(&p, &RawOptions::default(), b).unwrap_err();
        let Error::InvalidSetting(msg) = &e else {
            panic!("{b:?}: {e:?}")
        };
        assert!(msg.contains(needle), "{msg}");
        assert!(msg.contains(&format!("{:?}", b.lo)), "{msg}");
        assert!(msg.contains(&format!("{:?}", b.hi)), "{msg}");
        assert!(msg.contains("13x7x6"), "{msg}");
    }

    // Bad headers and files: the same errors as `load`, from `read_info` and `load_box`.
    let b = VoxelBox {
        lo: [0; 3],
        hi: [1; 3],
    };
    let sizes = "sizes: 4 3 2";
    let cases: Vec<PathBuf> = vec![
        nrrd_file(
            &dir,
            "no_sizes.nrrd",
            &["type: uint8", "dimension: 3"],
            &[0; 24],
        ),
        nrrd_file(
            &dir,
            "short.nrrd",
            &["type: uint8", "dimension: 3", sizes],
            &[0; 23],
        ),
        nrrd_file(
            &dir,
            "missing.nhdr",
            &[
                "type: uint8",
                "dimension: 3",
                sizes,
                "data file: nowhere.raw",
            ],
            &[],
        ),
        nrrd_file(
            &dir,
            "double.nrrd",
            &["type: double", "dimension: 3", sizes],
            &[0; 192],
        ),
        dir.path("absent.nii"),
        dir.path("v.xyz"),
        {
            let p = dir.path("short_4x3x2_uint16.raw");
            std::fs::write(&p, [0u8; 47]).unwrap();
            p
        },
        {
            let p = dir.path("unknown.raw");
            std::fs::write(&p, [0u8; 24]).unwrap();
            p
        },
        {
            let p = dir.path("cut.nii");
            write_nifti(&p, &sample(VoxelType::U8, DIMS, 1)).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            std::fs::write(&p, &bytes[..bytes.len() - 1]).unwrap();
            p
        },
    ];
    for p in cases {
        let whole = load(&p, &RawOptions::default()).unwrap_err().to_string();
        let info = read_info(&p, &RawOptions::default())
            .unwrap_err()
            .to_string();
        let part = load_box(&p, &RawOptions::default(), b)
            .unwrap_err()
            .to_string();
        assert_eq!(info, whole, "{}", p.display());
        assert_eq!(part, whole, "{}", p.display());
    }

    // A gzip stream that ends inside the box: a size mismatch, not a panic.
    let vol = sample(VoxelType::U16, DIMS, 601);
    let gz = dir.path("cut.nii.gz");
    write_nifti(&gz, &vol).unwrap();
    let bytes = std::fs::read(&gz).unwrap();
    std::fs::write(&gz, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_box(
        &gz,
        &RawOptions::default(),
        VoxelBox {
            lo: [0; 3],
            hi: DIMS,
        },
    );
    assert!(e.is_err());
}
