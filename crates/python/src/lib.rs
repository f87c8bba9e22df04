//! `sampar._sampar`: the Python extension module of sampar (package `sampar`,
//! `crates/python/python/sampar`).
//!
//! Every keyword of `render` and `Renderer` is a render option of the core
//! (`sampar_core::settings::Opt`; `base_scale="auto"` is `--base-scale auto`), set, checked and
//! resolved by the same code as the command line's flags (`RenderOptions`, and the reader and
//! camera options of `sampar_core::{source, framing}`), so that Python and the command line
//! agree on defaults, refusals and bits. Errors are raised as `ValueError` (bad input or
//! settings) or `OSError` (files), with the core's one-line message, its flags written as
//! Python keywords.
//!
//! The GIL is released while a volume is prepared or a frame renders, so that other Python
//! threads run; a pending `KeyboardInterrupt` is raised when a frame finishes.

use std::path::PathBuf;
use std::sync::Arc;

use glam::DVec3;
use numpy::ndarray::Array3;
use numpy::{
    dtype, IntoPyArray, PyArray3, PyArrayDescrMethods, PyReadonlyArray3, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use sampar_core::data::procedural::Scene;
use sampar_core::data::volume::NonFinite;
use sampar_core::framing::{world_camera, CameraOptions, WorldCamera};
use sampar_core::output::Image;
use sampar_core::render::{self, RenderSettings, RenderStats};
use sampar_core::settings::{Opt, RenderOptions};
use sampar_core::source::{TransferOptions, VolumeOptions};
use sampar_core::{Pyramid, VoxelData};

// ---------------------------------------------------------------------------------------------
// Errors: the CLI's messages, with its flags written as keywords
// ---------------------------------------------------------------------------------------------

/// `text` with every `--flag-name VALUE` written `flag_name=VALUE`, and a flag that is named
/// without a value written `flag_name`, so that a message names what a Python caller types.
/// A word after a flag is its value when it looks like one: a number, a quoted string, an
/// upper-case placeholder (`VALUE`, `NX,NY,NZ`), or a word that ends the clause (`--shade on,`).
pub fn keywords_for_flags(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let bytes = text.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        let starts_flag = bytes[i] == b'-'
            && bytes.get(i + 1) == Some(&b'-')
            && bytes.get(i + 2).is_some_and(u8::is_ascii_lowercase)
            && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric());
        if !starts_flag {
            let c = text[i..].chars().next().expect("in the text");
            out.push(c);
            i += c.len_utf8();
            continue;
        }
        let name_end = (i + 2..bytes.len())
            .find(|&j| {
                !(bytes[j].is_ascii_lowercase() || bytes[j].is_ascii_digit() || bytes[j] == b'-')
            })
            .unwrap_or(bytes.len());
        out.push_str(&text[i + 2..name_end].replace('-', "_"));
        i = name_end;
        if bytes.get(i) == Some(&b' ') {
            let rest = &text[i + 1..];
            let word_end = rest.find(' ').unwrap_or(rest.len());
            let word = &rest[..word_end];
            let first = word.chars().next().unwrap_or(' ');
            let placeholder = !word.is_empty()
                && word
                    .chars()
                    .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || ",|_.".contains(c))
                && word.chars().any(|c| c.is_ascii_uppercase());
            let after = rest[word_end..].trim_start();
            let ends_clause = word.ends_with([',', ';', ':', '.', ')'])
                || word_end == rest.len()
                || after.starts_with("or ")
                || after.starts_with("and ");
            let value = first.is_ascii_digit()
                || first == '"'
                || first == '\''
                || (first == '-' && word[1..].starts_with(|c: char| c.is_ascii_digit()))
                || placeholder
                || (ends_clause && !word.starts_with("--") && first.is_ascii_alphanumeric());
            if value {
                out.push('=');
                i += 1;
            }
        } else if bytes.get(i) == Some(&b'=') {
            // Already "--flag=value".
        }
    }
    out
}

