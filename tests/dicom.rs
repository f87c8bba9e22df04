//! DICOM series, written by the tests themselves with dicom-rs: sorting,
//! spacing, rescale, series selection, transfer syntaxes, multi-frame files, orientation.

use std::path::Path;

use dicom_core::value::PixelFragmentSequence;
use dicom_core::{dicom_value, DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::tags;
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};
use glam::DVec3;
use sampar::io::{self, RawOptions};
use sampar::{Volume, VoxelData};

use crate::common::*;

const EXPLICIT_LE: &str = "1.2.840.10008.1.2.1";
const IMPLICIT_LE: &str = "1.2.840.10008.1.2";
const EXPLICIT_BE: &str = "1.2.840.10008.1.2.2";
const RLE: &str = "1.2.840.10008.1.2.5";
const DEFLATE: &str = "1.2.840.10008.1.2.1.99";
const JPEG_2000: &str = "1.2.840.10008.1.2.4.90";
const CT_IMAGE: &str = "1.2.840.10008.5.1.4.1.1.2";

/// One slice (or a multi-frame file) of a test series.
#[derive(Clone)]
struct Slice {
    series: String,
    description: String,
    transfer_syntax: &'static str,
    rows: u16,
    columns: u16,
    orientation: [f64; 6],
    position: [f64; 3],
    spacing: [f64; 2],
    bits_stored: u16,
    signed: bool,
    rescale: Option<(f64, f64)>,
    instance: i32,
    /// The stored values, row by row (the low `bits_stored` bits are written).
    pixels: Vec<i32>,
}

impl Slice {
    fn new(position: [f64; 3], pixels: Vec<i32>) -> Slice {
        Slice {
            series: "1.2.826.0.1.3680043.2.1".into(),
            description: "test series".into(),
            transfer_syntax: EXPLICIT_LE,
            rows: 4,
            columns: 5,
            orientation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            position,
            spacing: [0.8, 0.6],
            bits_stored: 16,
            signed: true,
            rescale: None,
            instance: 1,
            pixels,
        }
    }
}

fn ds(values: &[f64]) -> PrimitiveValue {
    PrimitiveValue::Strs(values.iter().map(|v| format!("{v}")).collect())
}

/// The header elements of `s` (no pixel data).
fn header(s: &Slice, uid: &str) -> InMemDicomObject {
    let mut obj = InMemDicomObject::new_empty();
    let mut put = |tag, vr, v: PrimitiveValue| obj.put(DataElement::new(tag, vr, v));
    put(tags::SOP_CLASS_UID, VR::UI, CT_IMAGE.into());
    put(tags::SOP_INSTANCE_UID, VR::UI, uid.into());
    put(tags::SERIES_INSTANCE_UID, VR::UI, s.series.as_str().into());
    put(
        tags::SERIES_DESCRIPTION,
        VR::LO,
        s.description.as_str().into(),
    );
    put(tags::MODALITY, VR::CS, "CT".into());
    put(
        tags::INSTANCE_NUMBER,
        VR::IS,
        format!("{}", s.instance).into(),
    );
    put(tags::ROWS, VR::US, s.rows.into());
    put(tags::COLUMNS, VR::US, s.columns.into());
    put(tags::BITS_ALLOCATED, VR::US, 16u16.into());
    put(tags::BITS_STORED, VR::US, s.bits_stored.into());
    put(tags::HIGH_BIT, VR::US, (s.bits_stored - 1).into());
    put(
        tags::PIXEL_REPRESENTATION,
        VR::US,
        u16::from(s.signed).into(),
    );
    put(tags::SAMPLES_PER_PIXEL, VR::US, 1u16.into());
    put(
        tags::PHOTOMETRIC_INTERPRETATION,
        VR::CS,
        "MONOCHROME2".into(),
    );
    put(tags::IMAGE_ORIENTATION_PATIENT, VR::DS, ds(&s.orientation));
    put(tags::IMAGE_POSITION_PATIENT, VR::DS, ds(&s.position));
    put(tags::PIXEL_SPACING, VR::DS, ds(&s.spacing));
    put(tags::SLICE_THICKNESS, VR::DS, ds(&[5.0])); // not the spacing
    if let Some((slope, inter)) = s.rescale {
        put(tags::RESCALE_SLOPE, VR::DS, ds(&[slope]));
        put(tags::RESCALE_INTERCEPT, VR::DS, ds(&[inter]));
    }
    obj
}

