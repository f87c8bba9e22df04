//! DICOM series (`sampar-cli render DIR`, or any file of the series), read with the dicom-rs
//! crates: `dicom-object` parses the files (implicit and explicit VR, little and big endian,
//! deflate), `dicom-pixeldata` decodes the pixel data with its pure-Rust decoders (native, RLE
//! lossless, baseline JPEG). What sampar adds (`docs/formats.md`, "DICOM"):
//!
//! - **Series.** The files of the folder are grouped by SeriesInstanceUID; one series is read,
//!   several are listed (description, size, slices, UID) and `--series UID` picks one. Files
//!   that are not DICOM (no `DICM` at byte 128) and DICOMDIR indexes are passed over.
//! - **Order.** Slices are sorted by their position along the slice normal, `n = r x c` of
//!   ImageOrientationPatient's row and column directions, `d = ImagePositionPatient . n`:
//!   never by file name or InstanceNumber. The slice spacing is `(d_last - d_first) / (n - 1)`
//!   (SliceThickness is not spacing). Steps may differ from their median by
//!   [`SPACING_TOLERANCE`] of it; a step near a whole multiple of it is a missing slice; either
//!   beyond, or two slices at one position, mixed sizes or mixed orientations, are refused
//!   naming the positions or files.
//! - **Values.** Signed and unsigned pixels, 8 or 16 bits allocated, BitsStored below that
//!   (sign-extended from HighBit). RescaleSlope/RescaleIntercept are applied (CT in HU): the
//!   volume is then `f32`, `v slope + intercept` in `f64`, rounded once.
//! - **Place.** The voxel-to-patient transform from position, orientation and spacing
//!   (LPS, converted to RAS+: x and y negated) orients the volume ([`crate::data::orientation`]),
//!   unless `--orientation ignore`.
//! - **Multi-frame** files (enhanced CT/MR, RT dose) are one volume: frame positions from the
//!   per-frame functional groups (PlanePositionSequence), else from GridFrameOffsetVector; the
//!   orientation, spacing and rescale from the shared (or per-frame) groups or the top level.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dicom_core::Tag;
use dicom_dictionary_std::tags;
use dicom_object::{DefaultDicomObject, InMemDicomObject, OpenFileOptions};
use dicom_pixeldata::PixelDecoder;
use glam::DVec3;

use super::region::{Access, Placement, Source};
use super::{checked_sizes, dicom_check};
use crate::data::volume::NonFinite;
use crate::{Error, Result, Volume, VoxelData, VoxelType};

/// How far a slice step may differ from the median step, as a fraction of it (0.5%: scanners
/// write positions to a few micrometres; a tilted or variable-pitch series differs by far more).
pub const SPACING_TOLERANCE: f64 = 5e-3;

/// How far two slices' orientations (direction cosines) may differ.
const ORIENTATION_TOLERANCE: f64 = 1e-4;

/// What the reader takes from a DICOM file before its pixels.
#[derive(Clone, Debug)]
struct Header {
    path: PathBuf,
    series: String,
    description: String,
    rows: usize,
    columns: usize,
    /// Row direction (along a row: the column index grows) and column direction, LPS.
    orientation: Option<[DVec3; 2]>,
    /// PixelSpacing: (between rows, between columns).
    pixel_spacing: Option<[f64; 2]>,
    /// ImagePositionPatient of each frame (one for a single-frame file), LPS.
    positions: Vec<Option<DVec3>>,
    /// RescaleSlope and RescaleIntercept of each frame.
    rescale: Vec<(f64, f64)>,
    frames: usize,
    /// BitsAllocated, BitsStored, HighBit and PixelRepresentation (1: signed).
    bits: i64,
    bits_stored: i64,
    high_bit: i64,
    signed: bool,
    /// The transfer syntax UID.
    syntax: String,
    /// The file's length in bytes.
    file_len: u64,
}

impl Header {
    /// The most the whole file's data set may inflate to when it is deflated: its pixels (every
    /// frame, at most 2 samples of 32 bits each, as allocated) and a header of at most
    /// [`dicom_check::MAX_DEFLATED_HEADER`]. A deflate bomb behind a small image is refused
    /// there, not at the volume limit.
    fn inflate_limit(&self) -> u64 {
        let bytes_per_pixel = (self.bits.clamp(8, 32) as u64).div_ceil(8) * 2;
        (self.rows as u64 * self.columns as u64 * self.frames.max(1) as u64)
            .saturating_mul(bytes_per_pixel)
            .saturating_add(dicom_check::MAX_DEFLATED_HEADER)
    }
}

