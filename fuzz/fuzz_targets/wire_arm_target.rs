#![no_main]
use falcon_common::msg::*;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    falcon_fuzz::decoders::wire::<ArmTarget>(data);
});