/// The stored 16-bit words of `pixels`, keeping the low `bits` bits.
fn words(pixels: &[i32], bits: u16) -> Vec<u16> {
    pixels
        .iter()
        .map(|&v| (v as u32 & ((1u32 << bits) - 1)) as u16)
        .collect()
}

/// RLE lossless (PS3.5 annex G) of 16-bit words: two segments (high bytes, then low), each a
/// PackBits stream of literal runs, even-padded, after the 64-byte header.
fn rle_frame(words: &[u16]) -> Vec<u8> {
    let planes = [
        words.iter().map(|w| (w >> 8) as u8).collect::<Vec<u8>>(),
        words.iter().map(|w| (w & 0xFF) as u8).collect(),
    ];
    let mut segments: Vec<Vec<u8>> = Vec::new();
    for plane in &planes {
        let mut seg = Vec::new();
        for run in plane.chunks(128) {
            seg.push((run.len() - 1) as u8);
            seg.extend_from_slice(run);
        }
        if seg.len() % 2 == 1 {
            seg.push(0x80); // a no-op byte pads the segment to an even length
        }
        segments.push(seg);
    }
    let mut header = [0u32; 16];
    header[0] = 2;
    header[1] = 64;
    header[2] = 64 + segments[0].len() as u32;
    let mut out: Vec<u8> = header.iter().flat_map(|h| h.to_le_bytes()).collect();
    for seg in segments {
        out.extend(seg);
    }
    out
}

/// Writes slice `s` as a DICOM file at `path`.
fn write_slice(path: &Path, s: &Slice) {
    let uid = format!("1.2.826.0.1.3680043.2.2.{}", s.instance.unsigned_abs());
    let mut obj = header(s, &uid);
    let w = words(&s.pixels, s.bits_stored);
    match s.transfer_syntax {
        RLE | JPEG_2000 => {
            let frame = if s.transfer_syntax == RLE {
                rle_frame(&w)
            } else {
                vec![0xFF, 0x4F, 0xFF, 0x51, 0, 0] // the start of a codestream, nothing more
            };
            let seq = PixelFragmentSequence::new(Vec::<u32>::new(), vec![frame]);
            obj.put(DataElement::new(tags::PIXEL_DATA, VR::OB, seq));
        }
        _ => {
            obj.put(DataElement::new(
                tags::PIXEL_DATA,
                VR::OW,
                PrimitiveValue::U16(w.into()),
            ));
        }
    }
    write_object(obj, s.transfer_syntax, &uid, path);
}

/// Writes `obj` as a DICOM file of `syntax`, SOP instance `uid`, at `path`.
fn write_object(obj: InMemDicomObject, syntax: &str, uid: &str, path: &Path) {
    let meta = FileMetaTableBuilder::new()
        .transfer_syntax(syntax)
        .media_storage_sop_class_uid(CT_IMAGE)
        .media_storage_sop_instance_uid(uid);
    obj.with_meta(meta).unwrap().write_to_file(path).unwrap();
}

/// A series of `n` axial slices along +z (LPS) at `z0 + k * dz`, the pixel values
/// `1000 k + 10 row + column` so that each voxel says where it came from.
fn axial(n: usize, z0: f64, dz: f64) -> Vec<Slice> {
    (0..n)
        .map(|k| {
            let pixels = (0..4)
                .flat_map(|r| (0..5).map(move |c| 1000 * k as i32 + 10 * r + c))
                .collect();
            let mut s = Slice::new([-20.0, 10.0, z0 + k as f64 * dz], pixels);
            s.instance = k as i32 + 1;
            s
        })
        .collect()
}

/// Writes `slices` into `dir` under names that do not follow their order.
fn write_series(dir: &TempDir, slices: &[Slice]) {
    let n = slices.len();
    for (k, s) in slices.iter().enumerate() {
        // File names in another order than the positions: 7 k mod n (n not a multiple of 7).
        write_slice(&dir.path(&format!("IM{:04}", (7 * k + 3) % (n * 7 + 1))), s);
    }
}

fn load(path: &Path) -> sampar::Result<Volume> {
    io::load(path, &RawOptions::default())
}

fn load_with(path: &Path, f: impl FnOnce(&mut RawOptions)) -> sampar::Result<Volume> {
    let mut o = RawOptions::default();
    f(&mut o);
    io::load(path, &o)
}