/// Where the pixels of one slice of the volume come from.
struct Slice {
    file: usize,
    frame: usize,
    position: DVec3,
    rescale: (f64, f64),
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::BadHeader {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn unsupported(path: &Path, reason: impl Into<String>) -> Error {
    Error::Unsupported {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// True when `path` is a regular file that starts like a DICOM file: 128 bytes of preamble,
/// then `DICM`. Anything else (a FIFO, a device) is not opened for reading at all: reading a
/// FIFO would wait for a writer for ever.
pub fn is_dicom_file(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 132];
    super::open_regular(path)
        .and_then(|(mut f, _)| f.read_exact(&mut head).map_err(|e| Error::io(path, e)))
        .is_ok()
        && &head[128..] == b"DICM"
}

/// The DICOM files that `path` names: the regular files of a folder (not its subfolders), or
/// the folder of one file (its series is then the one read).
fn candidates(path: &Path) -> Result<(PathBuf, Vec<PathBuf>)> {
    let dir = if path.is_dir() {
        path.to_path_buf()
    } else {
        path.parent().unwrap_or(Path::new(".")).to_path_buf()
    };
    let entries = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_dicom_file(p))
        .collect();
    files.sort();
    Ok((dir, files))
}

fn string(obj: &InMemDicomObject, tag: Tag) -> Option<String> {
    obj.element(tag)
        .ok()
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim().trim_end_matches('\0').to_string())
}

fn floats(obj: &InMemDicomObject, tag: Tag) -> Option<Vec<f64>> {
    obj.element(tag)
        .ok()
        .and_then(|e| e.to_multi_float64().ok())
}

fn whole(obj: &InMemDicomObject, tag: Tag) -> Option<i64> {
    obj.element(tag).ok().and_then(|e| e.to_int::<i64>().ok())
}

/// The first item of sequence `tag` of `obj`.
fn item(obj: &InMemDicomObject, tag: Tag) -> Option<&InMemDicomObject> {
    obj.element(tag).ok()?.items()?.first()
}

/// The items of sequence `tag` of `obj` (empty when it has none).
fn items(obj: &InMemDicomObject, tag: Tag) -> &[InMemDicomObject] {
    obj.element(tag).ok().and_then(|e| e.items()).unwrap_or(&[])
}

fn orientation_of(obj: &InMemDicomObject) -> Option<[DVec3; 2]> {
    let v = floats(obj, tags::IMAGE_ORIENTATION_PATIENT)?;
    (v.len() == 6).then(|| [DVec3::new(v[0], v[1], v[2]), DVec3::new(v[3], v[4], v[5])])
}

fn position_of(obj: &InMemDicomObject) -> Option<DVec3> {
    let v = floats(obj, tags::IMAGE_POSITION_PATIENT)?;
    (v.len() == 3).then(|| DVec3::new(v[0], v[1], v[2]))
}

fn spacing_of(obj: &InMemDicomObject) -> Option<[f64; 2]> {
    let v = floats(obj, tags::PIXEL_SPACING)?;
    (v.len() == 2).then(|| [v[0], v[1]])
}

fn rescale_of(obj: &InMemDicomObject) -> Option<(f64, f64)> {
    let slope = floats(obj, tags::RESCALE_SLOPE).and_then(|v| v.first().copied());
    let inter = floats(obj, tags::RESCALE_INTERCEPT).and_then(|v| v.first().copied());
    (slope.is_some() || inter.is_some()).then(|| (slope.unwrap_or(1.0), inter.unwrap_or(0.0)))
}

/// The size of `path`, refused beyond what a volume may take before anything is read.
fn file_len(path: &Path) -> Result<u64> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let limit = crate::memory::max_volume_bytes();
    if len > limit {
        return Err(bad(
            path,
            format!(
                "is {len} bytes, more than the {limit} bytes a volume may take here; raise \
                 --max-voxels if this is one volume"
            ),
        ));
    }
    Ok(len)
}

/// The bytes read first for a header ([`read_header_bytes`]): a CT or MR header is a few
/// kilobytes; a longer one (enhanced multi-frame) is read on in steps of four times as much.
const HEADER_PREFIX: u64 = 8 << 10;

