//! Typed scalar volumes: `nx x ny x nz` voxels, `x` fastest, with a spacing per axis.
//!
//! Voxel `(i, j, k)` sits at world `(i*sx, j*sy, k*sz)` (`docs/conventions.md`).

use glam::DVec3;

use crate::data::orientation::{self, Orientation};
use crate::{Error, Result};

/// The smallest and largest spacing a volume may have, in world units per voxel: beyond them
/// the world box of a large volume, or products of lengths, leave `f64`'s comfortable range.
pub const MIN_SPACING: f64 = 1e-30;
/// See [`MIN_SPACING`].
pub const MAX_SPACING: f64 = 1e30;

/// A voxel's scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VoxelType {
    /// Unsigned 8 bits.
    U8,
    /// Unsigned 16 bits.
    U16,
    /// Signed 16 bits (CT in Hounsfield units).
    I16,
    /// 32-bit float.
    F32,
}

impl VoxelType {
    /// Size of one voxel in bytes.
    pub fn size(self) -> usize {
        match self {
            VoxelType::U8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            VoxelType::F32 => 4,
        }
    }

    /// The short name used on the command line and in file names (`u8`, `u16`, `i16`, `f32`).
    pub fn name(self) -> &'static str {
        match self {
            VoxelType::U8 => "u8",
            VoxelType::U16 => "u16",
            VoxelType::I16 => "i16",
            VoxelType::F32 => "f32",
        }
    }

    /// All four types, for tests and listings.
    pub const ALL: [VoxelType; 4] = [
        VoxelType::U8,
        VoxelType::U16,
        VoxelType::I16,
        VoxelType::F32,
    ];
}

impl std::fmt::Display for VoxelType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for VoxelType {
    type Err = Error;
    /// Accepts the short names and the common long ones (`uint8`, `uint16`, `int16`, `float32`,
    /// `float`, `uchar`, `ushort`, `short`).
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "u8" | "uint8" | "uchar" | "unsigned char" | "uint8_t" => Ok(VoxelType::U8),
            "u16" | "uint16" | "ushort" | "unsigned short" | "uint16_t" => Ok(VoxelType::U16),
            "i16" | "int16" | "short" | "signed short" | "int16_t" => Ok(VoxelType::I16),
            "f32" | "float32" | "float" => Ok(VoxelType::F32),
            _ => Err(Error::UnknownDtype(s.to_string())),
        }
    }
}

/// The voxels themselves, in one of the four scalar types.
#[derive(Clone, Debug, PartialEq)]
pub enum VoxelData {
    /// Unsigned 8-bit voxels.
    U8(Vec<u8>),
    /// Unsigned 16-bit voxels.
    U16(Vec<u16>),
    /// Signed 16-bit voxels.
    I16(Vec<i16>),
    /// 32-bit float voxels.
    F32(Vec<f32>),
}

impl VoxelData {
    /// The scalar type.
    pub fn voxel_type(&self) -> VoxelType {
        match self {
            VoxelData::U8(_) => VoxelType::U8,
            VoxelData::U16(_) => VoxelType::U16,
            VoxelData::I16(_) => VoxelType::I16,
            VoxelData::F32(_) => VoxelType::F32,
        }
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        match self {
            VoxelData::U8(v) => v.len(),
            VoxelData::U16(v) => v.len(),
            VoxelData::I16(v) => v.len(),
            VoxelData::F32(v) => v.len(),
        }
    }

    /// True when there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Voxel `index` as `f32` (exact for every type: u16 and i16 fit in f32's 24-bit mantissa).
    #[inline]
    pub fn get_f32(&self, index: usize) -> f32 {
        match self {
            VoxelData::U8(v) => v[index] as f32,
            VoxelData::U16(v) => v[index] as f32,
            VoxelData::I16(v) => v[index] as f32,
            VoxelData::F32(v) => v[index],
        }
    }

    /// All voxels converted to `f32` (exactly, see [`VoxelData::get_f32`]).
    pub fn to_f32(&self) -> Vec<f32> {
        match self {
            VoxelData::U8(v) => v.iter().map(|&x| x as f32).collect(),
            VoxelData::U16(v) => v.iter().map(|&x| x as f32).collect(),
            VoxelData::I16(v) => v.iter().map(|&x| x as f32).collect(),
            VoxelData::F32(v) => v.clone(),
        }
    }