/// The value the test pixels give slice `k`, row `r`, column `c`.
fn expected(k: usize, r: usize, c: usize) -> f32 {
    (1000 * k + 10 * r + c) as f32
}

#[test]
fn slices_are_sorted_by_position_not_by_name_or_instance_number() {
    let dir = TempDir::new("dicom-sort");
    let mut slices = axial(6, -40.0, 2.5);
    // InstanceNumber runs backwards, file names are shuffled.
    for s in &mut slices {
        s.instance = 100 - s.instance;
    }
    write_series(&dir, &slices);
    let v = load_with(&dir.0, |o| o.ignore_orientation = true).unwrap();
    assert_eq!(v.dims(), [5, 4, 6]);
    assert_eq!(
        v.spacing(),
        [0.6, 0.8, 2.5],
        "column, row and slice spacing"
    );
    assert_eq!(v.voxel_type(), sampar::VoxelType::I16);
    for k in 0..6 {
        for r in 0..4 {
            for c in 0..5 {
                assert_eq!(v.value(c, r, k), expected(k, r, c), "voxel {c},{r},{k}");
            }
        }
    }
    // Positions running the other way along the normal: the slices come out reversed.
    let dir2 = TempDir::new("dicom-reversed");
    let mut rev = axial(6, -40.0, 2.5);
    for (k, s) in rev.iter_mut().enumerate() {
        s.position[2] = -40.0 - k as f64 * 2.5;
    }
    write_series(&dir2, &rev);
    let v = load_with(&dir2.0, |o| o.ignore_orientation = true).unwrap();
    assert_eq!(v.value(0, 0, 0), expected(5, 0, 0));
    assert_eq!(v.value(0, 0, 5), expected(0, 0, 0));
    // Any file of the series names it too.
    let one = std::fs::read_dir(&dir.0)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert_eq!(load(&one).unwrap().dims(), [5, 4, 6]);
}

#[test]
fn every_voxel_lands_where_position_orientation_and_spacing_put_it() {
    // An oblique series: rows along (cos 30, sin 30, 0), columns along -z (LPS), slices along
    // the normal, 3 mm apart.
    let dir = TempDir::new("dicom-place");
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let row = DVec3::new(c, s, 0.0);
    let col = DVec3::new(0.0, 0.0, -1.0);
    let normal = row.cross(col);
    let origin = DVec3::new(12.0, -7.0, 30.0);
    let mut slices = axial(4, 0.0, 0.0);
    for (k, sl) in slices.iter_mut().enumerate() {
        sl.orientation = [row.x, row.y, row.z, col.x, col.y, col.z];
        sl.position = (origin + normal * 3.0 * k as f64).to_array();
    }
    write_series(&dir, &slices);
    let v = load(&dir.0).unwrap();
    let o = v.orientation().expect("oriented").clone();
    assert!(o.is_anatomical());
    let sp = v.spacing();
    let ras = |p: DVec3| DVec3::new(-p.x, -p.y, p.z);
    let [nx, ny, nz] = v.dims();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let n = v.value(i, j, k) as usize;
                let (sk, sr, sc) = (n / 1000, n / 10 % 10, n % 10);
                // Pixel (column sc, row sr) of slice sk in LPS, then RAS.
                let lps = origin
                    + row * (0.6 * sc as f64)
                    + col * (0.8 * sr as f64)
                    + normal * (3.0 * sk as f64);
                let native = DVec3::new(i as f64 * sp[0], j as f64 * sp[1], k as f64 * sp[2]);
                let got = o.world_from_native_point(native);
                assert!(
                    (got - ras(lps)).length() < 1e-9,
                    "stored {sc},{sr},{sk} at {got}, not {}",
                    ras(lps)
                );
            }
        }
    }
}

#[test]
fn rescale_gives_hounsfield_units_and_bits_stored_are_sign_extended() {
    let dir = TempDir::new("dicom-hu");
    let mut slices = axial(3, 0.0, 1.0);
    for s in &mut slices {
        s.rescale = Some((1.0, -1024.0));
        s.signed = false;
    }
    write_series(&dir, &slices);
    let v = load(&dir.0).unwrap();
    assert_eq!(v.voxel_type(), sampar::VoxelType::F32);
    assert_eq!(v.value(0, 0, 0), -1024.0);
    assert_eq!(v.value(2, 1, 2), 2012.0 - 1024.0);
    // 12 bits stored, signed: -5 is 0xFFB in the low bits, whatever the high bits hold.
    let dir2 = TempDir::new("dicom-12bit");
    let mut slices = axial(2, 0.0, 1.0);
    for s in &mut slices {
        s.bits_stored = 12;
        s.pixels[0] = -5;
        s.pixels[1] = 2047;
    }
    write_series(&dir2, &slices);
    let v = load(&dir2.0).unwrap();
    assert_eq!((v.value(0, 0, 0), v.value(1, 0, 0)), (-5.0, 2047.0));
}

