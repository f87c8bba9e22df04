#![no_main]
//! A NRRD file (its header, raw, gzip or ASCII data).

#[path = "common.rs"]
mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    common::load_bytes("fuzz.nrrd", data, &Default::default());
});
