//! The `sampar-cli` front end.
