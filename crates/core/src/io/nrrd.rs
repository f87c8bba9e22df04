//! NRRD (`NRRD0001`..`NRRD0005`): attached (`.nrrd`) or detached (`.nhdr` + data file) headers,
//! encodings raw, gzip and ascii. Parser written from the format's description.

use crate::data::volume::NonFinite;
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;

use super::region::{Access, Placement, Source, Stored};
use super::{checked_sizes, describe, read_exactly, volume_from_bytes, write_gzip};
use crate::{Error, Result, Volume, VoxelData, VoxelType};
use glam::{DMat3, DVec3};

/// The longest header the reader accepts (a real one is a few hundred bytes).
const MAX_HEADER_BYTES: u64 = 1 << 20;

const SUPPORTED_TYPES: &str =
    "uchar/uint8, short/int16, ushort/uint16 and float (convert other types to one of these)";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Raw,
    Gzip,
    Ascii,
}

/// A 4D file's non-spatial axis: its index, its size, its kind, and the four sizes.
type FourthAxis = (usize, u64, String, [u64; 4]);

/// The fields of a header that the reader uses.
#[derive(Debug)]
struct Header {
    ty: VoxelType,
    dims: [usize; 3],
    spacing: [f64; 3],
    big_endian: bool,
    encoding: Encoding,
    data_file: Option<PathBuf>,
    byte_skip: i64,
    line_skip: u64,
    /// Length in bytes of the header, including the blank line that ends it.
    header_len: u64,
    /// A 4D file's non-spatial axis: its index, its size and its kind (for messages), and the
    /// four sizes.
    fourth: Option<FourthAxis>,
    /// The voxel-to-world affine of a file with a `space` and `space directions`: the world
    /// steps of the three spatial axes and the origin, in RAS+ ([`crate::data::orientation`]), the
    /// `space` named, and whether that space is anatomical.
    affine: Option<([DVec3; 3], DVec3, String, bool)>,
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::BadHeader {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn bad_line(path: &Path, n: usize, line: &str, problem: &str) -> Error {
    bad(path, format!("line {n} `{line}`: {problem}"))
}

fn unsupported(path: &Path, reason: impl Into<String>) -> Error {
    Error::Unsupported {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn parse_type(path: &Path, n: usize, line: &str, value: &str) -> Result<VoxelType> {
    let v = value.split_whitespace().collect::<Vec<_>>().join(" ");
    let ty = match v.to_ascii_lowercase().as_str() {
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => VoxelType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            VoxelType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            VoxelType::U16
        }
        "float" => VoxelType::F32,
        _ => {
            return Err(unsupported(
                path,
                format!("line {n} `{line}`: NRRD type `{v}` is not supported; the supported types are {SUPPORTED_TYPES}"),
            ))
        }
    };
    Ok(ty)
}

/// Reads the header lines (up to the first blank line or the end of the file) and parses them.
/// The detached data file that the NRRD header `path` names, if it names one and can be read
/// (what a command must never write over).
pub fn data_file_of(path: &Path) -> Option<PathBuf> {
    let h = read_header(path).ok()?;
    let f = h.data_file?;
    Some(path.parent().unwrap_or(Path::new("")).join(f))
}

fn read_header(path: &Path) -> Result<Header> {
    let (file, _) = super::open_regular(path)?;
    let mut reader = BufReader::new(file);
    let mut consumed = 0u64;
    let mut lines: Vec<String> = Vec::new();
    loop {
        let mut raw = Vec::new();
        let n = (&mut reader)
            .take(MAX_HEADER_BYTES + 1 - consumed)
            .read_until(b'\n', &mut raw)
            .map_err(|e| Error::io(path, e))? as u64;
        if n == 0 {
            break;
        }
        consumed += n;
        if consumed > MAX_HEADER_BYTES {
            return Err(bad(
                path,
                format!("the header is longer than {MAX_HEADER_BYTES} bytes or has no blank line ending it; check that this is a NRRD file"),
            ));
        }
        if raw.last() == Some(&b'\n') {
            raw.pop();
        }
        if raw.last() == Some(&b'\r') {
            raw.pop();
        }
        if lines.is_empty() {
            let ok = raw.len() == 8
                && raw.starts_with(b"NRRD000")
                && raw.get(7).is_some_and(|c| (b'1'..=b'9').contains(c));
            if !ok {
                return Err(bad(
                    path,
                    "not a NRRD file: the first line must be the magic NRRD000X (X a digit); \
                     check the file or its extension",
                ));
            }
        } else if raw.is_empty() {
            break;
        }
        match String::from_utf8(raw) {
            Ok(s) => lines.push(s),
            Err(_) => {
                return Err(bad(
                    path,
                    format!(
                        "line {} is not text (not UTF-8); a header ends at the first blank line, \
                         check that one separates it from the data",
                        lines.len() + 1
                    ),
                ))
            }
        }
    }
    parse_header(path, &lines, consumed)
}

/// A header field's value with the line it came from (its number and text), for messages.
type At<T> = (usize, String, T);

/// The header's fields as written, each checked on its own; [`parse_header`] checks them
/// against each other.
#[derive(Default)]
struct Fields {
    ty: Option<VoxelType>,
    dimension: Option<usize>,
    sizes: Option<At<Vec<u64>>>,
    spacings: Option<At<Vec<f64>>>,
    /// The lengths of the space directions (NaN for `none`).
    directions: Option<At<Vec<f64>>>,
    direction_vectors: Vec<Option<Vec<f64>>>,
    space: Option<At<String>>,
    space_origin: Option<At<Vec<f64>>>,
    kinds: Option<At<Vec<String>>>,
    big_endian: bool,
    encoding: Option<Encoding>,
    data_file: Option<PathBuf>,
    byte_skip: i64,
    line_skip: u64,
}

/// The fields of the header's lines (the first, the magic, skipped): comments and key/value
/// pairs are passed over, every other line must be `field: value`.
fn read_fields(path: &Path, lines: &[String]) -> Result<Fields> {
    let mut f = Fields::default();
    for (idx, line) in lines.iter().enumerate().skip(1) {
        let n = idx + 1;
        let trimmed = line.trim();
        if trimmed.starts_with('#') || trimmed.is_empty() {
            continue;
        }
        let Some(colon) = line.find(':') else {
            return Err(bad_line(
                path,
                n,
                line,
                "expected `field: value`, `key:=value` or a `#` comment",
            ));
        };
        let (key, rest) = line.split_at(colon);
        // `rest` starts with the ':'.
        let rest = &rest[1..];
        if rest.starts_with('=') {
            continue; // key/value pair: not used
        }
        let key = key.trim().to_ascii_lowercase();
        f.set(path, n, line, &key, rest.trim())?;
    }
    Ok(f)
}

/// Whitespace-separated numbers, `nan` for NaN when `nan` is allowed.
fn numbers<T: std::str::FromStr>(value: &str) -> Option<Vec<T>> {
    value
        .split_whitespace()
        .map(|s| s.parse::<T>().ok())
        .collect()
}

impl Fields {
    /// Reads one field; fields that do not change the voxels (centers, units, ...) are passed
    /// over.
    fn set(&mut self, path: &Path, n: usize, line: &str, key: &str, value: &str) -> Result<()> {
        match key {
            "type" => self.ty = Some(parse_type(path, n, line, value)?),
            "dimension" => {
                let d: usize = value
                    .parse()
                    .map_err(|_| bad_line(path, n, line, "the dimension must be a whole number"))?;
                self.dimension = Some(d);
            }
            "sizes" => {
                let v = numbers::<u64>(value).ok_or_else(|| {
                    bad_line(
                        path,
                        n,
                        line,
                        "sizes must be whole numbers separated by spaces",
                    )
                })?;
                self.sizes = Some((n, line.to_string(), v));
            }
            "spacings" => {
                let v = value
                    .split_whitespace()
                    .map(|s| {
                        if s.eq_ignore_ascii_case("nan") {
                            Some(f64::NAN)
                        } else {
                            s.parse::<f64>().ok()
                        }
                    })
                    .collect::<Option<Vec<_>>>()
                    .ok_or_else(|| {
                        bad_line(
                            path,
                            n,
                            line,
                            "spacings must be numbers (or nan) separated by spaces",
                        )
                    })?;
                self.spacings = Some((n, line.to_string(), v));
            }
            "space directions" => {
                let v = parse_directions(value).ok_or_else(|| {
                    bad_line(
                        path,
                        n,
                        line,
                        "space directions must be vectors like (1,0,0) or `none`, separated by spaces",
                    )
                })?;
                let lengths = v
                    .iter()
                    .map(|d| {
                        d.as_ref()
                            .map_or(f64::NAN, |d| d.iter().map(|x| x * x).sum::<f64>().sqrt())
                    })
                    .collect();
                self.directions = Some((n, line.to_string(), lengths));
                self.direction_vectors = v;
            }
            "space" => self.space = Some((n, line.to_string(), value.to_ascii_lowercase())),
            "space origin" => {
                let v = parse_directions(value)
                    .and_then(|v| match &v[..] {
                        [Some(o)] => Some(o.clone()),
                        _ => None,
                    })
                    .ok_or_else(|| {
                        bad_line(
                            path,
                            n,
                            line,
                            "the space origin must be one vector like (0,0,0)",
                        )
                    })?;
                self.space_origin = Some((n, line.to_string(), v));
            }
            "endian" => {
                self.big_endian = match value.to_ascii_lowercase().as_str() {
                    "little" => false,
                    "big" => true,
                    _ => return Err(bad_line(path, n, line, "endian must be `little` or `big`")),
                }
            }
            "encoding" => self.encoding = Some(parse_encoding(path, n, line, value)?),
            "data file" | "datafile" => {
                self.data_file = Some(parse_data_file(path, n, line, value)?)
            }
            "byte skip" | "byteskip" => {
                self.byte_skip =
                    value
                        .parse::<i64>()
                        .ok()
                        .filter(|&b| b >= -1)
                        .ok_or_else(|| {
                            bad_line(path, n, line, "byte skip must be a whole number >= -1")
                        })?;
            }
            "line skip" | "lineskip" => {
                self.line_skip = value.parse::<u64>().map_err(|_| {
                    bad_line(path, n, line, "line skip must be a whole number >= 0")
                })?;
            }
            "kinds" => {
                let v = value
                    .split_whitespace()
                    .map(|k| k.to_ascii_lowercase())
                    .collect();
                self.kinds = Some((n, line.to_string(), v));
            }
            _ => {}
        }
        Ok(())
    }
}

/// `encoding:`: raw, gzip or ascii.
fn parse_encoding(path: &Path, n: usize, line: &str, value: &str) -> Result<Encoding> {
    Ok(match value.to_ascii_lowercase().as_str() {
        "raw" => Encoding::Raw,
        "gzip" | "gz" => Encoding::Gzip,
        "ascii" | "text" | "txt" => Encoding::Ascii,
        other => {
            return Err(unsupported(
                path,
                format!(
                    "line {n} `{line}`: NRRD encoding `{other}` is not supported; \
                     the supported encodings are raw, gzip and ascii (re-save the file \
                     with one of these, e.g. `unu save -e gzip`)"
                ),
            ))
        }
    })
}

/// `data file:`: one file (a LIST or a numbered pattern is refused).
fn parse_data_file(path: &Path, n: usize, line: &str, value: &str) -> Result<PathBuf> {
    let tokens: Vec<&str> = value.split_whitespace().collect();
    let is_list = tokens
        .first()
        .is_some_and(|t| t.eq_ignore_ascii_case("list"));
    let is_pattern = value.contains('%')
        && tokens.len() >= 4
        && tokens[tokens.len() - 3..]
            .iter()
            .all(|t| t.parse::<i64>().is_ok());
    if is_list || is_pattern {
        return Err(unsupported(
            path,
            format!(
                "line {n} `{line}`: data split over several files (LIST or a \
                 numbered pattern) is not supported; join the data into one file"
            ),
        ));
    }
    if value.is_empty() {
        return Err(bad_line(path, n, line, "the data file name is empty"));
    }
    Ok(PathBuf::from(value))
}

fn parse_header(path: &Path, lines: &[String], header_len: u64) -> Result<Header> {
    let f = read_fields(path, lines)?;
    let ty = f.ty.ok_or_else(|| {
        bad(
            path,
            format!("the header has no `type:` field; add one naming the voxel type ({SUPPORTED_TYPES})"),
        )
    })?;
    let dimension = f.dimension.ok_or_else(|| {
        bad(
            path,
            "the header has no `dimension:` field; add `dimension: 3`",
        )
    })?;
    let (sn, sline, sizes) = f.sizes.clone().ok_or_else(|| {
        bad(
            path,
            "the header has no `sizes:` field; add one giving the three sizes, x first (e.g. `sizes: 256 256 128`)",
        )
    })?;
    if sizes.len() != dimension {
        return Err(bad_line(
            path,
            sn,
            &sline,
            &format!(
                "{} sizes are given but the dimension is {dimension}; give one size per axis",
                sizes.len()
            ),
        ));
    }
    let (axes, fourth) = match dimension {
        3 => ([0, 1, 2], None),
        4 => {
            let (axes, fourth) = fourth_axis(path, &f, (sn, &sline, &sizes))?;
            (axes, Some(fourth))
        }
        _ => {
            return Err(unsupported(
                path,
                format!(
                    "only 3D and 4D NRRD volumes are supported, this one has dimension \
                     {dimension} with sizes {sizes:?}; extract a 3D volume first"
                ),
            ))
        }
    };
    let d = |a: usize| sizes.get(axes[a]).copied().unwrap_or(0);
    let dims64 = [d(0), d(1), d(2)];
    // Check before converting to usize, so huge values are reported rather than truncated.
    checked_sizes(dims64, ty)?;
    let dims = dims64.map(|x| x as usize);
    let spacing = spacing_of(path, &f, axes, dimension)?;
    let affine = affine_of(path, &f, axes)?;
    let encoding = f.encoding.unwrap_or(Encoding::Raw);
    if f.byte_skip == -1 && encoding != Encoding::Raw {
        return Err(bad(
            path,
            "`byte skip: -1` (data at the end of the file) is only allowed with `encoding: raw`; \
             give the number of bytes to skip instead",
        ));
    }
    Ok(Header {
        ty,
        dims,
        spacing,
        big_endian: f.big_endian,
        encoding,
        data_file: f.data_file,
        byte_skip: f.byte_skip,
        line_skip: f.line_skip,
        header_len,
        fourth,
        affine,
    })
}

/// A 4D file's three spatial axes and its fourth, non-spatial one (its index, size, kind and
/// the four sizes). An axis is spatial when its kind is `domain` or `space` (`time`, `list`,
/// `vector`, ... are not), or without kinds when it has a space direction (not `none`);
/// without either, a leading size-1 axis is the extra one.
fn fourth_axis(
    path: &Path,
    f: &Fields,
    (sn, sline, sizes): (usize, &str, &[u64]),
) -> Result<([usize; 3], FourthAxis)> {
    if let Some((dn, dline, v)) = f.directions.as_ref().filter(|d| d.2.len() != 4) {
        return Err(bad_line(
            path,
            *dn,
            dline,
            &format!(
                "{} space directions are given but the dimension is 4; give one per axis \
                 (`none` for the non-spatial one)",
                v.len()
            ),
        ));
    }
    if sizes.contains(&0) {
        return Err(bad_line(
            path,
            sn,
            sline,
            "every size must be at least 1; the header is corrupt",
        ));
    }
    let extra: Vec<usize> = if let Some((kn, kline, k)) = &f.kinds {
        if k.len() != 4 {
            return Err(bad_line(
                path,
                *kn,
                kline,
                &format!(
                    "{} kinds are given but the dimension is 4; give one per axis",
                    k.len()
                ),
            ));
        }
        (0..4)
            .filter(|&a| !matches!(k[a].as_str(), "domain" | "space"))
            .collect()
    } else if let Some((_, _, v)) = f.directions.as_ref().filter(|d| d.2.len() == 4) {
        (0..4).filter(|&a| v[a].is_nan()).collect()
    } else if sizes[0] == 1 {
        vec![0]
    } else {
        Vec::new()
    };
    let [a] = extra[..] else {
        return Err(unsupported(
            path,
            format!(
                "this 4D NRRD (sizes {sizes:?}) needs exactly one non-spatial axis to \
                 pick a 3D volume from, and {} of its axes are non-spatial; say which \
                 with a `kinds:` line (e.g. `kinds: domain domain domain time`)",
                extra.len()
            ),
        ));
    };
    let kind = f
        .kinds
        .as_ref()
        .map_or("none".to_string(), |k| k.2[a].clone());
    let others: Vec<usize> = (0..4).filter(|&b| b != a).collect();
    let all = [sizes[0], sizes[1], sizes[2], sizes[3]];
    Ok(([others[0], others[1], others[2]], (a, sizes[a], kind, all)))
}

/// The voxel spacing of the spatial `axes`: the space directions' lengths, else the
/// spacings; unknown (nan, none), zero or infinite spacings fall back to 1, signs are dropped.
fn spacing_of(path: &Path, f: &Fields, axes: [usize; 3], dimension: usize) -> Result<[f64; 3]> {
    let mut spacing = [1.0f64; 3];
    if let Some((n, line, v)) = &f.directions {
        if v.len() != dimension {
            return Err(bad_line(
                path,
                *n,
                line,
                &format!(
                    "{} space directions are given but the dimension is {dimension}; give one per axis",
                    v.len()
                ),
            ));
        }
        for (a, s) in spacing.iter_mut().enumerate() {
            *s = v.get(axes[a]).copied().unwrap_or(f64::NAN);
        }
    } else if let Some((n, line, v)) = &f.spacings {
        if v.len() != dimension {
            return Err(bad_line(
                path,
                *n,
                line,
                &format!(
                    "{} spacings are given but the dimension is {dimension}; give one per axis",
                    v.len()
                ),
            ));
        }
        for (a, s) in spacing.iter_mut().enumerate() {
            *s = v.get(axes[a]).copied().unwrap_or(f64::NAN);
        }
    }
    for s in &mut spacing {
        *s = s.abs();
        if !s.is_finite() || *s == 0.0 {
            *s = 1.0;
        }
    }

    Ok(spacing)
}

/// The voxel-to-world affine of a file with a `space` and `space directions` (in RAS+), the
/// space named and whether it is anatomical; `None` without them.
#[allow(clippy::type_complexity)]
fn affine_of(
    path: &Path,
    f: &Fields,
    axes: [usize; 3],
) -> Result<Option<([DVec3; 3], DVec3, String, bool)>> {
    Ok(match &f.space {
        Some((n, line, name)) if !f.direction_vectors.is_empty() => {
            let (to_ras, anatomical) = space_frame(name).ok_or_else(|| {
                bad_line(
                    path,
                    *n,
                    line,
                    "unknown space; NRRD names right-anterior-superior (RAS), \
                     left-anterior-superior (LAS), left-posterior-superior (LPS), their -time \
                     forms, scanner-xyz, 3D-right-handed and 3D-left-handed",
                )
            })?;
            let (dn, dline, _) = f.directions.as_ref().expect("vectors come with their line");
            let vector = |v: &[f64]| -> Option<DVec3> {
                (v.len() >= 3).then(|| to_ras * DVec3::new(v[0], v[1], v[2]))
            };
            let columns = axes.map(|a| f.direction_vectors.get(a).cloned().flatten());
            let columns = columns.map(|c| c.as_deref().and_then(vector));
            let [Some(c0), Some(c1), Some(c2)] = columns else {
                return Err(bad_line(
                    path,
                    *dn,
                    dline,
                    "each spatial axis needs a direction vector of at least 3 numbers (`none` \
                     only for a non-spatial axis)",
                ));
            };
            let origin = match &f.space_origin {
                Some((on, oline, o)) => vector(o).ok_or_else(|| {
                    bad_line(
                        path,
                        *on,
                        oline,
                        "the space origin needs at least 3 numbers",
                    )
                })?,
                None => DVec3::ZERO,
            };
            let source = format!("NRRD space {name}");
            Some(([c0, c1, c2], origin, source, anatomical))
        }
        _ => None,
    })
}

/// A NRRD `space`: the matrix that takes its coordinates to RAS+ (LPS negates x and y, LAS
/// negates x), and whether its axes are the patient's; `None` for an unknown name.
fn space_frame(name: &str) -> Option<(DMat3, bool)> {
    let name = name.strip_suffix("-time").unwrap_or(name);
    let diag = |x: f64, y: f64| DMat3::from_diagonal(DVec3::new(x, y, 1.0));
    match name {
        "right-anterior-superior" | "ras" | "rast" => Some((diag(1.0, 1.0), true)),
        "left-anterior-superior" | "las" | "last" => Some((diag(-1.0, 1.0), true)),
        "left-posterior-superior" | "lps" | "lpst" => Some((diag(-1.0, -1.0), true)),
        "scanner-xyz" | "3d-right-handed" => Some((DMat3::IDENTITY, false)),
        // A left-handed frame into a right-handed one: z turned round.
        "3d-left-handed" => Some((DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)), false)),
        _ => None,
    }
}

/// `(1,0,0) (0,2,0) none` -> the vectors, `None` for `none`.
fn parse_directions(value: &str) -> Option<Vec<Option<Vec<f64>>>> {
    let mut out = Vec::new();
    let mut rest = value.trim();
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix('(') {
            let close = after.find(')')?;
            let inner = after.get(..close)?;
            let v = inner
                .split(',')
                .map(|c| c.trim().parse::<f64>().ok())
                .collect::<Option<Vec<f64>>>()?;
            if v.is_empty() {
                return None;
            }
            out.push(Some(v));
            rest = after.get(close + 1..)?.trim_start();
        } else if rest.len() >= 4 && rest.get(..4)?.eq_ignore_ascii_case("none") {
            out.push(None);
            rest = rest.get(4..)?.trim_start();
        } else {
            return None;
        }
    }
    Some(out)
}