#[test]
fn transfer_syntaxes_read_alike_and_one_without_a_decoder_is_named() {
    let reference = {
        let dir = TempDir::new("dicom-ts-le");
        write_series(&dir, &axial(3, 0.0, 2.0));
        load(&dir.0).unwrap()
    };
    for ts in [IMPLICIT_LE, EXPLICIT_BE, RLE, DEFLATE] {
        let dir = TempDir::new(&format!("dicom-ts-{ts}"));
        let mut slices = axial(3, 0.0, 2.0);
        for s in &mut slices {
            s.transfer_syntax = ts;
        }
        write_series(&dir, &slices);
        let v = load(&dir.0).unwrap_or_else(|e| panic!("{ts}: {e}"));
        assert_eq!(v.data(), reference.data(), "{ts}");
        assert_eq!(v.orientation(), reference.orientation(), "{ts}");
    }
    let dir = TempDir::new("dicom-ts-j2k");
    let mut slices = axial(2, 0.0, 2.0);
    for s in &mut slices {
        s.transfer_syntax = JPEG_2000;
    }
    write_series(&dir, &slices);
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(e.contains("JPEG 2000") && e.contains(JPEG_2000), "{e}");
}

#[test]
fn gaps_duplicates_mixed_series_and_sizes_are_refused_with_the_way_out() {
    // A missing slice.
    let dir = TempDir::new("dicom-gap");
    let mut slices = axial(6, 0.0, 2.0);
    slices.remove(3);
    write_series(&dir, &slices);
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(
        e.contains("1 slice(s) are missing") && e.contains("4.0000 mm"),
        "{e}"
    );
    // Uneven, but within the tolerance: accepted; beyond: refused.
    let dir = TempDir::new("dicom-uneven");
    let mut slices = axial(5, 0.0, 2.0);
    slices[2].position[2] += 0.004;
    write_series(&dir, &slices);
    assert_eq!(load(&dir.0).unwrap().spacing()[2], 2.0);
    let dir = TempDir::new("dicom-uneven2");
    let mut slices = axial(5, 0.0, 2.0);
    slices[2].position[2] += 0.5;
    write_series(&dir, &slices);
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(e.contains("the spacing is not even"), "{e}");
    // A duplicate.
    let dir = TempDir::new("dicom-dup");
    let mut slices = axial(4, 0.0, 2.0);
    slices[3].position = slices[1].position;
    write_series(&dir, &slices);
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(e.contains("same position") && e.contains("--series"), "{e}");
    // Two series: refused with both listed; --series picks one.
    let dir = TempDir::new("dicom-two");
    write_series(&dir, &axial(3, 0.0, 2.0));
    let mut other = axial(2, 0.0, 3.0);
    for (k, s) in other.iter_mut().enumerate() {
        s.series = "1.2.826.0.1.3680043.2.9".into();
        s.description = "localizer".into();
        write_slice(&dir.path(&format!("LOC{k}")), s);
    }
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(
        e.contains("holds 2 series") && e.contains("--series") && e.contains("\"localizer\""),
        "{e}"
    );
    let v = load_with(&dir.0, |o| {
        o.series = Some("1.2.826.0.1.3680043.2.9".into())
    })
    .unwrap();
    assert_eq!(v.dims(), [5, 4, 2]);
    let e = load_with(&dir.0, |o| o.series = Some("9.9".into())).unwrap_err();
    assert!(e.to_string().contains("no series 9.9"), "{e}");
    // Mixed sizes and orientations.
    let dir = TempDir::new("dicom-mixed");
    let mut slices = axial(3, 0.0, 2.0);
    slices[1].orientation = [0.0, 1.0, 0.0, 0.0, 0.0, -1.0];
    write_series(&dir, &slices);
    assert!(load(&dir.0)
        .unwrap_err()
        .to_string()
        .contains("one orientation"));
    let dir = TempDir::new("dicom-sizes");
    let mut slices = axial(3, 0.0, 2.0);
    slices[2].rows = 2;
    slices[2].pixels.truncate(10);
    write_series(&dir, &slices);
    assert!(load(&dir.0).unwrap_err().to_string().contains("one size"));
    // A folder without DICOM.
    let empty = TempDir::new("dicom-empty");
    std::fs::write(empty.path("notes.txt"), "hello").unwrap();
    assert!(load(&empty.0)
        .unwrap_err()
        .to_string()
        .contains("holds no DICOM image"));
}

