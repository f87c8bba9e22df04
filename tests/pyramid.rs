//! The 3D mip pyramid (§4.5, Eq. 6): level sizes, the averaging rule, laziness, memory, threads.

use sampar::data::pyramid::{level_for_area, level_position, Pyramid};
use sampar::{Volume, VoxelData, VoxelType};
use std::sync::Arc;

fn pyramid(v: Volume) -> Pyramid {
    Pyramid::new(Arc::new(v))
}

/// A volume of `ty` whose every voxel is `value`.
fn constant(dims: [usize; 3], ty: VoxelType, value: f64) -> Volume {
    let n = dims.iter().product();
    let data = match ty {
        VoxelType::U8 => VoxelData::U8(vec![value as u8; n]),
        VoxelType::U16 => VoxelData::U16(vec![value as u16; n]),
        VoxelType::I16 => VoxelData::I16(vec![value as i16; n]),
        VoxelType::F32 => VoxelData::F32(vec![value as f32; n]),
    };
    Volume::new(dims, [1.0; 3], data).unwrap()
}

/// A volume of `ty` with pseudo-random voxels in the type's range.
fn noise(dims: [usize; 3], ty: VoxelType, seed: u64) -> Volume {
    let n: usize = dims.iter().product();
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let data = match ty {
        VoxelType::U8 => VoxelData::U8((0..n).map(|_| next() as u8).collect()),
        VoxelType::U16 => VoxelData::U16((0..n).map(|_| next() as u16).collect()),
        VoxelType::I16 => VoxelData::I16((0..n).map(|_| next() as i16).collect()),
        VoxelType::F32 => VoxelData::F32(
            (0..n)
                .map(|_| (next() % 4096) as f32 * 0.25 - 512.0)
                .collect(),
        ),
    };
    Volume::new(dims, [0.5, 1.0, 2.0], data).unwrap()
}

/// The exact mean of the clamped 2x2x2 parent block of level-1 voxel `(i, j, k)`.
fn block_mean(v: &Volume, i: usize, j: usize, k: usize) -> f64 {
    let d = v.dims();
    let mut s = 0.0;
    for c in 0..2 {
        for b in 0..2 {
            for a in 0..2 {
                let p = |x: usize, o: usize, n: usize| (2 * x + o).min(n - 1);
                s += v.value(p(i, a, d[0]), p(j, b, d[1]), p(k, c, d[2])) as f64;
            }
        }
    }
    s / 8.0
}

fn mean(v: &Volume) -> f64 {
    (0..v.len())
        .map(|i| v.data().get_f32(i) as f64)
        .sum::<f64>()
        / v.len() as f64
}

#[test]
fn level_dims_even_odd_and_one() {
    let p = pyramid(constant([8, 5, 1], VoxelType::U8, 0.0));
    assert_eq!(p.top_level(), 3);
    assert_eq!(p.level_dims(0), [8, 5, 1]);
    assert_eq!(p.level_dims(1), [4, 3, 1]);
    assert_eq!(p.level_dims(2), [2, 2, 1]);
    assert_eq!(p.level_dims(3), [1, 1, 1]);
    assert!(p.levels_built().is_empty());
    for l in 0..=3 {
        assert_eq!(p.level(l).dims(), p.level_dims(l));
    }
    assert_eq!(
        pyramid(constant([1, 1, 1], VoxelType::U8, 0.0)).top_level(),
        0
    );
    assert_eq!(
        pyramid(constant([2, 1, 1], VoxelType::U8, 0.0)).top_level(),
        1
    );
    assert_eq!(
        pyramid(constant([3, 1, 2], VoxelType::U8, 0.0)).top_level(),
        2
    );
    assert_eq!(
        pyramid(constant([64, 64, 64], VoxelType::U8, 0.0)).top_level(),
        6
    );
    assert_eq!(
        pyramid(constant([65, 3, 7], VoxelType::U8, 0.0)).top_level(),
        7
    );
}

#[test]
fn levels_keep_type_and_double_spacing() {
    for ty in VoxelType::ALL {
        let p = pyramid(noise([9, 6, 4], ty, 3));
        for l in 0..=p.top_level() {
            let v = p.level(l);
            assert_eq!(v.voxel_type(), ty);
            let d = (1u32 << l) as f64;
            assert_eq!(v.spacing(), [0.5 * d, 1.0 * d, 2.0 * d]);
        }
    }
}

