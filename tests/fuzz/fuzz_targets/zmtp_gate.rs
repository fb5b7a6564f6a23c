//! The daemon's ZMTP gate (`daemon::gate::Filter`) on any byte stream,
//! with or without a valid greeting and READY in front (first byte, bit 7)
//! and fed whole or in pieces of 1 to 128 bytes (first byte, low bits):
//! no panic; the verdict, the refusal offset and the handshake state do not
//! depend on how the stream is split; a refusal offset lies inside the
//! stream (and inside the piece that holds it); the valid handshake passes.
#![no_main]

use libfuzzer_sys::fuzz_target;

use sar_adapt::daemon::gate::Filter;

fn handshake() -> Vec<u8> {
    let mut g = vec![0xff, 0, 0, 0, 0, 0, 0, 0, 0, 0x7f, 3, 0];
    g.extend(b"NULL");
    g.resize(64, 0);
    let mut body = b"\x05READY\x0bSocket-Type".to_vec();
    body.extend(4u32.to_be_bytes());
    body.extend(b"PUSH");
    g.extend([0x04, body.len() as u8]);
    g.extend(body);
    g
}

fuzz_target!(|data: &[u8]| {
    let Some((&ctl, rest)) = data.split_first() else {
        return;
    };
    let mut s = if ctl & 0x80 != 0 { handshake() } else { Vec::new() };
    s.extend_from_slice(rest);
    let step = 1 + (ctl & 0x7f) as usize;

    let mut whole = Filter::default();
    let w = whole.feed(&s);

    let mut f = Filter::default();
    let mut off = 0usize;
    let mut pieces = Ok(());
    for c in s.chunks(step) {
        match f.feed(c) {
            Ok(()) => off += c.len(),
            Err((k, why)) => {
                assert!(k < c.len(), "refusal offset {k} outside a {}-byte piece", c.len());
                pieces = Err((off + k, why));
                break;
            }
        }
    }
    assert_eq!(w, pieces, "the verdict depends on the split (step {step})");
    if let Err((k, _)) = &w {
        assert!(*k < s.len());
    }
    if w.is_ok() {
        assert_eq!(whole.handshake_done(), f.handshake_done());
    }
    if ctl & 0x80 != 0 {
        // The valid handshake itself always passes.
        let mut g = Filter::default();
        assert_eq!(g.feed(&handshake()), Ok(()));
        assert!(g.handshake_done());
    }
});
