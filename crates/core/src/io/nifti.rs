//! NIfTI-1 single files (`.nii`, `.nii.gz`). The header is parsed by the `nifti` crate; the voxel
//! data are read here so that their size is checked before anything is allocated.

use crate::data::volume::NonFinite;
use std::io::{BufReader, Read, Write};
use std::path::Path;

use ::nifti::{Endianness, NiftiHeader};
use flate2::read::MultiGzDecoder;

use super::region::{Access, Placement, Source, Stored};
use super::{checked_sizes, describe, read_exactly, volume_from_bytes, write_gzip};
use crate::data::orientation::quaternion_rotation;
use crate::{Error, Result, Volume, VoxelData, VoxelType};
use glam::DVec3;

const SUPPORTED_TYPES: &str = "uint8 (2), int16 (4), uint16 (512) and float32 (16)";

/// The size of a NIfTI-1 header and of the extension flag that follows it in a `.nii` file.
const HEADER_BYTES: u64 = 348;
/// Bytes of a NIfTI-2 header.
const NIFTI2_HEADER_BYTES: u64 = 540;
const DATA_OFFSET: u64 = 352;

fn is_gz(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

fn datatype_name(code: i16) -> &'static str {
    match code {
        1 => "binary",
        2 => "uint8",
        4 => "int16",
        8 => "int32",
        16 => "float32",
        32 => "complex64",
        64 => "float64",
        128 => "rgb24",
        256 => "int8",
        512 => "uint16",
        768 => "uint32",
        1024 => "int64",
        1280 => "uint64",
        1536 => "float128",
        1792 => "complex128",
        2048 => "complex256",
        2304 => "rgba32",
        _ => "unknown",
    }
}

/// Reads into `buf` until it is full or the stream ends; the count read.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