#[test]
fn a_multi_frame_file_is_one_volume() {
    // The slices of `axial` as frames of one enhanced file, their positions in the per-frame
    // functional groups, listed out of order.
    let slices = axial(4, 5.0, 1.5);
    let dir = TempDir::new("dicom-multiframe");
    let first = &slices[0];
    let mut obj = header(first, "1.2.826.0.1.3680043.2.3.1");
    obj.remove_element(tags::IMAGE_POSITION_PATIENT);
    obj.put(DataElement::new(
        tags::NUMBER_OF_FRAMES,
        VR::IS,
        PrimitiveValue::from("4"),
    ));
    let order = [2usize, 0, 3, 1];
    let frames: Vec<InMemDicomObject> = order
        .iter()
        .map(|&k| {
            let mut pos = InMemDicomObject::new_empty();
            pos.put(DataElement::new(
                tags::IMAGE_POSITION_PATIENT,
                VR::DS,
                ds(&slices[k].position),
            ));
            let mut f = InMemDicomObject::new_empty();
            f.put(DataElement::new(
                tags::PLANE_POSITION_SEQUENCE,
                VR::SQ,
                dicom_core::value::DataSetSequence::from(vec![pos]),
            ));
            f
        })
        .collect();
    obj.put(DataElement::new(
        tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE,
        VR::SQ,
        dicom_core::value::DataSetSequence::from(frames),
    ));
    let pixels: Vec<u16> = order
        .iter()
        .flat_map(|&k| words(&slices[k].pixels, 16))
        .collect();
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OW,
        PrimitiveValue::U16(pixels.into()),
    ));
    write_object(
        obj,
        EXPLICIT_LE,
        "1.2.826.0.1.3680043.2.3.1",
        &dir.path("enhanced.dcm"),
    );
    let v = load(&dir.path("enhanced.dcm")).unwrap();
    let series = TempDir::new("dicom-multiframe-ref");
    write_series(&series, &slices);
    let reference = load(&series.0).unwrap();
    assert_eq!(v.dims(), [5, 4, 4]);
    assert_eq!(v.data(), reference.data());
    assert_eq!(v.spacing(), reference.spacing());
    // A legacy multi-frame (RT dose): one position, GridFrameOffsetVector along the normal.
    let dose = TempDir::new("dicom-dose");
    let mut obj = header(first, "1.2.826.0.1.3680043.2.3.2");
    obj.put(DataElement::new(
        tags::NUMBER_OF_FRAMES,
        VR::IS,
        PrimitiveValue::from("4"),
    ));
    obj.put(DataElement::new(
        tags::GRID_FRAME_OFFSET_VECTOR,
        VR::DS,
        dicom_value!(Strs, ["0", "1.5", "3", "4.5"]),
    ));
    let pixels: Vec<u16> = slices.iter().flat_map(|s| words(&s.pixels, 16)).collect();
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OW,
        PrimitiveValue::U16(pixels.into()),
    ));
    write_object(
        obj,
        EXPLICIT_LE,
        "1.2.826.0.1.3680043.2.3.2",
        &dose.path("dose.dcm"),
    );
    let v = load(&dose.path("dose.dcm")).unwrap();
    assert_eq!(v.data(), reference.data());
    assert_eq!(v.spacing(), reference.spacing());
    assert_eq!(v.orientation(), reference.orientation());
}

