//! Multi-resolution skewed memory (§4.6, Eq. 7-9, generalised): one-to-one, invertible,
//! conflict-free along every axis, Eq. 8 exactly for the paper's cubes, and coarse levels.

use proptest::prelude::*;
use sampar::engine::emulator::skew::{module_of, padded_row, PhysicalAddress, SkewedMemory};

fn dims() -> impl Strategy<Value = [usize; 3]> {
    [1usize..=40, 1usize..=40, 1usize..=40]
}

/// Every voxel of `level` gets a distinct (module, index) with index < words_per_module, and
/// `logical` inverts `address`.
fn check_bijective(mem: &SkewedMemory, level: u32) -> Result<(), TestCaseError> {
    let [nx, ny, nz] = mem.level_dims(level);
    let words = mem.words_per_module(level);
    let mut seen = vec![false; mem.n_p() * words];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let a = mem.address(level, i, j, k);
                prop_assert_eq!(a.level, level);
                prop_assert!(a.module < mem.n_p());
                prop_assert!(a.index < words, "index {} >= {}", a.index, words);
                let slot = &mut seen[a.module * words + a.index];
                prop_assert!(!*slot, "({}, {}, {}) collides at {:?}", i, j, k, a);
                *slot = true;
                prop_assert_eq!(mem.logical(a), Some([i, j, k]));
            }
        }
    }
    // The words no voxel took are exactly the padding, and `logical` says so.
    let padding = seen.iter().filter(|&&s| !s).count();
    prop_assert_eq!(padding, mem.footprint()[level as usize].padding_words);
    for (w, _) in seen.iter().enumerate().filter(|(_, &s)| !s) {
        let a = PhysicalAddress {
            module: w / words,
            level,
            index: w % words,
        };
        prop_assert_eq!(mem.logical(a), None);
    }
    Ok(())
}