fn unsupported(path: &Path, reason: impl Into<String>) -> Error {
    Error::Unsupported {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Reads a NIfTI-1 or NIfTI-2 volume (`.nii`, or `.nii.gz` gzip-compressed).
///
/// Types uint8, int16, uint16 and float32; 3D, or 4D and up with the fourth axis (time) picked by
/// [`read_nifti_with`] and every further size 1. The spacing is `|pixdim[1..4]|`, with 0 or
/// non-finite values replaced by 1. `scl_slope`/`scl_inter` are applied (`v scl_slope +
/// scl_inter` in `f64`, stored as `f32`) unless the slope is 0 or not finite, or they are 1 and
/// 0: transfer functions see physical units (CT in HU), as `docs/conventions.md` says. The sform
/// (when its code is set, else the qform) places the volume in the RAS+ world
/// ([`crate::data::orientation`]): the spacing is then the affine's column lengths, and a reflection
/// reverses the voxels along x. Without either, voxel `(i, j, k)` is at `(i*sx, j*sy, k*sz)`.
pub fn read_nifti(path: &Path) -> Result<Volume> {
    read_nifti_with(path, NonFinite::Refuse, None, true)
}

/// What the reader uses of a NIfTI-1 or NIfTI-2 header.
struct Header {
    /// `dim[0 ..= 7]`: the rank, then the sizes.
    dim: [i64; 8],
    datatype: i16,
    pixdim: [f64; 8],
    vox_offset: f64,
    /// `scl_slope` and `scl_inter`.
    scale: (f64, f64),
    big_endian: bool,
    /// Bytes of the header itself (348 or 540): where the stream stands after it.
    len: u64,
    /// `qform_code`, `quatern_b, c, d` and `qoffset_x, y, z`.
    qform: (i32, [f64; 3], [f64; 3]),
    /// `sform_code` and `srow_x, y, z`.
    sform: (i32, [[f64; 4]; 3]),
    /// `xyzt_units`: its low three bits are the spatial unit.
    units: i32,
}

impl Header {
    /// The voxel-to-world affine (columns, origin) and where it came from: the sform when its
    /// code is set, else the qform, else none (NIfTI's "method 1": no orientation).
    fn affine(&self, spacing: [f64; 3]) -> Option<([DVec3; 3], DVec3, String)> {
        let mm = self.millimetres_per_unit();
        self.affine_in_units(spacing)
            .map(|(c, o, s)| (c.map(|v| v * mm), o * mm, s))
    }

    /// Millimetres per unit of the affine (`xyzt_units & 7`: 1 metre, 2 mm, 3 micron; 0, the
    /// unknown unit, is taken as mm), so that the world is in mm as `docs/conventions.md` says.
    fn millimetres_per_unit(&self) -> f64 {
        match self.units & 7 {
            1 => 1000.0,
            3 => 0.001,
            _ => 1.0,
        }
    }

    /// The affine in the file's own units.
    fn affine_in_units(&self, spacing: [f64; 3]) -> Option<([DVec3; 3], DVec3, String)> {
        let (scode, srow) = self.sform;
        let (qcode, quatern, qoffset) = self.qform;
        if scode > 0 {
            let columns = [0, 1, 2].map(|a| DVec3::new(srow[0][a], srow[1][a], srow[2][a]));
            let origin = DVec3::new(srow[0][3], srow[1][3], srow[2][3]);
            Some((columns, origin, format!("NIfTI sform (code {scode})")))
        } else if qcode > 0 {
            let rotation = quaternion_rotation(quatern[0], quatern[1], quatern[2]);
            // pixdim[0] is qfac: -1 flips the third axis (a left-handed storage order).
            let qfac = if self.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
            let step = [spacing[0], spacing[1], spacing[2] * qfac];
            let columns = [0, 1, 2].map(|a| rotation.col(a) * step[a]);
            Some((
                columns,
                DVec3::from_array(qoffset),
                format!("NIfTI qform (code {qcode})"),
            ))
        } else {
            None
        }
    }
}

/// The NIfTI-1 header in `raw` (its byte order shown by `sizeof_hdr`, already checked).
fn nifti1_header(path: &Path, raw: &[u8]) -> Result<Header> {
    let bad = |reason: String| Error::BadHeader {
        path: path.to_path_buf(),
        reason,
    };
    // dim[0] in the byte order that sizeof_hdr shows (the nifti crate guesses the order from
    // dim[0] itself, so a corrupt dim[0] would otherwise read as a byte-swapped header).
    let little = i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) == 348;
    let rank = if little {
        i16::from_le_bytes([raw[40], raw[41]])
    } else {
        i16::from_be_bytes([raw[40], raw[41]])
    };
    if !(1..=7).contains(&rank) {
        return Err(bad(format!(
            "dim[0] is {rank}, but a NIfTI-1 file has 1 to 7 dimensions; the header is corrupt"
        )));
    }
    let header = NiftiHeader::from_reader(raw).map_err(|e| {
        bad(format!(
            "cannot read the NIfTI-1 header ({e}); the header is corrupt"
        ))
    })?;
    if header.magic != *b"n+1\0" {
        return Err(unsupported(
            path,
            "only single-file NIfTI-1 (.nii, magic n+1) is supported, this is a header/image pair \
             (.hdr + .img, magic ni1); convert it to a single .nii file",
        ));
    }
    Ok(Header {
        dim: header.dim.map(|d| d as i16 as i64),
        datatype: header.datatype,
        pixdim: header.pixdim.map(|p| p as f64),
        vox_offset: header.vox_offset as f64,
        scale: (header.scl_slope as f64, header.scl_inter as f64),
        big_endian: header.endianness == Endianness::Big,
        len: HEADER_BYTES,
        qform: (
            header.qform_code as i32,
            [header.quatern_b, header.quatern_c, header.quatern_d].map(f64::from),
            [header.quatern_x, header.quatern_y, header.quatern_z].map(f64::from),
        ),
        sform: (
            header.sform_code as i32,
            [header.srow_x, header.srow_y, header.srow_z].map(|r| r.map(f64::from)),
        ),
        units: header.xyzt_units as i32,
    })
}

/// The NIfTI-2 header in `raw` (540 bytes; the byte order shown by `sizeof_hdr`). Its fields
/// are NIfTI-1's, widened: `int64` sizes and offset, `double` spacings (the format's
/// `nifti_2_header`, offsets in bytes: magic 4, datatype 12, dim 16, pixdim 104, vox_offset 168,
/// scl 176, qform/sform codes 344, quatern 352, qoffset 376, srow 400).
fn nifti2_header(path: &Path, raw: &[u8]) -> Result<Header> {
    let little = i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) == 540;
    let bytes = |at: usize, n: usize| -> [u8; 8] {
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&raw[at..at + n]);
        if !little {
            b[..n].reverse();
        }
        b
    };
    let i64_at = |at: usize| i64::from_le_bytes(bytes(at, 8));
    let f64_at = |at: usize| f64::from_le_bytes(bytes(at, 8));
    let i16_at = |at: usize| {
        let b = bytes(at, 2);
        i16::from_le_bytes([b[0], b[1]])
    };
    let i32_at = |at: usize| {
        let b = bytes(at, 4);
        i32::from_le_bytes([b[0], b[1], b[2], b[3]])
    };
    match &raw[4..12] {
        b"n+2\0\r\n\x1a\n" => {}
        b"ni2\0\r\n\x1a\n" => {
            return Err(unsupported(
                path,
                "only single-file NIfTI-2 (.nii, magic n+2) is supported, this is a header/image \
                 pair (.hdr + .img, magic ni2); convert it to a single .nii file",
            ))
        }
        m => {
            return Err(Error::BadHeader {
                path: path.to_path_buf(),
                reason: format!(
                    "the NIfTI-2 magic is {m:?}, not \"n+2\\0\\r\\n\\x1a\\n\"; the header is \
                     corrupt (or the file was converted as text, which breaks its line ends)"
                ),
            })
        }
    }
    Ok(Header {
        dim: std::array::from_fn(|n| i64_at(16 + 8 * n)),
        datatype: i16_at(12),
        pixdim: std::array::from_fn(|n| f64_at(104 + 8 * n)),
        vox_offset: i64_at(168) as f64,
        scale: (f64_at(176), f64_at(184)),
        big_endian: !little,
        len: NIFTI2_HEADER_BYTES,
        // qform_code 344, sform_code 348, quatern_b..d 352, qoffset_x..z 376, srow_x..z 400.
        qform: (
            i32_at(344),
            [0, 1, 2].map(|n| f64_at(352 + 8 * n)),
            [0, 1, 2].map(|n| f64_at(376 + 8 * n)),
        ),
        sform: (
            i32_at(348),
            [0, 1, 2].map(|r| [0, 1, 2, 3].map(|c| f64_at(400 + 32 * r + 8 * c))),
        ),
        units: i32_at(500),
    })
}