/// Skips `n` lines of `r`, returning the bytes skipped.
fn skip_lines(r: &mut impl BufRead, n: u64, path: &Path) -> Result<u64> {
    let mut skipped = 0u64;
    for _ in 0..n {
        let mut sink = Vec::new();
        // Bound each line so that a file without newlines cannot fill memory.
        let got = r
            .take(MAX_HEADER_BYTES)
            .read_until(b'\n', &mut sink)
            .map_err(|e| Error::io(path, e))?;
        if got == 0 {
            return Err(bad(
                path,
                format!(
                    "`line skip: {n}` skips past the end of the data file; correct the line skip"
                ),
            ));
        }
        skipped += got as u64;
    }
    Ok(skipped)
}

/// Reads a NRRD volume (`.nrrd` with attached data, or `.nhdr` with a `data file:`).
pub fn read_nrrd(path: &Path) -> Result<Volume> {
    read_nrrd_with(path, NonFinite::Refuse, None, true)
}

/// [`read_nrrd`] with non-finite voxels refused or mapped by `non_finite` (`--nan`), and of a
/// 4D file the volume at index `timepoint` along its non-spatial axis (`--timepoint`; `None`
/// refuses a file holding more than one, naming the flag), placed in the world by its `space`,
/// `space directions` and `space origin` when `orientation` is true ([`crate::data::orientation`];
/// false is `--orientation ignore`: index × spacing).
pub fn read_nrrd_with(
    path: &Path,
    non_finite: NonFinite,
    timepoint: Option<usize>,
    orientation: bool,
) -> Result<Volume> {
    let h = read_header(path)?;
    let volume = read_voxels(path, &h, non_finite, timepoint)?;
    match placement_of(path, &h, orientation) {
        Some(p) => p.apply(volume),
        None => Ok(volume),
    }
}

