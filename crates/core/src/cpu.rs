//! What this CPU can run, asked once here so that the layers below the engines (the warp) and
//! the engines' lanes agree on it without one using the other.

/// True when this machine has AVX2 with POPCNT and BMI1: what the AVX2 kernels are compiled
/// for (the shear-warp lanes and the warp's rows).
#[cfg(target_arch = "x86_64")]
pub fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("popcnt")
        && std::arch::is_x86_feature_detected!("bmi1")
}

/// True when this machine has AVX-512F with everything [`has_avx2`] needs, and BMI2: what the
/// AVX-512 kernels are compiled for.
#[cfg(target_arch = "x86_64")]
pub fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && has_avx2()
        && std::arch::is_x86_feature_detected!("bmi2")
}

/// No AVX2 off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub fn has_avx2() -> bool {
    false
}

/// No AVX-512 off x86-64.
#[cfg(not(target_arch = "x86_64"))]
pub fn has_avx512() -> bool {
    false
}
