//! Wire round trips and mutations.

use super::*;

#[test]
pub(crate) fn every_message_type_round_trips_as_a_map() {
    let mut rng = Rng::seeded(0x5254);
    let (mut shim_types, mut daemon_types) = (0, 0);
    for _ in 0..300 {
        for m in shim_messages(&mut rng) {
            let b = encode(&m);
            assert!(write_value_is_map(&b), "{m:?}");
            assert_eq!(decode_shim(&b), Ok(m.clone()));
            // The other direction's decoder refuses it (the type tags differ or
            // the fields do).
            if !matches!(m, ShimMessage::Heartbeat { .. }) {
                assert!(decode_daemon(&b).is_err(), "{m:?}");
            }
            shim_types += 1;
        }
        for m in daemon_messages(&mut rng) {
            let b = encode(&m);
            assert!(write_value_is_map(&b), "{m:?}");
            assert_eq!(decode_daemon(&b), Ok(m.clone()));
            daemon_types += 1;
        }
    }
    assert_eq!((shim_types, daemon_types), (1200, 3000));
}

pub(crate) fn write_value_is_map(b: &[u8]) -> bool {
    let mut r = b;
    rmpv::decode::read_value(&mut r).is_ok_and(|v| v.is_map()) && r.is_empty()
}

pub(crate) fn mutate(rng: &mut Rng, b: &[u8]) -> Vec<u8> {
    let mut m = b.to_vec();
    for _ in 0..1 + rng.below(4) {
        if m.is_empty() {
            m.push(rng.next_u64() as u8);
            continue;
        }
        let i = rng.below(m.len() as u32) as usize;
        match rng.below(6) {
            0 => m[i] ^= 1 << rng.below(8),
            1 => m[i] = rng.next_u64() as u8,
            2 => m.insert(i, rng.next_u64() as u8),
            3 => {
                m.remove(i);
            }
            4 => {
                m[i] = pick(
                    rng,
                    &[0x00, 0x7f, 0x80, 0xc0, 0xcb, 0xdc, 0xdd, 0xde, 0xdf, 0xff],
                )
            }
            _ => {
                let j = rng.below(m.len() as u32) as usize;
                m.swap(i, j);
            }
        }
    }
    m
}

#[test]
pub(crate) fn mutated_valid_messages_never_panic() {
    let mut rng = Rng::seeded(0x004d_5554);
    let mut refused = 0u32;
    for _ in 0..1_500 {
        let mut all: Vec<(Vec<u8>, bool)> = shim_messages(&mut rng)
            .iter()
            .map(|m| (encode(m), true))
            .collect();
        all.extend(daemon_messages(&mut rng).iter().map(|m| (encode(m), false)));
        for (b, shim) in &all {
            let decode = |x: &[u8]| {
                if *shim {
                    decode_shim(x).map(|_| ())
                } else {
                    decode_daemon(x).map(|_| ())
                }
            };
            // Every strict prefix is incomplete; any byte after the map is refused.
            let cut = rng.below(b.len() as u32) as usize;
            assert!(decode(&b[..cut]).is_err(), "prefix of {} accepted", show(b));
            let mut longer = b.clone();
            longer.push(rng.next_u64() as u8);
            assert!(
                decode(&longer).is_err(),
                "trailing byte accepted after {}",
                show(b)
            );
            for _ in 0..4 {
                let m = mutate(&mut rng, b);
                if let Err(e) = decode(&m) {
                    check_error(&e, m.len());
                    refused += 1;
                }
                check_shim_round_trip(&m);
                check_daemon_round_trip(&m);
            }
        }
    }
    assert!(refused > 10_000, "only {refused} mutations refused");
}

#[test]
pub(crate) fn deep_wide_and_huge_inputs_are_refused_cheaply() {
    // Deep nesting inside an event value.
    // The bytes are written directly: building, encoding and dropping a
    // 30,000-deep `Value` recurses as deep, and the test's own stack is not
    // what is under test.
    for depth in [MAX_DEPTH * 2, 1_000, 30_000] {
        let mut b = write_value(&map(vec![("type", s("event")), ("key", s("FaceDetected"))]));
        b[0] = 0x84; // four entries: value and ts follow
        b.extend_from_slice(&write_value(&s("value")));
        b.extend(std::iter::repeat_n(0x91u8, depth)); // [[[... nil ...]]]
        b.push(0xc0);
        b.extend_from_slice(&write_value(&s("ts")));
        b.extend_from_slice(&write_value(&Value::F64(1.0)));
        if depth <= MAX_DEPTH * 2 {
            // The same bytes as the `Value` the decoder would have been given.
            let m = map(vec![
                ("type", s("event")),
                ("key", s("FaceDetected")),
                ("value", nested(depth, Value::Nil)),
                ("ts", Value::F64(1.0)),
            ]);
            assert_eq!(write_value(&m), b);
        }
        let r = decode_shim(&b);
        assert!(r.is_err(), "depth {depth} accepted");
    }
    // Headers that promise 4 billion entries or bytes, with nothing behind them.
    for header in [
        &[0xdd, 0xff, 0xff, 0xff, 0xff][..],
        &[0xdf, 0xff, 0xff, 0xff, 0xff],
        &[0xdb, 0xff, 0xff, 0xff, 0xff],
        &[0xc6, 0xff, 0xff, 0xff, 0xff],
        &[0xc9, 0xff, 0xff, 0xff, 0xff, 0x01],
    ] {
        assert!(decode_shim(header).is_err());
        assert!(decode_daemon(header).is_err());
        let mut inside = write_value(&map(vec![("type", s("event")), ("key", s("k"))]));
        inside[0] = 0x84; // claim four entries: the value comes next
        inside.extend_from_slice(&write_value(&s("value")));
        inside.extend_from_slice(header);
        assert!(decode_shim(&inside).is_err());
    }
    // A message just over the limit is refused before parsing; the largest
    // event that fits is accepted.
    let over = vec![0x90u8; MAX_MESSAGE_BYTES + 1];
    assert_eq!(
        decode_shim(&over),
        Err(DecodeError::TooLarge(MAX_MESSAGE_BYTES + 1))
    );
    let mut filler = MAX_MESSAGE_BYTES - 100;
    loop {
        let m = ShimMessage::Event {
            key: "k".into(),
            value: Value::from("x".repeat(filler)),
            ts: 1.0,
        };
        let b = encode(&m);
        if b.len() <= MAX_MESSAGE_BYTES {
            if b.len() == MAX_MESSAGE_BYTES {
                assert_eq!(decode_shim(&b), Ok(m));
                break;
            }
            filler += MAX_MESSAGE_BYTES - b.len();
        } else {
            filler -= b.len() - MAX_MESSAGE_BYTES;
        }
    }
}
