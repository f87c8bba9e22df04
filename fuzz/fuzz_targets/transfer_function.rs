#![no_main]
//! A transfer function's JSON (`--tf FILE`, and what the viewer's page sends).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Err(e) = sampar_core::datapath::transfer::TransferFunction::from_json(text) {
            assert!(!e.to_string().contains('\n'));
        }
    }
});