/// Reads `path` whole and checks its element structure ([`dicom_check::check_structure`])
/// before dicom-rs parses it: a length past the end of the file is an error, not an
/// allocation.
fn read_checked(path: &Path, inflate_limit: u64) -> Result<Vec<u8>> {
    file_len(path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    dicom_check::check_structure(&bytes, inflate_limit.min(crate::memory::max_volume_bytes()))
        .map_err(|reason| bad(path, format!("a corrupt or truncated DICOM file: {reason}")))?;
    Ok(bytes)
}

/// The first bytes of `path`, up to and including the header of its Pixel Data element, with
/// that header's structure checked ([`dicom_check::check_header`]), and the transfer syntax:
/// the pixel data are neither read nor checked here ([`read_checked`] does both when the
/// voxels are read). Reads [`HEADER_PREFIX`] bytes first and four times more while the header
/// goes on beyond them, so each file of a series is read in full once, not twice (a deflated
/// file, whose header is inside one deflate stream, is read whole here).
fn read_header_bytes(path: &Path) -> Result<(Vec<u8>, String)> {
    use std::io::Read;
    let len = file_len(path)?;
    let limit = crate::memory::max_volume_bytes();
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    let mut want = HEADER_PREFIX.min(len);
    loop {
        let have = bytes.len() as u64;
        (&mut file)
            .take(want - have)
            .read_to_end(&mut bytes)
            .map_err(|e| Error::io(path, e))?;
        // A file that shrank since its length was read ends here.
        let whole = bytes.len() as u64 == have || bytes.len() as u64 >= len;
        // A deflated data set is one stream, which a prefix cuts: only the whole file can be
        // inflated and walked (such a file is read twice: here and for its voxels), and
        // inflating ever longer prefixes would only repeat the work.
        if !whole
            && dicom_check::meta_syntax(&bytes).as_deref() == Some(dicom_check::DEFLATED_SYNTAX)
        {
            want = len;
            continue;
        }
        match dicom_check::check_header(&bytes, limit) {
            Ok((syntax, true)) => return Ok((bytes, syntax)),
            Ok((syntax, false)) if whole => return Ok((bytes, syntax)),
            Err(reason) if whole => {
                return Err(bad(
                    path,
                    format!("a corrupt or truncated DICOM file: {reason}"),
                ))
            }
            // The header goes on past these bytes (or was cut inside an element).
            _ => want = want.saturating_mul(4).min(len),
        }
    }
}

/// The header of one file (its pixel data unread).
fn read_header(path: &Path) -> Result<Option<Header>> {
    let (bytes, syntax) = read_header_bytes(path)?;
    let file_len = file_len(path)?;
    // The preamble (128 bytes, checked to be followed by `DICM`) is not the reader's.
    let obj = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .from_reader(&bytes[128..])
        .map_err(|e| bad(path, format!("not a readable DICOM file ({e})")))?;
    // A DICOMDIR (the index of a CD) holds no image.
    if obj
        .meta()
        .media_storage_sop_class_uid()
        .trim_end_matches('\0')
        == "1.2.840.10008.1.3.10"
    {
        return Ok(None);
    }
    let Some(rows) = whole(&obj, tags::ROWS) else {
        return Ok(None); // no image (a structured report, a presentation state, ...)
    };
    let columns = whole(&obj, tags::COLUMNS).unwrap_or(0);
    if rows < 1 || columns < 1 || rows > u16::MAX as i64 || columns > u16::MAX as i64 {
        return Err(bad(
            path,
            format!("Rows {rows} and Columns {columns} must both be 1 to 65535"),
        ));
    }
    let frames = whole(&obj, tags::NUMBER_OF_FRAMES).unwrap_or(1).max(1) as u64;
    // Bounded before anything is allocated for the frames: the volume they make must fit.
    checked_sizes([columns as u64, rows as u64, frames], VoxelType::U8)?;
    let frames = frames as usize;
    // Multi-frame: the functional groups (enhanced objects), else the top level.
    let shared = item(&obj, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame = items(&obj, tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE);
    fn group<'o>(
        frame: Option<&'o InMemDicomObject>,
        shared: Option<&'o InMemDicomObject>,
        seq: Tag,
    ) -> Option<&'o InMemDicomObject> {
        frame
            .and_then(|f| item(f, seq))
            .or_else(|| shared.and_then(|s| item(s, seq)))
    }
    let frame0 = per_frame.first();
    let orientation = group(frame0, shared, tags::PLANE_ORIENTATION_SEQUENCE)
        .and_then(orientation_of)
        .or_else(|| orientation_of(&obj));
    let pixel_spacing = group(frame0, shared, tags::PIXEL_MEASURES_SEQUENCE)
        .and_then(spacing_of)
        .or_else(|| spacing_of(&obj));
    let top_rescale = rescale_of(&obj).unwrap_or((1.0, 0.0));
    let mut positions = Vec::with_capacity(frames);
    let mut rescale = Vec::with_capacity(frames);
    if !per_frame.is_empty() {
        if per_frame.len() != frames {
            return Err(bad(
                path,
                format!(
                    "NumberOfFrames is {frames} but the per-frame functional groups hold {}",
                    per_frame.len()
                ),
            ));
        }
        for f in per_frame {
            positions
                .push(group(Some(f), shared, tags::PLANE_POSITION_SEQUENCE).and_then(position_of));
            rescale.push(
                group(Some(f), shared, tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE)
                    .and_then(rescale_of)
                    .unwrap_or(top_rescale),
            );
        }
    } else if frames > 1 {
        // A legacy multi-frame (RT dose): offsets along the normal from the first position.
        let origin = position_of(&obj);
        let offsets = floats(&obj, tags::GRID_FRAME_OFFSET_VECTOR).unwrap_or_default();
        if offsets.len() != frames {
            return Err(bad(
                path,
                format!(
                    "a file of {frames} frames needs their positions: per-frame functional \
                     groups or a GridFrameOffsetVector of {frames} offsets (it has {})",
                    offsets.len()
                ),
            ));
        }
        let normal = orientation.map(|[r, c]| r.cross(c));
        // Offsets from the first frame when the first is 0; else positions along the normal
        // themselves (PS3.3 C.8.8.3.2).
        let relative = offsets[0] == 0.0;
        for o in offsets {
            positions.push(origin.zip(normal).map(|(p, n)| {
                if relative {
                    p + n * o
                } else {
                    p + n * (o - p.dot(n))
                }
            }));
            rescale.push(top_rescale);
        }
    } else {
        positions.push(position_of(&obj));
        rescale.push(top_rescale);
    }
    Ok(Some(Header {
        path: path.to_path_buf(),
        series: string(&obj, tags::SERIES_INSTANCE_UID).unwrap_or_default(),
        description: string(&obj, tags::SERIES_DESCRIPTION).unwrap_or_default(),
        rows: rows as usize,
        columns: columns as usize,
        orientation,
        pixel_spacing,
        positions,
        rescale,
        frames,
        bits: whole(&obj, tags::BITS_ALLOCATED).unwrap_or(16),
        bits_stored: whole(&obj, tags::BITS_STORED).unwrap_or(16),
        high_bit: whole(&obj, tags::HIGH_BIT).unwrap_or(-1),
        signed: whole(&obj, tags::PIXEL_REPRESENTATION) == Some(1),
        syntax,
        file_len,
    }))
}

