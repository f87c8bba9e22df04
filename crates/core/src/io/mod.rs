//! Volume readers and writers: raw, NRRD (attached or detached, raw or gzip) and NIfTI-1.
//!
//! Every reader checks the dimensions (with [`checked_voxel_count`]) and the amount of data
//! against the header *before* allocating the voxels, reads compressed data through a
//! `take(expected + 1)` so that a decompression bomb cannot allocate more than the header
//! announces, and never panics on file contents. What each reader accepts and refuses is
//! described in `docs/formats.md`.

pub mod dicom;
mod dicom_check;
pub mod nifti;
pub mod nrrd;
pub mod plan;
pub mod raw;
pub mod region;

use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

use crate::data::volume::{checked_voxel_count, NonFinite};
use crate::{Error, Result, Volume, VoxelData, VoxelType};

pub use self::nifti::{read_nifti, write_nifti};
pub use self::nrrd::{read_nrrd, write_nrrd};
pub use self::raw::{read_raw, write_raw};
pub use self::region::{load_box, load_box_counted, read_info, LoadedBox, VolumeInfo, VoxelBox};

/// Options for raw files (and overrides). All optional; dims/dtype can come from the file name.
///
/// `spacing`, when given, also overrides the spacing read from a NRRD or NIfTI header in
/// [`load`]; `dims`, `dtype` and `big_endian` only concern raw files.
#[derive(Clone, Debug, Default)]
pub struct RawOptions {
    /// A raw file's voxels along x, y, z (`--dims`).
    pub dims: Option<[usize; 3]>,
    /// A raw file's voxel type (`--dtype`).
    pub dtype: Option<VoxelType>,
    /// The spacing, overriding a header's (`--spacing`).
    pub spacing: Option<[f64; 3]>,
    /// A raw file is big-endian (`--big-endian`).
    pub big_endian: bool,
    /// NaN and infinities in float data: refused (the default) or mapped (`--nan`), for every
    /// format.
    pub non_finite: NonFinite,
    /// Which 3D volume of a 4D NIfTI or NRRD file to read (`--timepoint`, 0-based along the
    /// fourth, non-spatial axis). `None` reads a 3D file, or a 4D one holding a single volume,
    /// and refuses one holding more, naming `--timepoint` and how many it holds.
    pub timepoint: Option<usize>,
    /// `--orientation ignore`: index × spacing as the world for every file, the file's
    /// orientation (NIfTI sform/qform, NRRD `space`) unread.
    pub ignore_orientation: bool,
    /// Of a DICOM folder holding several series, the SeriesInstanceUID to read (`--series`).
    pub series: Option<String>,
}

/// The way out named by an error about a file's orientation.
pub(crate) const IGNORE: &str =
    "give --orientation ignore to render it in index x spacing (storage order) instead";

/// The file extensions [`load`] understands, for messages.
const SUPPORTED: &str =
    ".raw, .bin, .dat, .vol (raw), .nrrd, .nhdr (NRRD), .nii, .nii.gz (NIfTI-1 and \
     NIfTI-2), a DICOM folder or one of its files (.dcm, or any name starting with the DICOM \
     preamble)";

/// The kind of file a name denotes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Raw,
    Nrrd,
    Nifti,
    Dicom,
}

fn kind_of(path: &Path) -> Option<Kind> {
    let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
    let volume_file = [
        ".nii", ".nii.gz", ".nrrd", ".nhdr", ".raw", ".bin", ".dat", ".vol",
    ]
    .iter()
    .any(|e| name.ends_with(e));
    // A folder is a DICOM series, unless it is named like a volume file (then it is refused
    // as not a regular file).
    if path.is_dir() && !volume_file {
        return Some(Kind::Dicom);
    }
    if [".dcm", ".dicom", ".ima"].iter().any(|e| name.ends_with(e)) {
        return Some(Kind::Dicom);
    }
    if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        Some(Kind::Nifti)
    } else if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        Some(Kind::Nrrd)
    } else if [".raw", ".bin", ".dat", ".vol"]
        .iter()
        .any(|e| name.ends_with(e))
    {
        Some(Kind::Raw)
    } else if dicom::is_dicom_file(path) {
        // Scanners name their files IM0001, 1.2.840..., without an extension.
        Some(Kind::Dicom)
    } else {
        None
    }
}