/// The placement of the file whose header is `h` (its `space`, `space directions` and `space
/// origin`), unless `orientation` is false or it has none.
fn placement_of(path: &Path, h: &Header, orientation: bool) -> Option<Placement> {
    let (columns, origin, source, anatomical) = h.affine.clone().filter(|_| orientation)?;
    Some(Placement {
        columns,
        origin,
        anatomical,
        prefix: source.clone(),
        source,
        path: path.to_path_buf(),
    })
}

/// What [`super::region`] reads of a NRRD file: its header, the sizes and the data's place
/// checked as [`read_nrrd_with`] checks them; raw and gzip data are read in place, ascii data
/// whole.
pub(crate) fn source(path: &Path, timepoint: Option<usize>, orientation: bool) -> Result<Source> {
    let h = read_header(path)?;
    let sizes = sizes_of(path, &h, timepoint)?;
    let what = what_of(&h, sizes.volumes);
    let at = locate(path, &h)?;
    let (start, gzip) = match h.encoding {
        Encoding::Raw => (raw_begin(&h, &at, sizes.expected, &what)?, None),
        Encoding::Gzip => (at.pos, Some(h.byte_skip as u64)),
        Encoding::Ascii => (0, None),
    };
    let (stored_sizes, fourth) = match &h.fourth {
        Some((a, _, _, all)) => (*all, *a),
        None => ([h.dims[0], h.dims[1], h.dims[2], 1].map(|d| d as u64), 3),
    };
    let access = match h.encoding {
        Encoding::Ascii => Access::Whole { bytes: at.file_len },
        _ => Access::Stored(Stored {
            path: at.data_path,
            start,
            gzip,
            sizes: stored_sizes,
            fourth,
            t: sizes.t as u64,
            ty: h.ty,
            big_endian: h.big_endian,
            rescale: None,
            what,
            expected: sizes.expected,
        }),
    };
    Ok(Source {
        dims: h.dims,
        ty: h.ty,
        spacing: h.spacing,
        placement: placement_of(path, &h, orientation),
        time_point: (sizes.t, sizes.volumes as usize),
        access,
    })
}