/// Any `N_p` consecutive voxels of every beam along i, j and k (all of them, if the beam is
/// shorter) lie in distinct modules.
fn check_conflict_free(mem: &SkewedMemory, level: u32) -> Result<(), TestCaseError> {
    let n_p = mem.n_p();
    let dims = mem.level_dims(level);
    for axis in 0..3 {
        let len = dims[axis];
        let window = len.min(n_p);
        // The other two axes pick the beam.
        let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
        for u in 0..dims[a1] {
            for w in 0..dims[a2] {
                let voxel = |t: usize| {
                    let mut x = [0; 3];
                    x[axis] = t;
                    x[a1] = u;
                    x[a2] = w;
                    x
                };
                let module = |t: usize| {
                    let [i, j, k] = voxel(t);
                    mem.address(level, i, j, k).module
                };
                // Sliding window of module counts: each window of `window` voxels has no repeat.
                let mut count = vec![0u32; n_p];
                let mut repeats = 0;
                for t in 0..len {
                    let m = module(t);
                    count[m] += 1;
                    if count[m] == 2 {
                        repeats += 1;
                    }
                    if t >= window {
                        let old = module(t - window);
                        if count[old] == 2 {
                            repeats -= 1;
                        }
                        count[old] -= 1;
                    }
                    if t + 1 >= window {
                        prop_assert_eq!(
                            repeats,
                            0,
                            "axis {} beam ({}, {}) window ending at {}",
                            axis,
                            u,
                            w,
                            t
                        );
                    }
                }
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(crate::common::proptest_config(64))]

    #[test]
    fn map_is_one_to_one_and_invertible(
        n_p in 1usize..=64,
        levels in prop::collection::vec(dims(), 1..=3),
    ) {
        let mem = SkewedMemory::new(n_p, &levels).unwrap();
        for l in 0..mem.levels() {
            check_bijective(&mem, l)?;
        }
    }

    #[test]
    fn beams_are_conflict_free(n_p in 1usize..=64, d in dims()) {
        let mem = SkewedMemory::new(n_p, &[d]).unwrap();
        check_conflict_free(&mem, 0)?;
    }

    #[test]
    fn module_is_sum_mod_n_p(n_p in 1usize..=64, d in dims()) {
        let mem = SkewedMemory::new(n_p, &[d]).unwrap();
        let [nx, ny, nz] = d;
        for (i, j, k) in [(0, 0, 0), (nx - 1, ny - 1, nz - 1), (nx / 2, ny / 3, nz - 1)] {
            prop_assert_eq!(mem.address(0, i, j, k).module, module_of(i, j, k, n_p));
            prop_assert_eq!(module_of(i, j, k, n_p), (i + j + k) % n_p);
        }
    }

    #[test]
    fn footprint_adds_up(n_p in 1usize..=64, d in dims()) {
        let mem = SkewedMemory::new(n_p, &[d]).unwrap();
        let f = mem.footprint()[0];
        let px = padded_row(d[0], n_p);
        prop_assert_eq!(f.padded_row, px);
        prop_assert!(px >= n_p && px.is_multiple_of(n_p) && px >= d[0] && px < d[0] + n_p);
        prop_assert_eq!(f.words_per_module, px / n_p * d[1] * d[2]);
        prop_assert_eq!(f.total_words, n_p * f.words_per_module);
        prop_assert_eq!(f.padding_words, f.total_words - d[0] * d[1] * d[2]);
        prop_assert_eq!(f.bytes(2), 2 * f.total_words);
    }

    #[test]
    fn store_puts_each_voxel_at_its_address(n_p in 1usize..=64, d in dims()) {
        let mem = SkewedMemory::new(n_p, &[d]).unwrap();
        let [nx, ny, nz] = d;
        // Voxel value = 1 + its linear index, so 0 marks padding.
        let data: Vec<u32> = (1..=(nx * ny * nz) as u32).collect();
        let modules = mem.store(0, &data);
        prop_assert_eq!(modules.len(), n_p);
        for m in &modules {
            prop_assert_eq!(m.len(), mem.words_per_module(0));
        }
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let a = mem.address(0, i, j, k);
                    prop_assert_eq!(modules[a.module][a.index], data[i + nx * (j + ny * k)]);
                }
            }
        }
        let zeros = modules.iter().flatten().filter(|&&v| v == 0).count();
        prop_assert_eq!(zeros, mem.footprint()[0].padding_words);
    }
}

/// Eq. 7-9 verbatim, for a cube level of edge `v` (a multiple of `n_p`).
fn paper_address(i: usize, j: usize, k: usize, v: usize, n_p: usize) -> (usize, usize) {
    let m = (i + j + k) % v;
    (m % n_p, m / n_p + j * v / n_p + k * v * v / n_p)
}

#[test]
fn cubes_match_eq_7_to_9_exactly() {
    for (v, n_p) in [(8, 4), (16, 4), (4, 4), (16, 8), (32, 2)] {
        let mem = SkewedMemory::new(n_p, &[[v, v, v]]).unwrap();
        assert_eq!(mem.padded_row(0), v, "px = V' when N_p | V'");
        assert_eq!(mem.footprint()[0].padding_words, 0);
        for k in 0..v {
            for j in 0..v {
                for i in 0..v {
                    let a = mem.address(0, i, j, k);
                    assert_eq!(
                        (a.module, a.index),
                        paper_address(i, j, k, v, n_p),
                        "V={v} N_p={n_p} voxel ({i}, {j}, {k})"
                    );
                }
            }
        }
    }
}

