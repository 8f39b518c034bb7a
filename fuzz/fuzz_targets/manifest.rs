#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| disperse_reports::fuzz::manifest(data));
