//! The wire decoder on random bytes.

use super::*;

#[test]
pub(crate) fn wire_random_bytes_never_panic_and_what_decodes_round_trips() {
    let mut rng = Rng::seeded(0x5752_4531);
    // Bytes that look like the start of a message make the decoders go deeper.
    let prefixes: Vec<Vec<u8>> = {
        let mut r = Rng::seeded(7);
        let mut p: Vec<Vec<u8>> = shim_messages(&mut r).iter().map(encode).collect();
        p.extend(daemon_messages(&mut r).iter().map(encode));
        p
    };
    let mut decoded = 0;
    for i in 0..200_000u32 {
        let mut b = if i % 4 == 0 {
            let p = pick(&mut rng, &prefixes);
            let cut = rng.below(p.len() as u32) as usize;
            let mut b = p[..cut].to_vec();
            b.extend(bytes(&mut rng, 24));
            b
        } else {
            bytes(&mut rng, 96)
        };
        if i % 1000 == 0 {
            b.resize(MAX_MESSAGE_BYTES + 1, 0x90);
        }
        for r in [decode_shim(&b).err(), decode_daemon(&b).err()] {
            match r {
                Some(e) => check_error(&e, b.len()),
                None if i % 4 != 0 => decoded += 1,
                None => {}
            }
        }
        check_shim_round_trip(&b);
        check_daemon_round_trip(&b);
    }
    // Purely random bytes are practically never a valid message; a decoder
    // that accepted them would be broken.
    assert!(decoded < 20, "{decoded} random byte strings decoded");
}
