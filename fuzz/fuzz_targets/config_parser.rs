//! Fuzz target: the configuration parser on arbitrary text; a file it accepts must validate.
#![no_main]

use libfuzzer_sys::fuzz_target;
use swarmlab::config::Config;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(text) = std::str::from_utf8(bytes) {
        if let Ok(c) = Config::from_layers(Some(("fuzz.toml", text)), &[]) {
            assert!(c.validate().is_ok(), "accepted but invalid: {text}");
        }
    }
});