    /// Decodes `bytes` (exactly `count * size` of them) into voxels of type `ty`.
    pub fn from_bytes(ty: VoxelType, bytes: &[u8], big_endian: bool) -> VoxelData {
        macro_rules! decode {
            ($t:ty, $n:expr, $variant:ident) => {{
                let v: Vec<$t> = bytes
                    .chunks_exact($n)
                    .map(|c| {
                        let a: [u8; $n] = c.try_into().expect("chunk size");
                        if big_endian {
                            <$t>::from_be_bytes(a)
                        } else {
                            <$t>::from_le_bytes(a)
                        }
                    })
                    .collect();
                VoxelData::$variant(v)
            }};
        }
        match ty {
            VoxelType::U8 => VoxelData::U8(bytes.to_vec()),
            VoxelType::U16 => decode!(u16, 2, U16),
            VoxelType::I16 => decode!(i16, 2, I16),
            VoxelType::F32 => decode!(f32, 4, F32),
        }
    }

    /// Encodes the voxels as bytes in the given byte order (the inverse of [`VoxelData::from_bytes`]).
    pub fn to_bytes(&self, big_endian: bool) -> Vec<u8> {
        macro_rules! encode {
            ($v:expr) => {
                $v.iter()
                    .flat_map(|x| {
                        if big_endian {
                            x.to_be_bytes().to_vec()
                        } else {
                            x.to_le_bytes().to_vec()
                        }
                    })
                    .collect()
            };
        }
        match self {
            VoxelData::U8(v) => v.clone(),
            VoxelData::U16(v) => encode!(v),
            VoxelData::I16(v) => encode!(v),
            VoxelData::F32(v) => encode!(v),
        }
    }
}

/// Checks `dims` and returns the voxel count; errors on a zero dimension, an overflowing product,
/// or a volume over the memory limit (`memory.rs`). Call it before allocating anything of that
/// size.
pub fn checked_voxel_count(dims: [u64; 3], ty: VoxelType) -> Result<usize> {
    if dims.contains(&0) {
        return Err(Error::InvalidDims {
            dims: dims.to_vec(),
            reason: "every dimension must be at least 1".into(),
        });
    }
    let count = (dims[0] as u128)
        .checked_mul(dims[1] as u128)
        .and_then(|c| c.checked_mul(dims[2] as u128));
    let Some(count) = count.filter(|&c| c <= usize::MAX as u128 && c <= u64::MAX as u128) else {
        return Err(Error::InvalidDims {
            dims: dims.to_vec(),
            reason: "the voxel count overflows".into(),
        });
    };
    let bytes = count * ty.size() as u128;
    let too_large = |limit: String| Error::TooLarge {
        dims: dims.map(|d| d as usize),
        dtype: ty.name(),
        bytes,
        limit,
    };
    match crate::memory::user_max_voxels() {
        Some(n) if count > n as u128 => {
            return Err(too_large(format!(
                "{n} voxels (--max-voxels or SAMPAR_MAX_VOXELS); raise it if the machine has \
                 the memory"
            )))
        }
        Some(_) => {}
        None => {
            let max = crate::memory::max_volume_bytes();
            if bytes > max as u128 {
                let (mem, source) = crate::memory::limit();
                return Err(too_large(format!(
                    "{max} bytes, {:.0} % of {source} ({mem} bytes), which a render needs \
                     about 2.5 times its volume of; crop or downsample the data, or raise the \
                     limit with --max-voxels N (or SAMPAR_MAX_VOXELS)",
                    crate::memory::VOLUME_SHARE * 100.0
                )));
            }
        }
    }
    Ok(count as usize)
}

/// A scalar volume: dimensions, spacing and typed voxels, `x` fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    dims: [usize; 3],
    spacing: [f64; 3],
    data: VoxelData,
    /// Non-finite voxels a reader mapped by `--nan` ([`NonFinite`]) before making the volume.
    non_finite_mapped: u64,
    /// The volume's index along a 4D file's fourth (non-spatial) axis, and how many volumes
    /// that axis holds (`--timepoint`; `(0, 1)` for a 3D file).
    time_point: (usize, usize),
    /// Where the file placed the volume in the patient's world (`None`: world = native, index ×
    /// spacing).
    orientation: Option<Orientation>,
}

/// What to do with NaN and infinities in a float volume (`--nan`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum NonFinite {
    /// Refuse the volume, naming the first such voxel (the default).
    #[default]
    Refuse,
    /// Map them to this value.
    Value(f32),
    /// Map them to the least finite voxel.
    Min,
    /// Map them to the greatest finite voxel.
    Max,
}