/// True when the gzip stream from `pos` to the end of the file (`len` bytes) ends in a
/// trailer whose length (ISIZE: the last member's length modulo 2^32) is `total`'s; the
/// reader is left at `pos`. False when it differs or cannot be read, so the caller measures.
fn gzip_trailer_agrees(reader: &mut BufReader<File>, pos: u64, len: u64, total: u64) -> bool {
    if len < pos.saturating_add(18) {
        return false;
    }
    let mut trailer = [0u8; 4];
    let read = reader
        .seek(SeekFrom::Start(len - 4))
        .and_then(|_| reader.read_exact(&mut trailer));
    let back = reader.seek(SeekFrom::Start(pos));
    read.is_ok() && back.is_ok() && u32::from_le_bytes(trailer) as u64 == total & 0xFFFF_FFFF
}

/// The sizes of the file whose header is `h` as `--timepoint` reads it: one volume's voxels
/// and bytes, how many volumes the file holds, the one read, and every volume's voxels and
/// bytes (all checked against the volume limit: a 4D file is read whole).
pub(crate) struct Sizes {
    pub(crate) volumes: u64,
    pub(crate) t: usize,
    pub(crate) count: usize,
    pub(crate) expected: u64,
    pub(crate) expected3: u64,
}

fn sizes_of(path: &Path, h: &Header, timepoint: Option<usize>) -> Result<Sizes> {
    let (count3, expected3) = checked_sizes(h.dims.map(|d| d as u64), h.ty)?;
    // A 4D file is read whole, then its volume picked out (its axis may be any of the four).
    let volumes = h.fourth.as_ref().map_or(1, |f| f.1);
    let t = match &h.fourth {
        Some((a, n, kind, _)) => {
            super::time_point(path, timepoint, *n, &format!("axis {a} (kind {kind})"))?
        }
        None => super::time_point(path, timepoint, 1, "")?,
    };
    // The whole file is read: all its volumes must fit the volume limit, checked before any
    // allocation (as one volume `volumes` times as deep).
    let (count, expected) = if volumes > 1 {
        let d = h.dims.map(|d| d as u64);
        let deep = d[2].checked_mul(volumes).ok_or_else(|| Error::BadHeader {
            path: path.to_path_buf(),
            reason: format!(
                "{volumes} volumes of {} slices overflow a 64-bit size",
                d[2]
            ),
        })?;
        checked_sizes([d[0], d[1], deep], h.ty)?
    } else {
        (count3, expected3)
    };
    Ok(Sizes {
        volumes,
        t,
        count,
        expected,
        expected3,
    })
}

