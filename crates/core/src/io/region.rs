//! Part of a volume file: what its header says ([`read_info`]) and the voxels of a box of it
//! ([`load_box`]), for a process that holds one brick of a volume split between several.
//!
//! Both share the readers' header code with [`super::load`] (the same checks, the same errors
//! for a bad header): each reader says what the file holds and where its voxels lie (a
//! `Source`), and this module reads the box from there.
//!
//! - **Uncompressed data** (raw files, NRRD `encoding: raw`, `.nii`): each row of the box
//!   (`hi[0] - lo[0]` voxels) is sought and read alone; a box spanning whole rows (or whole
//!   slices) reads runs of them at once. Only the box's bytes are read.
//! - **gzip** (NRRD `encoding: gzip`, `.nii.gz`): the stream is inflated from its start, what
//!   lies outside the box is discarded through a small buffer, and reading stops after the
//!   box's last byte. Memory: that buffer and the box.
//! - **Anything else** (DICOM, NRRD `encoding: ascii`): read whole by [`super::load`] and
//!   cropped.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use glam::DVec3;

use super::{RawOptions, IGNORE};
use crate::data::orientation::{self, Orientation};
use crate::data::volume::NonFinite;
use crate::{Error, Result, Volume, VoxelData, VoxelType};

/// A box of voxel indices of a volume, half-open, in the axes [`super::load`] gives it (the
/// bricks' type).
pub use crate::data::brick::VoxelBox;

/// What a file's header says of the volume [`super::load`] would read from it, the voxels
/// unread ([`read_info`]).
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeInfo {
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// The voxel type of the volume (`f32` for a file whose values are rescaled: NIfTI
    /// `scl_slope`, DICOM RescaleSlope).
    pub voxel_type: VoxelType,
    /// The spacing, after [`RawOptions::spacing`] overrides it.
    pub spacing: [f64; 3],
    /// Where the file places the volume in the world (`None`: index × spacing).
    pub orientation: Option<Orientation>,
    /// The volume's index along a 4D file's fourth axis and how many the file holds
    /// (`(0, 1)` for a 3D file), as [`Volume::time_point`] says.
    pub time_point: (usize, usize),
}

/// The voxels of a box and the bytes read from the file(s) to get them ([`load_box_counted`]).
#[derive(Clone, Debug)]
pub struct LoadedBox {
    /// The box's voxels (see [`load_box`]).
    pub volume: Volume,
    /// The bytes read from the file(s) for the voxels, headers not counted: the box's bytes
    /// for uncompressed data; for gzip the compressed bytes inflated, up to the box's end; for
    /// a file read whole, its length. A `--nan min` or `max` mapping of a box holding NaN reads
    /// the whole volume once more, to take the least or greatest finite voxel of the volume.
    pub bytes_read: u64,
}

/// What the header of `path` says of the volume [`super::load`] would read with `raw`: dims,
/// voxel type, spacing (after `raw.spacing`), orientation and time point, the voxels unread.
/// The header is checked as `load` checks it, with the same errors; so are the data's length
/// where it is known without reading them (a raw file, NRRD raw encoding, `.nii`) and a
/// detached NRRD's data file. A DICOM series reads the headers of its files.
///
/// ```
/// use sampar_core::io::{read_info, write_nrrd, RawOptions};
/// use sampar_core::data::procedural::Scene;
///
/// let dir = std::env::temp_dir().join(format!("sampar-info-{}", std::process::id()));
/// std::fs::create_dir_all(&dir).unwrap();
/// let path = dir.join("ramp.nrrd");
/// write_nrrd(&path, &Scene::Ramp.generate([4, 3, 2])?, false, true)?;
/// let info = read_info(&path, &RawOptions::default())?;
/// assert_eq!(info.dims, [4, 3, 2]);
/// # std::fs::remove_dir_all(&dir).unwrap();
/// # Ok::<(), sampar_core::Error>(())
/// ```
pub fn read_info(path: &Path, raw: &RawOptions) -> Result<VolumeInfo> {
    let source = source(path, raw)?;
    Ok(info_of(&source, raw)?.0)
}

