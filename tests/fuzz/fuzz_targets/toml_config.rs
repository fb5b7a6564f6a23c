//! The daemon config loader (`Config::from_str_over_defaults`) on any UTF-8
//! text: no panic, every error one printable line (no control characters),
//! and an accepted config passes its own check.
#![no_main]

use libfuzzer_sys::fuzz_target;

use sar_adapt::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::from_str_over_defaults("fuzz.toml", text) {
        Ok(c) => c
            .check("fuzz.toml")
            .expect("an accepted config must pass its check"),
        Err(e) => {
            let s = e.to_string();
            assert!(
                !s.chars().any(char::is_control),
                "not one printable line: {s:?}"
            );
        }
    }
});