impl NonFinite {
    /// Parses `min`, `max` or a finite number.
    pub fn parse(s: &str) -> Result<NonFinite> {
        match s.to_ascii_lowercase().as_str() {
            "min" => Ok(NonFinite::Min),
            "max" => Ok(NonFinite::Max),
            t => match t.parse::<f32>() {
                Ok(v) if v.is_finite() => Ok(NonFinite::Value(v)),
                _ => Err(Error::InvalidSetting(format!(
                    "--nan {s:?}: say min, max or a finite number to map NaN and infinities to"
                ))),
            },
        }
    }

    /// Maps the non-finite voxels of `data` by this rule and returns how many there were
    /// (`Refuse` leaves them for [`Volume::new`] to refuse). Integer data has none.
    pub fn apply(self, data: &mut VoxelData) -> Result<u64> {
        let VoxelData::F32(v) = data else {
            return Ok(0);
        };
        let finite = || v.iter().copied().filter(|x| x.is_finite());
        let to = match self {
            NonFinite::Refuse => return Ok(0),
            NonFinite::Value(x) => x,
            NonFinite::Min => finite().fold(f32::INFINITY, f32::min),
            NonFinite::Max => finite().fold(f32::NEG_INFINITY, f32::max),
        };
        if !to.is_finite() {
            return Err(Error::InvalidSetting(
                "--nan min or max: the volume has no finite voxel to take the value from; give \
                 --nan VALUE (a number)"
                    .into(),
            ));
        }
        let mut n = 0;
        for x in v.iter_mut().filter(|x| !x.is_finite()) {
            *x = to;
            n += 1;
        }
        Ok(n)
    }
}

impl Volume {
    /// How many NaN or infinite voxels the reader mapped by `--nan` (0 when none, or when the
    /// volume was not read with a mapping rule).
    pub fn non_finite_mapped(&self) -> u64 {
        self.non_finite_mapped
    }

    /// Records the voxels a reader mapped.
    pub fn with_non_finite_mapped(mut self, n: u64) -> Volume {
        self.non_finite_mapped = n;
        self
    }

    /// Which volume of its file this is: `(index, count)` along a 4D file's fourth axis
    /// (`--timepoint`), `(0, 1)` for a 3D file.
    pub fn time_point(&self) -> (usize, usize) {
        self.time_point
    }

    /// Records which volume of a 4D file this is.
    pub(crate) fn with_time_point(mut self, index: usize, count: usize) -> Volume {
        self.time_point = (index, count);
        self
    }

    /// Where the file placed the volume in the patient's world ([`crate::data::orientation`]);
    /// `None` when world = native (index × spacing).
    pub fn orientation(&self) -> Option<&Orientation> {
        self.orientation.as_ref()
    }

    /// The volume placed by `orientation` (or in its native frame, `None`).
    pub fn with_orientation(mut self, orientation: Option<Orientation>) -> Volume {
        self.orientation = orientation;
        self
    }

    /// This volume placed in the world by a file's voxel-to-world affine: `columns[a]` is the
    /// world step of one voxel along index axis `a` and `origin` the world position of voxel
    /// `(0, 0, 0)` ([`crate::data::orientation`]).
    ///
    /// The spacing becomes the column lengths; a reflection is removed by reversing the voxels
    /// along x. The error says what is wrong with the affine; the reader adds the file's name
    /// and the way out (`--orientation ignore`).
    pub fn oriented(
        self,
        columns: [DVec3; 3],
        origin: DVec3,
        anatomical: bool,
        source: &str,
    ) -> std::result::Result<Volume, String> {
        // Step 1: the spacing, from the column lengths (steps 2 and 3 are the orientation's).
        if !origin.is_finite() || columns.iter().any(|c| !c.is_finite()) {
            return Err("its affine holds a non-finite number".into());
        }
        let spacing = columns.map(|c| c.length());
        if let Some(a) = (0..3).find(|&a| !(MIN_SPACING..=MAX_SPACING).contains(&spacing[a])) {
            return Err(format!(
                "its voxel axis {a} has length {} in the world; a voxel's step must be between \
                 {MIN_SPACING:e} and {MAX_SPACING:e}",
                spacing[a]
            ));
        }
        let (orientation, reflected) =
            orientation::from_affine(columns, spacing, origin, self.dims[0], anatomical, source)?;
        let volume = if reflected { self.reversed_x() } else { self };
        volume
            .respaced(spacing)
            .map(|v| v.with_orientation(Some(orientation)))
            .map_err(|e| e.to_string())
    }

