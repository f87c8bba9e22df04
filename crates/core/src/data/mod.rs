//! The data layer: the volume and everything derived from it before a camera exists.
//!
//! [`volume`] (the scalars and their spacing), [`orientation`] (where they lie in the patient's
//! world), [`procedural`] (built-in scenes), [`pyramid`] (the mip levels), `prepare` (the
//! slice-ordered, per-view-axis copies the engines stream from, kept in
//! [`crate::render::Prepared`]) and [`brick`] (boxes of voxels and the windows cut for them).
//! Nothing here knows a camera, a datapath or an engine.

pub mod brick;
pub mod orientation;
pub(crate) mod prepare;
pub mod procedural;
pub mod pyramid;
pub mod volume;