/// The exception for a core error: `OSError` for files, `ValueError` for everything else, with
/// the first line of the message, its flags written as keywords.
fn core_err(e: sampar_core::Error) -> PyErr {
    let os = matches!(
        &e,
        sampar_core::Error::Io { .. }
            | sampar_core::Error::DataFile { .. }
            | sampar_core::Error::Output { .. }
    );
    let text = e.to_string();
    let line = text.lines().next().unwrap_or_default();
    let message = keywords_for_flags(line);
    if os {
        PyOSError::new_err(message)
    } else {
        PyValueError::new_err(message)
    }
}

// ---------------------------------------------------------------------------------------------
// Keywords to options
// ---------------------------------------------------------------------------------------------

/// A Python value as an option's text: `on`/`off` for a bool, items joined by commas for a
/// sequence, `str()` otherwise (Python's shortest round-trip text of a float, which Rust
/// parses to the same `f64`).
fn flag_text(value: &Bound<'_, PyAny>) -> PyResult<String> {
    if let Ok(b) = value.extract::<bool>() {
        return Ok(if b { "on" } else { "off" }.into());
    }
    if let Ok(s) = value.extract::<String>() {
        return Ok(s);
    }
    // Any other iterable (a tuple, a list, a numpy array): its items joined by commas.
    if let Ok(items) = value.try_iter() {
        let parts: PyResult<Vec<String>> = items.map(|v| flag_text(&v?)).collect();
        return Ok(parts?.join(","));
    }
    Ok(value.str()?.to_string())
}

/// The `TypeError` for a keyword that is none of `names`.
fn unknown_keyword(key: &str, mut names: Vec<String>) -> PyErr {
    names.sort();
    PyTypeError::new_err(format!(
        "unknown keyword '{key}'; the keywords are: {}",
        names.join(", ")
    ))
}

/// The render options of `**options` and `engine`: each keyword a render option of the core
/// ([`Opt`]), set from its value's text; `None` leaves an option at its default.
fn render_options(engine: &str, options: Option<&Bound<'_, PyDict>>) -> PyResult<RenderOptions> {
    let mut o = RenderOptions::default();
    o.set(Opt::Engine, engine).map_err(core_err)?;
    for (key, value) in options.into_iter().flat_map(|d| d.iter()) {
        let key: String = key.extract()?;
        let opt = Opt::from_keyword(&key)
            .filter(|&o| o != Opt::Engine && !key.contains('-'))
            .ok_or_else(|| {
                let names = Opt::ALL
                    .into_iter()
                    .filter(|&o| o != Opt::Engine)
                    .map(Opt::keyword)
                    .collect();
                unknown_keyword(&key, names)
            })?;
        if !value.is_none() {
            o.set(opt, &flag_text(&value)?).map_err(core_err)?;
        }
    }
    Ok(o)
}