/// [`read_nifti`] with non-finite voxels refused or mapped by `non_finite` (`--nan`), and the
/// volume at index `timepoint` of a 4D file (`--timepoint`; `None` refuses a file holding more
/// than one, naming the flag), placed in the world by its sform or qform when `orientation` is
/// true ([`crate::data::orientation`]; false is `--orientation ignore`: index × pixdim).
pub fn read_nifti_with(
    path: &Path,
    non_finite: NonFinite,
    timepoint: Option<usize>,
    orientation: bool,
) -> Result<Volume> {
    let parsed = parse(path, timepoint)?;
    // The bytes read are held beside the voxels, and rescaled voxels are made anew as f32.
    let dims = parsed.dims64.map(|d| d as usize);
    crate::io::plan::check_plan(dims, parsed.final_ty(), parsed.expected)?;
    let layout = parsed.layout(path)?;
    let Parsed {
        header,
        stream,
        scale,
        ..
    } = parsed;
    let bytes = layout.read(path, &header, stream)?;
    let volume = build_volume(path, &header, &layout, bytes, scale, non_finite)?;
    match placement_of(path, &header, volume.spacing(), orientation) {
        Some(p) => p.apply(volume),
        None => Ok(volume),
    }
}

/// A NIfTI file's header read and checked, the stream standing after it.
struct Parsed {
    header: Header,
    stream: Box<dyn Read>,
    gz: bool,
    file_len: u64,
    /// The volumes the file holds and the one read.
    count: u64,
    t: usize,
    /// The stored type, one volume's dims and bytes.
    ty: VoxelType,
    dims64: [u64; 3],
    expected: u64,
    scale: Option<(f64, f64)>,
}

