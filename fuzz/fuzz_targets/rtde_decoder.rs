//! Any byte stream through the RTDE decoder, recipe decoding and answer parsing: errors are
//! fine, a panic is a bug.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    afford2act::real::rtde::fuzz_decode(data);
});
