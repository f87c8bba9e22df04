//! sampar: re-exports [`sampar_core`], and the measuring side as [`lab`].
pub use sampar_core::*;
pub use sampar_lab as lab;