/// Reads and checks the header of `path` (the dims, the volume `timepoint`, the type).
fn parse(path: &Path, timepoint: Option<usize>) -> Result<Parsed> {
    let (file, file_len) = super::open_regular(path)?;
    let gz = is_gz(path);
    let mut stream = open_stream(path, file, gz)?;
    let header = read_header(path, &mut stream, gz)?;
    let (count, t) = check_dims(path, &header, timepoint)?;
    let ty = voxel_type(path, header.datatype)?;
    let dims64 = [1, 2, 3].map(|a| header.dim[a] as u64);
    let (_, expected) = checked_sizes(dims64, ty)?;
    let scale = rescale_of(header.scale);
    Ok(Parsed {
        header,
        stream,
        gz,
        file_len,
        count,
        t,
        ty,
        dims64,
        expected,
        scale,
    })
}

impl Parsed {
    /// The volume's type: `f32` when the values are rescaled.
    fn final_ty(&self) -> VoxelType {
        if self.scale.is_some() {
            VoxelType::F32
        } else {
            self.ty
        }
    }

    /// Where the volumes lie, checked against the length of a plain file.
    fn layout(&self, path: &Path) -> Result<Layout> {
        let layout = Layout {
            dims64: self.dims64,
            ty: self.ty,
            expected: self.expected,
            count: self.count,
            t: self.t,
            offset: data_offset(path, &self.header)?,
        };
        if !self.gz {
            layout.check_file_length(path, self.file_len)?;
        }
        Ok(layout)
    }
}

/// The placement by the file's sform or qform (for a volume of `spacing`), unless
/// `orientation` is false or it has neither.
fn placement_of(
    path: &Path,
    header: &Header,
    spacing: [f64; 3],
    orientation: bool,
) -> Option<Placement> {
    let (columns, origin, source) = header.affine(spacing).filter(|_| orientation)?;
    Some(Placement {
        columns,
        origin,
        anatomical: true,
        prefix: source.clone(),
        source,
        path: path.to_path_buf(),
    })
}

/// What [`super::region`] reads of a NIfTI file: its header and the data's place checked as
/// [`read_nifti_with`] checks them.
pub(crate) fn source(path: &Path, timepoint: Option<usize>, orientation: bool) -> Result<Source> {
    let parsed = parse(path, timepoint)?;
    let layout = parsed.layout(path)?;
    let spacing = spacing_of(&parsed.header);
    let d = parsed.dims64;
    Ok(Source {
        dims: d.map(|d| d as usize),
        ty: parsed.final_ty(),
        spacing,
        placement: placement_of(path, &parsed.header, spacing, orientation),
        time_point: (parsed.t, parsed.count as usize),
        access: Access::Stored(Stored {
            path: path.to_path_buf(),
            start: if parsed.gz { 0 } else { layout.offset },
            gzip: parsed.gz.then_some(layout.offset),
            sizes: [d[0], d[1], d[2], parsed.count],
            fourth: 3,
            t: parsed.t as u64,
            ty: parsed.ty,
            big_endian: parsed.header.big_endian,
            rescale: parsed.scale,
            what: layout.what(),
            expected: layout.all(path)?,
        }),
    })
}

/// The spacing of a volume: `|pixdim[1..4]|`, 0 or non-finite values replaced by 1.
fn spacing_of(header: &Header) -> [f64; 3] {
    [1, 2, 3].map(|a| {
        let s = header.pixdim[a].abs();
        if s.is_finite() && s > 0.0 {
            s
        } else {
            1.0
        }
    })
}

/// A stored value rescaled (`v slope + inter` in `f64`, rounded once to `f32`).
pub(crate) fn rescaled(v: f32, (slope, inter): (f64, f64)) -> f32 {
    (v as f64 * slope + inter) as f32
}

