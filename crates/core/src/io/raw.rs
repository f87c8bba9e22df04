//! Headerless raw files: voxels in file order z, y, x (x fastest), little-endian unless told big.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use super::region::{Access, Source, Stored};

use super::RawOptions;
use super::{checked_sizes, describe, parse_raw_file_name, read_exactly, volume_from_bytes};
use crate::{Error, Result, Volume, VoxelType};

/// Reads a raw volume. Dims and type come from `opts`, else from the file name (see
/// [`parse_raw_file_name`]); options override the name. Spacing defaults to `(1, 1, 1)`. The
/// file's length must be exactly dims product x type size, checked before anything is read.
pub fn read_raw(path: &Path, opts: &RawOptions) -> Result<Volume> {
    let (dims, ty, expected) = shape(path, opts)?;
    // The file's bytes are held beside the decoded voxels (u8 voxels are those bytes).
    let loading = if ty == VoxelType::U8 { 0 } else { expected };
    crate::io::plan::check_plan(dims, ty, loading)?;
    let file = open_sized(path, dims, ty, expected)?;
    let bytes = read_exactly(
        std::io::BufReader::new(file),
        expected,
        path,
        &describe(dims, ty),
    )?;
    let spacing = opts.spacing.unwrap_or([1.0; 3]);
    volume_from_bytes(dims, spacing, ty, bytes, opts.big_endian, opts.non_finite)
}

/// The dims and type of a raw file (from `opts`, else its name) and its data's length.
fn shape(path: &Path, opts: &RawOptions) -> Result<([usize; 3], VoxelType, u64)> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (name_dims, name_type) = parse_raw_file_name(&name);
    let (dims, ty) = match (opts.dims.or(name_dims), opts.dtype.or(name_type)) {
        (Some(d), Some(t)) => (d, t),
        (d, t) => {
            let missing = match (d, t) {
                (None, None) => "dimensions and voxel type",
                (None, Some(_)) => "dimensions",
                _ => "voxel type",
            };
            return Err(Error::RawShapeUnknown {
                path: path.to_path_buf(),
                missing: missing.into(),
            });
        }
    };
    let (_, expected) = checked_sizes(dims.map(|d| d as u64), ty)?;
    Ok((dims, ty, expected))
}

/// Opens the raw file, refusing one whose length is not `expected`.
fn open_sized(path: &Path, dims: [usize; 3], ty: VoxelType, expected: u64) -> Result<File> {
    let (file, actual) = super::open_regular(path)?;
    if actual != expected {
        return Err(Error::SizeMismatch {
            path: path.to_path_buf(),
            expected,
            actual,
            what: describe(dims, ty),
        });
    }
    Ok(file)
}

/// What [`super::region`] reads of a raw file: its shape checked and its length too.
pub(crate) fn source(path: &Path, opts: &RawOptions) -> Result<Source> {
    let (dims, ty, expected) = shape(path, opts)?;
    open_sized(path, dims, ty, expected)?;
    Ok(Source {
        dims,
        ty,
        spacing: opts.spacing.unwrap_or([1.0; 3]),
        placement: None,
        time_point: (0, 1),
        access: Access::Stored(Stored {
            path: path.to_path_buf(),
            start: 0,
            gzip: None,
            sizes: [dims[0] as u64, dims[1] as u64, dims[2] as u64, 1],
            fourth: 3,
            t: 0,
            ty,
            big_endian: opts.big_endian,
            rescale: None,
            what: describe(dims, ty),
            expected,
        }),
    })
}

/// Writes the voxels of `vol` as a raw file (file order z, y, x), little- or big-endian. The
/// dims, type and spacing are not stored: name the file like `name_256x256x128_uint8.raw` to keep
/// the first two. The file is written whole or not at all.
pub fn write_raw(path: &Path, vol: &Volume, big_endian: bool) -> Result<()> {
    let bytes = vol.data().to_bytes(big_endian);
    crate::output::write_atomically(path, |w| w.write_all(&bytes))
}