#[test]
fn a_series_renders_like_the_same_volume_as_raw_and_in_patient_orientation() {
    // A 24x20x16 smooth volume written as a series and as raw; with --orientation ignore
    // both are index x spacing and render alike.
    let blobs = smooth_blobs([24, 20, 16], [0.6, 0.8, 2.0]);
    let dir = TempDir::new("dicom-render");
    let series = dir.path("series");
    std::fs::create_dir_all(&series).unwrap();
    let [nx, ny, nz] = blobs.dims();
    let b = &blobs;
    for k in 0..nz {
        let pixels = (0..ny)
            .flat_map(|r| (0..nx).map(move |c| (b.value(c, r, k) * 1000.0).round() as i32))
            .collect();
        let mut s = Slice::new([0.0, 0.0, 2.0 * k as f64], pixels);
        (s.rows, s.columns, s.instance) = (ny as u16, nx as u16, k as i32 + 1);
        write_slice(&series.join(format!("{k}.dcm")), &s);
    }
    let stored = Volume::from_fn_f32(blobs.dims(), blobs.spacing(), |i, j, k| {
        (blobs.value(i, j, k) * 1000.0).round()
    })
    .unwrap();
    let ints = VoxelData::I16(stored.data().to_f32().iter().map(|&v| v as i16).collect());
    let raw = Volume::new(stored.dims(), stored.spacing(), ints).unwrap();
    io::write_raw(&dir.path("v.raw"), &raw, false).unwrap();
    let render = |args: &[&str], out: &str| {
        let out = dir.path(out);
        let mut list = vec![
            "render",
            "--size",
            "40,40",
            "--quiet",
            "-o",
            out.to_str().unwrap(),
        ];
        list.extend_from_slice(args);
        sampar_cli::run(crate::common::args(&list)).unwrap_or_else(|e| panic!("{list:?}: {e}"));
        sampar::output::Image::read_exr(&out).unwrap()
    };
    let tf = [
        "--tf",
        "grey-ramp",
        "--eye",
        "30,-20,60",
        "--target",
        "7,7.6,15",
    ];
    let mut a: Vec<&str> = vec![series.to_str().unwrap(), "--orientation", "ignore"];
    a.extend_from_slice(&tf);
    let from_dicom = render(&a, "d.exr");
    let raw_path = dir.path("v.raw");
    let mut b: Vec<&str> = vec![
        raw_path.to_str().unwrap(),
        "--dims",
        "24,20,16",
        "--dtype",
        "i16",
        "--spacing",
        "0.6,0.8,2",
    ];
    b.extend_from_slice(&tf);
    let from_raw = render(&b, "r.exr");
    assert!(from_raw.pixels().iter().any(|p| p[3] > 0.1));
    let db = psnr(&from_dicom, &from_raw);
    let control = psnr(&shifted(&from_raw), &from_raw);
    assert!(
        db > 100.0 && control < 100.0,
        "{db:.1} dB, shift {control:.1} dB"
    );
    // Oriented: the axial LPS series seen from the front (anterior is -y in LPS, +y in RAS).
    let front = render(&[series.to_str().unwrap(), "--view", "anterior"], "f.exr");
    assert!(front.get(20, 20)[3] > 0.0, "nothing in the middle");
    // info names the series and the orientation.
    let dicom = io::load(&series, &RawOptions::default()).unwrap();
    let text = sampar_cli::describe(&dicom);
    assert!(
        text.contains("DICOM (LPS)") && text.contains("voxel axes point"),
        "{text}"
    );
    let listing = io::dicom::describe_series(&series).unwrap();
    assert!(
        listing.contains("test series") && listing.contains("24 x 20 x 16"),
        "{listing}"
    );
}

#[test]
fn review_a_tilted_gantry_huge_frame_counts_and_high_bit() {
    // Slices that drift sideways as they advance (a tilted gantry) are a sheared grid: refused
    // with the way out, which reads them in index x spacing.
    let dir = TempDir::new("dicom-tilt");
    let mut slices = axial(4, 0.0, 2.0);
    for (k, s) in slices.iter_mut().enumerate() {
        s.position[1] += 0.7 * k as f64;
    }
    write_series(&dir, &slices);
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(
        e.contains("not 90") && e.contains("--orientation ignore"),
        "{e}"
    );
    assert!(load_with(&dir.0, |o| o.ignore_orientation = true).is_ok());
    // NumberOfFrames far beyond the data: an error, not an allocation.
    let dir = TempDir::new("dicom-frames");
    let s = &axial(1, 0.0, 1.0)[0];
    let mut obj = header(s, "1.2.826.0.1.3680043.2.4.1");
    obj.put(DataElement::new(
        tags::NUMBER_OF_FRAMES,
        VR::IS,
        PrimitiveValue::from("999999999999"),
    ));
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OW,
        PrimitiveValue::U16(words(&s.pixels, 16).into()),
    ));
    write_object(
        obj,
        EXPLICIT_LE,
        "1.2.826.0.1.3680043.2.4.1",
        &dir.path("many.dcm"),
    );
    let e = load(&dir.path("many.dcm")).unwrap_err().to_string();
    assert!(e.contains("999999999999"), "{e}");
    // 12 bits stored at the top of the word (HighBit 15): shifted down, then sign-extended.
    let dir = TempDir::new("dicom-highbit");
    let mut slices = axial(2, 0.0, 1.0);
    for s in &mut slices {
        s.bits_stored = 16; // written whole, the header then says 12 bits ending at bit 15
        for p in &mut s.pixels {
            *p = ((*p as i16 as i32) << 4) & 0xFFFF;
        }
        s.pixels[0] = (-5i32 << 4) & 0xFFFF;
    }
    for (k, s) in slices.iter().enumerate() {
        let path = dir.path(&format!("{k}.dcm"));
        write_slice(&path, s);
        let mut obj = dicom_object::open_file(&path).unwrap();
        obj.put(DataElement::new(
            tags::BITS_STORED,
            VR::US,
            PrimitiveValue::from(12u16),
        ));
        obj.put(DataElement::new(
            tags::HIGH_BIT,
            VR::US,
            PrimitiveValue::from(15u16),
        ));
        obj.write_to_file(&path).unwrap();
    }
    let v = load(&dir.0).unwrap();
    assert_eq!(v.value(0, 0, 0), -5.0);
    assert_eq!(v.value(3, 2, 1), expected(1, 2, 3));
}