#[test]
fn f32_power_of_two_dyadic_mean_is_exact() {
    // Quarter-integer values: every partial sum is exact in f32, so each level keeps the mean.
    let v = noise([16, 8, 32], VoxelType::F32, 7);
    let m0 = mean(&v);
    let p = pyramid(v);
    for l in 1..=p.top_level() {
        assert_eq!(mean(p.level(l)), m0, "level {l}");
    }
    assert_eq!(p.level(p.top_level()).value(0, 0, 0) as f64, m0);
}

#[test]
fn integer_levels_are_the_rounded_block_means() {
    for ty in [VoxelType::U8, VoxelType::U16, VoxelType::I16] {
        // [64, 64, 66] is large enough for the level to be built on several threads.
        for dims in [[16, 16, 16], [7, 5, 3], [64, 64, 66]] {
            let v = noise(dims, ty, 11);
            let p = pyramid(v.clone());
            let l1 = p.level(1);
            let d = l1.dims();
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let exact = block_mean(&v, i, j, k);
                        let got = l1.value(i, j, k) as f64;
                        // Half up: exact - 1/2 < got <= exact + 1/2.
                        assert!(got - exact <= 0.5 && exact - got < 0.5, "{ty} {i} {j} {k}");
                        assert_eq!(got, (exact + 0.5).floor(), "{ty} {i} {j} {k}");
                    }
                }
            }
            if dims == [16, 16, 16] {
                assert!((mean(l1) - mean(&v)).abs() <= 0.5, "{ty}");
            }
        }
    }
}

#[test]
fn constant_volumes_stay_constant_without_overflow() {
    let cases = [
        (VoxelType::U8, 255.0),
        (VoxelType::U8, 0.0),
        (VoxelType::U16, 65535.0),
        (VoxelType::I16, -32768.0),
        (VoxelType::I16, 32767.0),
        (VoxelType::F32, -1.5e38),
        (VoxelType::F32, 3.25),
    ];
    for (ty, c) in cases {
        for dims in [[8, 8, 8], [7, 5, 3], [1, 1, 9]] {
            let p = pyramid(constant(dims, ty, c));
            for l in 0..=p.top_level() {
                let v = p.level(l);
                for idx in 0..v.len() {
                    assert_eq!(v.data().get_f32(idx), c as f32, "{ty} {dims:?} level {l}");
                }
            }
        }
    }
}

#[test]
fn f32_near_max_stays_finite() {
    let p = pyramid(constant([2, 2, 2], VoxelType::F32, f32::MAX as f64));
    assert_eq!(p.level(1).value(0, 0, 0), f32::MAX);
}

/// A 2x2x2 volume of `ty` holding `v` (x fastest), and its level 1.
fn block_of(ty: VoxelType, v: [i32; 8]) -> f32 {
    let data = match ty {
        VoxelType::U8 => VoxelData::U8(v.map(|x| x as u8).to_vec()),
        VoxelType::I16 => VoxelData::I16(v.map(|x| x as i16).to_vec()),
        VoxelType::U16 => VoxelData::U16(v.map(|x| x as u16).to_vec()),
        VoxelType::F32 => VoxelData::F32(v.map(|x| x as f32).to_vec()),
    };
    let p = pyramid(Volume::new([2, 2, 2], [1.0; 3], data).unwrap());
    assert_eq!(p.top_level(), 1);
    p.level(1).value(0, 0, 0)
}