/// The data described in messages: `2 volumes of 4x3x2 uint16 voxels of 2 byte(s), raw encoding`.
fn what_of(h: &Header, volumes: u64) -> String {
    let what = if volumes > 1 {
        format!("{volumes} volumes of ")
    } else {
        String::new()
    };
    format!(
        "{what}{}, {:?} encoding",
        describe(h.dims, h.ty),
        h.encoding
    )
    .to_lowercase()
}

/// The data of a file, opened: the file holding them, a reader past the header (of an
/// attached file) and the `line skip`, where that reader stands and the file's length.
struct Located {
    data_path: PathBuf,
    reader: BufReader<File>,
    pos: u64,
    file_len: u64,
}

/// Opens the data of the file whose header is `h` (attached, or the detached data file, which
/// must be a regular file) and skips the header's `line skip`.
fn locate(path: &Path, h: &Header) -> Result<Located> {
    // Where the data lives.
    let (data_path, start) = match &h.data_file {
        Some(f) => {
            let dir = path.parent().unwrap_or(Path::new(""));
            (dir.join(f), 0u64)
        }
        None => (path.to_path_buf(), h.header_len),
    };
    if h.data_file.is_some() {
        // A detached data file must be a regular file: say what it is otherwise.
        if let Ok(meta) = std::fs::metadata(&data_path) {
            if !meta.is_file() {
                let what = if meta.is_dir() {
                    "it is a directory".to_string()
                } else {
                    super::special_name(&meta)
                };
                return Err(Error::BadHeader {
                    path: path.to_path_buf(),
                    reason: format!(
                        "its data file {} cannot be read: {what}, not a regular file; correct \
                         the header's `data file:` line",
                        data_path.display()
                    ),
                });
            }
        }
    }
    let mut file = super::open_nonblocking(&data_path).map_err(|e| {
        if h.data_file.is_some() {
            Error::DataFile {
                header: path.to_path_buf(),
                data: data_path.clone(),
                source: e,
            }
        } else {
            Error::io(path, e)
        }
    })?;
    let file_len = file.metadata().map_err(|e| Error::io(&data_path, e))?.len();
    file.seek(SeekFrom::Start(start))
        .map_err(|e| Error::io(&data_path, e))?;
    let mut reader = BufReader::new(file);
    let skipped = skip_lines(&mut reader, h.line_skip, &data_path)?;
    Ok(Located {
        data_path,
        reader,
        pos: start + skipped,
        file_len,
    })
}