/// Loads any supported file, dispatching on the extension: .raw/.bin/.dat/.vol (raw),
/// .nrrd/.nhdr, .nii/.nii.gz, .dcm or a folder (DICOM; files without an extension are sniffed
/// for the DICOM preamble). Unknown extension: an error naming the supported ones. `raw` holds
/// the options a file cannot say (`--dims`, `--dtype`, ...), and those that override it.
///
/// ```
/// use sampar_core::io::{load, write_nrrd, RawOptions};
/// use sampar_core::data::procedural::Scene;
///
/// let dir = std::env::temp_dir().join(format!("sampar-load-{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let path = dir.join("ramp.nrrd");
/// write_nrrd(&path, &Scene::Ramp.generate([4, 3, 2])?, false, false)?;
/// let volume = load(&path, &RawOptions::default())?;
/// assert_eq!(volume.dims(), [4, 3, 2]);
/// # std::fs::remove_dir_all(&dir).unwrap();
/// # Ok::<(), sampar_core::Error>(())
/// ```
pub fn load(path: &Path, raw: &RawOptions) -> Result<Volume> {
    let named = named(path);
    let vol = match checked_kind(path)? {
        Kind::Raw => {
            // A raw file is one 3D volume: --timepoint may only name it.
            time_point(path, raw.timepoint, 1, "")?;
            return read_raw(path, raw).map_err(named);
        }
        Kind::Nrrd => {
            let use_orientation = !raw.ignore_orientation;
            nrrd::read_nrrd_with(path, raw.non_finite, raw.timepoint, use_orientation)
                .map_err(named)?
        }
        Kind::Dicom => {
            time_point(path, raw.timepoint, 1, "")?;
            dicom::read_dicom_with(
                path,
                raw.non_finite,
                raw.series.as_deref(),
                !raw.ignore_orientation,
            )
            .map_err(named)?
        }
        Kind::Nifti => {
            let use_orientation = !raw.ignore_orientation;
            nifti::read_nifti_with(path, raw.non_finite, raw.timepoint, use_orientation)
                .map_err(named)?
        }
    };
    match raw.spacing {
        Some(spacing) => vol.respaced(spacing),
        None => Ok(vol),
    }
}

/// The kind of `path` for [`load`]: the file itself checked first (a missing file is "no such
/// file", not an unknown shape), an unknown extension refused naming the supported ones.
fn checked_kind(path: &Path) -> Result<Kind> {
    if kind_of(path).is_some_and(|k| k != Kind::Dicom || !path.is_dir()) {
        open_regular(path)?;
    }
    kind_of(path).ok_or_else(|| Error::Unsupported {
        path: path.to_path_buf(),
        reason: format!(
            "unknown volume file extension; supported are {SUPPORTED} \
             (rename the file or convert it to one of these)"
        ),
    })
}

/// A reader's error as [`load`] gives it: a non-finite voxel names the file.
fn named(path: &Path) -> impl Fn(Error) -> Error + '_ {
    move |e: Error| match e {
        Error::NonFinite { .. } => Error::BadHeader {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
        other => other,
    }
}

/// Parses names of the common form `name_256x256x128_uint8.raw` (also `_u8`, `uint16`, `int16`, `float32`, `float`, case-insensitive; dims and type in either order) into (dims, dtype).
///
/// The name is split at `_`, `-`, `.` and spaces; the last token of the form `NxNxN` gives the
/// dims and the last token naming a voxel type (see [`VoxelType`]'s `FromStr`) gives the type.
pub fn parse_raw_file_name(name: &str) -> (Option<[usize; 3]>, Option<VoxelType>) {
    // Only the file name counts, not the directories above it.
    let name = name.rsplit(['/', '\\']).next().unwrap_or(name);
    let mut dims = None;
    let mut dtype = None;
    for token in name.split(['_', '-', '.', ' ']) {
        if token.is_empty() {
            continue;
        }
        if let Some(d) = parse_dims_token(token) {
            dims = Some(d);
        } else if let Ok(t) = token.parse::<VoxelType>() {
            dtype = Some(t);
        }
    }
    (dims, dtype)
}

/// `256x256x128` (any case of `x`) -> `[256, 256, 128]`.
fn parse_dims_token(token: &str) -> Option<[usize; 3]> {
    let lower = token.to_ascii_lowercase();
    let parts: Vec<&str> = lower.split('x').collect();
    if parts.len() != 3 {
        return None;
    }
    let mut dims = [0usize; 3];
    for (d, p) in dims.iter_mut().zip(&parts) {
        if p.is_empty() || !p.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        *d = p.parse().ok()?;
    }
    Some(dims)
}

/// Opens `path` for reading, refusing anything but a regular file with a message that says
/// what it is ("no such file", "a directory", "a character device", ...), and returns the
/// file and its length.
pub(crate) fn open_regular(path: &Path) -> Result<(File, u64)> {
    let not_a_file = |what: &str| Error::BadHeader {
        path: path.to_path_buf(),
        reason: format!("{what}, not a regular file; give a volume file"),
    };
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(not_a_file("it is a directory"));
    }
    if !meta.is_file() {
        return Err(not_a_file(&special_name(&meta)));
    }
    // Opened without waiting (a FIFO put in its place since the look would otherwise wait for
    // a writer for ever), and looked at again through the open file.
    let file = open_nonblocking(path).map_err(|e| Error::io(path, e))?;
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(not_a_file(&special_name(&meta)));
    }
    Ok((file, meta.len()))
}