/// A listing of the series found, one line each, for messages and `info`.
fn list_series(groups: &BTreeMap<String, Vec<Header>>) -> String {
    groups
        .iter()
        .map(|(uid, files)| {
            let h = &files[0];
            let slices: usize = files.iter().map(|f| f.frames).sum();
            format!(
                "\n  {uid}: \"{}\", {} x {} x {slices} ({} files)",
                h.description,
                h.columns,
                h.rows,
                files.len()
            )
        })
        .collect()
}

/// The series of `path` (a folder, or one of its files): its headers, in file-name order.
fn series_of(path: &Path, series: Option<&str>) -> Result<Vec<Header>> {
    let (dir, files) = candidates(path)?;
    let mut groups: BTreeMap<String, Vec<Header>> = BTreeMap::new();
    for f in &files {
        if let Some(h) = read_header(f)? {
            groups.entry(h.series.clone()).or_default().push(h);
        }
    }
    if groups.is_empty() {
        return Err(bad(
            &dir,
            "holds no DICOM image (no file with `DICM` at byte 128 and Rows/Columns): a folder \
             is read as a DICOM series; give the folder of a series, or a volume file (.raw, \
             .nrrd, .nhdr, .nii, .nii.gz)",
        ));
    }
    // A file named: its series. Else --series, else the only one.
    let wanted = match (series, path.is_file()) {
        (Some(uid), _) => uid.to_string(),
        (None, true) => {
            // Its header was read with the folder's, unless it was named another way.
            let read = groups.values().flatten().find(|h| h.path == path);
            match read {
                Some(h) => Some(h.series.clone()),
                None => read_header(path)?.map(|h| h.series),
            }
            .ok_or_else(|| bad(path, "is not a DICOM image; give a file of the series"))?
        }
        (None, false) if groups.len() == 1 => groups.keys().next().cloned().unwrap_or_default(),
        (None, false) => {
            return Err(bad(
                &dir,
                format!(
                    "holds {} series; pick one with --series UID:{}",
                    groups.len(),
                    list_series(&groups)
                ),
            ))
        }
    };
    let listing = list_series(&groups);
    groups.remove(&wanted).ok_or_else(|| {
        bad(
            &dir,
            format!("holds no series {wanted}; the series here:{listing}"),
        )
    })
}