/// Where the `expected` bytes of raw-encoded data begin (`byte skip` past the line skip, or
/// for `-1` the last bytes of the file), checked to be exactly the rest of the file.
fn raw_begin(h: &Header, at: &Located, expected: u64, what: &str) -> Result<u64> {
    let (pos, file_len) = (at.pos, at.file_len);
    let begin = if h.byte_skip == -1 {
        // The data are the last `expected` bytes of the file.
        file_len.checked_sub(expected).filter(|&b| b >= pos)
    } else {
        pos.checked_add(h.byte_skip as u64)
    };
    let available = file_len.saturating_sub(begin.unwrap_or(file_len));
    match begin.filter(|_| available == expected) {
        Some(begin) => Ok(begin),
        None => {
            let actual = if h.byte_skip == -1 {
                file_len.saturating_sub(pos)
            } else {
                available
            };
            Err(Error::SizeMismatch {
                path: at.data_path.clone(),
                expected,
                actual,
                what: what.to_string(),
            })
        }
    }
}

/// The voxels of the file whose header is `h`.
fn read_voxels(
    path: &Path,
    h: &Header,
    non_finite: NonFinite,
    timepoint: Option<usize>,
) -> Result<Volume> {
    let Sizes {
        volumes,
        t,
        count,
        expected,
        expected3,
    } = sizes_of(path, h, timepoint)?;
    // The file's bytes (every volume of a 4D file, and the one picked out of them) are held
    // beside the decoded voxels.
    let loading = if volumes > 1 {
        expected + expected3
    } else {
        expected
    };
    crate::io::plan::check_plan(h.dims, h.ty, loading)?;
    let what = what_of(h, volumes);
    let pick = |bytes: Vec<u8>| match &h.fourth {
        Some((a, _, _, sizes)) if volumes > 1 => pick_volume(&bytes, *sizes, *a, t, h.ty.size()),
        _ => bytes,
    };
    let at = locate(path, h)?;
    let raw_start = match h.encoding {
        Encoding::Raw => raw_begin(h, &at, expected, &what)?,
        _ => 0,
    };
    let Located {
        data_path,
        mut reader,
        pos,
        file_len,
    } = at;
    let bytes = match h.encoding {
        Encoding::Raw => {
            let mut file = reader.into_inner();
            file.seek(SeekFrom::Start(raw_start))
                .map_err(|e| Error::io(&data_path, e))?;
            read_exactly(BufReader::new(file), expected, &data_path, &what)?
        }
        Encoding::Gzip => {
            let skip = h.byte_skip as u64;
            let total = skip.saturating_add(expected);
            // The stream's length is checked before any voxel is kept: by the trailer's
            // length (of a one-member stream), else by inflating into nothing. A small file
            // that announces gigabytes is refused without holding them.
            if !gzip_trailer_agrees(&mut reader, pos, file_len, total) {
                let counted = std::io::copy(
                    &mut MultiGzDecoder::new(&mut reader).take(total.saturating_add(1)),
                    &mut std::io::sink(),
                )
                .map_err(|e| Error::io(&data_path, e))?;
                if counted != total {
                    return Err(Error::SizeMismatch {
                        path: data_path,
                        expected,
                        actual: counted.saturating_sub(skip),
                        what: if counted > total {
                            format!("{what}; the data goes on past the expected end")
                        } else {
                            format!("{what}; the decompressed data end there")
                        },
                    });
                }
                reader
                    .seek(SeekFrom::Start(pos))
                    .map_err(|e| Error::io(&data_path, e))?;
            }
            let mut dec = MultiGzDecoder::new(reader);
            skip_bytes(
                &mut dec,
                skip,
                expected,
                &data_path,
                &what,
                "decompressed data end",
            )?;
            read_exactly(dec, expected, &data_path, &what)?
        }
        Encoding::Ascii => {
            let skip = h.byte_skip as u64;
            skip_bytes(&mut reader, skip, expected, &data_path, &what, "file ends")?;
            let data = read_ascii(reader, h.ty, count, &data_path, &what)?;
            let data = if volumes > 1 {
                VoxelData::from_bytes(h.ty, &pick(data.to_bytes(false)), false)
            } else {
                data
            };
            return Ok(super::volume_mapping(h.dims, h.spacing, data, non_finite)?
                .with_time_point(t, volumes as usize));
        }
    };
    Ok(volume_from_bytes(
        h.dims,
        h.spacing,
        h.ty,
        pick(bytes),
        h.big_endian,
        non_finite,
    )?
    .with_time_point(t, volumes as usize))
}

