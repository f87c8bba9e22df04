//! # sampar-core
//!
//! Volumes, the sample-order reference ray caster, and (in later modules) the shear-warp
//! renderer, mip pyramid, separable kernels, skewed memory and the cycle-level emulator of the
//! pipeline architecture of Ogata, Ohkami, Pfister, Lauer and Dohi (J. ITE 54(9), 2000).

pub mod error;
pub mod io;
pub mod volume;

pub use error::{Error, Result};
pub use volume::{Volume, VoxelData, VoxelType};