    /// The same volume with each row of voxels reversed along x.
    fn reversed_x(self) -> Volume {
        let nx = self.dims[0];
        let (dims, spacing) = (self.dims, self.spacing);
        let (mapped, (t, count)) = (self.non_finite_mapped, self.time_point);
        let mut data = self.data;
        match &mut data {
            VoxelData::U8(v) => v.chunks_mut(nx).for_each(<[u8]>::reverse),
            VoxelData::U16(v) => v.chunks_mut(nx).for_each(<[u16]>::reverse),
            VoxelData::I16(v) => v.chunks_mut(nx).for_each(<[i16]>::reverse),
            VoxelData::F32(v) => v.chunks_mut(nx).for_each(<[f32]>::reverse),
        }
        Volume::new(dims, spacing, data)
            .expect("the same voxels, reordered")
            .with_non_finite_mapped(mapped)
            .with_time_point(t, count)
    }

    /// The same voxels with another spacing (checked as by [`Volume::new`]), keeping what the
    /// reader recorded (its orientation's rotation and origin too).
    pub fn respaced(self, spacing: [f64; 3]) -> Result<Volume> {
        let (n, (t, count)) = (self.non_finite_mapped, self.time_point);
        let orientation = self.orientation;
        Ok(Volume::new(self.dims, spacing, self.data)?
            .with_non_finite_mapped(n)
            .with_time_point(t, count)
            .with_orientation(orientation))
    }

    /// Makes a volume, checking that the data fills `dims` exactly, that spacings are finite and
    /// positive, and that a float volume holds no NaN or infinity.
    pub fn new(dims: [usize; 3], spacing: [f64; 3], data: VoxelData) -> Result<Volume> {
        let count = checked_voxel_count(dims.map(|d| d as u64), data.voxel_type())?;
        if data.len() != count {
            return Err(Error::InvalidDims {
                dims: dims.map(|d| d as u64).to_vec(),
                reason: format!("they need {count} voxels but {} were given", data.len()),
            });
        }
        if spacing
            .iter()
            .any(|s| !(MIN_SPACING..=MAX_SPACING).contains(s))
        {
            return Err(Error::InvalidSpacing(spacing));
        }
        if let VoxelData::F32(v) = &data {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                let (i, j, k) = (
                    index % dims[0],
                    index / dims[0] % dims[1],
                    index / (dims[0] * dims[1]),
                );
                return Err(Error::NonFinite {
                    i,
                    j,
                    k,
                    value: v[index],
                });
            }
        }
        Ok(Volume {
            dims,
            spacing,
            data,
            non_finite_mapped: 0,
            time_point: (0, 1),
            orientation: None,
        })
    }

    /// Makes an `f32` volume by evaluating `f(i, j, k)` at every voxel.
    pub fn from_fn_f32(
        dims: [usize; 3],
        spacing: [f64; 3],
        f: impl Fn(usize, usize, usize) -> f32 + Sync,
    ) -> Result<Volume> {
        let count = checked_voxel_count(dims.map(|d| d as u64), VoxelType::F32)?;
        let mut v = Vec::with_capacity(count);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    v.push(f(i, j, k));
                }
            }
        }
        Volume::new(dims, spacing, VoxelData::F32(v))
    }

    /// `nx, ny, nz`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// World distance between voxel centres along each axis.
    pub fn spacing(&self) -> [f64; 3] {
        self.spacing
    }

    /// The voxels.
    pub fn data(&self) -> &VoxelData {
        &self.data
    }

    /// Consumes the volume, returning its voxels.
    pub fn into_data(self) -> VoxelData {
        self.data
    }

    /// The scalar type.
    pub fn voxel_type(&self) -> VoxelType {
        self.data.voxel_type()
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Never true: a volume has at least one voxel.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Linear index of voxel `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Voxel `(i, j, k)` as `f32`.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data.get_f32(self.index(i, j, k))
    }

    /// The world-space box of voxel centres, `[0, (n-1) s]` per axis: where the field is defined.
    pub fn extent(&self) -> [f64; 3] {
        [0, 1, 2].map(|a| (self.dims[a] - 1) as f64 * self.spacing[a])
    }

    /// The world-space centre of the box of voxel centres.
    pub fn centre(&self) -> [f64; 3] {
        self.extent().map(|e| e * 0.5)
    }

    /// Smallest and largest voxel value (slabs in parallel, each a plain loop over its type).
    pub fn value_range(&self) -> (f64, f64) {
        use rayon::prelude::*;
        fn range<T: Copy + Send + Sync + PartialOrd + Into<f64>>(v: &[T]) -> (f64, f64) {
            v.par_chunks(1 << 16)
                .map(|c| {
                    let (mut lo, mut hi) = (c[0], c[0]);
                    for &x in c {
                        if x < lo {
                            lo = x;
                        }
                        if x > hi {
                            hi = x;
                        }
                    }
                    (lo.into(), hi.into())
                })
                .reduce(
                    || (f64::INFINITY, f64::NEG_INFINITY),
                    |a, b| (a.0.min(b.0), a.1.max(b.1)),
                )
        }
        match &self.data {
            VoxelData::U8(v) => range(v),
            VoxelData::U16(v) => range(v),
            VoxelData::I16(v) => range(v),
            VoxelData::F32(v) => range(v),
        }
    }

    /// A histogram of `bins` equal bins over the value range.
    pub fn histogram(&self, bins: usize) -> Histogram {
        let dims = self.dims();
        self.histogram_of_box(bins, self.value_range(), [0; 3], dims)
    }

    /// The histogram of the voxels of the box `[lo, hi)` in `bins` equal bins over `range`
    /// (a value outside it counts in the nearest end bin). The histograms of boxes that tile
    /// a volume, each over the volume's range, add up to the volume's [`Volume::histogram`]
    /// bin by bin: a sort-last render's ranks make the whole volume's default transfer
    /// function from their bricks.
    pub fn histogram_of_box(
        &self,
        bins: usize,
        (lo, hi): (f64, f64),
        box_lo: [usize; 3],
        box_hi: [usize; 3],
    ) -> Histogram {
        let bins = bins.max(1);
        let mut counts = vec![0u64; bins];
        let width = (hi - lo) / bins as f64;
        let [nx, ny, _] = self.dims();
        for z in box_lo[2]..box_hi[2] {
            for y in box_lo[1]..box_hi[1] {
                for x in box_lo[0]..box_hi[0] {
                    let v = self.data.get_f32(x + nx * (y + ny * z)) as f64;
                    let b = if width > 0.0 {
                        (((v - lo) / width).max(0.0) as usize).min(bins - 1)
                    } else {
                        0
                    };
                    counts[b] += 1;
                }
            }
        }
        Histogram { lo, hi, counts }
    }
}

/// Counts of voxel values in equal bins over `[lo, hi]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// The low end of the first bin.
    pub lo: f64,
    /// The high end of the last bin.
    pub hi: f64,
    /// Voxels per bin.
    pub counts: Vec<u64>,
}

