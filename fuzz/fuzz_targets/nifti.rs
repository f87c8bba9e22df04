#![no_main]
//! A NIfTI-1 or NIfTI-2 file, plain and as the gzip stream of a `.nii.gz` (the first byte
//! chooses), every time point allowed.

#[path = "common.rs"]
mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&choice, rest)) = data.split_first() else {
        return;
    };
    let name = if choice & 1 == 0 { "fuzz.nii" } else { "fuzz.nii.gz" };
    let options = sampar_core::io::RawOptions {
        timepoint: Some(usize::from(choice >> 1) % 4),
        ..Default::default()
    };
    common::load_bytes(name, rest, &options);
});
