//! Every knob of the engines in one place: what [`RenderSettings`] holds.
//!
//! Each engine's settings live beside its code; this module gathers the types a user sets, so
//! that the internals they come from need not be reached.
//!
//! ```
//! use sampar_core::settings::{BaseScale, Engine, Kernel, ProjectionMode, RenderSettings};
//!
//! let mut s = RenderSettings::default();
//! s.engine = Engine::ShearWarp;
//! s.shearwarp.kernel = Kernel::Lagrange3;
//! s.shearwarp.base_scale = BaseScale::Fixed(1);
//! s.shearwarp.mode = ProjectionMode::Mip;
//! s.threads = Some(2);
//! # let _ = s;
//! ```

pub use crate::arith::{Arith, FixedFormat};
pub use crate::classify::ProjectionMode;
pub use crate::kernel::Kernel;
pub use crate::lanes::LaneChoice;
pub use crate::raycast::RaycastSettings;
pub use crate::render::{Engine, RenderSettings};
pub use crate::shade::Shading;
pub use crate::shear::{BaseScale, Crop};
pub use crate::shearwarp::ShearWarpSettings;