/// Opens `path` for reading without blocking on a FIFO or a device (reads of a regular file
/// are the same either way).
pub(crate) fn open_nonblocking(path: &Path) -> std::io::Result<File> {
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    options.open(path)
}

/// "it is a character device" and the like, for a file that is neither regular nor a directory.
pub(crate) fn special_name(meta: &std::fs::Metadata) -> String {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        let kind = if t.is_char_device() {
            "a character device"
        } else if t.is_block_device() {
            "a block device"
        } else if t.is_fifo() {
            "a FIFO (named pipe)"
        } else if t.is_socket() {
            "a socket"
        } else {
            "a special file"
        };
        format!("it is {kind}")
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        "it is a special file".into()
    }
}

/// Checks `dims` for type `ty` and returns `(voxel count, bytes of voxel data)`.
pub(crate) fn checked_sizes(dims: [u64; 3], ty: VoxelType) -> Result<(usize, u64)> {
    let count = checked_voxel_count(dims, ty)?;
    // checked_voxel_count bounds the byte size by the memory limit, so this cannot overflow.
    Ok((count, count as u64 * ty.size() as u64))
}

/// A description of the expected data for [`Error::SizeMismatch`].
pub(crate) fn describe(dims: [usize; 3], ty: VoxelType) -> String {
    format!(
        "{}x{}x{} {} voxels of {} byte(s)",
        dims[0],
        dims[1],
        dims[2],
        ty,
        ty.size()
    )
}

/// Reads exactly `expected` bytes from `r`, reading at most `expected + 1` so that a stream that
/// is too long (a decompression bomb, say) costs no more memory than the data announced, and
/// reserving memory as the bytes arrive, so that one too short costs no more than it holds.
pub(crate) fn read_exactly(
    r: impl Read,
    expected: u64,
    path: &Path,
    what: &str,
) -> Result<Vec<u8>> {
    // Grow as the data arrive: a header may announce more than the stream holds (a short
    // gzip stream), and nothing is reserved beyond what was read plus one chunk.
    const CHUNK: u64 = 64 << 20;
    let mut buf = Vec::with_capacity(expected.min(CHUNK) as usize);
    r.take(expected.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| Error::io(path, e))?;
    let actual = buf.len() as u64;
    if actual != expected {
        let what = if actual > expected {
            format!("{what}; the data goes on past the expected end")
        } else {
            what.to_string()
        };
        return Err(Error::SizeMismatch {
            path: path.to_path_buf(),
            expected,
            actual,
            what,
        });
    }
    Ok(buf)
}

/// The volume to read of a file that holds `count` along its fourth axis (`axis`, a
/// description for messages), as `--timepoint` (`timepoint`) asks: refused, naming the flag and
/// the count, when the file holds several and none was asked for, or when the one asked for is
/// not there.
pub(crate) fn time_point(
    path: &Path,
    timepoint: Option<usize>,
    count: u64,
    axis: &str,
) -> Result<usize> {
    let unsupported = |reason: String| Error::Unsupported {
        path: path.to_path_buf(),
        reason,
    };
    match timepoint {
        None if count <= 1 => Ok(0),
        None => Err(unsupported(format!(
            "the file holds {count} 3D volumes along its {axis}; choose one with \
             --timepoint N (0 to {})",
            count - 1
        ))),
        Some(t) if (t as u64) < count.max(1) => Ok(t),
        Some(t) if count <= 1 => Err(unsupported(format!(
            "--timepoint {t}: the file holds a single 3D volume; drop --timepoint (or give 0)"
        ))),
        Some(t) => Err(unsupported(format!(
            "--timepoint {t}: the file holds {count} volumes along its {axis}, numbered 0 to {}",
            count - 1
        ))),
    }
}

/// Makes a volume from decoded bytes (`dims` already checked against `bytes.len()`).
pub(crate) fn volume_from_bytes(
    dims: [usize; 3],
    spacing: [f64; 3],
    ty: VoxelType,
    bytes: Vec<u8>,
    big_endian: bool,
    non_finite: NonFinite,
) -> Result<Volume> {
    let data = match ty {
        VoxelType::U8 => VoxelData::U8(bytes),
        _ => VoxelData::from_bytes(ty, &bytes, big_endian),
    };
    volume_mapping(dims, spacing, data, non_finite)
}

/// [`Volume::new`] after mapping non-finite voxels by `non_finite`.
pub(crate) fn volume_mapping(
    dims: [usize; 3],
    spacing: [f64; 3],
    mut data: VoxelData,
    non_finite: NonFinite,
) -> Result<Volume> {
    let mapped = non_finite.apply(&mut data)?;
    Ok(Volume::new(dims, spacing, data)?.with_non_finite_mapped(mapped))
}

/// Writes `bytes` gzip-compressed to `w`.
pub(crate) fn write_gzip(w: &mut impl Write, bytes: &[u8]) -> std::io::Result<()> {
    let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::default());
    enc.write_all(bytes)?;
    enc.finish()?;
    Ok(())
}
