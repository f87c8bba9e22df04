#![no_main]
//! A raw file named with its shape (`name_5x4x3_uint16.raw`).

#[path = "common.rs"]
mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    common::load_bytes("fuzz_5x4x3_uint16.raw", data, &Default::default());
});