/// The reader options of `load(path, **options)`.
fn volume_options(
    path: Option<PathBuf>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<VolumeOptions> {
    let mut v = VolumeOptions {
        volume: path,
        ..Default::default()
    };
    for (key, value) in options.into_iter().flat_map(|d| d.iter()) {
        let key: String = key.extract()?;
        if !VolumeOptions::KEYWORDS.contains(&key.as_str()) {
            let names = VolumeOptions::KEYWORDS
                .iter()
                .map(|k| k.to_string())
                .collect();
            return Err(unknown_keyword(&key, names));
        }
        if !value.is_none() {
            v.set(&key, &flag_text(&value)?).map_err(core_err)?;
        }
    }
    Ok(v)
}

// ---------------------------------------------------------------------------------------------
// Volume
// ---------------------------------------------------------------------------------------------

/// A volume of `nx x ny x nz` voxels: its own copy of the voxels, with its spacing and, when
/// it has one, its place in the patient's RAS+ world.
#[pyclass(module = "sampar", frozen)]
pub struct Volume {
    inner: Arc<sampar_core::Volume>,
    /// The built-in scene it was made from: its preset is the default transfer function.
    scene: Option<Scene>,
}

/// The voxels of a 3D numpy array of `T`, indexed `[z, y, x]`, in x-fastest order: one copy,
/// whatever the layout (C, Fortran or strided).
fn voxels<T: numpy::Element + Copy>(array: &Bound<'_, PyAny>) -> PyResult<Vec<T>> {
    let a: PyReadonlyArray3<'_, T> = array.extract()?;
    Ok(a.as_array().iter().copied().collect())
}

#[pymethods]
impl Volume {
    #[new]
    #[pyo3(signature = (array, spacing = (1.0, 1.0, 1.0), affine = None, nan = None))]
    fn new(
        py: Python<'_>,
        array: &Bound<'_, PyAny>,
        spacing: (f64, f64, f64),
        affine: Option<[[f64; 4]; 4]>,
        nan: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Volume> {
        let untyped = array.cast::<PyUntypedArray>().map_err(|_| {
            PyTypeError::new_err(format!(
                "expected a numpy array, got {}; pass numpy.asarray(data)",
                array
                    .get_type()
                    .name()
                    .map_or("?".into(), |n| n.to_string())
            ))
        })?;
        if untyped.ndim() != 3 {
            return Err(PyValueError::new_err(format!(
                "the array has {} dimensions (shape {:?}); a volume is 3D, indexed [z, y, x]",
                untyped.ndim(),
                untyped.shape()
            )));
        }
        let shape = untyped.shape();
        let dims = [shape[2], shape[1], shape[0]];
        if dims.contains(&0) {
            return Err(PyValueError::new_err(format!(
                "the array has shape {shape:?}: a volume needs at least one voxel along each axis"
            )));
        }
        let dt = untyped.dtype();
        let data = if dt.is_equiv_to(&dtype::<u8>(py)) {
            VoxelData::U8(voxels(array)?)
        } else if dt.is_equiv_to(&dtype::<u16>(py)) {
            VoxelData::U16(voxels(array)?)
        } else if dt.is_equiv_to(&dtype::<i16>(py)) {
            VoxelData::I16(voxels(array)?)
        } else if dt.is_equiv_to(&dtype::<f32>(py)) {
            VoxelData::F32(voxels(array)?)
        } else {
            return Err(PyValueError::new_err(format!(
                "arrays of {} are not supported: give uint8, uint16, int16 or float32 (for \
                 example array.astype(numpy.float32))",
                dt.str()?
            )));
        };
        let mut data = data;
        let rule = match nan {
            None => NonFinite::Refuse,
            Some(v) => NonFinite::parse(&flag_text(v)?).map_err(core_err)?,
        };
        let mapped = rule.apply(&mut data).map_err(core_err)?;
        let volume = match affine {
            None => sampar_core::Volume::new(dims, [spacing.0, spacing.1, spacing.2], data)
                .map_err(core_err)?,
            Some(m) => {
                if spacing != (1.0, 1.0, 1.0) {
                    return Err(PyValueError::new_err(
                        "give spacing or affine, not both: the affine's column lengths are the \
                         spacing",
                    ));
                }
                if m[3] != [0.0, 0.0, 0.0, 1.0] {
                    return Err(PyValueError::new_err(format!(
                        "the affine's last row is {:?}; a voxel-to-world affine ends in \
                         [0, 0, 0, 1]",
                        m[3]
                    )));
                }
                let column = |c: usize| DVec3::new(m[0][c], m[1][c], m[2][c]);
                let plain = sampar_core::Volume::new(dims, [1.0; 3], data).map_err(core_err)?;
                plain
                    .oriented([column(0), column(1), column(2)], column(3), true, "affine")
                    .map_err(|reason| {
                        PyValueError::new_err(format!(
                            "the affine cannot place the volume: {reason}"
                        ))
                    })?
            }
        };
        Ok(Volume {
            inner: Arc::new(volume.with_non_finite_mapped(mapped)),
            scene: None,
        })
    }

    /// Voxels along x, y, z.
    #[getter]
    fn dims(&self) -> (usize, usize, usize) {
        let [x, y, z] = self.inner.dims();
        (x, y, z)
    }

    /// numpy's shape of the voxels: (nz, ny, nx).
    #[getter]
    fn shape(&self) -> (usize, usize, usize) {
        let [x, y, z] = self.inner.dims();
        (z, y, x)
    }

    /// World units per voxel along x, y, z (mm for an oriented volume).
    #[getter]
    fn spacing(&self) -> (f64, f64, f64) {
        let [x, y, z] = self.inner.spacing();
        (x, y, z)
    }

    /// The voxel type: "u8", "u16", "i16" or "f32".
    #[getter]
    fn dtype(&self) -> &'static str {
        self.inner.voxel_type().name()
    }

    /// What `sampar-cli info` prints about the volume.
    fn info(&self) -> String {
        sampar_core::info::describe(&self.inner)
    }

    /// The voxels as a new numpy array indexed [z, y, x] (in the stored order: an oriented
    /// volume that was mirrored into a right-handed frame comes back mirrored along x).
    fn to_numpy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let [x, y, z] = self.inner.dims();
        let shape = (z, y, x);
        let bad = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
        Ok(match self.inner.data() {
            VoxelData::U8(v) => Array3::from_shape_vec(shape, v.clone())
                .map_err(bad)?
                .into_pyarray(py)
                .into_any(),
            VoxelData::U16(v) => Array3::from_shape_vec(shape, v.clone())
                .map_err(bad)?
                .into_pyarray(py)
                .into_any(),
            VoxelData::I16(v) => Array3::from_shape_vec(shape, v.clone())
                .map_err(bad)?
                .into_pyarray(py)
                .into_any(),
            VoxelData::F32(v) => Array3::from_shape_vec(shape, v.clone())
                .map_err(bad)?
                .into_pyarray(py)
                .into_any(),
        })
    }

    fn __repr__(&self) -> String {
        let [x, y, z] = self.inner.dims();
        let [sx, sy, sz] = self.inner.spacing();
        format!(
            "sampar.Volume({x}x{y}x{z} {}, spacing ({sx}, {sy}, {sz}){})",
            self.inner.voxel_type().name(),
            if self.inner.orientation().is_some() {
                ", oriented"
            } else {
                ""
            }
        )
    }
}