/// Volume `t` along axis `axis` of 4D data of `sizes` (axis 0 fastest) with elements of `size`
/// bytes: the other three axes in their order.
fn pick_volume(bytes: &[u8], sizes: [u64; 4], axis: usize, t: usize, size: usize) -> Vec<u8> {
    let n = sizes.map(|s| s as usize);
    let stride = [1, n[0], n[0] * n[1], n[0] * n[1] * n[2]];
    let o: Vec<usize> = (0..4).filter(|&a| a != axis).collect();
    let mut out = Vec::with_capacity(n[o[0]] * n[o[1]] * n[o[2]] * size);
    for k in 0..n[o[2]] {
        for j in 0..n[o[1]] {
            let row = t * stride[axis] + j * stride[o[1]] + k * stride[o[2]];
            for i in 0..n[o[0]] {
                let e = row + i * stride[o[0]];
                out.extend_from_slice(&bytes[e * size..(e + 1) * size]);
            }
        }
    }
    out
}

/// Reads `count` whitespace-separated numbers of type `ty`.
fn read_ascii(
    r: impl BufRead,
    ty: VoxelType,
    count: usize,
    path: &Path,
    what: &str,
) -> Result<VoxelData> {
    let mut data = match ty {
        VoxelType::U8 => VoxelData::U8(Vec::with_capacity(count.min(1 << 20))),
        VoxelType::U16 => VoxelData::U16(Vec::with_capacity(count.min(1 << 20))),
        VoxelType::I16 => VoxelData::I16(Vec::with_capacity(count.min(1 << 20))),
        VoxelType::F32 => VoxelData::F32(Vec::with_capacity(count.min(1 << 20))),
    };
    let size = ty.size() as u64;
    let mismatch = |found: u64| Error::SizeMismatch {
        path: path.to_path_buf(),
        expected: count as u64 * size,
        actual: found * size,
        what: format!("{what}; {found} values found, {count} needed"),
    };
    let mut token = Vec::new();
    let push = |token: &[u8], data: &mut VoxelData| -> Result<()> {
        if data.len() >= count {
            return Err(mismatch(count as u64 + 1));
        }
        let index = data.len();
        let bad_value = || {
            bad(
                path,
                format!(
                    "ascii value `{}` of voxel {index} is not a valid {ty}; correct the data",
                    String::from_utf8_lossy(token)
                ),
            )
        };
        let s = std::str::from_utf8(token).map_err(|_| bad_value())?;
        match data {
            VoxelData::U8(v) => v.push(s.parse().map_err(|_| bad_value())?),
            VoxelData::U16(v) => v.push(s.parse().map_err(|_| bad_value())?),
            VoxelData::I16(v) => v.push(s.parse().map_err(|_| bad_value())?),
            VoxelData::F32(v) => v.push(s.parse().map_err(|_| bad_value())?),
        }
        Ok(())
    };
    for byte in r.bytes() {
        let b = byte.map_err(|e| Error::io(path, e))?;
        if b.is_ascii_whitespace() || b == b',' {
            if !token.is_empty() {
                push(&token, &mut data)?;
                token.clear();
            }
        } else {
            if token.len() > 64 {
                return Err(bad(
                    path,
                    format!(
                        "ascii value of voxel {} is longer than 64 characters; correct the data",
                        data.len()
                    ),
                ));
            }
            token.push(b);
        }
    }
    if !token.is_empty() {
        push(&token, &mut data)?;
    }
    if data.len() != count {
        return Err(mismatch(data.len() as u64));
    }
    Ok(data)
}