/// Orders the slices of a series along its normal and checks their spacing; returns them with
/// the normal and the slice spacing.
fn order_slices(dir: &Path, headers: &[Header]) -> Result<(Vec<Slice>, [DVec3; 2], f64)> {
    let first = &headers[0];
    for h in headers {
        if (h.rows, h.columns) != (first.rows, first.columns) {
            return Err(bad(
                &h.path,
                format!(
                    "is {} x {} pixels, but {} is {} x {}: a series has one size; pick another \
                     series or remove the odd file",
                    h.columns,
                    h.rows,
                    first.path.display(),
                    first.columns,
                    first.rows
                ),
            ));
        }
    }
    let mut slices = Vec::new();
    for (file, h) in headers.iter().enumerate() {
        for frame in 0..h.frames {
            let position = h.positions[frame];
            slices.push((file, frame, position, h.rescale[frame]));
        }
    }
    // A single slice needs no position; several need positions and one orientation.
    let orientation = first.orientation.unwrap_or([DVec3::X, DVec3::Y]);
    if slices.len() > 1 {
        for h in headers {
            let Some(o) = h.orientation else {
                return Err(bad(
                    &h.path,
                    "has no ImageOrientationPatient: the slices of a series cannot be ordered \
                     without it",
                ));
            };
            if (o[0] - orientation[0]).abs().max_element() > ORIENTATION_TOLERANCE
                || (o[1] - orientation[1]).abs().max_element() > ORIENTATION_TOLERANCE
            {
                return Err(bad(
                    &h.path,
                    format!(
                        "is oriented {:?}, but {} is oriented {:?}: a volume has one orientation \
                         (is this a localizer? pick another series or remove it)",
                        [o[0].to_array(), o[1].to_array()],
                        first.path.display(),
                        [orientation[0].to_array(), orientation[1].to_array()]
                    ),
                ));
            }
        }
    }
    let normal = orientation[0].cross(orientation[1]);
    let mut placed = Vec::with_capacity(slices.len());
    for (file, frame, position, rescale) in slices {
        let position = match position {
            Some(p) => p,
            None if headers.len() == 1 && headers[0].frames == 1 => DVec3::ZERO,
            None => {
                return Err(bad(
                    &headers[file].path,
                    format!(
                        "frame {frame} has no ImagePositionPatient: the slices cannot be ordered"
                    ),
                ))
            }
        };
        placed.push(Slice {
            file,
            frame,
            position,
            rescale,
        });
    }
    let along = |s: &Slice| s.position.dot(normal);
    placed.sort_by(|a, b| along(a).total_cmp(&along(b)));
    if placed.len() < 2 {
        let thickness = 1.0;
        return Ok((placed, orientation, thickness));
    }
    // The steps along the normal: none zero, all within the tolerance of their median.
    let steps: Vec<f64> = placed
        .windows(2)
        .map(|w| along(&w[1]) - along(&w[0]))
        .collect();
    let mut sorted = steps.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let name = |s: &Slice| {
        let h = &headers[s.file];
        if h.frames > 1 {
            format!("{} frame {}", h.path.display(), s.frame)
        } else {
            h.path.display().to_string()
        }
    };
    for (n, &step) in steps.iter().enumerate() {
        let (a, b) = (&placed[n], &placed[n + 1]);
        if step <= median * SPACING_TOLERANCE || median <= 0.0 {
            return Err(bad(
                dir,
                format!(
                    "{} and {} lie at the same position along the slice normal ({:.4} mm): a \
                     duplicate slice, or two series in one; pick one with --series or remove \
                     the copy",
                    name(a),
                    name(b),
                    along(a)
                ),
            ));
        }
        if (step - median).abs() > SPACING_TOLERANCE * median {
            let missing = (step / median).round();
            let what = if missing >= 2.0 && (step - missing * median).abs() <= 0.1 * median {
                format!(
                    "about {} slice(s) are missing between them",
                    missing as i64 - 1
                )
            } else {
                "the spacing is not even".to_string()
            };
            return Err(bad(
                dir,
                format!(
                    "the slices at {:.4} mm ({}) and {:.4} mm ({}) along the normal are {step:.4} \
                     mm apart, the others {median:.4} mm: {what} (allowed: {}% of the spacing); \
                     sampar does not resample an uneven series",
                    along(a),
                    name(a),
                    along(b),
                    name(b),
                    SPACING_TOLERANCE * 100.0
                ),
            ));
        }
    }
    let spacing = (along(&placed[placed.len() - 1]) - along(&placed[0])) / steps.len() as f64;
    Ok((placed, orientation, spacing))
}