/// Loads a volume file (raw, NRRD, NIfTI, DICOM) with the reader keywords of
/// `sampar-cli render` (dims, dtype, spacing, big_endian, nan, timepoint, orientation, series,
/// max_voxels).
#[pyfunction]
#[pyo3(signature = (path, **options))]
fn load(py: Python<'_>, path: PathBuf, options: Option<&Bound<'_, PyDict>>) -> PyResult<Volume> {
    let options = volume_options(Some(path), options)?;
    let loaded = py.detach(|| options.load()).map_err(core_err)?;
    Ok(Volume {
        inner: Arc::new(loaded.volume),
        scene: loaded.scene,
    })
}

/// A built-in procedural scene (blobs, constant[:V], ramp, checker[:CELL], phantom, shell,
/// head) of `size` voxels per axis, as `sampar-cli render --scene NAME --scene-size SIZE`.
#[pyfunction]
#[pyo3(signature = (name = "blobs", size = 128))]
fn scene(py: Python<'_>, name: &str, size: usize) -> PyResult<Volume> {
    let options = VolumeOptions {
        scene: Some(name.to_string()),
        scene_size: size,
        ..Default::default()
    };
    let loaded = py.detach(|| options.load()).map_err(core_err)?;
    Ok(Volume {
        inner: Arc::new(loaded.volume),
        scene: loaded.scene,
    })
}

// ---------------------------------------------------------------------------------------------
// Camera
// ---------------------------------------------------------------------------------------------

/// Where the eye is and how it projects, in the volume's world (the patient's RAS+ mm for an
/// oriented volume, index x spacing otherwise). The image size is given to `render`.
#[pyclass(module = "sampar", frozen)]
#[derive(Clone)]
pub struct Camera {
    eye: [f64; 3],
    target: [f64; 3],
    up: [f64; 3],
    fov: Option<f64>,
    parallel_scale: Option<f64>,
}

impl Camera {
    /// This camera as the core's world camera.
    fn world(&self) -> WorldCamera {
        WorldCamera {
            eye: self.eye,
            target: self.target,
            up: self.up,
            fov: self.fov,
            parallel_scale: self.parallel_scale,
        }
    }