impl Histogram {
    /// The value at the lower edge of bin `b`.
    pub fn bin_start(&self, b: usize) -> f64 {
        self.lo + (self.hi - self.lo) * b as f64 / self.counts.len() as f64
    }

    /// The value below which a fraction `q` of the voxels lie (bin resolution).
    pub fn quantile(&self, q: f64) -> f64 {
        let total: u64 = self.counts.iter().sum();
        let target = (q.clamp(0.0, 1.0) * total as f64).ceil() as u64;
        let mut acc = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            acc += c;
            if acc >= target.max(1) {
                return self.bin_start(b + 1);
            }
        }
        self.hi
    }

    /// Otsu's threshold: the bin edge that best separates the histogram into two classes.
    pub fn otsu_threshold(&self) -> f64 {
        let n = self.counts.len();
        let total: f64 = self.counts.iter().map(|&c| c as f64).sum();
        let sum_all: f64 = self
            .counts
            .iter()
            .enumerate()
            .map(|(b, &c)| b as f64 * c as f64)
            .sum();
        let (mut w0, mut sum0) = (0.0, 0.0);
        let (mut best, mut best_b) = (-1.0, n / 2);
        for b in 0..n.saturating_sub(1) {
            w0 += self.counts[b] as f64;
            sum0 += b as f64 * self.counts[b] as f64;
            let w1 = total - w0;
            if w0 == 0.0 || w1 == 0.0 {
                continue;
            }
            let m0 = sum0 / w0;
            let m1 = (sum_all - sum0) / w1;
            let between = w0 * w1 * (m0 - m1) * (m0 - m1);
            if between > best {
                best = between;
                best_b = b + 1;
            }
        }
        self.bin_start(best_b)
    }
}
