//! The wire decoder on structured maps, against an oracle.

use super::*;

#[derive(Clone, Copy, PartialEq, Debug)]
pub(crate) enum Verdict {
    Valid,
    Invalid,
    /// Accepted or not by serde's rules in ways the protocol does not fix
    /// (a bin holding UTF-8 for a string, an ext value): no expectation.
    Either,
}

pub(crate) fn worst(a: Verdict, b: Verdict) -> Verdict {
    use Verdict::*;
    match (a, b) {
        (Invalid, _) | (_, Invalid) => Invalid,
        (Either, _) | (_, Either) => Either,
        _ => Valid,
    }
}

#[derive(Clone, Copy, Debug)]
pub(crate) enum Kind {
    Uint(u64),
    F64,
    F64NonNeg,
    Bool,
    /// Checked string: at most MAX_TEXT_BYTES (non-empty when the flag is set).
    Text(bool),
    OptText,
    /// List of strings: at most n entries, entries checked when the flag is set.
    Strings(usize, bool),
    Any,
    Animation,
    OptMeta,
    /// A reply code: nil or a string of at most MAX_CODE_BYTES.
    OptCode,
}

use Kind::*;

/// A message type: its `type` tag and its fields (name, kind, required).
pub(crate) type MessageType = (&'static str, &'static [(&'static str, Kind, bool)]);

pub(crate) const SHIM: &[MessageType] = &[
    (
        "hello",
        &[
            ("protocol", Uint(u32::MAX as u64), true),
            ("software", Text(false), true),
            ("capabilities", Strings(64, false), false),
        ],
    ),
    (
        "heartbeat",
        &[("seq", Uint(u64::MAX), true), ("ts", F64, true)],
    ),
    (
        "event",
        &[
            ("key", Text(true), true),
            ("value", Any, true),
            ("ts", F64, true),
        ],
    ),
    (
        "reply",
        &[
            ("id", Uint(u64::MAX), true),
            ("ok", Bool, true),
            ("error", OptText, false),
            ("elapsed_ms", F64NonNeg, true),
            ("code", OptCode, false),
            ("missing", Strings(wire::MAX_PATHS, true), false),
        ],
    ),
];

pub(crate) const DAEMON: &[MessageType] = &[
    (
        "hello",
        &[
            ("protocol", Uint(u32::MAX as u64), true),
            ("software", Text(false), true),
        ],
    ),
    (
        "heartbeat",
        &[("seq", Uint(u64::MAX), true), ("ts", F64, true)],
    ),
    (
        "say",
        &[
            ("id", Uint(u64::MAX), true),
            ("text", Text(false), true),
            ("volume", Uint(u8::MAX as u64), true),
            ("speed", Uint(u16::MAX as u64), true),
            ("pitch", Uint(u16::MAX as u64), true),
            ("meta", OptMeta, false),
        ],
    ),
    (
        "animate",
        &[
            ("id", Uint(u64::MAX), true),
            ("animation", Text(false), true),
            ("kind", Animation, true),
            ("meta", OptMeta, false),
        ],
    ),
    (
        "set_vocabulary",
        &[
            ("id", Uint(u64::MAX), true),
            ("words", Strings(MAX_WORDS, true), true),
            ("word_spotting", Bool, true),
        ],
    ),
    ("stop_all", &[("id", Uint(u64::MAX), true)]),
    (
        "tablet",
        &[
            ("id", Uint(u64::MAX), true),
            ("text", OptText, false),
            ("image", OptText, false),
            ("options", Strings(wire::MAX_OPTIONS, true), false),
        ],
    ),
    (
        "set_language",
        &[("id", Uint(u64::MAX), true), ("language", Text(true), true)],
    ),
    (
        "check_animations",
        &[
            ("id", Uint(u64::MAX), true),
            ("paths", Strings(wire::MAX_PATHS, true), true),
        ],
    ),
    (
        "session",
        &[("id", Uint(u64::MAX), true), ("active", Bool, true)],
    ),
];

/// A value of the wrong msgpack type for every kind of field (never a
/// string, which some kinds accept, nor an int, which floats accept).
pub(crate) fn wrong_type(rng: &mut Rng) -> Value {
    match rng.below(4) {
        0 => Value::Boolean(true),
        1 => Value::Array(vec![Value::from(1)]),
        2 => map(vec![("x", Value::from(1))]),
        _ => Value::Nil,
    }
}

pub(crate) fn field_value(rng: &mut Rng, kind: Kind) -> (Value, Verdict) {
    use Verdict::*;
    let bad = rng.chance(0.12);
    match kind {
        Uint(max) => {
            if !bad {
                let v = match rng.below(3) {
                    0 => max,
                    1 => 0,
                    _ => rng.next_u64() % max.saturating_add(1).max(1),
                };
                (Value::from(v), Valid)
            } else {
                match rng.below(5) {
                    0 if max < u64::MAX => (Value::from(max + 1), Invalid),
                    1 => (Value::from(-1), Invalid),
                    2 => (Value::F64(1.0), Invalid),
                    3 => (s("7"), Invalid),
                    _ => (wrong_type(rng), Invalid),
                }
            }
        }
        F64 | F64NonNeg => {
            if !bad {
                match rng.below(4) {
                    0 => (Value::from(rng.next_u64() >> 20), Valid),
                    1 => (Value::F32(0.5), Valid),
                    2 if matches!(kind, F64) => (Value::F64(-1e300), Valid),
                    _ => (Value::F64(rng.f64() * 1e9), Valid),
                }
            } else {
                match rng.below(6) {
                    0 => (Value::F64(f64::NAN), Invalid),
                    1 => (Value::F64(f64::INFINITY), Invalid),
                    2 => (Value::F32(f32::NEG_INFINITY), Invalid),
                    3 if matches!(kind, F64NonNeg) => (Value::F64(-0.5), Invalid),
                    4 => (s("1.0"), Invalid),
                    _ => (wrong_type(rng), Invalid),
                }
            }
        }
        Bool => {
            if !bad {
                (Value::Boolean(rng.chance(0.5)), Valid)
            } else {
                let v = pick(
                    rng,
                    &[Value::from(1), Value::from(0), s("true"), Value::Nil],
                );
                (v.clone(), Invalid)
            }
        }
        Text(_) | OptText => {
            let non_empty = matches!(kind, Text(true));
            if !bad {
                match rng.below(10) {
                    0 => (Value::from(text_of_len(rng, MAX_TEXT_BYTES)), Valid),
                    1 if matches!(kind, OptText) => (Value::Nil, Valid),
                    2 => (Value::Binary(b"bytes".to_vec()), Either),
                    3 if !non_empty => (s(""), Valid),
                    _ => (Value::from(short_text(rng) + "x"), Valid),
                }
            } else {
                match rng.below(5) {
                    0 | 1 => (Value::from(text_of_len(rng, MAX_TEXT_BYTES + 1)), Invalid),
                    2 if non_empty => (s(""), Invalid),
                    3 => (Value::from(5), Invalid),
                    _ if matches!(kind, OptText) => (Value::Boolean(false), Invalid),
                    _ => (wrong_type(rng), Invalid),
                }
            }
        }
        OptCode => {
            if !bad {
                match rng.below(3) {
                    0 => (Value::Nil, Valid),
                    1 => (Value::from("x".repeat(wire::MAX_CODE_BYTES)), Valid),
                    _ => (
                        s(pick(
                            rng,
                            &["naoqi_down", "grammar", "unsupported", "failed"],
                        )),
                        Valid,
                    ),
                }
            } else {
                match rng.below(2) {
                    0 => (Value::from("x".repeat(wire::MAX_CODE_BYTES + 1)), Invalid),
                    _ => (Value::from(5), Invalid),
                }
            }
        }
        Strings(max, checked) => {
            if !bad {
                let n = if rng.chance(0.1) {
                    max
                } else {
                    rng.below(5) as usize
                };
                // Entries of exactly the longest checked length are valid
                // either way (unchecked lists are only bounded by the message).
                let items = (0..n)
                    .map(|i| {
                        if i == 0 && rng.chance(0.3) {
                            Value::from(text_of_len(rng, MAX_TEXT_BYTES))
                        } else {
                            Value::from(short_text(rng))
                        }
                    })
                    .collect();
                (Value::Array(items), Valid)
            } else {
                match rng.below(5) {
                    0 => (Value::Array((0..=max).map(|_| s("w")).collect()), Invalid),
                    1 if checked => (
                        Value::Array(vec![
                            s("a"),
                            Value::from(text_of_len(rng, MAX_TEXT_BYTES + 1)),
                        ]),
                        Invalid,
                    ),
                    2 => (Value::Array(vec![s("a"), Value::from(3)]), Invalid),
                    3 => (s("word"), Invalid),
                    _ => (Value::Nil, Invalid),
                }
            }
        }
        Any => {
            if !bad {
                let v = random_value(rng, 3);
                let verdict = if format!("{v:?}").contains("Ext(") {
                    Either
                } else {
                    Valid
                };
                (v, verdict)
            } else {
                // Far deeper than MAX_DEPTH.
                (nested(MAX_DEPTH * 3, Value::Nil), Invalid)
            }
        }
        Animation => {
            if !bad {
                (s(pick(rng, &["path", "tag"])), Valid)
            } else {
                (
                    (pick(
                        rng,
                        &[s("Path"), s(""), s("dance"), Value::from(0), Value::Nil],
                    ))
                    .clone(),
                    Invalid,
                )
            }
        }
        OptMeta => {
            if !bad {
                if rng.chance(0.3) {
                    return (Value::Nil, Valid);
                }
                let mut e = vec![("stage", s("question"))];
                if rng.chance(0.5) {
                    e.push(("question", Value::from(rng.below(100))));
                }
                if rng.chance(0.5) {
                    e.push((
                        "action",
                        if rng.chance(0.5) {
                            Value::Nil
                        } else {
                            s("neutral")
                        },
                    ));
                }
                if rng.chance(0.5) {
                    e.push(("recipe", s("tiramisu")));
                }
                (map(e), Valid)
            } else {
                let v = match rng.below(4) {
                    0 => map(vec![("question", Value::from(1))]),
                    1 => map(vec![("stage", s("x")), ("colour", s("red"))]),
                    2 => map(vec![("stage", Value::from(3))]),
                    _ => map(vec![("stage", s("x")), ("question", Value::from(-1))]),
                };
                (v, Invalid)
            }
        }
    }
}

/// A structured-random message map for `types` and what the decoder must say.
pub(crate) fn structured_message(rng: &mut Rng, types: &[MessageType]) -> (Vec<u8>, Verdict) {
    use Verdict::*;
    let (name, fields) = pick(rng, types);
    let mut verdict = Valid;
    let mut entries: Vec<(Value, Value)> = Vec::new();
    match rng.below(40) {
        0 => verdict = Invalid, // no `type`
        1 => {
            entries.push((s("type"), s(pick(rng, &["launch", "Hello", "", "say_"]))));
            verdict = Invalid;
        }
        2 => {
            // A `type` that is not a string, the variant's index included.
            let index = types.iter().position(|(n, _)| *n == name).unwrap_or(0);
            let tag = pick(
                rng,
                &[
                    Value::Nil,
                    Value::Boolean(true),
                    Value::Array(vec![]),
                    Value::from(index),
                    Value::Binary(name.as_bytes().to_vec()),
                ],
            );
            entries.push((s("type"), tag));
            verdict = Invalid;
        }
        _ => entries.push((s("type"), s(name))),
    }
    for &(field, kind, required) in fields {
        if rng.chance(0.04) {
            if required {
                verdict = Invalid;
            }
            continue;
        }
        let (v, fv) = field_value(rng, kind);
        verdict = worst(verdict, fv);
        entries.push((s(field), v));
    }
    if rng.chance(0.04) {
        entries.push((
            s(pick(rng, &["colour", "Type", "id ", "person"])),
            Value::from(1),
        ));
        verdict = Invalid;
    }
    // Key order does not matter.
    for i in (1..entries.len()).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        entries.swap(i, j);
    }
    let b = write_value(&Value::Map(entries));
    if b.len() > MAX_MESSAGE_BYTES {
        verdict = Invalid;
    }
    (b, verdict)
}

#[test]
pub(crate) fn wire_structured_maps_follow_the_protocol_rules() {
    let mut rng = Rng::seeded(0x4d41_5053);
    let mut seen = [[0u32; 3]; 2];
    for i in 0..50_000u32 {
        let shim = i % 2 == 0;
        let (b, verdict) = structured_message(&mut rng, if shim { SHIM } else { DAEMON });
        let result = if shim {
            decode_shim(&b).map(|_| ())
        } else {
            decode_daemon(&b).map(|_| ())
        };
        match (&result, verdict) {
            (Ok(()), Verdict::Invalid) => {
                panic!("iteration {i}: invalid message accepted: {}", show(&b))
            }
            (Err(e), Verdict::Valid) => {
                panic!("iteration {i}: valid message refused ({e}): {}", show(&b))
            }
            (Err(e), _) => check_error(e, b.len()),
            _ => {}
        }
        seen[usize::from(!shim)][verdict as usize] += 1;
        if shim {
            check_shim_round_trip(&b);
        } else {
            check_daemon_round_trip(&b);
        }
    }
    // Both verdicts must actually be exercised in both directions.
    for side in seen {
        assert!(side[0] > 5_000 && side[1] > 5_000, "{seen:?}");
    }
}

pub(crate) fn show(b: &[u8]) -> String {
    let mut r = b;
    match rmpv::decode::read_value(&mut r) {
        Ok(v) => {
            let t = v.to_string();
            if t.chars().count() > 400 {
                let head: String = t.chars().take(400).collect();
                format!("{head}... ({} bytes)", b.len())
            } else {
                t
            }
        }
        Err(_) => format!("{b:02x?}"),
    }
}
