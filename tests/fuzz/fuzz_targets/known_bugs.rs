//! Inputs that hit a bug already reported and reproduced in
//! tests/properties.rs, skipped so the run can look for new ones. Set
//! `SAR_FUZZ_KNOWN_BUGS=crash` to feed them through anyway (to check a fix).
//! Delete this file and its calls once the bug is fixed.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

pub static SKIPPED: AtomicU64 = AtomicU64::new(0);

fn enabled() -> bool {
    static E: OnceLock<bool> = OnceLock::new();
    *E.get_or_init(|| std::env::var("SAR_FUZZ_KNOWN_BUGS").as_deref() != Ok("crash"))
}

/// `bug_asset_errors_echo_control_characters`: a value holding a carriage
/// return is echoed raw in a one-line error (`parse_toml` strips control
/// characters since 91d8512; the config's endpoint check still echoes).
/// True (and counted) when `error` has a `\r`; a `\n` is still a failure.
pub fn carriage_return_in_error(error: &str) -> bool {
    let hit = enabled() && error.contains('\r');
    if hit {
        let n = SKIPPED.fetch_add(1, Ordering::Relaxed) + 1;
        if n.is_power_of_two() {
            eprintln!("known bug (control characters in asset errors): {n} inputs skipped");
        }
    }
    hit
}
