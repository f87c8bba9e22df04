//! The crop box in the oracle: the same bits in every shear-warp engine (the oracle's part of
//! `tests/views.rs`).

use glam::DVec3;

use super::common::*;
use crate::data::procedural::Scene;
use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::{Camera, Projection};
use crate::render::{self, Engine, RenderSettings};
use crate::settings::{BaseScale, Crop, LaneChoice};
use crate::Pyramid;

fn settings(engine: Engine, crop: Option<Crop>) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.crop = crop;
    s.raycast.crop = crop;
    s
}

fn run(p: &Pyramid, c: &Camera, tf: &TransferFunction, s: &RenderSettings) -> crate::output::Image {
    render::render(p, c, tf, s, &|_, _| {}).unwrap().0
}

#[test]
fn crop_gives_the_same_bits_in_every_shear_warp_engine() {
    let p = pyramid(Scene::Shell.generate([30, 33, 31]).unwrap());
    let tf = TransferFunction::preset("shell").unwrap();
    let centre = DVec3::from_array(p.base().centre());
    let cameras = [
        camera_at(
            centre + DVec3::new(5.0, 4.0, 24.0),
            centre,
            Projection::Perspective { fov_deg: 60.0 },
            32,
        ),
        view(p.base(), DVec3::new(0.9, 0.3, -0.4), true, 32),
        view(p.base(), DVec3::new(-0.2, -1.0, 0.3), false, 32),
    ];
    let crop = Crop::new([6.5, 22.0, -10.0, 20.25, 4.0, 26.0]).unwrap();
    for camera in &cameras {
        for (scale, n) in [(1, 1), (2, 3)] {
            let mut s = settings(Engine::ShearWarp, Some(crop));
            s.shearwarp.base_scale = BaseScale::Fixed(scale);
            s.shearwarp.preintegrate = n;
            let image = run(&p, camera, &tf, &s);
            let whole = {
                let mut w = s;
                w.shearwarp.crop = None;
                run(&p, camera, &tf, &w)
            };
            assert!(!same_bits(&image, &whole), "the crop changes the image");
            let classifier = s.shearwarp.classifier(&tf, p.base().value_range());
            let oracle =
                crate::engine::shearwarp::oracle::render(&p, &classifier, camera, &s.shearwarp)
                    .unwrap()
                    .0;
            assert!(
                same_bits(&image, &oracle),
                "oracle: rmse {}",
                rmse(&image, &oracle)
            );
            for (lanes, skip, threads) in [
                (LaneChoice::Scalar, true, 1),
                (LaneChoice::Auto, false, 3),
                (LaneChoice::Portable, true, 2),
            ] {
                let mut t = s;
                (t.shearwarp.lanes, t.shearwarp.skip, t.threads) = (lanes, skip, Some(threads));
                assert!(
                    same_bits(&image, &run(&p, camera, &tf, &t)),
                    "{lanes:?} lanes skip {skip}"
                );
            }
            let mut e = s;
            e.engine = Engine::Emulator;
            let emulated = run(&p, camera, &tf, &e);
            assert!(
                same_bits(&image, &emulated),
                "emulator: rmse {}",
                rmse(&image, &emulated)
            );
        }
    }
}
