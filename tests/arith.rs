//! The fixed-point datapath: its rules, and its error against f32.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/arith.rs`.

use glam::DVec3;
use sampar::render::{self, Engine, RenderSettings};
use sampar::settings::{Arith, FixedFormat};

use crate::common::*;

fn wide() -> FixedFormat {
    sampar::lab::fixedpoint::wide_format()
}

fn with(arith: Arith, engine: Engine) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        ..Default::default()
    };
    s.shearwarp.arith = arith;
    s
}

#[test]
fn arith_parses_and_refuses() {
    assert_eq!(Arith::parse("f32").unwrap(), Arith::F32);
    assert_eq!(
        Arith::parse("fixed").unwrap(),
        Arith::Fixed(FixedFormat::default())
    );
    let Arith::Fixed(f) = Arith::parse("fixed:10,14").unwrap() else {
        panic!()
    };
    assert_eq!((f.weight, f.acc), (10, 14));
    let Arith::Fixed(f) = Arith::parse("fixed:weight=8,trans=20,accbits=30").unwrap() else {
        panic!()
    };
    assert_eq!((f.weight, f.trans, f.acc_bits), (8, 20, 30));
    for bad in [
        "f64",
        "fixed:1,2,3",
        "fixed:weight=0",
        "fixed:acc=30,accbits=20",
        "fixed:size=3",
        "fixed:x,y",
    ] {
        let err = Arith::parse(bad).unwrap_err().to_string();
        assert!(err.contains("--arith"), "{bad}: {err}");
    }
}

#[test]
fn wide_fixed_point_matches_f32() {
    let p = pyramid(smooth_blobs([24, 20, 16], [1.0; 3]));
    let tf = smooth_tf();
    for parallel in [true, false] {
        let camera = view(p.base(), DVec3::new(0.3, 0.2, 1.0), parallel, 48);
        let float = render_with(&p, &camera, &tf, &with(Arith::F32, Engine::ShearWarp));
        let fixed = render_with(
            &p,
            &camera,
            &tf,
            &with(Arith::Fixed(wide()), Engine::ShearWarp),
        );
        let db = psnr(&fixed, &float);
        assert!(db > 70.0, "wide fixed point vs f32: {db:.1} dB");
        let emulated = render_with(
            &p,
            &camera,
            &tf,
            &with(Arith::Fixed(wide()), Engine::Emulator),
        );
        assert!(same_bits(&fixed, &emulated));
    }
}

#[test]
fn fewer_bits_mean_larger_errors() {
    // Against the f32 image (so that sampling error, common to both, drops out): 4 weight bits
    // are far worse than 16, and 6 accumulator bits far worse than 20.
    let p = pyramid(smooth_blobs([24, 24, 24], [1.0; 3]));
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.3, 0.25, 1.0), false, 48);
    let float = render_with(&p, &camera, &tf, &with(Arith::F32, Engine::ShearWarp));
    let at = |f: FixedFormat| {
        psnr(
            &render_with(&p, &camera, &tf, &with(Arith::Fixed(f), Engine::ShearWarp)),
            &float,
        )
    };
    let (w4, w16) = (
        at(FixedFormat {
            weight: 4,
            ..wide()
        }),
        at(FixedFormat {
            weight: 16,
            ..wide()
        }),
    );
    assert!(
        w16 > w4 + 10.0,
        "weights: 4 bits {w4:.1} dB, 16 bits {w16:.1} dB"
    );
    let (a6, a20) = (
        at(FixedFormat { acc: 6, ..wide() }),
        at(FixedFormat { acc: 20, ..wide() }),
    );
    assert!(
        a20 > a6 + 10.0,
        "accumulators: 6 bits {a6:.1} dB, 20 bits {a20:.1} dB"
    );
}

#[test]
fn faint_slices_in_fixed_point() {
    // 1024 slices of opacity 1e-4: the fixed-point transmittance with 16 fraction bits rounds
    // T alpha (about 6.5 units of 2^-16) every slice; the error stays within 1024 half-units.
    let FaintSlab {
        pyramid: p,
        tf,
        camera,
        exact,
    } = faint_slab();
    for (trans, color) in [(16u32, 16u32), (24, 20)] {
        let f = FixedFormat {
            trans,
            color,
            ..FixedFormat::default()
        };
        for engine in [Engine::ShearWarp, Engine::Emulator] {
            let (image, _) =
                render::render(&p, &camera, &tf, &with(Arith::Fixed(f), engine), &|_, _| {})
                    .unwrap();
            let a = image.get(1, 1)[3] as f64;
            let bound = 1024.0 * 0.5 / (1u64 << trans) as f64
                + 1024.0 * 1e-4 * 0.5 / (1u64 << color) as f64 * 1e4;
            eprintln!(
                "FIG fixed trans={trans} color={color} {engine:?}: alpha error {:.3e}",
                a - exact
            );
            assert!(
                (a - exact).abs() < bound,
                "trans {trans}: {a} vs {exact} (bound {bound:.2e})"
            );
        }
    }
}

#[test]
fn bits_sweep_finds_the_smallest_widths() {
    let sweeps = sampar::lab::fixedpoint::reference_scenes(16, 24, Some(2)).unwrap();
    assert_eq!(sweeps.len(), 3);
    for sw in &sweeps {
        assert_eq!(sw.weight.len(), sampar::lab::fixedpoint::BITS.len());
        assert!(sw.f32_db.is_finite());
        // At 24 bits everything is within the tolerance of f32.
        assert!(sw.weight.last().unwrap().1 >= sw.f32_db - 0.5);
        assert!(
            sw.min_weight.is_some() && sw.min_acc.is_some(),
            "{}",
            sw.name
        );
    }
    // On [0, 1] data the accumulator's fraction bits are the precision: 4 bits are far from f32.
    let unit = &sweeps[2];
    assert!(
        unit.acc[0].2 + 20.0 < unit.acc.last().unwrap().2,
        "{:?}",
        unit.acc
    );
    let table = sampar::lab::fixedpoint::format_table(&sweeps);
    assert!(table.contains("Smallest widths within 0.5 dB of f32"));
}