fn bad_header(path: &Path, reason: String) -> Error {
    Error::BadHeader {
        path: path.to_path_buf(),
        reason,
    }
}

/// The file's bytes, decompressed for a `.nii.gz` (which must start with the gzip magic).
fn open_stream(path: &Path, file: std::fs::File, gz: bool) -> Result<Box<dyn Read>> {
    let bad = |reason: String| bad_header(path, reason);
    let mut file = BufReader::new(file);
    if gz {
        // A .nii.gz must start with the gzip magic bytes 1f 8b.
        let mut magic = [0u8; 2];
        let got = read_up_to(&mut file, &mut magic).map_err(|e| Error::io(path, e))?;
        if got < 2 || magic != [0x1f, 0x8b] {
            return Err(bad(
                "not gzip data (it does not start with the gzip bytes 1f 8b); a plain NIfTI file \
                 is named .nii"
                    .into(),
            ));
        }
    }
    let file = std::io::Cursor::new(if gz { vec![0x1f, 0x8b] } else { Vec::new() }).chain(file);
    let stream: Box<dyn Read> = if gz {
        Box::new(MultiGzDecoder::new(file))
    } else {
        Box::new(file)
    };

    Ok(stream)
}

/// The header: 348 bytes (NIfTI-1) or 540 (NIfTI-2), told apart by `sizeof_hdr` in either
/// byte order; read here so that a short file says so.
fn read_header(path: &Path, stream: &mut Box<dyn Read>, gz: bool) -> Result<Header> {
    let bad = |reason: String| bad_header(path, reason);
    let mut raw = [0u8; NIFTI2_HEADER_BYTES as usize];
    let truncated = |got: usize, need: u64, version: &str| {
        bad(format!(
            "the file is truncated: a {version} header has {need} bytes, this {} has {got}",
            if gz { "stream" } else { "file" }
        ))
    };
    let read_err = |e: std::io::Error| {
        bad(format!(
            "cannot read the NIfTI header: {}",
            crate::output::io_reason(&e)
        ))
    };
    let got = read_up_to(stream, &mut raw[..HEADER_BYTES as usize]).map_err(read_err)?;
    if got < HEADER_BYTES as usize {
        let size = (got >= 4).then(|| i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]));
        return Err(match size {
            Some(540) => truncated(got, NIFTI2_HEADER_BYTES, "NIfTI-2"),
            Some(n) if n.swap_bytes() == 540 => truncated(got, NIFTI2_HEADER_BYTES, "NIfTI-2"),
            _ => truncated(got, HEADER_BYTES, "NIfTI-1"),
        });
    }
    // sizeof_hdr first, to tell NIfTI-2 (540) from NIfTI-1 (348) in either byte order.
    let sizeof_hdr = i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
    if sizeof_hdr == 540 || sizeof_hdr.swap_bytes() == 540 {
        let more = &mut raw[HEADER_BYTES as usize..];
        let got = read_up_to(stream, more).map_err(read_err)?;
        if got < more.len() {
            return Err(truncated(
                HEADER_BYTES as usize + got,
                NIFTI2_HEADER_BYTES,
                "NIfTI-2",
            ));
        }
        nifti2_header(path, &raw)
    } else if sizeof_hdr == 348 || sizeof_hdr.swap_bytes() == 348 {
        nifti1_header(path, &raw[..HEADER_BYTES as usize])
    } else {
        Err(bad(format!(
            "not a NIfTI file: the header size field is {sizeof_hdr}, not 348 (NIfTI-1) or 540 \
             (NIfTI-2); check the file or its extension"
        )))
    }
}