    /// The camera options of this camera, with `size`.
    fn options(&self, size: (usize, usize)) -> CameraOptions {
        CameraOptions::explicit(&self.world(), [size.0, size.1])
    }
}

#[pymethods]
impl Camera {
    #[new]
    #[pyo3(signature = (eye, target, up = (0.0, 1.0, 0.0), fov = None, parallel_scale = None))]
    fn new(
        eye: (f64, f64, f64),
        target: (f64, f64, f64),
        up: (f64, f64, f64),
        fov: Option<f64>,
        parallel_scale: Option<f64>,
    ) -> PyResult<Camera> {
        if fov.is_some() && parallel_scale.is_some() {
            return Err(PyValueError::new_err(
                "give fov (perspective) or parallel_scale (parallel), not both",
            ));
        }
        let camera = Camera {
            eye: [eye.0, eye.1, eye.2],
            target: [target.0, target.1, target.2],
            up: [up.0, up.1, up.2],
            fov: fov.or(if parallel_scale.is_none() {
                Some(30.0)
            } else {
                None
            }),
            parallel_scale,
        };
        // The same checks as the command line, on a unit volume.
        let probe = sampar_core::Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 8]))
            .map_err(core_err)?;
        camera.options((16, 16)).camera(&probe).map_err(core_err)?;
        Ok(camera)
    }

    /// The camera that frames the whole volume, as `sampar-cli render` does without `--eye`:
    /// from the default oblique direction, or from a named view (`anterior`, `left`, ...,
    /// `+x` ... `-z`); perspective with `fov`, or parallel; for images of `size`'s aspect.
    #[staticmethod]
    #[pyo3(signature = (volume, view = None, parallel = false, fov = None, size = (512, 512)))]
    fn framing(
        volume: &Volume,
        view: Option<&str>,
        parallel: bool,
        fov: Option<f64>,
        size: (usize, usize),
    ) -> PyResult<Camera> {
        let options = CameraOptions {
            view: view.map(str::to_string),
            parallel,
            fov,
            size: [size.0, size.1],
            ..Default::default()
        };
        let native = options.camera(&volume.inner).map_err(core_err)?;
        // Back into the world the keywords of Camera are in.
        let w = world_camera(&volume.inner, &native);
        Ok(Camera {
            eye: w.eye,
            target: w.target,
            up: w.up,
            fov: w.fov,
            parallel_scale: w.parallel_scale,
        })
    }

    /// The eye.
    #[getter]
    fn eye(&self) -> (f64, f64, f64) {
        (self.eye[0], self.eye[1], self.eye[2])
    }

    /// The point looked at.
    #[getter]
    fn target(&self) -> (f64, f64, f64) {
        (self.target[0], self.target[1], self.target[2])
    }

    /// The up vector.
    #[getter]
    fn up(&self) -> (f64, f64, f64) {
        (self.up[0], self.up[1], self.up[2])
    }

    /// The vertical field of view in degrees, or None for a parallel camera.
    #[getter]
    fn fov(&self) -> Option<f64> {
        self.fov
    }

    /// Half the view height in world units, or None for a perspective camera.
    #[getter]
    fn parallel_scale(&self) -> Option<f64> {
        self.parallel_scale
    }

    /// The same camera with the eye moved: a turntable step about the target, by `degrees`
    /// about the up vector.
    fn orbited(&self, degrees: f64) -> Camera {
        let (eye, target, up) = (
            DVec3::from_array(self.eye),
            DVec3::from_array(self.target),
            DVec3::from_array(self.up).normalize(),
        );
        let turn = glam::DQuat::from_axis_angle(up, degrees.to_radians());
        Camera {
            eye: (target + turn * (eye - target)).to_array(),
            ..self.clone()
        }
    }

    /// The `sampar-cli render` flags of this camera at `size`.
    #[pyo3(signature = (size = (512, 512)))]
    fn cli_flags(&self, size: (usize, usize)) -> Vec<String> {
        self.options(size).flags()
    }

    fn __repr__(&self) -> String {
        let projection = match (self.fov, self.parallel_scale) {
            (_, Some(s)) => format!("parallel_scale={s}"),
            (Some(f), None) => format!("fov={f}"),
            (None, None) => String::new(),
        };
        format!(
            "sampar.Camera(eye={:?}, target={:?}, up={:?}, {projection})",
            self.eye, self.target, self.up
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Transfer function
// ---------------------------------------------------------------------------------------------

/// Raw value to colour and opacity, piecewise linear between points `(value, r, g, b, a)`; `a`
/// is the opacity per `unit` world length.
#[pyclass(module = "sampar", frozen)]
#[derive(Clone)]
pub struct TransferFunction {
    inner: sampar_core::datapath::transfer::TransferFunction,
}

#[pymethods]
impl TransferFunction {
    #[new]
    #[pyo3(signature = (points, unit = 1.0))]
    fn new(points: Vec<(f64, f64, f64, f64, f64)>, unit: f64) -> PyResult<Self> {
        let points = points
            .into_iter()
            .map(|(v, r, g, b, a)| [v, r, g, b, a])
            .collect();
        let inner = sampar_core::datapath::transfer::TransferFunction::new(points, unit)
            .map_err(core_err)?;
        Ok(TransferFunction { inner })
    }

    /// A built-in preset by name (`ct-bone`, `ct-bone-shaded`, `mri`, `blobs`, ...).
    #[staticmethod]
    fn preset(name: &str) -> PyResult<Self> {
        let inner =
            sampar_core::datapath::transfer::TransferFunction::preset(name).map_err(core_err)?;
        Ok(TransferFunction { inner })
    }

    /// The names of the presets.
    #[staticmethod]
    fn presets() -> Vec<&'static str> {
        sampar_core::datapath::transfer::TransferFunction::preset_names()
    }

    /// A preset name or a JSON file, as `--tf` takes it.
    #[staticmethod]
    fn load(name_or_path: &str) -> PyResult<Self> {
        let inner = sampar_core::datapath::transfer::TransferFunction::load(name_or_path)
            .map_err(core_err)?;
        Ok(TransferFunction { inner })
    }

    /// A grey ramp, black and transparent at `level - width/2`, white and opaque at
    /// `level + width/2` (`--window W,L`).
    #[staticmethod]
    fn window(width: f64, level: f64) -> PyResult<Self> {
        let inner = sampar_core::datapath::transfer::TransferFunction::window(width, level)
            .map_err(core_err)?;
        Ok(TransferFunction { inner })
    }

    /// The points `(value, r, g, b, a)`.
    #[getter]
    fn points(&self) -> Vec<(f64, f64, f64, f64, f64)> {
        self.inner
            .points()
            .iter()
            .map(|p| (p[0], p[1], p[2], p[3], p[4]))
            .collect()
    }

    /// The world length the opacities are given per.
    #[getter]
    fn unit(&self) -> f64 {
        self.inner.unit()
    }

    /// The JSON that `--tf FILE` reads.
    fn to_json(&self) -> String {
        self.inner.to_json()
    }

    fn __repr__(&self) -> String {
        format!(
            "sampar.TransferFunction({} points, unit={})",
            self.inner.points().len(),
            self.inner.unit()
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Rendering
// ---------------------------------------------------------------------------------------------

/// `(height, width, 4)` float32: premultiplied linear RGBA, row 0 the top, the EXR's content.
fn image_to_numpy<'py>(py: Python<'py>, image: &Image) -> Bound<'py, PyArray3<f32>> {
    let (w, h) = (image.width(), image.height());
    let flat: Vec<f32> = image.pixels().iter().flatten().copied().collect();
    Array3::from_shape_vec((h, w, 4), flat)
        .expect("h x w x 4 values")
        .into_pyarray(py)
}

fn image_from_numpy(image: &Bound<'_, PyAny>) -> PyResult<Image> {
    let a: PyReadonlyArray3<'_, f32> = image.extract().map_err(|_| {
        PyValueError::new_err(
            "expected a float32 array of shape (height, width, 4): premultiplied RGBA, as \
             render returns",
        )
    })?;
    let view = a.as_array();
    let (h, w, c) = view.dim();
    if c != 4 {
        return Err(PyValueError::new_err(format!(
            "the image has {c} channels; give (height, width, 4) premultiplied RGBA"
        )));
    }
    let flat: Vec<f32> = view.iter().copied().collect();
    let pixels = flat
        .chunks_exact(4)
        .map(|p| [p[0], p[1], p[2], p[3]])
        .collect();
    Ok(Image::from_pixels(w, h, pixels))
}

