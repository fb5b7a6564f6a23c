//! Every message the shim can send (hello, heartbeat, event, reply) and any
//! other bytes through `wire::decode_shim`; what decodes must re-encode and
//! decode to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;

use sar_adapt::wire::{decode_shim, encode};

fuzz_target!(|data: &[u8]| {
    let Ok(m) = decode_shim(data) else { return };
    let bytes = encode(&m);
    let again = decode_shim(&bytes).expect("a decoded shim message must re-encode to a valid one");
    // `ts` and `elapsed_ms` are refused when NaN, but an event's free-form
    // `value` may hold a NaN float: compare the encodings then.
    #[allow(clippy::eq_op)]
    let self_equal = m == m;
    if self_equal {
        assert_eq!(again, m);
    } else {
        assert_eq!(encode(&again), bytes);
    }
});
