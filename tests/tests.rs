//! The one integration-test binary; each module tests one part of the library.

mod delay;
mod skew;
mod timing;