/// The voxels of the box `b` of the volume [`super::load`] reads from `path` with `raw`: a
/// volume of dims `b.hi - b.lo`, of `load`'s voxel type and spacing, holding what `load`
/// holds at voxels `b.lo + (i, j, k)`, with the same `--nan` mapping (`min` and `max` take the
/// whole volume's least or greatest finite voxel, as `load` does).
///
/// The box's volume carries the whole volume's orientation ([`Volume::orientation`]: the
/// world placement of the whole volume's voxel `(0, 0, 0)`) and its time point; its own voxel
/// `(0, 0, 0)` is the whole volume's `b.lo`, which the caller places (at native `b.lo ×
/// spacing`). Uncompressed data are read row by row, gzip data inflated up to the box's end,
/// DICOM series and NRRD ascii data read whole and cropped (module docs).
///
/// An empty box, or one reaching beyond the volume, is an [`Error::InvalidSetting`] naming
/// the box and the dims. The memory the box needs is checked ([`super::plan::check_plan`])
/// before it is allocated. Checks on the voxels' values see only the box's: a NaN under the
/// default `--nan` refusal, or a NIfTI rescale beyond `f32`, outside the box is not refused
/// (`load` refuses the file); a compressed stream's length is not checked past the box.
pub fn load_box(path: &Path, raw: &RawOptions, b: VoxelBox) -> Result<Volume> {
    Ok(load_box_counted(path, raw, b)?.volume)
}

/// [`load_box`], and the bytes it read from the file(s) ([`LoadedBox::bytes_read`]).
pub fn load_box_counted(path: &Path, raw: &RawOptions, b: VoxelBox) -> Result<LoadedBox> {
    let source = source(path, raw)?;
    let (info, reflected) = info_of(&source, raw)?;
    check_box(b, info.dims)?;
    match &source.access {
        Access::Whole { bytes } => {
            let whole = super::load(path, raw)?;
            check_box(b, whole.dims())?;
            Ok(LoadedBox {
                volume: crop(&whole, b)?,
                bytes_read: *bytes,
            })
        }
        Access::Stored(stored) => read_box(path, raw, &info, reflected, stored, b),
    }
}

/// What a reader says of a file for [`read_info`] and [`load_box`]: the volume `load` would
/// read, its header's placement, and where the voxels lie.
pub(crate) struct Source {
    /// Voxels along x, y, z.
    pub(crate) dims: [usize; 3],
    /// The volume's voxel type (after a rescale).
    pub(crate) ty: VoxelType,
    /// The spacing the reader gives the volume before placing it.
    pub(crate) spacing: [f64; 3],
    /// The placement `load` gives it (`None` without one, or with `--orientation ignore`).
    pub(crate) placement: Option<Placement>,
    /// The volume's index along a 4D file's fourth axis, and their count.
    pub(crate) time_point: (usize, usize),
    pub(crate) access: Access,
}

/// How the voxels of a file can be read.
pub(crate) enum Access {
    /// An array of fixed-size elements, plain or gzip-compressed.
    Stored(Stored),
    /// Only whole (DICOM, NRRD ascii): `load` it and crop; `bytes` is the files' length.
    Whole { bytes: u64 },
}

/// Where a file's voxels lie: an array of `sizes` (axis 0 fastest, four axes; a 3D file's
/// fourth is of size 1), one of whose axes (`fourth`) is not spatial and is read at `t`.
pub(crate) struct Stored {
    /// The file holding the data.
    pub(crate) path: PathBuf,
    /// Where the data start in the file (plain), or where the gzip stream starts (gzip).
    pub(crate) start: u64,
    /// `Some(skip)` for gzip: the data start `skip` bytes into the inflated stream.
    pub(crate) gzip: Option<u64>,
    pub(crate) sizes: [u64; 4],
    pub(crate) fourth: usize,
    pub(crate) t: u64,
    /// The stored type and byte order.
    pub(crate) ty: VoxelType,
    pub(crate) big_endian: bool,
    /// A rescale `v slope + inter` to `f32` (NIfTI).
    pub(crate) rescale: Option<(f64, f64)>,
    /// The data, for messages, and their length in bytes.
    pub(crate) what: String,
    pub(crate) expected: u64,
}

/// A file's voxel-to-world affine, as a reader places the volume with it, and the file and the
/// words that open an error about it.
#[derive(Clone, Debug)]
pub(crate) struct Placement {
    pub(crate) columns: [DVec3; 3],
    pub(crate) origin: DVec3,
    pub(crate) anatomical: bool,
    pub(crate) source: String,
    pub(crate) path: PathBuf,
    pub(crate) prefix: String,
}

