//! A file's orientation (NIfTI sform/qform, NRRD `space`) places the volume in
//! the patient's RAS+ world, the camera lives in that world, anatomical views, and
//! `--orientation ignore`.

use glam::{DMat3, DVec3};
use sampar::data::orientation::quaternion_rotation;
use sampar::io::{self, RawOptions};
use sampar::output::Image;
use sampar::Volume;

use crate::common::*;

/// The reference volume, stored in RAS order: world = index x spacing.
fn ras_volume() -> Volume {
    smooth_blobs([20, 24, 28], [1.0, 1.5, 0.8])
}

/// The same field stored in another order: storage axis 0 runs to the patient's left (-x),
/// axis 1 downwards (-z), axis 2 to the front (+y); a reflection and a permutation at once.
/// Returns the volume (no orientation) and its voxel-to-world affine (columns, origin).
fn las_storage(ras: &Volume) -> (Volume, [DVec3; 3], DVec3) {
    let [nx, ny, nz] = ras.dims();
    let [sx, sy, sz] = ras.spacing();
    let stored = Volume::from_fn_f32([nx, nz, ny], [sx, sz, sy], |i, j, k| {
        ras.value(nx - 1 - i, k, nz - 1 - j)
    })
    .unwrap();
    let columns = [
        DVec3::new(-sx, 0.0, 0.0),
        DVec3::new(0.0, 0.0, -sz),
        DVec3::new(0.0, sy, 0.0),
    ];
    let origin = DVec3::new((nx - 1) as f64 * sx, 0.0, (nz - 1) as f64 * sz);
    (stored, columns, origin)
}

/// Writes `volume` as a NIfTI-1 file with this sform (code 1) and no qform.
fn write_nifti_sform(path: &std::path::Path, volume: &Volume, columns: [DVec3; 3], origin: DVec3) {
    io::write_nifti(path, volume).unwrap();
    let mut bytes = std::fs::read(path).unwrap();
    bytes[252..254].copy_from_slice(&0i16.to_le_bytes());
    bytes[254..256].copy_from_slice(&1i16.to_le_bytes());
    let affine = [columns[0], columns[1], columns[2], origin];
    for (c, column) in affine.iter().enumerate() {
        for (row, v) in column.to_array().iter().enumerate() {
            let at = 280 + 16 * row + 4 * c;
            bytes[at..at + 4].copy_from_slice(&(*v as f32).to_le_bytes());
        }
    }
    std::fs::write(path, bytes).unwrap();
}

