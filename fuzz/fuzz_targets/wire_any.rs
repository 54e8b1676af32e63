#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    falcon_fuzz::decoders::wire_any(data);
});