impl Placement {
    /// `volume` placed by this affine ([`Volume::oriented`]), an error naming the file.
    pub(crate) fn apply(&self, volume: Volume) -> Result<Volume> {
        volume
            .oriented(self.columns, self.origin, self.anatomical, &self.source)
            .map_err(|reason| Error::BadHeader {
                path: self.path.clone(),
                reason: format!("{}: {reason}; {IGNORE}", self.prefix),
            })
    }
}

/// The [`Source`] of `path`, dispatched as [`super::load`] dispatches.
fn source(path: &Path, raw: &RawOptions) -> Result<Source> {
    use super::Kind;
    let kind = super::checked_kind(path)?;
    let orientation = !raw.ignore_orientation;
    match kind {
        Kind::Raw => {
            super::time_point(path, raw.timepoint, 1, "")?;
            super::raw::source(path, raw)
        }
        Kind::Nrrd => super::nrrd::source(path, raw.timepoint, orientation),
        Kind::Dicom => {
            super::time_point(path, raw.timepoint, 1, "")?;
            super::dicom::source(path, raw.series.as_deref(), orientation)
        }
        Kind::Nifti => super::nifti::source(path, raw.timepoint, orientation),
    }
    .map_err(super::named(path))
}

/// The info of `source` as `load` makes the volume (its spacing and placement checked on a
/// one-voxel stand-in, so with the same errors), and whether `load` reverses x (to remove a
/// reflection).
fn info_of(source: &Source, raw: &RawOptions) -> Result<(VolumeInfo, bool)> {
    let stand_in = |spacing| Volume::new([1, 1, 1], spacing, VoxelData::U8(vec![0]));
    let mut spacing = stand_in(source.spacing)?.spacing();
    let mut orientation = None;
    let mut reflected = false;
    if let Some(p) = &source.placement {
        spacing = p.apply(stand_in(spacing)?)?.spacing();
        let (o, r) = orientation::from_affine(
            p.columns,
            spacing,
            p.origin,
            source.dims[0],
            p.anatomical,
            &p.source,
        )
        .map_err(|reason| Error::BadHeader {
            path: p.path.clone(),
            reason: format!("{}: {reason}; {IGNORE}", p.prefix),
        })?;
        orientation = Some(o);
        reflected = r;
    }
    if let Some(s) = raw.spacing {
        spacing = stand_in(s)?.spacing();
    }
    let info = VolumeInfo {
        dims: source.dims,
        voxel_type: source.ty,
        spacing,
        orientation,
        time_point: source.time_point,
    };
    Ok((info, reflected))
}

/// The dims of a box.
fn box_dims(b: VoxelBox) -> [usize; 3] {
    [0, 1, 2].map(|a| b.hi[a].saturating_sub(b.lo[a]))
}

/// Refuses a box that is empty or reaches beyond `dims`.
fn check_box(b: VoxelBox, dims: [usize; 3]) -> Result<()> {
    let shown = format!(
        "the box {:?} to {:?} (x, y, z voxel indices, the upper one excluded)",
        b.lo, b.hi
    );
    let volume = format!("the volume is {}x{}x{} voxels", dims[0], dims[1], dims[2]);
    for (a, axis) in ["x", "y", "z"].iter().enumerate() {
        if b.lo[a] >= b.hi[a] {
            return Err(Error::InvalidSetting(format!(
                "{shown} is empty along {axis} ({} to {}); give lo < hi on every axis \
                 ({volume})",
                b.lo[a], b.hi[a]
            )));
        }
    }
    for (a, axis) in ["x", "y", "z"].iter().enumerate() {
        if b.hi[a] > dims[a] {
            return Err(Error::InvalidSetting(format!(
                "{shown} reaches beyond the volume along {axis} ({} > {}); {volume}",
                b.hi[a], dims[a]
            )));
        }
    }
    Ok(())
}

/// The box `b` of `whole` (checked to lie inside it), with its orientation and time point.
fn crop(whole: &Volume, b: VoxelBox) -> Result<Volume> {
    fn rows<T: Copy>(v: &[T], dims: [usize; 3], b: VoxelBox) -> Vec<T> {
        let mut out = Vec::with_capacity(box_dims(b).iter().product());
        for k in b.lo[2]..b.hi[2] {
            for j in b.lo[1]..b.hi[1] {
                let row = (k * dims[1] + j) * dims[0];
                out.extend_from_slice(&v[row + b.lo[0]..row + b.hi[0]]);
            }
        }
        out
    }
    let dims = whole.dims();
    let data = match whole.data() {
        VoxelData::U8(v) => VoxelData::U8(rows(v, dims, b)),
        VoxelData::U16(v) => VoxelData::U16(rows(v, dims, b)),
        VoxelData::I16(v) => VoxelData::I16(rows(v, dims, b)),
        VoxelData::F32(v) => VoxelData::F32(rows(v, dims, b)),
    };
    let (t, count) = whole.time_point();
    Ok(Volume::new(box_dims(b), whole.spacing(), data)?
        .with_non_finite_mapped(whole.non_finite_mapped())
        .with_time_point(t, count)
        .with_orientation(whole.orientation().cloned()))
}