/// Checks the dimensions (before the type: a corrupt `dim[]` is the problem to name first):
/// 3D, or 4D with the volume `timepoint` picked. Returns the volumes in the file and the one
/// to read.
fn check_dims(path: &Path, header: &Header, timepoint: Option<usize>) -> Result<(u64, usize)> {
    let bad = |reason: String| bad_header(path, reason);
    let dim = header.dim;
    let rank = dim[0];
    if !(1..=7).contains(&rank) {
        return Err(bad(format!(
            "dim[0] is {rank}, but a NIfTI file has 1 to 7 dimensions; the header is corrupt"
        )));
    }
    let rank = rank as usize;
    if let Some(a) = (1..=rank).find(|&a| dim[a] < 1) {
        return Err(bad(format!(
            "dim[{a}] is {}, but every size must be at least 1; the header is corrupt",
            dim[a]
        )));
    }
    let shown = &dim[1..=rank];
    if rank < 3 {
        return Err(unsupported(
            path,
            format!(
                "only 3D and 4D NIfTI volumes are supported, this one has {rank} dimension(s) \
                 with sizes {shown:?}"
            ),
        ));
    }
    if dim[5..=rank.max(4)].iter().any(|&d| d != 1) {
        return Err(unsupported(
            path,
            format!(
                "this NIfTI file has {rank} dimensions with sizes {shown:?}: beyond the fourth \
                 (time) every size must be 1; extract a 3D or 4D volume first"
            ),
        ));
    }
    let count = if rank >= 4 { dim[4] as u64 } else { 1 };
    let t = super::time_point(path, timepoint, count, "fourth (time) dimension")?;
    Ok((count, t))
}

/// The voxel type of a NIfTI datatype code.
fn voxel_type(path: &Path, code: i16) -> Result<VoxelType> {
    Ok(match code {
        2 => VoxelType::U8,
        4 => VoxelType::I16,
        512 => VoxelType::U16,
        16 => VoxelType::F32,
        code => {
            return Err(unsupported(
                path,
                format!(
                    "NIfTI datatype {code} ({}) is not supported; the supported datatypes are \
                     {SUPPORTED_TYPES} (convert the data to one of these)",
                    datatype_name(code)
                ),
            ))
        }
    })
}

/// Where the voxels start: `vox_offset`, checked to be a whole number of bytes past the header
/// (at most 2^53: beyond it an f32 or f64 offset is no longer a whole number of bytes that any
/// file holds).
fn data_offset(path: &Path, header: &Header) -> Result<u64> {
    let offset = header.vox_offset;
    let least = header.len + 4;
    if !offset.is_finite()
        || offset < header.len as f64
        || offset.fract() != 0.0
        || offset > (1u64 << 53) as f64
    {
        return Err(Error::BadHeader {
            path: path.to_path_buf(),
            reason: format!(
                "vox_offset is {offset}, it must be a whole number >= {} ({least} for a .nii); \
                 the header is corrupt",
                header.len
            ),
        });
    }
    Ok(offset as u64)
}

/// Where the volume asked for lies: `count` volumes of `expected` bytes from `offset`, the
/// one at `t` to read.
struct Layout {
    dims64: [u64; 3],
    ty: VoxelType,
    expected: u64,
    count: u64,
    t: usize,
    offset: u64,
}

impl Layout {
    /// Every volume's bytes (`count x expected`; the header bounds both).
    fn all(&self, path: &Path) -> Result<u64> {
        self.expected.checked_mul(self.count).ok_or_else(|| {
            bad_header(
                path,
                format!(
                    "{} volumes of {} bytes overflow a 64-bit size; the header is corrupt",
                    self.count, self.expected
                ),
            )
        })
    }

    fn what(&self) -> String {
        describe(self.dims64.map(|d| d as usize), self.ty)
    }

    /// A plain file holds exactly the volumes its header declares.
    fn check_file_length(&self, path: &Path, file_len: u64) -> Result<()> {
        let (all, count, what) = (self.all(path)?, self.count, self.what());
        let actual = file_len.saturating_sub(self.offset);
        if actual != all {
            let what = if count > 1 {
                format!("{count} volumes of {what}")
            } else {
                what
            };
            return Err(Error::SizeMismatch {
                path: path.to_path_buf(),
                expected: all,
                actual,
                what,
            });
        }
        Ok(())
    }