/// Each file of a series is read in full once: the grouping pass reads a file's first bytes
/// until its header ends, so a header longer than that first read must still be read whole,
/// and the pixel data, which that pass never checks, must be checked when the voxels are read.
#[test]
fn dicom_headers_read_alone_a_long_header_and_cut_pixel_data() {
    // A slice whose header holds 300 KiB before its pixel data (a private element, as some
    // scanners write): read like the others.
    let dir = TempDir::new("dicom-long-header");
    let slices = axial(3, 0.0, 2.0);
    write_series(&dir, &slices);
    let plain = load(&dir.0).unwrap();
    let long = dir.path("IM0010");
    let mut obj = dicom_object::open_file(&long).unwrap().into_inner();
    obj.put(DataElement::new(
        dicom_core::Tag(0x0009, 0x1001),
        VR::OB,
        PrimitiveValue::from(vec![0x55u8; 300 << 10]),
    ));
    write_object(obj, EXPLICIT_LE, "1.2.826.0.1.3680043.2.2.9", &long);
    assert!(std::fs::metadata(&long).unwrap().len() > 300 << 10);
    let v = load(&dir.0).unwrap();
    assert_eq!(v.dims(), plain.dims());
    for k in 0..3 {
        for r in 0..4 {
            for c in 0..5 {
                assert_eq!(v.value(c, r, k), expected(k, r, c), "voxel {c},{r},{k}");
            }
        }
    }
    // The same file named instead of its folder: the same volume.
    assert_eq!(load(&long).unwrap().dims(), plain.dims());
    // A file cut inside its pixel data: its header reads, its voxels are refused by name.
    let cut = dir.path("IM0010");
    let bytes = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() - 7]).unwrap();
    let series = io::dicom::describe_series(&dir.0).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        series.contains("5 x 4 x 3 (3 files)"),
        "the three headers read: {series}"
    );
    let e = load(&dir.0).unwrap_err().to_string();
    assert!(
        e.contains("IM0010") && e.contains("corrupt or truncated"),
        "{e}"
    );
}

/// A deflated file whose header is longer than the first read (incompressible bytes in a
/// private element): its header can only be walked whole, and it reads like the others.
#[test]
fn dicom_a_deflated_file_whose_header_outgrows_the_first_read() {
    let dir = TempDir::new("dicom-deflated-long-header");
    let mut slices = axial(3, 0.0, 2.0);
    for s in &mut slices {
        s.transfer_syntax = DEFLATE;
    }
    write_series(&dir, &slices);
    let long = dir.path("IM0010");
    let mut obj = dicom_object::open_file(&long).unwrap().into_inner();
    // Random bytes: deflate cannot shrink them much.
    let mut rng = crate::common::seeded_rng(1);
    let noise: Vec<u8> = (0..64 << 10)
        .map(|_| proptest::prelude::Rng::next_u64(&mut rng) as u8)
        .collect();
    obj.put(DataElement::new(
        dicom_core::Tag(0x0009, 0x1001),
        VR::OB,
        PrimitiveValue::from(noise),
    ));
    write_object(obj, DEFLATE, "1.2.826.0.1.3680043.2.2.9", &long);
    assert!(std::fs::metadata(&long).unwrap().len() > 32 << 10);
    let v = load(&dir.0).unwrap();
    assert_eq!(v.dims(), [5, 4, 3]);
    for k in 0..3 {
        for r in 0..4 {
            for c in 0..5 {
                assert_eq!(v.value(c, r, k), expected(k, r, c), "voxel {c},{r},{k}");
            }
        }
    }
    // Named instead of its folder: its series, as for any file.
    assert_eq!(load(&long).unwrap().dims(), [5, 4, 3]);
}

