//! Every command the daemon can send (hello, heartbeat, say, animate,
//! set_vocabulary, stop_all, tablet) and any other bytes through
//! `wire::decode_daemon`; what decodes must re-encode and decode equal.
#![no_main]

use libfuzzer_sys::fuzz_target;

use sar_adapt::wire::{decode_daemon, encode};

fuzz_target!(|data: &[u8]| {
    let Ok(m) = decode_daemon(data) else { return };
    let bytes = encode(&m);
    let again =
        decode_daemon(&bytes).expect("a decoded daemon command must re-encode to a valid one");
    // No daemon command holds a free-form value and `ts` is refused when
    // NaN, so equality is exact.
    assert_eq!(again, m);
});