/// RLE lossless, decoded by sampar ([`dicom_check::decode_rle`]).
const RLE_LOSSLESS: &str = "1.2.840.10008.1.2.5";

/// The stored values of frame `frame` of the file of header `h`, as `f64`, sign-extended from
/// BitsStored.
fn frame_values(
    h: &Header,
    obj: &DefaultDicomObject,
    frame: usize,
    out: &mut Vec<f64>,
) -> Result<()> {
    let path = &h.path;
    let count = h.rows * h.columns;
    let bits = h.bits;
    if bits != 8 && bits != 16 {
        return Err(unsupported(
            path,
            format!("has {bits} bits allocated per pixel; sampar reads 8 and 16"),
        ));
    }
    let bytes = bits as usize / 8;
    let cannot = |e: String| {
        unsupported(
            path,
            format!(
                "cannot decode its pixel data (transfer syntax {}{}): {e}; sampar decodes \
                 uncompressed, deflate, RLE lossless and baseline JPEG (convert others, e.g. \
                 `gdcmconv --raw`)",
                h.syntax,
                transfer_syntax_name(&h.syntax)
                    .map(|n| format!(", {n}"))
                    .unwrap_or_default()
            ),
        )
    };
    let data: Vec<u8> = if h.syntax == RLE_LOSSLESS {
        let fragments = obj
            .element(tags::PIXEL_DATA)
            .ok()
            .and_then(|e| e.value().fragments())
            .ok_or_else(|| bad(path, "RLE lossless pixel data without fragments"))?;
        let fragment = fragments.get(frame).ok_or_else(|| {
            bad(
                path,
                format!(
                    "RLE pixel data of {} fragments has no frame {frame}",
                    fragments.len()
                ),
            )
        })?;
        dicom_check::decode_rle(fragment, count, bytes).map_err(|e| bad(path, e))?
    } else {
        // The decoders of dicom-pixeldata; a panic inside one (corrupt compressed data) is
        // an error here too.
        let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            obj.decode_pixel_data_frame(frame as u32)
                .map(|d| (d.samples_per_pixel(), d.data().to_vec()))
        }))
        .map_err(|_| cannot("the decoder failed on corrupt data".into()))?
        .map_err(|e| cannot(e.to_string()))?;
        if decoded.0 != 1 {
            return Err(unsupported(
                path,
                format!(
                    "has {} samples per pixel (colour); sampar reads grey-scale images",
                    decoded.0
                ),
            ));
        }
        decoded.1
    };
    if data.len() < count * bytes {
        return Err(bad(
            path,
            format!(
                "frame {frame} holds {} bytes; {count} pixels of {bits} bits need {}",
                data.len(),
                count * bytes
            ),
        ));
    }
    // The stored bits end at HighBit (BitsStored - 1 when it is missing or out of range).
    let stored = (h.bits_stored.clamp(1, bits)) as u32;
    let high = if (stored as i64 - 1..bits).contains(&h.high_bit) {
        h.high_bit as u32
    } else {
        stored - 1
    };
    let shift = high + 1 - stored;
    let signed = h.signed;
    let sign = |raw: u32| -> f64 {
        let raw = (raw >> shift) & ((1u64 << stored) - 1) as u32;
        if signed && (raw >> (stored - 1)) & 1 == 1 {
            raw as f64 - (1u64 << stored) as f64
        } else {
            raw as f64
        }
    };
    if bytes == 1 {
        out.extend(data[..count].iter().map(|&b| sign(b as u32)));
    } else {
        out.extend(
            data[..2 * count]
                .chunks_exact(2)
                .map(|b| sign(u16::from_le_bytes([b[0], b[1]]) as u32)),
        );
    }
    Ok(())
}