/// The frame's stats (the frame fields and `engine_counters` of `docs/stats.md`) as a dict.
fn stats_dict<'py>(py: Python<'py>, stats: &RenderStats) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(stats).expect("the stats serialise");
    py.import("json")?.call_method1("loads", (text,))
}

/// The transfer function and settings a render uses.
fn resolve(
    volume: &Volume,
    tf: Option<&TransferFunction>,
    engine: &str,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<(
    sampar_core::datapath::transfer::TransferFunction,
    RenderSettings,
)> {
    let options = render_options(engine, options)?;
    let tf = match tf {
        Some(t) => t.inner.clone(),
        None => TransferOptions::default()
            .transfer_function(&volume.inner, volume.scene)
            .map_err(core_err)?,
    };
    let settings = options
        .settings(volume.inner.orientation(), tf.shade())
        .map_err(core_err)?;
    Ok((tf, settings))
}

fn camera_of(
    volume: &Volume,
    camera: Option<&Camera>,
    size: (usize, usize),
) -> PyResult<sampar_core::geometry::camera::Camera> {
    let options = match camera {
        Some(c) => c.options(size),
        None => CameraOptions {
            size: [size.0, size.1],
            ..Default::default()
        },
    };
    options.camera(&volume.inner).map_err(core_err)
}

/// Renders one image of `volume`; see the package's docs.
#[pyfunction(name = "render")]
#[pyo3(signature = (volume, camera = None, tf = None, size = (512, 512), engine = "shearwarp", stats = false, **options))]
#[allow(clippy::too_many_arguments)]
fn render_image<'py>(
    py: Python<'py>,
    volume: &Volume,
    camera: Option<&Camera>,
    tf: Option<&TransferFunction>,
    size: (usize, usize),
    engine: &str,
    stats: bool,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let (tf, settings) = resolve(volume, tf, engine, options)?;
    let camera = camera_of(volume, camera, size)?;
    let pyramid = Pyramid::new(volume.inner.clone());
    let (image, frame) = py
        .detach(|| render::render(&pyramid, &camera, &tf, &settings, &|_, _| {}))
        .map_err(core_err)?;
    py.check_signals()?;
    let array = image_to_numpy(py, &image).into_any();
    if stats {
        Ok(PyTuple::new(py, [array, stats_dict(py, &frame)?])?.into_any())
    } else {
        Ok(array)
    }
}