#[test]
fn known_blocks_give_the_rounded_mean() {
    // (sum + 4) >> 3.
    assert_eq!(block_of(VoxelType::U8, [1, 2, 1, 2, 1, 2, 1, 2]), 2.0); // 12: 1.5 -> 2
    assert_eq!(block_of(VoxelType::U8, [1, 0, 1, 0, 1, 0, 1, 0]), 1.0); // 4: 0.5 -> 1
    assert_eq!(block_of(VoxelType::U8, [3, 0, 0, 0, 0, 0, 0, 0]), 0.0); // 3: 0.375 -> 0
    assert_eq!(block_of(VoxelType::U8, [5, 6, 0, 0, 0, 0, 0, 0]), 1.0); // 11: 1.375 -> 1
    assert_eq!(
        block_of(VoxelType::U16, [65535, 65535, 65535, 65535, 0, 0, 0, 0]),
        32768.0
    );
    // i16 negative sums round half up too (an arithmetic shift, not truncation toward zero).
    assert_eq!(
        block_of(VoxelType::I16, [-1, -2, -1, -2, -1, -2, -1, -2]),
        -1.0
    ); // -12: -1.5 -> -1
    assert_eq!(
        block_of(VoxelType::I16, [-1, -2, -1, -2, -1, -2, -1, -3]),
        -2.0
    ); // -13: -1.625 -> -2
    assert_eq!(block_of(VoxelType::I16, [-1, 0, -1, 0, -1, 0, -1, 0]), 0.0); // -4: -0.5 -> 0
    assert_eq!(block_of(VoxelType::I16, [-5, 0, 0, 0, 0, 0, 0, 0]), -1.0); // -5: -0.625 -> -1
    assert_eq!(block_of(VoxelType::F32, [1, 2, 1, 2, 1, 2, 1, 2]), 1.5);
}

#[test]
fn f32_adds_in_the_fixed_order() {
    // ((1e8 + 1) + (-1e8 + 1)) + ((0 + 0) + (0 + 0)) = 0 in f32; (1e8 - 1e8) + (1 + 1) would be 2.
    let v = [1e8f32, 1.0, -1e8, 1.0, 0.0, 0.0, 0.0, 0.0];
    let p = pyramid(Volume::new([2, 2, 2], [1.0; 3], VoxelData::F32(v.to_vec())).unwrap());
    assert_eq!(p.level(1).value(0, 0, 0), 0.0);
    // Along k: the two slice sums are added last. ((1e8 + 0) + (0 + 0)) + ((-1e8 + 0) + (1 + 1))
    // is 1e8 + -1e8 = 0 in f32, where a running sum in index order would reach 2.
    let v = [1e8f32, 0.0, 0.0, 0.0, -1e8, 0.0, 1.0, 1.0];
    let p = pyramid(Volume::new([2, 2, 2], [1.0; 3], VoxelData::F32(v.to_vec())).unwrap());
    assert_eq!(p.level(1).value(0, 0, 0), 0.0);
}

#[test]
fn odd_axes_repeat_the_edge_voxel() {
    // 1D: [1, 2, 7] -> [1.5, 7]: the last voxel is its own missing child.
    let p = pyramid(Volume::new([3, 1, 1], [1.0; 3], VoxelData::F32(vec![1.0, 2.0, 7.0])).unwrap());
    let l1 = p.level(1);
    assert_eq!(l1.dims(), [2, 1, 1]);
    assert_eq!((l1.value(0, 0, 0), l1.value(1, 0, 0)), (1.5, 7.0));
    assert_eq!(p.level(2).value(0, 0, 0), (1.5 + 7.0) / 2.0);
    // u8: [10, 11, 200] -> [(4*10 + 4*11 + 4) >> 3, 200] = [11, 200].
    let p = pyramid(Volume::new([3, 1, 1], [1.0; 3], VoxelData::U8(vec![10, 11, 200])).unwrap());
    assert_eq!(
        (p.level(1).value(0, 0, 0), p.level(1).value(1, 0, 0)),
        (11.0, 200.0)
    );
    // 3D, odd on every axis: the corner voxel is the parent's corner voxel, the edges are
    // averages of the edge voxels only.
    let v =
        Volume::from_fn_f32([3, 5, 3], [1.0; 3], |i, j, k| (i + 4 * j + 16 * k) as f32).unwrap();
    let p = pyramid(v.clone());
    let l1 = p.level(1);
    assert_eq!(l1.dims(), [2, 3, 2]);
    assert_eq!(l1.value(1, 2, 1), v.value(2, 4, 2));
    for (i, j, k) in [(1, 0, 0), (0, 2, 1), (1, 1, 1), (0, 0, 0)] {
        assert_eq!(
            l1.value(i, j, k) as f64,
            block_mean(&v, i, j, k),
            "{i} {j} {k}"
        );
    }
}

