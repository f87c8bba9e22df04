//! Transfer functions: raw scalar value to colour and opacity (`docs/conventions.md`).
//!
//! A transfer function is a list of control points `[value, r, g, b, a]`, sorted by value,
//! interpolated linearly between points and clamped beyond the first and last. Two points may
//! share a value: that is a step, and the function takes the later point's colour at the step
//! (it is right-continuous). `a` is the opacity of a path `unit` world units long, so a step of
//! length `d` has `alpha = 1 - (1 - a)^(d / unit)` ([`opacity_for_length`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::data::volume::Volume;
use crate::{Error, Result};

/// A piecewise-linear transfer function with its opacity unit length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferFunction {
    points: Vec<[f64; 5]>,
    #[serde(default = "default_unit")]
    unit: f64,
    /// `"shade": true` or `false`: whether renders with it are lit (`shade.rs`); `--shade` on
    /// the command line wins. Absent: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shade: Option<bool>,
}

fn default_unit() -> f64 {
    1.0
}

/// The presets shipped in `assets/tf/`, usable by name (`--tf ct-bone`).
const PRESETS: &[(&str, &str)] = &[
    ("blobs", include_str!("../../../../assets/tf/blobs.json")),
    (
        "ct-bone",
        include_str!("../../../../assets/tf/ct-bone.json"),
    ),
    (
        "ct-bone-shaded",
        include_str!("../../../../assets/tf/ct-bone-shaded.json"),
    ),
    (
        "ct-brain",
        include_str!("../../../../assets/tf/ct-brain.json"),
    ),
    (
        "ct-skin",
        include_str!("../../../../assets/tf/ct-skin.json"),
    ),
    (
        "ct-ventricles",
        include_str!("../../../../assets/tf/ct-ventricles.json"),
    ),
    (
        "grey-ramp",
        include_str!("../../../../assets/tf/grey-ramp.json"),
    ),
    ("mri", include_str!("../../../../assets/tf/mri.json")),
    ("shell", include_str!("../../../../assets/tf/shell.json")),
];

