#![no_main]
//! A DICOM file (alone in its folder: its series is itself).

#[path = "common.rs"]
mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    common::load_bytes("fuzz.dcm", data, &Default::default());
});
