//! The one integration-test binary; each module covers one part of the project.

mod kernel;
mod pyramid;
mod raycast;
mod transfer;