impl TransferFunction {
    /// Makes a transfer function, checking that there is at least one point, that values are
    /// finite and sorted (equal values allowed), that colours and opacities lie in `[0, 1]`,
    /// and that `unit` is finite and positive.
    pub fn new(points: Vec<[f64; 5]>, unit: f64) -> Result<TransferFunction> {
        if points.is_empty() {
            return Err(Error::TransferFunction(
                "it has no control points; give at least one [value, r, g, b, a]".into(),
            ));
        }
        for (n, p) in points.iter().enumerate() {
            if !p[0].is_finite() {
                return Err(Error::TransferFunction(format!(
                    "point {n} has a non-finite value"
                )));
            }
            if p[1..].iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(Error::TransferFunction(format!(
                    "point {n} ({:?}) has a colour or opacity outside [0, 1]",
                    p
                )));
            }
            if n > 0 && p[0] < points[n - 1][0] {
                return Err(Error::TransferFunction(format!(
                    "points are not sorted by value: point {n} ({}) comes after {}; sort them",
                    p[0],
                    points[n - 1][0]
                )));
            }
        }
        if !unit.is_finite() || unit <= 0.0 {
            return Err(Error::TransferFunction(format!(
                "unit must be a finite length > 0, not {unit}"
            )));
        }
        Ok(TransferFunction {
            points,
            unit,
            shade: None,
        })
    }

    /// The transfer function's own say on shading (`"shade"` in its JSON), if any.
    pub fn shade(&self) -> Option<bool> {
        self.shade
    }

    /// The same function with `"shade"` set.
    pub fn with_shade(mut self, shade: Option<bool>) -> TransferFunction {
        self.shade = shade;
        self
    }

    /// Parses the JSON form `{"points": [[value, r, g, b, a], ...], "unit": 1.0, "shade":
    /// false}` (`unit` and `shade` optional); other keys
    /// (such as `"description"`) are ignored.
    pub fn from_json(text: &str) -> Result<TransferFunction> {
        let raw: TransferFunction = serde_json::from_str(text).map_err(|e| {
            Error::TransferFunction(format!(
                "not a transfer function JSON ({e}); expected {{\"points\": [[value, r, g, b, a], ...], \"unit\": 1.0}}"
            ))
        })?;
        Ok(TransferFunction::new(raw.points, raw.unit)?.with_shade(raw.shade))
    }

    /// Loads a JSON file, or a preset when `name_or_path` is one of [`TransferFunction::preset_names`]
    /// and no such file exists.
    pub fn load(name_or_path: &str) -> Result<TransferFunction> {
        let path = Path::new(name_or_path);
        if path.exists() {
            // A folder is never a transfer function: a preset's name that a folder of the
            // working directory happens to share still names the preset.
            if path.is_dir() && PRESETS.iter().any(|(n, _)| *n == name_or_path) {
                return TransferFunction::preset(name_or_path);
            }
            if path.is_dir() {
                return Err(Error::TransferFunction(format!(
                    "{}: is a directory, not a transfer function JSON file; give the file or a \
                     preset ({})",
                    path.display(),
                    Self::preset_names().join(", ")
                )));
            }
            let text = read_json_file(path)?;
            return TransferFunction::from_json(&text).map_err(|e| match e {
                Error::TransferFunction(m) => {
                    Error::TransferFunction(format!("{}: {m}", path.display()))
                }
                other => other,
            });
        }
        TransferFunction::preset(name_or_path)
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<TransferFunction> {
        match PRESETS.iter().find(|(n, _)| *n == name) {
            Some((_, text)) => TransferFunction::from_json(text),
            None => Err(Error::TransferFunction(format!(
                "'{name}' is neither a file nor a preset; presets: {}",
                Self::preset_names().join(", ")
            ))),
        }
    }

    /// Names of the shipped presets.
    pub fn preset_names() -> Vec<&'static str> {
        PRESETS.iter().map(|(n, _)| *n).collect()
    }

    /// The control points.
    pub fn points(&self) -> &[[f64; 5]] {
        &self.points
    }

    /// The length, in world units, over which a point's opacity `a` applies.
    pub fn unit(&self) -> f64 {
        self.unit
    }

    /// The JSON form.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a transfer function serialises")
    }

    /// RGBA of a raw scalar value: linear between points, clamped outside, right-continuous at
    /// a step.
    pub fn evaluate(&self, value: f64) -> [f64; 4] {
        let p = &self.points;
        // Step 1: the first point whose value lies strictly above `value`.
        let above = p.partition_point(|q| q[0] <= value);
        if above == 0 {
            return [p[0][1], p[0][2], p[0][3], p[0][4]];
        }
        if above == p.len() {
            let q = p[p.len() - 1];
            return [q[1], q[2], q[3], q[4]];
        }
        // Step 2: interpolate between the last point at or below and the first above.
        let (a, b) = (p[above - 1], p[above]);
        let t = (value - a[0]) / (b[0] - a[0]);
        [1, 2, 3, 4].map(|c| a[c] + (b[c] - a[c]) * t)
    }

    /// The value range over which the opacity is non-zero, or `None` when it is zero everywhere.
    pub fn visible_range(&self) -> Option<(f64, f64)> {
        let p = &self.points;
        let first = p.iter().position(|q| q[4] > 0.0)?;
        let last = p.iter().rposition(|q| q[4] > 0.0)?;
        let lo = if first == 0 {
            f64::NEG_INFINITY
        } else {
            p[first - 1][0]
        };
        let hi = if last == p.len() - 1 {
            f64::INFINITY
        } else {
            p[last + 1][0]
        };
        Some((lo, hi))
    }

    /// The grey ramp of a radiology window (`--window W,L`): black and transparent at
    /// `L - W/2` and below, white at `L + W/2` and above, colour and opacity rising linearly in
    /// between (opacity 1 per world unit at the top). Refused unless `W > 0` and both are
    /// finite.
    pub fn window(width: f64, level: f64) -> Result<TransferFunction> {
        if !(width.is_finite() && width > 0.0 && level.is_finite()) {
            return Err(Error::TransferFunction(format!(
                "--window {width},{level}: give a finite width above 0 and a finite level \
                 (e.g. --window 400,40 for soft tissue in HU)"
            )));
        }
        let (lo, hi) = (level - 0.5 * width, level + 0.5 * width);
        TransferFunction::new(
            vec![[lo, 0.0, 0.0, 0.0, 0.0], [hi, 1.0, 1.0, 1.0, 1.0]],
            1.0,
        )
    }

    /// A transfer function derived from a volume's histogram, so that a bare render of an
    /// unknown file shows its structure: values below Otsu's threshold (background, air) are
    /// transparent; above it the opacity rises to 0.6 at the 99.5th percentile, and the colour
    /// runs from a dim blue through orange to near-white.
    pub fn from_histogram(volume: &Volume) -> TransferFunction {
        Self::from_histogram_of(&volume.histogram(256), volume.spacing())
    }

    /// [`TransferFunction::from_histogram`] of a histogram of 256 bins over the data's range
    /// (`Volume::histogram`, or the sum of a volume's bricks' `Volume::histogram_of_box`) and
    /// the voxel spacing.
    pub fn from_histogram_of(
        hist: &crate::data::volume::Histogram,
        spacing: [f64; 3],
    ) -> TransferFunction {
        let (lo, hi) = (hist.lo, hist.hi);
        if hi <= lo {
            // A constant volume: make it a uniform grey fog.
            return TransferFunction::new(vec![[lo, 0.8, 0.8, 0.8, 0.05]], 1.0)
                .expect("valid preset");
        }
        let threshold = hist.otsu_threshold().clamp(lo, hi);
        let top = hist
            .quantile(0.995)
            .max(threshold + (hi - lo) * 1e-3)
            .min(hi);
        let mid = threshold + 0.5 * (top - threshold);
        // Opacity per unit length scaled by the voxel size, so thin and thick data look alike.
        let unit = spacing.iter().cloned().fold(f64::INFINITY, f64::min);
        let mut points = vec![
            [lo, 0.0, 0.0, 0.0, 0.0],
            [threshold, 0.2, 0.3, 0.8, 0.0],
            [mid, 0.95, 0.55, 0.2, 0.08],
            [top, 1.0, 0.95, 0.85, 0.6],
        ];
        if top < hi {
            points.push([hi, 1.0, 1.0, 1.0, 0.6]);
        }
        TransferFunction::new(points, unit).expect("histogram points are sorted and in range")
    }
}