/// The bytes read and discarded at once when skipping through a stream, and the most read
/// into one piece.
const PIECE: usize = 1 << 16;

/// A reader counting the bytes it returns.
struct Counting<R> {
    inner: R,
    count: u64,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count += n as u64;
        Ok(n)
    }
}

impl<R: Seek> Seek for Counting<R> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// The stored data as read: sought (plain) or inflated (gzip), standing at `pos` (a file
/// offset, or an offset into the inflated stream).
enum Reader {
    Plain(Counting<File>),
    Gzip(Box<MultiGzDecoder<BufReader<Counting<File>>>>),
}

struct Runs<'a> {
    stored: &'a Stored,
    reader: Reader,
    pos: u64,
    buf: Vec<u8>,
}

impl Runs<'_> {
    fn open(stored: &Stored) -> Result<Runs<'_>> {
        let path = &stored.path;
        let mut file = super::open_nonblocking(path).map_err(|e| Error::io(path, e))?;
        let (reader, pos) = match stored.gzip {
            None => (
                Reader::Plain(Counting {
                    inner: file,
                    count: 0,
                }),
                0,
            ),
            Some(_) => {
                file.seek(SeekFrom::Start(stored.start))
                    .map_err(|e| Error::io(path, e))?;
                let counting = Counting {
                    inner: file,
                    count: 0,
                };
                let dec = MultiGzDecoder::new(BufReader::new(counting));
                (Reader::Gzip(Box::new(dec)), 0)
            }
        };
        Ok(Runs {
            stored,
            reader,
            pos,
            buf: Vec::new(),
        })
    }

    /// The bytes read from the file so far.
    fn bytes_read(&self) -> u64 {
        match &self.reader {
            Reader::Plain(c) => c.count,
            Reader::Gzip(d) => d.get_ref().get_ref().count,
        }
    }

    /// A stream that ends before `at` (an offset into the data): a size mismatch.
    fn ended(&self, at: u64) -> Error {
        let ends = match self.stored.gzip {
            Some(_) => "the decompressed data end there",
            None => "the file ends there",
        };
        Error::SizeMismatch {
            path: self.stored.path.clone(),
            expected: self.stored.expected,
            actual: at,
            what: format!("{}; {ends}", self.stored.what),
        }
    }

    /// Reads `len` bytes from `at` (an offset into the data), handing them to `sink` in pieces
    /// of whole elements.
    fn run(&mut self, at: u64, len: u64, sink: &mut dyn FnMut(&[u8]) -> Result<()>) -> Result<()> {
        let path = self.stored.path.clone();
        let io = |e: std::io::Error| Error::io(&path, e);
        let eof = |e: &std::io::Error| e.kind() == std::io::ErrorKind::UnexpectedEof;
        self.buf.resize(PIECE, 0);
        match &mut self.reader {
            Reader::Plain(file) => {
                let target = self.stored.start.saturating_add(at);
                if self.pos != target {
                    file.seek(SeekFrom::Start(target)).map_err(io)?;
                    self.pos = target;
                }
            }
            Reader::Gzip(dec) => {
                let target = self.stored.gzip.unwrap_or(0).saturating_add(at);
                while self.pos < target {
                    let n = (target - self.pos).min(PIECE as u64) as usize;
                    match dec.read_exact(&mut self.buf[..n]) {
                        Ok(()) => self.pos += n as u64,
                        Err(e) if eof(&e) => return Err(self.ended(at)),
                        Err(e) => return Err(io(e)),
                    }
                }
            }
        }
        let mut done = 0u64;
        while done < len {
            let n = (len - done).min(PIECE as u64) as usize;
            let got = match &mut self.reader {
                Reader::Plain(file) => file.read_exact(&mut self.buf[..n]),
                Reader::Gzip(dec) => dec.read_exact(&mut self.buf[..n]),
            };
            match got {
                Ok(()) => {}
                Err(e) if eof(&e) => return Err(self.ended(at + done)),
                Err(e) => return Err(io(e)),
            }
            self.pos += n as u64;
            done += n as u64;
            sink(&self.buf[..n])?;
        }
        Ok(())
    }
}