self_cell::self_cell!(
    /// A prepared renderer and the pyramid it borrows from.
    struct PreparedRenderer {
        owner: Pyramid,
        #[not_covariant]
        dependent: Prepared,
    }
);

/// The renderer of [`PreparedRenderer`], named with the lifetime self_cell gives it.
type Prepared<'a> = render::Renderer<'a>;

/// A volume prepared once for a transfer function and settings (mip levels, slice copies,
/// skipping structures, gradients are built on first use and kept), so that rendering many
/// cameras costs only the frames.
#[pyclass(module = "sampar", frozen)]
pub struct Renderer {
    cell: PreparedRenderer,
    volume: Py<Volume>,
}

#[pymethods]
impl Renderer {
    #[new]
    #[pyo3(signature = (volume, tf = None, engine = "shearwarp", **options))]
    fn new(
        py: Python<'_>,
        volume: Py<Volume>,
        tf: Option<&TransferFunction>,
        engine: &str,
        options: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let v = volume.get();
        let (tf, settings) = resolve(v, tf, engine, options)?;
        let pyramid = Pyramid::new(v.inner.clone());
        let cell = py.detach(|| {
            PreparedRenderer::try_new(pyramid, |p| render::Renderer::new(p, &tf, &settings))
        });
        let cell = cell.map_err(core_err)?;
        Ok(Renderer { cell, volume })
    }