#[test]
fn levels_are_built_lazily() {
    let p = pyramid(noise([32, 32, 32], VoxelType::U16, 5));
    assert!(p.levels_built().is_empty());
    assert_eq!(p.overhead_bytes(), 0);
    let _ = p.level(0);
    assert!(p.levels_built().is_empty());
    let l2 = p.level(2).clone();
    assert_eq!(p.levels_built(), vec![1, 2]);
    assert_eq!(p.overhead_bytes(), (16 * 16 * 16 + 8 * 8 * 8) * 2);
    // Asking again builds nothing new and gives the same level.
    assert_eq!(p.level(2), &l2);
    assert_eq!(p.levels_built(), vec![1, 2]);
    let _ = p.level(4);
    assert_eq!(p.levels_built(), vec![1, 2, 3, 4]);
}

#[test]
#[should_panic(expected = "top level is 3")]
fn a_level_above_the_top_panics() {
    let p = pyramid(constant([8, 8, 8], VoxelType::U8, 0.0));
    let _ = p.level(4);
}

#[test]
fn overhead_of_a_cube_is_below_a_seventh() {
    let v = 64usize;
    for ty in VoxelType::ALL {
        let p = pyramid(constant([v; 3], ty, 1.0));
        let size = ty.size() as u64;
        let full = p.full_overhead_bytes();
        // sum_{L=1}^{6} (V/2^L)^3 = (V^3 - 1)/7 for V a power of two.
        assert_eq!(full, ((v * v * v - 1) / 7) as u64 * size);
        assert!((full as f64) < (v * v * v) as f64 / 7.0 * size as f64);
        assert_eq!(p.overhead_bytes(), 0);
        let _ = p.level(p.top_level());
        assert_eq!(p.overhead_bytes(), full);
    }
}

#[test]
fn level_position_maps_centres_to_indices() {
    for level in 0..6u32 {
        let d = (1u32 << level) as f64;
        for i in 0..10 {
            let centre = d * i as f64 + (d - 1.0) / 2.0;
            assert_eq!(level_position(centre, level), i as f64, "L={level} i={i}");
        }
    }
    assert_eq!(level_position(0.0, 1), -0.25);
    assert_eq!(level_position(7.0, 0), 7.0);
    // A level-L voxel's centre is the mean of its children's positions: the pyramid of a linear
    // ramp samples the ramp at level_position's inverse.
    let v = Volume::from_fn_f32([16, 1, 1], [1.0; 3], |i, _, _| i as f32).unwrap();
    let p = pyramid(v);
    for l in 1..=4 {
        let d = (1u32 << l) as f32;
        let lv = p.level(l);
        for i in 0..lv.dims()[0] {
            assert_eq!(lv.value(i, 0, 0), d * i as f32 + (d - 1.0) / 2.0);
        }
    }
}

#[test]
fn eq6_level_selection() {
    assert_eq!(level_for_area(0.5), 0);
    assert_eq!(level_for_area(1.0), 0);
    assert_eq!(level_for_area(1.99), 0);
    assert_eq!(level_for_area(2.0), 1);
    assert_eq!(level_for_area(3.9), 1);
    assert_eq!(level_for_area(4.0), 2);
    assert_eq!(level_for_area(f64::NAN), 0);
}

#[test]
fn concurrent_levels_agree() {
    fn is_sync<T: Sync + Send>() {}
    is_sync::<Pyramid>();
    let base = noise([64, 48, 40], VoxelType::I16, 9);
    let reference = pyramid(base.clone());
    let expect: Vec<Volume> = (0..=reference.top_level())
        .map(|l| reference.level(l).clone())
        .collect();
    // Plain threads asking for different levels at once.
    let p = pyramid(base.clone());
    std::thread::scope(|s| {
        for t in 0..6u32 {
            let (p, expect) = (&p, &expect);
            s.spawn(move || {
                for l in (0..=p.top_level()).rev().skip(t as usize % 3) {
                    assert_eq!(p.level(l), &expect[l as usize]);
                }
            });
        }
    });
    // Rayon tasks, as rendering threads are.
    let p = pyramid(base);
    rayon::scope(|s| {
        for t in 0..32u32 {
            let (p, expect) = (&p, &expect);
            s.spawn(move |_| {
                let l = 1 + t % p.top_level();
                assert_eq!(p.level(l), &expect[l as usize]);
            });
        }
    });
}
