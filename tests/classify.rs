//! The classification table and the opacity polynomial (`docs/datapath.md` §5).
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/classify.rs`.

use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::render::{self, RenderSettings};

use crate::common::*;

#[test]
fn the_table_costs_less_than_70_db_on_the_built_in_scenes() {
    // Each built-in scene with its preset, rendered with the table and with the exact transfer
    // function (f64 and powf per sample), parallel and perspective.
    for (scene, size) in [(Scene::Blobs, 64), (Scene::Phantom, 64)] {
        let volume = scene.generate([size; 3]).unwrap();
        let p = pyramid(volume);
        let tf = TransferFunction::preset(scene.preset()).unwrap();
        for parallel in [false, true] {
            let camera = view(p.base(), DVec3::new(0.3, -0.5, 1.0), parallel, 96);
            let table = render_with(&p, &camera, &tf, &RenderSettings::default());
            let mut exact = RenderSettings::default();
            exact.shearwarp.exact_classification = true;
            let (reference, _) = render::render(&p, &camera, &tf, &exact, &|_, _| {}).unwrap();
            let db = psnr(&table, &reference);
            println!("{scene:?} parallel={parallel}: table vs exact {db:.1} dB");
            assert!(db > 70.0, "{scene:?} parallel={parallel}: {db:.1} dB");
        }
    }
}