    /// The bytes of volume `t`: past the rest of the header and the volumes before it, then
    /// (for one before the last) the rest of the volumes must be there too, as a compressed
    /// stream has no length to check up front.
    fn read(&self, path: &Path, header: &Header, mut stream: Box<dyn Read>) -> Result<Vec<u8>> {
        let bad = |reason: String| bad_header(path, reason);
        let (expected, count, t, offset) = (self.expected, self.count, self.t, self.offset);
        let all = self.all(path)?;
        let what = self.what();
        let skip = (offset - header.len)
            .checked_add(t as u64 * expected)
            .ok_or_else(|| {
                bad(format!(
                    "vox_offset {offset} and {count} volumes overflow a 64-bit size"
                ))
            })?;
        let skipped = std::io::copy(&mut (&mut stream).take(skip), &mut std::io::sink())
            .map_err(|e| Error::io(path, e))?;
        if skipped != skip {
            return Err(Error::SizeMismatch {
                path: path.to_path_buf(),
                expected: all,
                actual: skipped.saturating_sub(offset - header.len),
                what: format!("{what}; the file ends before volume {t} at vox_offset {offset}"),
            });
        }
        // The volume, then (for one before the last) the rest of the volumes must be there too:
        // a compressed stream has no length to check up front.
        Ok(if t as u64 + 1 >= count {
            read_exactly(stream, expected, path, &what)?
        } else {
            let bytes = read_exactly((&mut stream).take(expected), expected, path, &what)?;
            let rest = all - (t as u64 + 1) * expected;
            let after = std::io::copy(&mut (&mut stream).take(rest + 1), &mut std::io::sink())
                .map_err(|e| Error::io(path, e))?;
            if after != rest {
                return Err(Error::SizeMismatch {
                    path: path.to_path_buf(),
                    expected: all,
                    actual: (t as u64 + 1) * expected + after,
                    what: format!("{count} volumes of {what}"),
                });
            }
            bytes
        })
    }
}

/// The volume of `bytes`: rescaled to physical units when the header says so (as `f32`, its
/// size checked against the limit), non-finite voxels handled by `non_finite`.
fn build_volume(
    path: &Path,
    header: &Header,
    layout: &Layout,
    bytes: Vec<u8>,
    scale: Option<(f64, f64)>,
    non_finite: NonFinite,
) -> Result<Volume> {
    let (dims64, ty) = (layout.dims64, layout.ty);
    let dims = dims64.map(|d| d as usize);
    let spacing = spacing_of(header);
    let volume = if let Some((slope, inter)) = scale {
        // Rescaled voxels are f32 (in f64, rounded once): check that size against the limit.
        checked_sizes(dims64, VoxelType::F32)?;
        let data = VoxelData::from_bytes(ty, &bytes, header.big_endian);
        drop(bytes);
        check_rescale(&data, slope, inter).map_err(|r| bad_header(path, r))?;
        let values = (0..data.len())
            .map(|n| rescaled(data.get_f32(n), (slope, inter)))
            .collect();
        super::volume_mapping(dims, spacing, VoxelData::F32(values), non_finite)?
    } else {
        volume_from_bytes(dims, spacing, ty, bytes, header.big_endian, non_finite)?
    }
    .with_time_point(layout.t, layout.count as usize);
    Ok(volume)
}

/// The file's rescale to physical units (CT in HU), as docs/conventions.md asks of every
/// transfer function's input: `scl_slope` 0 (or not finite) means none, and so does 1, 0.
fn rescale_of((slope, inter): (f64, f64)) -> Option<(f64, f64)> {
    let inter = if inter.is_finite() { inter } else { 0.0 };
    (slope.is_finite() && slope != 0.0 && (slope, inter) != (1.0, 0.0)).then_some((slope, inter))
}

/// Refuses a rescale that takes a stored value beyond `f32` (the map is linear, so the extremes
/// of the stored values tell), naming the header fields rather than the data.
pub(crate) fn check_rescale(
    data: &VoxelData,
    slope: f64,
    inter: f64,
) -> std::result::Result<(), String> {
    let (lo, hi) = (0..data.len())
        .map(|n| data.get_f32(n) as f64)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    for v in [lo, hi].into_iter().filter(|v| v.is_finite()) {
        let scaled = v * slope + inter;
        if !(scaled as f32).is_finite() {
            return Err(format!(
                "scl_slope {slope:e} and scl_inter {inter:e} scale the stored value {v} to \
                 {scaled:e}, beyond the range of 32-bit floats; the header's scaling is \
                 corrupt (correct scl_slope and scl_inter)"
            ));
        }
    }
    Ok(())
}