/// Hands the stored elements of the spatial box `lo`..`hi` (of the file's axes, at the
/// stored volume `t`) to `sink` in file order, and returns the bytes read from the file.
fn read_elements(
    stored: &Stored,
    lo: [u64; 3],
    hi: [u64; 3],
    sink: &mut dyn FnMut(&[u8]) -> Result<()>,
) -> Result<u64> {
    let sizes = stored.sizes;
    let e = stored.ty.size() as u64;
    // The box along the four stored axes. The elements of volume t along axis 0 are
    // interleaved with the others': there the box spans the whole axis, and the sink keeps
    // the elements at t.
    let widened = stored.fourth == 0 && sizes[0] > 1;
    let mut lo4 = [0u64; 4];
    let mut hi4 = [0u64; 4];
    let mut spatial = 0;
    for a in 0..4 {
        if a == stored.fourth {
            (lo4[a], hi4[a]) = if widened {
                (0, sizes[0])
            } else {
                (stored.t, stored.t + 1)
            };
        } else {
            (lo4[a], hi4[a]) = (lo[spatial], hi[spatial]);
            spatial += 1;
        }
    }
    let stride = [
        1,
        sizes[0],
        sizes[0] * sizes[1],
        sizes[0] * sizes[1] * sizes[2],
    ];
    // A run: the box's elements along axis 0, and along the next axes while the box spans
    // every axis before them whole.
    let mut last = 0;
    let mut run = hi4[0] - lo4[0];
    while last < 3 && lo4[last] == 0 && hi4[last] == sizes[last] {
        last += 1;
        run *= hi4[last] - lo4[last];
    }
    let mut kept = 0u64;
    let mut keep = |piece: &[u8]| -> Result<()> {
        if !widened {
            return sink(piece);
        }
        // Element n of the box is at t when n % sizes[0] == t (runs start at index 0).
        let mut out = Vec::with_capacity(piece.len() / sizes[0] as usize + e as usize);
        for element in piece.chunks_exact(e as usize) {
            if kept % sizes[0] == stored.t {
                out.extend_from_slice(element);
            }
            kept += 1;
        }
        sink(&out)
    };
    let mut runs = Runs::open(stored)?;
    let mut index = lo4;
    loop {
        let first: u64 = (0..4).map(|a| index[a] * stride[a]).sum();
        runs.run(first * e, run * e, &mut keep)?;
        // The next run: the odometer over the axes after `last`.
        let mut a = last + 1;
        loop {
            if a >= 4 {
                return Ok(runs.bytes_read());
            }
            index[a] += 1;
            if index[a] < hi4[a] {
                break;
            }
            index[a] = lo4[a];
            a += 1;
        }
    }
}

/// Decodes stored elements as the volume's values: by type and byte order, rescaled.
fn decode(stored: &Stored, bytes: &[u8]) -> VoxelData {
    let data = VoxelData::from_bytes(stored.ty, bytes, stored.big_endian);
    match stored.rescale {
        Some(scale) => VoxelData::F32(
            (0..data.len())
                .map(|n| super::nifti::rescaled(data.get_f32(n), scale))
                .collect(),
        ),
        None => data,
    }
}