    /// Renders the view of `camera` (the framing camera when None) at `size`: a float32 array
    /// `(height, width, 4)`, and with `stats=True` also the frame's stats as a dict.
    #[pyo3(signature = (camera = None, size = (512, 512), stats = false))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        camera: Option<&Camera>,
        size: (usize, usize),
        stats: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let camera = camera_of(self.volume.get(), camera, size)?;
        let result = py.detach(|| {
            self.cell.with_dependent(|_, renderer| {
                renderer.prepare(&camera)?;
                renderer.render(&camera, &|_, _| {})
            })
        });
        let (image, frame) = result.map_err(core_err)?;
        py.check_signals()?;
        let array = image_to_numpy(py, &image).into_any();
        if stats {
            Ok(PyTuple::new(py, [array, stats_dict(py, &frame)?])?.into_any())
        } else {
            Ok(array)
        }
    }

    /// Seconds of one-time work so far (value range, slice copies, skipping structures).
    #[getter]
    fn prepare_seconds(&self) -> f64 {
        self.cell.with_dependent(|_, r| r.prepare_seconds())
    }

    /// The worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.cell.with_dependent(|_, r| r.threads())
    }
}

// ---------------------------------------------------------------------------------------------
// Images
// ---------------------------------------------------------------------------------------------

/// Writes `image` ((height, width, 4) float32, premultiplied RGBA) as OpenEXR, whole or not at
/// all.
#[pyfunction]
fn write_exr(path: PathBuf, image: &Bound<'_, PyAny>) -> PyResult<()> {
    image_from_numpy(image)?.write_exr(&path).map_err(core_err)
}

/// Writes `image` over `background` (linear RGB) as an sRGB 8-bit PNG, whole or not at all.
#[pyfunction]
#[pyo3(signature = (path, image, background = (0.1, 0.1, 0.12)))]
fn write_png(path: PathBuf, image: &Bound<'_, PyAny>, background: (f32, f32, f32)) -> PyResult<()> {
    image_from_numpy(image)?
        .write_png(&path, [background.0, background.1, background.2])
        .map_err(core_err)
}

/// Reads an RGBA OpenEXR file as a (height, width, 4) float32 array.
#[pyfunction]
fn read_exr<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let image = Image::read_exr(&path).map_err(core_err)?;
    Ok(image_to_numpy(py, &image))
}

/// The extension module.
#[pymodule]
fn _sampar(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Volume>()?;
    m.add_class::<Camera>()?;
    m.add_class::<TransferFunction>()?;
    m.add_class::<Renderer>()?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(scene, m)?)?;
    m.add_function(wrap_pyfunction!(render_image, m)?)?;
    m.add_function(wrap_pyfunction!(write_exr, m)?)?;
    m.add_function(wrap_pyfunction!(write_png, m)?)?;
    m.add_function(wrap_pyfunction!(read_exr, m)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::keywords_for_flags;

    #[test]
    fn flags_read_as_keywords() {
        assert_eq!(
            keywords_for_flags("--threads 0: give at least one thread"),
            "threads=0: give at least one thread"
        );
        assert_eq!(
            keywords_for_flags("give --shade on, or drop --ambient"),
            "give shade=on, or drop ambient"
        );
        assert_eq!(
            keywords_for_flags("--step applies to --engine raycast, not to --engine shearwarp;"),
            "step applies to engine=raycast, not to engine=shearwarp;"
        );
        assert_eq!(
            keywords_for_flags("give --nan VALUE, --nan min or --dims NX,NY,NZ --dtype u8"),
            "give nan=VALUE, nan=min or dims=NX,NY,NZ dtype=u8"
        );
        assert_eq!(
            keywords_for_flags("--mode \"foo\": say"),
            "mode=\"foo\": say"
        );
        assert_eq!(
            keywords_for_flags("--base-scale 9 is out of range (1 to 8)"),
            "base_scale=9 is out of range (1 to 8)"
        );
        assert_eq!(keywords_for_flags("a-b --x"), "a-b x");
        assert_eq!(keywords_for_flags("no flags — here"), "no flags — here");
    }
}