/// A deflated file whose pixel data are followed by 256 MiB of padding (a deflate bomb of a
/// few hundred kilobytes behind a 5x4 image) is refused at the size its image allows, not at
/// the volume limit; and reading another series of its folder inflates its header alone.
#[test]
fn a_dicom_deflate_bomb_is_bounded_by_its_image() {
    let dir = TempDir::new("dicom-deflate-bomb");
    let mut slices = axial(3, 0.0, 2.0);
    for s in &mut slices {
        s.transfer_syntax = DEFLATE;
    }
    write_series(&dir, &slices);
    let mut bomb = slices[0].clone();
    bomb.series = "1.2.826.0.1.3680043.2.99".into();
    bomb.instance = 99;
    let path = dir.path("BOMB");
    write_slice(&path, &bomb);
    let mut obj = dicom_object::open_file(&path).unwrap().into_inner();
    // Data set trailing padding (FFFC,FFFC) after the pixel data: zeros inflate 1000-fold.
    obj.put(DataElement::new(
        dicom_core::Tag(0xFFFC, 0xFFFC),
        VR::OB,
        PrimitiveValue::from(vec![0u8; 256 << 20]),
    ));
    write_object(obj, DEFLATE, "1.2.826.0.1.3680043.2.2.99", &path);
    assert!(
        std::fs::metadata(&path).unwrap().len() < 2 << 20,
        "a small file"
    );
    let message = load(&path).unwrap_err().to_string();
    assert!(message.contains("inflates to more than"), "{message}");
    // The other series of the folder, named by one of its files: its volume, in time.
    let start = std::time::Instant::now();
    let other = std::fs::read_dir(&dir.0)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.file_name().unwrap() != "BOMB")
        .unwrap();
    assert_eq!(load(&other).unwrap().dims(), [5, 4, 3]);
    println!("the other series read in {:?}", start.elapsed());
}

#[test]
fn a_box_of_a_series_is_the_crop_of_the_whole_and_its_info_is_the_headers() {
    use proptest::prelude::Rng;
    let dir = TempDir::new("dicom-box");
    let mut slices = axial(7, -40.0, 2.5);
    for s in &mut slices {
        s.rescale = Some((2.0, -1024.0));
    }
    write_series(&dir, &slices);
    let mut rng = seeded_rng(700);
    for ignore in [false, true] {
        let opts = RawOptions {
            ignore_orientation: ignore,
            ..Default::default()
        };
        let whole = io::load(&dir.0, &opts).unwrap();
        let info = io::read_info(&dir.0, &opts).unwrap();
        assert_eq!(info.dims, whole.dims());
        assert_eq!(info.voxel_type, whole.voxel_type());
        assert_eq!(info.spacing, whole.spacing());
        assert_eq!(info.orientation.as_ref(), whole.orientation());
        let dims = whole.dims();
        for _ in 0..20 {
            let lo: [usize; 3] = std::array::from_fn(|a| rng.next_u32() as usize % dims[a]);
            let hi: [usize; 3] =
                std::array::from_fn(|a| lo[a] + 1 + rng.next_u32() as usize % (dims[a] - lo[a]));
            let part = io::load_box(&dir.0, &opts, io::VoxelBox { lo, hi }).unwrap();
            assert_eq!(part.dims(), [0, 1, 2].map(|a| hi[a] - lo[a]));
            assert_eq!(part.spacing(), whole.spacing());
            assert_eq!(part.orientation(), whole.orientation());
            for k in 0..hi[2] - lo[2] {
                for j in 0..hi[1] - lo[1] {
                    for i in 0..hi[0] - lo[0] {
                        assert_eq!(
                            part.value(i, j, k),
                            whole.value(lo[0] + i, lo[1] + j, lo[2] + k)
                        );
                    }
                }
            }
        }
    }
}