/// The box `b` (in `load`'s axes) of the stored data.
fn read_box(
    path: &Path,
    raw: &RawOptions,
    info: &VolumeInfo,
    reflected: bool,
    stored: &Stored,
    b: VoxelBox,
) -> Result<LoadedBox> {
    let dims = box_dims(b);
    let count: usize = dims.iter().product();
    let box_bytes = count as u64 * stored.ty.size() as u64;
    // The stored bytes are held beside the voxels, unless they are the voxels (u8).
    let loading = if stored.ty == VoxelType::U8 && stored.rescale.is_none() {
        0
    } else {
        box_bytes
    };
    super::checked_sizes(dims.map(|d| d as u64), info.voxel_type)?;
    super::plan::check_plan(dims, info.voxel_type, loading)?;
    // The box in the file's axes: a reflection that `load` removes reverses x.
    let nx = info.dims[0];
    let (x0, x1) = if reflected {
        (nx - b.hi[0], nx - b.lo[0])
    } else {
        (b.lo[0], b.hi[0])
    };
    let lo = [x0, b.lo[1], b.lo[2]].map(|v| v as u64);
    let hi = [x1, b.hi[1], b.hi[2]].map(|v| v as u64);
    let mut bytes = Vec::with_capacity(box_bytes as usize);
    let mut bytes_read = read_elements(stored, lo, hi, &mut |piece| {
        bytes.extend_from_slice(piece);
        Ok(())
    })?;
    let mut data = match (stored.ty, stored.rescale) {
        (VoxelType::U8, None) => VoxelData::U8(bytes),
        (ty, None) => VoxelData::from_bytes(ty, &bytes, stored.big_endian),
        (ty, Some((slope, inter))) => {
            let values = VoxelData::from_bytes(ty, &bytes, stored.big_endian);
            drop(bytes);
            // The reader's check of the rescale, on the box's stored values.
            super::nifti::check_rescale(&values, slope, inter).map_err(|reason| {
                Error::BadHeader {
                    path: path.to_path_buf(),
                    reason,
                }
            })?;
            VoxelData::F32(
                (0..values.len())
                    .map(|n| super::nifti::rescaled(values.get_f32(n), (slope, inter)))
                    .collect(),
            )
        }
    };
    let mapped = map_non_finite(raw.non_finite, stored, info, &mut data, &mut bytes_read)?;
    let shift = |e: Error| match e {
        Error::NonFinite { i, j, k, value } => Error::NonFinite {
            i: i + x0,
            j: j + b.lo[1],
            k: k + b.lo[2],
            value,
        },
        other => other,
    };
    let mut volume = Volume::new(dims, info.spacing, data)
        .map_err(shift)
        .map_err(super::named(path))?;
    if reflected {
        volume = reversed_x(volume)?;
    }
    let (t, volumes) = info.time_point;
    Ok(LoadedBox {
        volume: volume
            .with_non_finite_mapped(mapped)
            .with_time_point(t, volumes)
            .with_orientation(info.orientation.clone()),
        bytes_read,
    })
}

/// Maps the non-finite voxels of the box's `data` by `rule` as `load` maps the whole volume's:
/// `min` and `max` take the whole volume's least or greatest finite voxel, read (only when
/// the box holds a non-finite voxel) in one more pass through a small buffer.
fn map_non_finite(
    rule: NonFinite,
    stored: &Stored,
    info: &VolumeInfo,
    data: &mut VoxelData,
    bytes_read: &mut u64,
) -> Result<u64> {
    let all_finite = match &*data {
        VoxelData::F32(v) => v.iter().all(|x| x.is_finite()),
        _ => true,
    };
    let to = match rule {
        NonFinite::Refuse | NonFinite::Value(_) => return rule.apply(data),
        _ if all_finite => return Ok(0),
        NonFinite::Min | NonFinite::Max => {
            let max = rule == NonFinite::Max;
            let mut extreme = if max {
                f32::NEG_INFINITY
            } else {
                f32::INFINITY
            };
            let whole = [0, 1, 2].map(|a| info.dims[a] as u64);
            *bytes_read += read_elements(stored, [0; 3], whole, &mut |piece| {
                let VoxelData::F32(v) = decode(stored, piece) else {
                    return Ok(());
                };
                for x in v.into_iter().filter(|x| x.is_finite()) {
                    extreme = if max { extreme.max(x) } else { extreme.min(x) };
                }
                Ok(())
            })?;
            extreme
        }
    };
    if !to.is_finite() {
        // The volume has no finite voxel: the rule's own error, as `load` gives it.
        rule.apply(&mut VoxelData::F32(Vec::new()))?;
    }
    NonFinite::Value(to).apply(data)
}

/// `volume` with each row reversed along x (as `load` removes a reflection).
fn reversed_x(volume: Volume) -> Result<Volume> {
    let (dims, spacing) = (volume.dims(), volume.spacing());
    let nx = dims[0];
    let mut data = volume.into_data();
    match &mut data {
        VoxelData::U8(v) => v.chunks_mut(nx).for_each(<[u8]>::reverse),
        VoxelData::U16(v) => v.chunks_mut(nx).for_each(<[u16]>::reverse),
        VoxelData::I16(v) => v.chunks_mut(nx).for_each(<[i16]>::reverse),
        VoxelData::F32(v) => v.chunks_mut(nx).for_each(<[f32]>::reverse),
    }
    Volume::new(dims, spacing, data)
}