/// The 348-byte NIfTI-1 header (little-endian) of `vol`, plus the 4-byte extension flag.
fn header_bytes(path: &Path, vol: &Volume) -> Result<Vec<u8>> {
    let dims = vol.dims();
    if dims.iter().any(|&d| d > i16::MAX as usize) {
        return Err(Error::Output {
            path: path.to_path_buf(),
            reason: format!(
                "NIfTI-1 stores sizes up to {}, the volume is {dims:?}; write NRRD or raw instead",
                i16::MAX
            ),
        });
    }
    let (datatype, bitpix): (i16, i16) = match vol.voxel_type() {
        VoxelType::U8 => (2, 8),
        VoxelType::I16 => (4, 16),
        VoxelType::U16 => (512, 16),
        VoxelType::F32 => (16, 32),
    };
    let sp = vol.spacing().map(|s| s as f32);
    let mut h = vec![0u8; DATA_OFFSET as usize];
    let mut put = |at: usize, b: &[u8]| h[at..at + b.len()].copy_from_slice(b);
    put(0, &348i32.to_le_bytes());
    put(38, b"r");
    let dim: [i16; 8] = [
        3,
        dims[0] as i16,
        dims[1] as i16,
        dims[2] as i16,
        1,
        1,
        1,
        1,
    ];
    for (n, d) in dim.iter().enumerate() {
        put(40 + 2 * n, &d.to_le_bytes());
    }
    put(70, &datatype.to_le_bytes());
    put(72, &bitpix.to_le_bytes());
    let pixdim: [f32; 8] = [1.0, sp[0], sp[1], sp[2], 1.0, 1.0, 1.0, 1.0];
    for (n, p) in pixdim.iter().enumerate() {
        put(76 + 4 * n, &p.to_le_bytes());
    }
    put(108, &(DATA_OFFSET as f32).to_le_bytes()); // vox_offset
    put(112, &1.0f32.to_le_bytes()); // scl_slope
    put(123, &[2]); // xyzt_units: mm
    put(148, b"sampar");
    // An oriented volume keeps its place in an sform (code 1, scanner); without one both codes
    // stay 0, NIfTI's "no orientation", so that reading the file back gives index x pixdim.
    if let Some(o) = vol.orientation() {
        put(254, &1i16.to_le_bytes()); // sform_code
                                       // Column c of the affine is the world step of one voxel along axis c; the fourth is
                                       // the origin.
        let spacing = vol.spacing();
        let r = o.rotation();
        let columns = [0, 1, 2].map(|c| r.col(c) * spacing[c]);
        let affine = [columns[0], columns[1], columns[2], o.origin()];
        for (c, column) in affine.iter().enumerate() {
            for (row, v) in column.to_array().iter().enumerate() {
                put(280 + 16 * row + 4 * c, &(*v as f32).to_le_bytes());
            }
        }
    }
    put(344, b"n+1\0");
    // Bytes 348..352: the extension flag, all zero (no extensions).
    Ok(h)
}

/// Writes a single-file NIfTI-1 (`.nii`, or gzip-compressed when the name ends in `.gz`),
/// little-endian, with `pixdim` holding the spacing (stored as f32), `scl_slope` 1, and an sform
/// holding the volume's orientation when it has one (else no orientation: both codes 0).
/// The file is written whole or not at all.
pub fn write_nifti(path: &Path, vol: &Volume) -> Result<()> {
    let mut bytes = header_bytes(path, vol)?;
    bytes.extend_from_slice(&vol.data().to_bytes(false));
    if is_gz(path) {
        crate::output::write_atomically(path, |w| write_gzip(w, &bytes))
    } else {
        crate::output::write_atomically(path, |w| w.write_all(&bytes))
    }
}
