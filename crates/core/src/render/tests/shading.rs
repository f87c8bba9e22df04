//! The gradient and the Phong term of one sample (the white-box part of `tests/shading.rs`).

use crate::datapath::shade::{gradient_component, lit, Shading};
use crate::Volume;

#[test]
fn gradients_are_central_differences_in_world_units() {
    // v = i^2 along x with spacing 0.5: interior (v[i+1] - v[i-1]) / (2 s) = 4 i, faces
    // one-sided; y and z constant: 0; an axis of one voxel: 0.
    let v = Volume::from_fn_f32([5, 3, 1], [0.5, 2.0, 1.0], |i, _, _| (i * i) as f32).unwrap();
    let gx = gradient_component(&v, 0);
    let row: Vec<f32> = gx[..5].to_vec();
    assert_eq!(row, [2.0, 4.0, 8.0, 12.0, 14.0]);
    assert!(gradient_component(&v, 1).iter().all(|&g| g == 0.0));
    assert!(gradient_component(&v, 2).iter().all(|&g| g == 0.0));
    // The light model: facing (d = 1), edge-on (d = 0), two-sided, flat.
    let s = Shading::default();
    let face = lit([0.0, 0.0, -3.0], [0.0, 0.0, 1.0], 0.0, &s);
    assert_eq!((face.a, face.s), (0.1 + 0.7, 0.2));
    let edge = lit([3.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0, &s);
    assert_eq!((edge.a, edge.s), (0.1, 0.0));
    let flat = lit([1e-7, 0.0, 0.0], [0.0, 0.0, 1.0], 1e-6, &s);
    assert_eq!((flat.a, flat.s), (1.0, 0.0));
    let zero = lit([0.0; 3], [0.0, 0.0, 1.0], 0.0, &s);
    assert_eq!((zero.a, zero.s), (1.0, 0.0));
    // At the extremes: no square overflows (1e30) or underflows (1e-30); not finite: unlit.
    for scale in [1e30f32, 1e-30] {
        let big = lit([0.0, 0.0, -3.0 * scale], [0.0, 0.0, 1.0], 0.0, &s);
        assert_eq!((big.a, big.s), (0.1 + 0.7, 0.2), "|g| ~ {scale}");
    }
    let inf = lit([f32::INFINITY, 0.0, 1.0], [0.0, 0.0, 1.0], 0.0, &s);
    assert_eq!((inf.a, inf.s), (1.0, 0.0));
    // d^p by squaring: p = 3 at d = 0.5 is 0.125.
    let half = lit(
        [1.0, 0.0, 3f32.sqrt()],
        [1.0, 0.0, 0.0],
        0.0,
        &Shading { power: 3, ..s },
    );
    assert!((half.s - 0.2 * 0.125).abs() < 1e-7, "{}", half.s);
}
