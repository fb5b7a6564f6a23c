//! The ZMTP gate.

use super::*;

/// The bytes a ZMTP 3.0 NULL-mechanism PUSH peer sends first.
pub(crate) fn zmtp_handshake() -> Vec<u8> {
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

/// A stream of well-formed frames (short, long, multipart) after the handshake.
pub(crate) fn zmtp_stream(rng: &mut Rng) -> Vec<u8> {
    let mut s = zmtp_handshake();
    for _ in 0..rng.below(12) {
        let len = pick(rng, &[0usize, 1, 17, 255, 256, 3000, MAX_MESSAGE_BYTES / 4]);
        let more = rng.below(4) == 0;
        if len > 255 || rng.below(3) == 0 {
            s.push(0x02 | more as u8);
            s.extend((len as u64).to_be_bytes());
        } else {
            s.extend([more as u8, len as u8]);
        }
        s.extend((0..len).map(|_| rng.next_u64() as u8));
    }
    s
}

/// Feeds `s` in pieces of `step` bytes: Ok, or the absolute offset and why.
pub(crate) fn gate_verdict(
    s: &[u8],
    step: usize,
) -> (
    Result<(), (usize, sar_adapt::daemon::gate::Violation)>,
    bool,
) {
    let mut f = sar_adapt::daemon::gate::Filter::default();
    let mut off = 0;
    for c in s.chunks(step.max(1)) {
        match f.feed(c) {
            Ok(()) => off += c.len(),
            Err((k, why)) => {
                assert!(k < c.len(), "offset {k} outside its {}-byte piece", c.len());
                return (Err((off + k, why)), f.handshake_done());
            }
        }
    }
    (Ok(()), f.handshake_done())
}

#[test]
pub(crate) fn the_zmtp_gate_passes_real_streams_and_its_verdict_does_not_depend_on_the_split() {
    let mut rng = Rng::seeded(0x6a7e);
    let mut refused = 0;
    for i in 0..20_000 {
        let good = zmtp_stream(&mut rng);
        // Well-formed streams within the limits always pass, in any split.
        for step in [1, 7, good.len()] {
            let (v, done) = gate_verdict(&good, step);
            assert_eq!(v, Ok(()), "iteration {i}, step {step}");
            assert!(done);
        }
        // Mutated ones: the same verdict and offset whole or in pieces.
        let bad = if i % 2 == 0 {
            mutate(&mut rng, &good)
        } else {
            let mut b = good.clone();
            b.extend(bytes(&mut rng, 64));
            b
        };
        let whole = gate_verdict(&bad, bad.len());
        for step in [1, 2, 3, 64, 1 + rng.below(200) as usize] {
            assert_eq!(
                gate_verdict(&bad, step),
                whole,
                "iteration {i}, step {step}"
            );
        }
        if let (Err((k, _)), _) = &whole {
            assert!(*k < bad.len());
            refused += 1;
        }
    }
    assert!(refused > 1000, "mutations refused only {refused} times");
}