/// Writes `volume` as a NIfTI-1 file with this qform (code 1: quaternion, offset, qfac).
fn write_nifti_qform(
    path: &std::path::Path,
    volume: &Volume,
    quaternion: [f64; 3],
    offset: [f64; 3],
    qfac: f32,
) {
    io::write_nifti(path, volume).unwrap();
    let mut bytes = std::fs::read(path).unwrap();
    bytes[252..254].copy_from_slice(&1i16.to_le_bytes());
    bytes[254..256].copy_from_slice(&0i16.to_le_bytes());
    bytes[76..80].copy_from_slice(&qfac.to_le_bytes());
    for (n, v) in quaternion.iter().chain(&offset).enumerate() {
        let at = 256 + 4 * n;
        bytes[at..at + 4].copy_from_slice(&(*v as f32).to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

/// A detached NRRD header in LPS for `volume`'s raw data, with these RAS columns and origin.
fn write_nrrd_lps(dir: &TempDir, name: &str, volume: &Volume, columns: [DVec3; 3], origin: DVec3) {
    io::write_raw(&dir.path(&format!("{name}.raw")), volume, false).unwrap();
    let lps = |v: DVec3| format!("({},{},{})", -v.x, -v.y, v.z);
    let [nx, ny, nz] = volume.dims();
    let header = format!(
        "NRRD0004\ntype: float\ndimension: 3\nsizes: {nx} {ny} {nz}\nspace: left-posterior-superior\n\
         space directions: {} {} {}\nspace origin: {}\nendian: little\nencoding: raw\n\
         data file: {name}.raw\n\n",
        lps(columns[0]),
        lps(columns[1]),
        lps(columns[2]),
        lps(origin)
    );
    std::fs::write(dir.path(&format!("{name}.nhdr")), header).unwrap();
}

/// Renders `file` (or, with `raw`, a raw f32 file of `dims` and `spacing`) through the CLI at
/// 48x48 with `extra` flags: the image and the `--stats` JSON.
fn render(
    dir: &TempDir,
    file: &str,
    raw: Option<&Volume>,
    extra: &[&str],
) -> (Image, serde_json::Value) {
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let (out, stats) = (
        dir.path(&format!("o{n}.exr")),
        dir.path(&format!("s{n}.json")),
    );
    let path = dir.path(file);
    let mut list: Vec<String> = [
        "render",
        path.to_str().unwrap(),
        "--size",
        "48,48",
        "--quiet",
        "--tf",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let tf = dir.path("tf.json");
    std::fs::write(&tf, smooth_tf().to_json()).unwrap();
    list.push(tf.to_str().unwrap().into());
    for s in [
        "-o",
        out.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ] {
        list.push(s.into());
    }
    if let Some(v) = raw {
        let [nx, ny, nz] = v.dims();
        let [sx, sy, sz] = v.spacing();
        list.extend([
            "--dims".into(),
            format!("{nx},{ny},{nz}"),
            "--dtype".into(),
            "f32".into(),
            "--spacing".into(),
            format!("{sx},{sy},{sz}"),
        ]);
    }
    list.extend(extra.iter().map(|s| s.to_string()));
    let list: Vec<&str> = list.iter().map(String::as_str).collect();
    sampar_cli::run(args(&list)).unwrap_or_else(|e| panic!("{list:?}: {e}"));
    let json = serde_json::from_str(&std::fs::read_to_string(stats).unwrap()).unwrap();
    (Image::read_exr(&out).unwrap(), json)
}

#[test]
fn every_voxel_lands_where_the_sform_or_qform_puts_it() {
    // Values are the storage index, so each native voxel says where it came from.
    let dims = [5usize, 4, 3];
    let spacing = [0.5, 2.0, 1.25];
    let stored =
        Volume::from_fn_f32(dims, spacing, |i, j, k| (i + 5 * (j + 4 * k)) as f32).unwrap();
    let dir = TempDir::new("orient-voxels");
    let rotation = |deg: f64| DMat3::from_rotation_z(deg.to_radians());
    // (file, the expected world of storage voxel (i, j, k)).
    type Placement = Box<dyn Fn([f64; 3]) -> DVec3>;
    let mut cases: Vec<(String, Placement)> = Vec::new();
    // An oblique sform with a reflection: rotation by 30 degrees about z, x flipped.
    let columns = [
        rotation(30.0) * DVec3::new(-0.5, 0.0, 0.0),
        rotation(30.0) * DVec3::new(0.0, 2.0, 0.0),
        DVec3::new(0.0, 0.0, 1.25),
    ];
    let origin = DVec3::new(-10.0, 4.0, 7.5);
    write_nifti_sform(&dir.path("s.nii"), &stored, columns, origin);
    cases.push((
        "s.nii".into(),
        Box::new(move |p| columns[0] * p[0] + columns[1] * p[1] + columns[2] * p[2] + origin),
    ));
    // A qform: 90 degrees about z (quaternion (0, 0, sin 45)), qfac -1 flipping the third axis.
    let half = std::f64::consts::FRAC_1_SQRT_2;
    write_nifti_qform(
        &dir.path("q.nii"),
        &stored,
        [0.0, 0.0, half],
        [1.0, 2.0, 3.0],
        -1.0,
    );
    let r = quaternion_rotation(0.0, 0.0, half);
    assert!((r.col(0) - DVec3::Y).length() < 1e-6 && (r.col(1) + DVec3::X).length() < 1e-6);
    cases.push((
        "q.nii".into(),
        Box::new(move |p| {
            r * DVec3::new(p[0] * 0.5, p[1] * 2.0, -p[2] * 1.25) + DVec3::new(1.0, 2.0, 3.0)
        }),
    ));
    for (file, expected) in &cases {
        let v = io::load(&dir.path(file), &RawOptions::default()).unwrap();
        let o = v
            .orientation()
            .unwrap_or_else(|| panic!("{file}: no orientation"));
        assert!(o.is_anatomical());
        assert!(
            (o.rotation().determinant() - 1.0).abs() < 1e-9,
            "{file}: a reflection is left"
        );
        let s = v.spacing();
        let [nx, ny, nz] = v.dims();
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let n = v.value(i, j, k) as usize;
                    let storage = [n % 5, n / 5 % 4, n / 20].map(|x| x as f64);
                    let native = DVec3::new(i as f64 * s[0], j as f64 * s[1], k as f64 * s[2]);
                    let got = o.world_from_native_point(native);
                    let want = expected(storage);
                    assert!(
                        (got - want).length() < 1e-5,
                        "{file}: voxel {storage:?} at {got} in the world, not {want}"
                    );
                }
            }
        }
    }
    // --orientation ignore reads the storage order and pixdim.
    let ignored = io::load(
        &dir.path("s.nii"),
        &RawOptions {
            ignore_orientation: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(ignored.orientation().is_none());
    assert_eq!(ignored.data(), stored.data());
}

#[test]
fn a_permuted_flipped_file_renders_like_the_ras_raw_volume_with_the_same_world_camera() {
    let ras = ras_volume();
    let (stored, columns, origin) = las_storage(&ras);
    let dir = TempDir::new("orient-render");
    io::write_raw(&dir.path("ras.raw"), &ras, false).unwrap();
    write_nifti_sform(&dir.path("las.nii"), &stored, columns, origin);
    write_nrrd_lps(&dir, "las", &stored, columns, origin);
    // An oblique eye in the world, and a crop box in the world.
    let camera = [
        "--eye",
        "40,-50,70",
        "--target",
        "9.5,17.25,10.8",
        "--up",
        "0,0,1",
    ];
    let crop = ["--crop", "2,15,0,30,4,20"];
    for engine in ["shearwarp", "raycast"] {
        for extra in [&[][..], &crop[..]] {
            let flags: Vec<&str> = camera
                .iter()
                .chain(extra)
                .copied()
                .chain(["--engine", engine])
                .collect();
            let (reference, _) = render(&dir, "ras.raw", Some(&ras), &flags);
            assert!(
                reference.pixels().iter().any(|p| p[3] > 0.2),
                "an empty reference"
            );
            // Measured: shear-warp 130 dB (62 with the crop, whose edge falls between the slices
            // of the other storage order), the ray caster 163 dB or exact; a shift is 29 dB.
            let floor = if engine == "raycast" { 100.0 } else { 50.0 };
            let control = psnr(&shifted(&reference), &reference);
            assert!(
                control < floor,
                "{engine}: the shift control ({control:.1} dB) passes"
            );
            for file in ["las.nii", "las.nhdr"] {
                let (image, stats) = render(&dir, file, None, &flags);
                let db = psnr(&image, &reference);
                assert!(
                    db > floor,
                    "{engine} {file} {extra:?}: {db:.1} dB against the RAS raw volume, floor {floor}"
                );
                let world_eye = &stats["orientation"]["world_eye"];
                let eye: Vec<f64> = (0..3).map(|a| world_eye[a].as_f64().unwrap()).collect();
                assert!(
                    (eye[0] - 40.0).abs() < 1e-9 && (eye[2] - 70.0).abs() < 1e-9,
                    "{eye:?}"
                );
            }
        }
    }
    // Ignoring the orientation renders the storage order: another picture.
    let flags: Vec<&str> = camera
        .iter()
        .copied()
        .chain(["--orientation", "ignore"])
        .collect();
    let (reference, _) = render(&dir, "ras.raw", Some(&ras), &camera);
    let (ignored, stats) = render(&dir, "las.nii", None, &flags);
    assert!(stats.get("orientation").is_none());
    assert!(psnr(&ignored, &reference) < 30.0, "ignore changed nothing");
}

#[test]
fn an_oblique_orientation_moves_the_camera_not_the_voxels() {
    let ras = ras_volume();
    let dir = TempDir::new("orient-oblique");
    let rotation =
        DMat3::from_rotation_z(25f64.to_radians()) * DMat3::from_rotation_x(10f64.to_radians());
    let s = ras.spacing();
    let columns = [0, 1, 2].map(|a| rotation.col(a) * s[a]);
    let origin = DVec3::new(-30.0, 12.0, 5.0);
    write_nifti_sform(&dir.path("oblique.nii"), &ras, columns, origin);
    // The world eye, and the same eye in the native frame for --orientation ignore. The
    // rotation is read back from f32 storage: take it from the file.
    let v = io::load(&dir.path("oblique.nii"), &RawOptions::default()).unwrap();
    let o = v.orientation().unwrap().clone();
    assert!(o.signed_permutation().is_none());
    let eye = DVec3::new(-10.0, 80.0, 40.0);
    let target = o.world_from_native_point(DVec3::new(9.5, 17.25, 10.8));
    let up = DVec3::Z;
    let text = |p: DVec3| format!("{},{},{}", p.x, p.y, p.z);
    let world = [
        "--eye".to_string(),
        text(eye),
        "--target".into(),
        text(target),
        "--up".into(),
        text(up),
    ];
    let native = [
        "--eye".to_string(),
        text(o.native_from_world_point(eye)),
        "--target".into(),
        text(o.native_from_world_point(target)),
        "--up".into(),
        text(o.native_from_world_vector(up)),
        "--orientation".into(),
        "ignore".into(),
    ];
    let world: Vec<&str> = world.iter().map(String::as_str).collect();
    let native: Vec<&str> = native.iter().map(String::as_str).collect();
    let (a, _) = render(&dir, "oblique.nii", None, &world);
    let (b, _) = render(&dir, "oblique.nii", None, &native);
    assert!(a.pixels().iter().any(|p| p[3] > 0.2));
    assert!(psnr(&a, &b) > 90.0, "{:.1} dB", psnr(&a, &b));
    // The default camera of oriented data: anterior (+y side), superior up.
    let (_, stats) = render(&dir, "oblique.nii", None, &[]);
    let w = &stats["orientation"];
    let centre = o.world_from_native_point(DVec3::new(9.5, 17.25, 10.8));
    let eye: Vec<f64> = (0..3)
        .map(|i| w["world_eye"][i].as_f64().unwrap())
        .collect();
    assert!(eye[1] - centre.y > 40.0, "{eye:?}");
    assert!((eye[0] - centre.x).abs() < 1e-6 && (eye[2] - centre.z).abs() < 1e-6);
    let up: Vec<f64> = (0..3).map(|i| w["world_up"][i].as_f64().unwrap()).collect();
    assert!((up[2] - 1.0).abs() < 1e-9, "{up:?}");
    // A world crop box of an oblique volume is refused, naming the way out.
    let crop = dir.path("o.exr");
    fails(
        &[
            "render",
            dir.path("oblique.nii").to_str().unwrap(),
            "--crop",
            "0,10,0,10,0,10",
            "-o",
            crop.to_str().unwrap(),
        ],
        &["--crop", "oblique", "--orientation ignore"],
    );
}

#[test]
fn a_sheared_affine_is_refused_with_the_way_out() {
    let dir = TempDir::new("orient-shear");
    let v = ras_volume();
    let columns = [
        DVec3::X,
        DVec3::new(0.3, 1.5, 0.0),
        DVec3::new(0.0, 0.0, 0.8),
    ];
    write_nifti_sform(&dir.path("shear.nii"), &v, columns, DVec3::ZERO);
    let e = io::load(&dir.path("shear.nii"), &RawOptions::default()).unwrap_err();
    let text = e.to_string();
    for needle in [
        "shear.nii",
        "sform",
        "degrees, not 90",
        "--orientation ignore",
    ] {
        assert!(text.contains(needle), "{text}");
    }
    // A zero column is refused too.
    let columns = [DVec3::X, DVec3::ZERO, DVec3::Z];
    write_nifti_sform(&dir.path("zero.nii"), &v, columns, DVec3::ZERO);
    let e = io::load(&dir.path("zero.nii"), &RawOptions::default()).unwrap_err();
    assert!(e.to_string().contains("voxel axis 1 has length 0"), "{e}");
    // And both read with --orientation ignore.
    let ignore = RawOptions {
        ignore_orientation: true,
        ..Default::default()
    };
    assert!(io::load(&dir.path("shear.nii"), &ignore).is_ok());
}

#[test]
fn anatomical_views_of_oriented_data() {
    let dir = TempDir::new("orient-views");
    let ras = ras_volume();
    let (stored, columns, origin) = las_storage(&ras);
    write_nifti_sform(&dir.path("las.nii"), &stored, columns, origin);
    let centre = DVec3::new(9.5, 17.25, 10.8);
    for (view, direction, up) in [
        ("anterior", DVec3::Y, DVec3::Z),
        ("posterior", -DVec3::Y, DVec3::Z),
        ("right", DVec3::X, DVec3::Z),
        ("left", -DVec3::X, DVec3::Z),
        ("superior", DVec3::Z, DVec3::Y),
        ("inferior", -DVec3::Z, DVec3::Y),
        ("+x", DVec3::X, DVec3::Y),
    ] {
        let (image, stats) = render(&dir, "las.nii", None, &["--view", view]);
        let w = &stats["orientation"];
        let get = |key: &str| DVec3::from_array([0, 1, 2].map(|i| w[key][i].as_f64().unwrap()));
        let offset = get("world_eye") - centre;
        assert!(
            offset.normalize().dot(direction) > 1.0 - 1e-9 && offset.length() > 30.0,
            "{view}: the eye is at {offset} from the centre"
        );
        assert!(
            (get("world_up") - up).length() < 1e-9,
            "{view}: up {}",
            get("world_up")
        );
        // Framed: something in the middle, nothing on the border.
        assert!(image.get(24, 24)[3] > 0.0, "{view}: nothing in the middle");
        assert!((0..48).all(|x| image.get(x, 0)[3] == 0.0 && image.get(x, 47)[3] == 0.0));
    }
    // With --target, the view's eye lies on its side of the target, not of the centre.
    let (_, stats) = render(
        &dir,
        "las.nii",
        None,
        &["--view", "anterior", "--target", "5,10,8"],
    );
    let eye: Vec<f64> = (0..3)
        .map(|i| stats["orientation"]["world_eye"][i].as_f64().unwrap())
        .collect();
    assert!(
        (eye[0] - 5.0).abs() < 1e-9 && (eye[2] - 8.0).abs() < 1e-9 && eye[1] > 40.0,
        "{eye:?}"
    );
    // The anterior view sees the patient's right on the image's left.
    let (image, _) = render(&dir, "las.nii", None, &["--view", "anterior"]);
    let (mirror, _) = render(
        &dir,
        "las.nii",
        None,
        &["--view", "anterior", "--up", "0,0,-1"],
    );
    assert!(
        psnr(&image, &mirror) < 30.0,
        "the view is symmetric: the test sees nothing"
    );
    // Not for data without an orientation.
    io::write_raw(&dir.path("ras.raw"), &ras, false).unwrap();
    fails(
        &[
            "render",
            dir.path("ras.raw").to_str().unwrap(),
            "--dims",
            "20,24,28",
            "--dtype",
            "f32",
            "--view",
            "anterior",
        ],
        &["anatomical views need a patient orientation", "--view +x"],
    );
}

#[test]
fn orientation_round_trips_through_the_writers_and_info_prints_it() {
    let ras = ras_volume();
    let (stored, columns, origin) = las_storage(&ras);
    let oriented = stored.oriented(columns, origin, true, "test").unwrap();
    let o = oriented.orientation().unwrap().clone();
    // The reflection is gone, and the voxels are RAS-ordered along x again.
    assert_eq!(o.axis_codes(), "RIA");
    let dir = TempDir::new("orient-write");
    for name in ["w.nii", "w.nii.gz", "w.nrrd", "w.nhdr"] {
        let path = dir.path(name);
        if name.contains("nii") {
            io::write_nifti(&path, &oriented).unwrap();
        } else {
            io::write_nrrd(&path, &oriented, name.ends_with("nhdr"), false).unwrap();
        }
        let back = io::load(&path, &RawOptions::default()).unwrap();
        assert_eq!(back.data(), oriented.data(), "{name}");
        let b = back.orientation().unwrap();
        assert!(
            (b.rotation() - o.rotation()).abs_diff_eq(DMat3::ZERO, 1e-6),
            "{name}"
        );
        assert!((b.origin() - o.origin()).length() < 1e-5, "{name}");
        let text = sampar_cli::describe(&back);
        assert!(
            text.contains("voxel axes point RIA (RAS+ mm)"),
            "{name}: {text}"
        );
    }
    // A volume without orientation is written without one (NIfTI codes 0, NRRD spacings).
    let path = dir.path("plain.nii");
    io::write_nifti(&path, &ras).unwrap();
    let back = io::load(&path, &RawOptions::default()).unwrap();
    assert!(back.orientation().is_none());
    assert!(sampar_cli::describe(&back).contains("orientation none"));
}

#[test]
fn a_nifti_affine_in_metres_or_microns_is_placed_in_millimetres() {
    let dir = TempDir::new("orient-units");
    let v = Volume::from_fn_f32([3, 2, 2], [1.0; 3], |i, _, _| i as f32).unwrap();
    for (code, per_mm) in [(1u8, 1e-3), (2, 1.0), (3, 1e3), (0, 1.0)] {
        let path = dir.path(&format!("u{code}.nii"));
        let columns = [
            DVec3::X * 0.5 * per_mm,
            DVec3::Y * 2.0 * per_mm,
            DVec3::Z * per_mm,
        ];
        write_nifti_sform(&path, &v, columns, DVec3::new(10.0, 0.0, 0.0) * per_mm);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[123] = code; // xyzt_units: metre 1, mm 2, micron 3, unknown 0
        std::fs::write(&path, bytes).unwrap();
        let back = io::load(&path, &RawOptions::default()).unwrap();
        let s = back.spacing();
        assert!(
            (s[0] - 0.5).abs() < 1e-6 && (s[1] - 2.0).abs() < 1e-6 && (s[2] - 1.0).abs() < 1e-6,
            "units {code}: spacing {s:?} mm"
        );
        let origin = back.orientation().unwrap().origin();
        assert!(
            (origin.x - 10.0).abs() < 1e-4,
            "units {code}: origin {origin}"
        );
    }
}
