//! sampar: re-exports [`sampar_core`].
pub use sampar_core::*;
