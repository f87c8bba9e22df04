//! The one integration-test binary; each module covers one part of the project.

mod raycast;
mod transfer;
