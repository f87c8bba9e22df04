//! Projection modes in the oracle: the same bits in every engine (the oracle's part of
//! `tests/modes.rs`).

use super::common::*;
use crate::data::procedural::Scene;
use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::{Camera, Projection};
use crate::output::Image;
use crate::render::{self, Engine, RenderSettings};
use crate::settings::LaneChoice;
use crate::settings::ProjectionMode;
use crate::settings::{Arith, FixedFormat};
use crate::Pyramid;
use glam::DVec3;

const MODES: [ProjectionMode; 3] = [
    ProjectionMode::Mip,
    ProjectionMode::Minip,
    ProjectionMode::Average,
];

fn settings(engine: Engine, mode: ProjectionMode) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.mode = mode;
    s.raycast.mode = mode;
    s
}

fn run(p: &Pyramid, camera: &Camera, tf: &TransferFunction, s: &RenderSettings) -> Image {
    render::render(p, camera, tf, s, &|_, _| {}).unwrap().0
}

#[test]
fn modes_give_the_same_bits_in_every_lane_skip_thread_count_oracle_and_emulator() {
    let p = pyramid(Scene::Shell.generate([24, 27, 25]).unwrap());
    let tf = TransferFunction::preset("shell").unwrap();
    let centre = DVec3::from_array(p.base().centre());
    let cameras = [
        camera_at(
            centre + DVec3::new(4.0, 3.0, 18.0),
            centre,
            Projection::Perspective { fov_deg: 70.0 },
            30,
        ),
        view(p.base(), DVec3::new(-0.35, 1.0, 0.25), true, 30),
    ];
    for camera in &cameras {
        for mode in MODES {
            for arith in [Arith::F32, Arith::Fixed(FixedFormat::default())] {
                let mut s = settings(Engine::ShearWarp, mode);
                s.shearwarp.arith = arith;
                let image = run(&p, camera, &tf, &s);
                let classifier = s.shearwarp.classifier(&tf, p.base().value_range());
                let oracle =
                    crate::engine::shearwarp::oracle::render(&p, &classifier, camera, &s.shearwarp)
                        .unwrap()
                        .0;
                assert!(
                    same_bits(&image, &oracle),
                    "{mode:?} {arith:?}: oracle rmse {}",
                    rmse(&image, &oracle)
                );
                for (lanes, skip, threads) in [
                    (LaneChoice::Scalar, true, 1),
                    (LaneChoice::Auto, false, 3),
                    (LaneChoice::Portable, true, 2),
                    (LaneChoice::Avx2, true, 2),
                ] {
                    if !lanes.available() {
                        continue;
                    }
                    let mut t = s;
                    (t.shearwarp.lanes, t.shearwarp.skip, t.threads) = (lanes, skip, Some(threads));
                    let other = run(&p, camera, &tf, &t);
                    assert!(
                        same_bits(&image, &other),
                        "{mode:?} {arith:?} {lanes:?} lanes skip {skip}"
                    );
                }
                let mut e = s;
                e.engine = Engine::Emulator;
                let emulated = run(&p, camera, &tf, &e);
                assert!(
                    same_bits(&image, &emulated),
                    "{mode:?} {arith:?}: emulator rmse {}",
                    rmse(&image, &emulated)
                );
            }
        }
    }
}