#[test]
fn pyramid_levels_match_eq_8_while_v_prime_ge_n_p() {
    // V = 16, N_p = 4: levels 16, 8, 4 follow Eq. 8 with V' = V/D; levels 2 and 1 (V' < N_p,
    // where Eq. 8 has V'/N_p < 1) pad their rows to N_p.
    let mem = SkewedMemory::for_pyramid(4, [16, 16, 16], 5).unwrap();
    for l in 0..3 {
        let v = 16 >> l;
        for k in 0..v {
            for j in 0..v {
                for i in 0..v {
                    let a = mem.address(l, i, j, k);
                    assert_eq!((a.module, a.index), paper_address(i, j, k, v, 4));
                    // Original-grid addressing, first line of Eq. 9.
                    let d = 1 << l;
                    assert_eq!(mem.address_from_base(l, i * d + d - 1, j * d, k * d), a);
                }
            }
        }
    }
    for l in 0..mem.levels() {
        check_bijective(&mem, l).unwrap();
        check_conflict_free(&mem, l).unwrap();
    }
}

#[test]
fn coarse_levels_below_n_p() {
    // V' = 2 with N_p = 4: px = 4, one word per row and module, half of them padding.
    let mem = SkewedMemory::for_pyramid(4, [16, 16, 16], 5).unwrap();
    let f = mem.footprint();
    assert_eq!(f[3].dims, [2, 2, 2]);
    assert_eq!(f[3].padded_row, 4);
    assert_eq!(mem.words_per_module(3), 4);
    assert_eq!(f[3].padding_words, 8);
    // V' = 1: a single voxel in module 0, word 0.
    assert_eq!(f[4].dims, [1, 1, 1]);
    assert_eq!(
        mem.address(4, 0, 0, 0),
        PhysicalAddress {
            module: 0,
            level: 4,
            index: 0
        }
    );
    // A 2x2x2 level's 2x2 slice, read along i: each scanline in distinct modules.
    for k in 0..2 {
        for j in 0..2 {
            assert_ne!(
                mem.address(3, 0, j, k).module,
                mem.address(3, 1, j, k).module
            );
        }
    }
}

#[test]
fn odd_pyramid_covers_every_base_voxel() {
    // Ceil-halving: floor(i/D) of every base voxel is a level voxel, even for odd sizes.
    let base = [5, 7, 3];
    let mem = SkewedMemory::for_pyramid(4, base, 4).unwrap();
    assert_eq!(mem.level_dims(1), [3, 4, 2]);
    assert_eq!(mem.level_dims(3), [1, 1, 1]);
    for l in 0..mem.levels() {
        for k in 0..base[2] {
            for j in 0..base[1] {
                for i in 0..base[0] {
                    let a = mem.address_from_base(l, i, j, k);
                    let d = 1 << l;
                    assert_eq!(mem.logical(a), Some([i / d, j / d, k / d]));
                }
            }
        }
    }
}

#[test]
fn bad_configurations_are_refused() {
    for n_p in [0, 65, 1000] {
        let msg = SkewedMemory::new(n_p, &[[8, 8, 8]])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("between 1 and 64"), "{msg}");
    }
    assert!(SkewedMemory::new(64, &[[8, 8, 8]]).is_ok());
    assert!(SkewedMemory::new(1, &[[8, 8, 8]]).is_ok());
    assert!(SkewedMemory::new(4, &[[8, 8, 8], [0, 4, 4]]).is_err());
    assert!(SkewedMemory::new(4, &[[usize::MAX, 2, 2]]).is_err());
    // Out-of-memory physical addresses have no voxel.
    let mem = SkewedMemory::new(4, &[[8, 8, 8]]).unwrap();
    let bad = [(4, 0, 0), (0, 1, 0), (0, 0, mem.words_per_module(0))];
    for (module, level, index) in bad {
        let a = PhysicalAddress {
            module,
            level,
            index,
        };
        assert_eq!(mem.logical(a), None, "{a:?}");
    }
}

#[test]
#[should_panic(expected = "outside level")]
fn address_outside_the_level_panics() {
    let mem = SkewedMemory::new(4, &[[8, 8, 8]]).unwrap();
    mem.address(0, 8, 0, 0);
}

#[test]
#[should_panic(expected = "needs 512 voxels")]
fn store_checks_the_level_size() {
    let mem = SkewedMemory::new(4, &[[8, 8, 8]]).unwrap();
    mem.store(0, &[0u8; 100]);
}