/// The names of the transfer syntaxes a user meets, for messages.
fn transfer_syntax_name(uid: &str) -> Option<&'static str> {
    Some(match uid {
        "1.2.840.10008.1.2" => "implicit VR little endian",
        "1.2.840.10008.1.2.1" => "explicit VR little endian",
        "1.2.840.10008.1.2.2" => "explicit VR big endian",
        dicom_check::DEFLATED_SYNTAX => "deflated explicit VR little endian",
        "1.2.840.10008.1.2.5" => "RLE lossless",
        "1.2.840.10008.1.2.4.50" => "JPEG baseline",
        "1.2.840.10008.1.2.4.57" | "1.2.840.10008.1.2.4.70" => "JPEG lossless",
        "1.2.840.10008.1.2.4.80" | "1.2.840.10008.1.2.4.81" => "JPEG-LS",
        "1.2.840.10008.1.2.4.90" | "1.2.840.10008.1.2.4.91" => "JPEG 2000",
        _ => return None,
    })
}

/// Reads the DICOM series of `path` (a folder, or any file of the series): `series` picks one
/// of several by its UID; with `orientation` false (`--orientation ignore`) the volume keeps
/// index x spacing in slice order. See the module docs.
pub fn read_dicom_with(
    path: &Path,
    non_finite: NonFinite,
    series: Option<&str>,
    orientation: bool,
) -> Result<Volume> {
    let _ = non_finite; // DICOM pixels are integers: nothing is non-finite.
    let plan = series_plan(path, series)?;
    let SeriesPlan {
        headers,
        slices,
        dims: [nx, ny, nz],
        ty,
        count,
        ..
    } = &plan;
    let (nx, ny, nz, ty, count) = (*nx, *ny, *nz, *ty, *count);
    // Beside the voxels: one file's bytes and its parsed object, and one frame's values.
    let largest_file = headers.iter().map(|h| h.file_len).max().unwrap_or(0);
    let frame = (nx * ny) as u64 * 8;
    crate::io::plan::check_plan([nx, ny, nz], ty, 2 * largest_file + frame)?;
    let mut data = match ty {
        VoxelType::U8 => VoxelData::U8(Vec::with_capacity(count)),
        VoxelType::U16 => VoxelData::U16(Vec::with_capacity(count)),
        VoxelType::I16 => VoxelData::I16(Vec::with_capacity(count)),
        VoxelType::F32 => VoxelData::F32(Vec::with_capacity(count)),
    };
    let mut values: Vec<f64> = Vec::new();
    let mut open: Option<(usize, DefaultDicomObject)> = None;
    for s in slices {
        if open.as_ref().is_none_or(|(f, _)| *f != s.file) {
            let p = &headers[s.file].path;
            let bytes = read_checked(p, headers[s.file].inflate_limit())?;
            let obj = OpenFileOptions::new()
                .from_reader(&bytes[128..])
                .map_err(|e| bad(p, format!("not a readable DICOM file ({e})")))?;
            open = Some((s.file, obj));
        }
        let (_, obj) = open.as_ref().expect("opened above");
        values.clear();
        frame_values(&headers[s.file], obj, s.frame, &mut values)?;
        if values.len() != nx * ny {
            return Err(bad(
                &headers[s.file].path,
                format!(
                    "frame {} holds {} pixels, not {nx} x {ny}",
                    s.frame,
                    values.len()
                ),
            ));
        }
        let (slope, inter) = s.rescale;
        // The stored values fit their type (8 bits unsigned, 16 bits either way).
        match &mut data {
            VoxelData::U8(v) => v.extend(values.iter().map(|&x| x as u8)),
            VoxelData::U16(v) => v.extend(values.iter().map(|&x| x as u16)),
            VoxelData::I16(v) => v.extend(values.iter().map(|&x| x as i16)),
            VoxelData::F32(v) => v.extend(values.iter().map(|&x| (x * slope + inter) as f32)),
        }
    }
    let volume = Volume::new([nx, ny, nz], plan.spacing, data)?;
    match plan.placement.filter(|_| orientation) {
        Some(p) => p.apply(volume),
        None => Ok(volume),
    }
}

