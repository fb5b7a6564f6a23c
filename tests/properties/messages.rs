//! The message types: random and edge-case daemon and shim messages.

use super::*;

pub(crate) fn meta(rng: &mut Rng) -> Meta {
    Meta {
        stage: pick(rng, &["greeting", "question", "feedback", ""]).to_string(),
        question: rng.chance(0.5).then(|| rng.below(20)),
        action: rng.chance(0.5).then(|| short_text(rng)),
        recipe: rng.chance(0.5).then(|| "tiramisu".to_string()),
    }
}

pub(crate) fn finite(rng: &mut Rng) -> f64 {
    let x = rng.f64() * 1e6;
    pick(rng, &[0.0, -0.0, 1.5e9, f64::MAX, f64::MIN_POSITIVE, x])
}

pub(crate) fn edge_text(rng: &mut Rng) -> String {
    let n = pick(rng, &[0usize, 1, 7, MAX_TEXT_BYTES - 1, MAX_TEXT_BYTES]);
    text_of_len(rng, n)
}

/// One valid message of every shim type, with random field values.
pub(crate) fn shim_messages(rng: &mut Rng) -> Vec<ShimMessage> {
    vec![
        ShimMessage::Hello {
            protocol: rng.next_u64() as u32,
            software: edge_text(rng),
            capabilities: (0..rng.below(65)).map(|_| short_text(rng)).collect(),
        },
        ShimMessage::Heartbeat {
            seq: rng.next_u64(),
            ts: finite(rng),
        },
        ShimMessage::Event {
            key: {
                let mut k = edge_text(rng);
                if k.is_empty() {
                    k.push('k');
                }
                k
            },
            value: loop {
                // NaN inside a free-form value is legal but not equal to itself.
                let v = random_value(rng, 4);
                let b = write_value(&v);
                if b.len() < MAX_MESSAGE_BYTES / 2 && !format!("{v}").contains("NaN") {
                    break v;
                }
            },
            ts: finite(rng),
        },
        ShimMessage::Reply {
            id: rng.next_u64(),
            ok: rng.chance(0.5),
            error: rng.chance(0.5).then(|| edge_text(rng)),
            elapsed_ms: finite(rng).abs(),
            code: rng.chance(0.5).then(|| {
                pick(rng, &["naoqi_down", "grammar", "unsupported", "failed", ""]).to_string()
            }),
            missing: {
                let n = pick(rng, &[0u32, 1, 30]);
                (0..n).map(|_| short_text(rng)).collect()
            },
        },
    ]
}

/// One valid command of every daemon type, with random field values.
pub(crate) fn daemon_messages(rng: &mut Rng) -> Vec<DaemonMessage> {
    vec![
        DaemonMessage::Hello {
            protocol: rng.next_u64() as u32,
            software: edge_text(rng),
        },
        DaemonMessage::Heartbeat {
            seq: rng.next_u64(),
            ts: finite(rng),
        },
        DaemonMessage::Say {
            id: rng.next_u64(),
            text: edge_text(rng),
            volume: rng.next_u64() as u8,
            speed: rng.next_u64() as u16,
            pitch: rng.next_u64() as u16,
            meta: rng.chance(0.5).then(|| meta(rng)),
        },
        DaemonMessage::Animate {
            id: rng.next_u64(),
            animation: edge_text(rng),
            kind: pick(rng, &[AnimationKind::Path, AnimationKind::Tag]),
            meta: rng.chance(0.5).then(|| meta(rng)),
        },
        DaemonMessage::SetVocabulary {
            id: rng.next_u64(),
            words: {
                let n = pick(rng, &[0u32, 1, 30, MAX_WORDS as u32]);
                (0..n).map(|_| short_text(rng)).collect()
            },
            word_spotting: rng.chance(0.5),
        },
        DaemonMessage::StopAll { id: rng.next_u64() },
        DaemonMessage::Tablet {
            id: rng.next_u64(),
            text: rng.chance(0.5).then(|| edge_text(rng)),
            image: rng.chance(0.5).then(|| edge_text(rng)),
            options: {
                let n = pick(rng, &[0u32, 1, 4, wire::MAX_OPTIONS as u32]);
                (0..n).map(|_| short_text(rng)).collect()
            },
        },
        DaemonMessage::SetLanguage {
            id: rng.next_u64(),
            language: pick(rng, &["Italian", "English"]).to_string(),
        },
        DaemonMessage::CheckAnimations {
            id: rng.next_u64(),
            paths: {
                let n = pick(rng, &[0u32, 1, 30, wire::MAX_PATHS as u32]);
                (0..n).map(|_| short_text(rng)).collect()
            },
        },
        DaemonMessage::Session {
            id: rng.next_u64(),
            active: rng.chance(0.5),
        },
    ]
}

/// False when a NaN float hides inside (an event's free-form value).
#[allow(clippy::eq_op)]
pub(crate) fn self_equal<T: PartialEq>(x: &T) -> bool {
    x == x
}

pub(crate) fn check_shim_round_trip(b: &[u8]) {
    if let Ok(m) = decode_shim(b) {
        let e = encode(&m);
        let again = decode_shim(&e).expect("a decoded shim message re-encodes validly");
        if self_equal(&m) {
            assert_eq!(again, m);
        } else {
            assert_eq!(encode(&again), e, "NaN-holding message changed");
        }
    }
}

pub(crate) fn check_daemon_round_trip(b: &[u8]) {
    if let Ok(m) = decode_daemon(b) {
        let again = decode_daemon(&encode(&m)).expect("a decoded command re-encodes validly");
        assert_eq!(again, m);
    }
}

pub(crate) fn check_error(e: &DecodeError, len: usize) {
    assert_one_line("wire", &e.to_string());
    match e {
        DecodeError::Empty => assert_eq!(len, 0),
        DecodeError::TooLarge(n) => assert!(*n == len && len > MAX_MESSAGE_BYTES),
        _ => assert!(len > 0 && len <= MAX_MESSAGE_BYTES),
    }
}