/// Opacity of a step of world length `d` for a point opacity `a` per `unit`:
/// `alpha = 1 - (1 - a)^(d / unit)` (`docs/conventions.md`).
#[inline]
pub fn opacity_for_length(a: f64, d: f64, unit: f64) -> f64 {
    if a >= 1.0 {
        1.0
    } else if a <= 0.0 {
        0.0
    } else {
        1.0 - (1.0 - a).powf(d / unit)
    }
}

/// The longest transfer function file read: a few hundred control points take kilobytes.
pub const MAX_FILE_BYTES: u64 = 16 << 20;

/// The text of the transfer function file `path`: a regular file (a FIFO or a device is
/// refused without being read) of at most [`MAX_FILE_BYTES`].
fn read_json_file(path: &Path) -> Result<String> {
    use std::io::Read;
    let fail = |reason: String| {
        Error::TransferFunction(format!(
            "{}: {reason}; give a JSON file",
            crate::text::shown(path)
        ))
    };
    let (file, len) = crate::io::open_regular(path).map_err(|e| match e {
        Error::BadHeader { reason, .. } => fail(reason),
        Error::Io { source, .. } => fail(crate::output::io_reason(&source)),
        other => other,
    })?;
    if len > MAX_FILE_BYTES {
        return Err(fail(format!(
            "it is {len} bytes, more than the {MAX_FILE_BYTES} a transfer function may take"
        )));
    }
    let mut text = String::new();
    file.take(MAX_FILE_BYTES)
        .read_to_string(&mut text)
        .map_err(|e| {
            fail(format!(
                "cannot be read as text ({})",
                crate::output::io_reason(&e)
            ))
        })?;
    Ok(text)
}