/// A series as its headers describe it: the files, the slices in order, the volume's dims,
/// type, voxel count and spacing, and its placement (when the files have an orientation).
struct SeriesPlan {
    headers: Vec<Header>,
    slices: Vec<Slice>,
    dims: [usize; 3],
    ty: VoxelType,
    count: usize,
    spacing: [f64; 3],
    placement: Option<Placement>,
}

/// The series of `path` (`series` picks one of several), from its files' headers.
fn series_plan(path: &Path, series: Option<&str>) -> Result<SeriesPlan> {
    let headers = series_of(path, series)?;
    let dir = headers[0]
        .path
        .parent()
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let (slices, axes, slice_spacing) = order_slices(&dir, &headers)?;
    let first = &headers[0];
    let (nx, ny, nz) = (first.columns, first.rows, slices.len());
    let [row_spacing, column_spacing] = first.pixel_spacing.unwrap_or([1.0, 1.0]);
    let rescaled = slices.iter().any(|s| s.rescale != (1.0, 0.0));

    // The voxels: the type the pixels need (every file alike), checked against the volume
    // limit before anything is allocated.
    if let Some(h) = headers
        .iter()
        .find(|h| (h.bits, h.signed) != (first.bits, first.signed))
    {
        return Err(bad(
            &h.path,
            format!(
                "has {} bits allocated, {}, but {} has {}, {}: one series has one pixel type",
                h.bits,
                if h.signed { "signed" } else { "unsigned" },
                first.path.display(),
                first.bits,
                if first.signed { "signed" } else { "unsigned" }
            ),
        ));
    }
    let ty = match (rescaled, first.bits, first.signed) {
        (true, _, _) => VoxelType::F32,
        (false, 8, false) => VoxelType::U8,
        (false, _, false) => VoxelType::U16,
        (false, _, true) => VoxelType::I16,
    };
    let (count, _) = checked_sizes([nx as u64, ny as u64, nz as u64], ty)?;
    let spacing = [column_spacing, row_spacing, slice_spacing].map(|s| {
        if s.is_finite() && s > 0.0 {
            s
        } else {
            1.0
        }
    });
    let placement = first.orientation.map(|_| {
        // LPS to RAS+: x and y negated.
        let ras = |v: DVec3| DVec3::new(-v.x, -v.y, v.z);
        // The slice step from the positions themselves, not the normal: a tilted gantry's
        // slices drift sideways, which `orient` then refuses as a sheared grid.
        let normal = axes[0].cross(axes[1]);
        let step = match slices.len() {
            0 | 1 => normal * spacing[2],
            n => (slices[n - 1].position - slices[0].position) / (n - 1) as f64,
        };
        Placement {
            columns: [
                ras(axes[0] * spacing[0]),
                ras(axes[1] * spacing[1]),
                ras(step),
            ],
            origin: ras(slices[0].position),
            anatomical: true,
            source: "DICOM (LPS)".into(),
            path: dir.clone(),
            prefix: "DICOM orientation".into(),
        }
    });
    Ok(SeriesPlan {
        headers,
        slices,
        dims: [nx, ny, nz],
        ty,
        count,
        spacing,
        placement,
    })
}

/// What [`super::region`] reads of a DICOM series: the headers only; its voxels are read
/// whole.
pub(crate) fn source(path: &Path, series: Option<&str>, orientation: bool) -> Result<Source> {
    let plan = series_plan(path, series)?;
    Ok(Source {
        dims: plan.dims,
        ty: plan.ty,
        spacing: plan.spacing,
        placement: plan.placement.filter(|_| orientation),
        time_point: (0, 1),
        access: Access::Whole {
            bytes: plan.headers.iter().map(|h| h.file_len).sum(),
        },
    })
}

/// One line per series in the folder of `path`, for `info`.
pub fn describe_series(path: &Path) -> Result<String> {
    let (_, files) = candidates(path)?;
    let mut groups: BTreeMap<String, Vec<Header>> = BTreeMap::new();
    for f in &files {
        if let Some(h) = read_header(f)? {
            groups.entry(h.series.clone()).or_default().push(h);
        }
    }
    Ok(list_series(&groups))
}