fn nrrd_type(ty: VoxelType) -> &'static str {
    match ty {
        VoxelType::U8 => "uint8",
        VoxelType::U16 => "uint16",
        VoxelType::I16 => "int16",
        VoxelType::F32 => "float",
    }
}

/// Writes a NRRD; `detached` writes `X.nhdr` + `X.raw` (or .raw.gz) beside it; `gzip` uses encoding gzip.
///
/// The header goes to `path` as given (name it `X.nhdr` when detached, `X.nrrd` otherwise); a
/// detached header names its data file relative to itself. Data are little-endian. Each file is
/// written whole or not at all.
pub fn write_nrrd(path: &Path, vol: &Volume, detached: bool, gzip: bool) -> Result<()> {
    let [nx, ny, nz] = vol.dims();
    let [sx, sy, sz] = vol.spacing();
    // An oriented volume keeps its place: a RAS space, one direction per axis and the origin.
    let geometry = match vol.orientation() {
        Some(o) => {
            let v = |p: DVec3| format!("({:?},{:?},{:?})", p.x, p.y, p.z);
            let r = o.rotation();
            let space = if o.is_anatomical() {
                "right-anterior-superior"
            } else {
                "3D-right-handed"
            };
            format!(
                "space: {space}\nspace directions: {} {} {}\nspace origin: {}\n",
                v(r.col(0) * sx),
                v(r.col(1) * sy),
                v(r.col(2) * sz),
                v(o.origin())
            )
        }
        None => format!("spacings: {sx:?} {sy:?} {sz:?}\n"),
    };
    let mut header = format!(
        "NRRD0004\n# written by sampar\ntype: {}\ndimension: 3\nsizes: {nx} {ny} {nz}\n\
         {geometry}endian: little\nencoding: {}\n",
        nrrd_type(vol.voxel_type()),
        if gzip { "gzip" } else { "raw" },
    );
    let bytes = vol.data().to_bytes(false);
    let write_data = |w: &mut std::io::BufWriter<File>| {
        if gzip {
            write_gzip(w, &bytes)
        } else {
            w.write_all(&bytes)
        }
    };
    if detached {
        let stem = path
            .file_stem()
            .ok_or_else(|| Error::Output {
                path: path.to_path_buf(),
                reason: "the path names no file; give a file name like X.nhdr".into(),
            })?
            .to_string_lossy()
            .into_owned();
        let data_name = format!("{stem}{}", if gzip { ".raw.gz" } else { ".raw" });
        let data_path = path.with_file_name(&data_name);
        if data_path == path {
            return Err(Error::Output {
                path: path.to_path_buf(),
                reason: "a detached header cannot have the name of its data file; name it X.nhdr"
                    .into(),
            });
        }
        header.push_str(&format!("data file: {data_name}\n"));
        crate::output::write_atomically(&data_path, write_data)?;
        crate::output::write_atomically(path, |w| w.write_all(header.as_bytes()))
    } else {
        header.push('\n');
        crate::output::write_atomically(path, |w| {
            w.write_all(header.as_bytes())?;
            write_data(w)
        })
    }
}

/// Skips the header's `byte skip` of a data stream; a stream that ends first is a size
/// mismatch (`ends` says what ended: the file, or the decompressed data).
fn skip_bytes(
    reader: &mut impl Read,
    skip: u64,
    expected: u64,
    path: &Path,
    what: &str,
    ends: &str,
) -> Result<()> {
    let got = std::io::copy(&mut reader.take(skip), &mut std::io::sink())
        .map_err(|e| Error::io(path, e))?;
    if got != skip {
        return Err(Error::SizeMismatch {
            path: path.to_path_buf(),
            expected,
            actual: 0,
            what: format!("{what}; the {ends} within the byte skip of {skip}"),
        });
    }
    Ok(())
}
