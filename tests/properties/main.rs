//! Property tests over every decoder that reads untrusted bytes: the ZMTP
//! gate in front of the sockets, the wire protocol (both directions),
//! perception values, the Q-table loader and the TOML loaders. Fixed seeds (`sar_adapt::rng::Rng`), stable toolchain, no
//! extra dependencies: the same inputs on every run, so a failure names a
//! seed and an iteration that reproduce it. The coverage-guided fuzz
//! targets over the same entry points live in `tests/fuzz/` (see tests/fuzz/README.md).
//!
//! `SAR_WRITE_FUZZ_SEEDS=DIR cargo test --release --test properties
//! fuzz_seeds` writes the seed corpora (real messages, shipped files) under
//! `DIR/<target>/`.

use rmpv::Value;
use sar_adapt::assets::{self, AssetError, Source};
use sar_adapt::config::Config;
use sar_adapt::daemon::word_hypotheses;
use sar_adapt::engagement::EngagementParams;
use sar_adapt::game::answer;
use sar_adapt::game::language::Language;
use sar_adapt::game::perception::{self, Ingest, Perception, PerceptionConfig};
use sar_adapt::game::personality::PersonalityProfile;
use sar_adapt::game::recipe::Recipe;
use sar_adapt::game::words;
use sar_adapt::learn::qtable::{Hyperparameters, Provenance, QTable};
use sar_adapt::learn::reward::Reward;
use sar_adapt::learn::usermodel::UserModel;
use sar_adapt::rng::Rng;
use sar_adapt::session::PerceptionSummary;
use sar_adapt::wire::{
    self, decode_daemon, decode_shim, encode, AnimationKind, DaemonMessage, DecodeError, Meta,
    ShimMessage, MAX_DEPTH, MAX_MESSAGE_BYTES, MAX_TEXT_BYTES, MAX_WORDS,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

// ---- helpers ---------------------------------------------------------------

fn pick<T: Clone>(rng: &mut Rng, xs: &[T]) -> T {
    xs[rng.below(xs.len() as u32) as usize].clone()
}

fn bytes(rng: &mut Rng, max_len: u32) -> Vec<u8> {
    let n = rng.below(max_len + 1) as usize;
    (0..n).map(|_| rng.next_u64() as u8).collect()
}

fn write_value(v: &Value) -> Vec<u8> {
    let mut b = Vec::new();
    rmpv::encode::write_value(&mut b, v).expect("encoding into a Vec");
    b
}

fn s(x: &str) -> Value {
    Value::from(x)
}

fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(entries.into_iter().map(|(k, v)| (s(k), v)).collect())
}

/// A string of `n` bytes (ASCII, with an occasional two-byte letter when
/// `n` allows it).
fn text_of_len(rng: &mut Rng, n: usize) -> String {
    let mut out = String::with_capacity(n);
    while out.len() < n {
        if n - out.len() >= 2 && rng.chance(0.1) {
            out.push('è');
        } else {
            out.push(char::from(b'a' + rng.below(26) as u8));
        }
    }
    out
}

fn short_text(rng: &mut Rng) -> String {
    let n = rng.below(24) as usize;
    text_of_len(rng, n)
}

/// One line, and no control character (a `\r` or an escape sequence from
/// the input could rewrite a terminal line or forge a log line).
fn assert_one_line(what: &str, s: &str) {
    assert!(
        !s.chars().any(char::is_control),
        "{what}: error is not one printable line: {s:?}"
    );
}

/// A random rmpv value: every msgpack type, NaN and infinities, long
/// strings, big arrays, nesting up to `depth`.
fn random_value(rng: &mut Rng, depth: u32) -> Value {
    let leaf_only = depth == 0;
    match rng.below(if leaf_only { 12 } else { 15 }) {
        0 => Value::Nil,
        1 => Value::Boolean(rng.chance(0.5)),
        2 => Value::from(rng.next_u64() >> rng.below(64)),
        3 => Value::from(-((rng.next_u64() >> (1 + rng.below(63))) as i64)),
        4 => Value::F64(pick(
            rng,
            &[
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                -0.0,
                1e308,
                -1e-308,
            ],
        )),
        5 => Value::F64(rng.f64() * 8.0 - 4.0),
        6 => Value::F32(pick(rng, &[f32::NAN, f32::INFINITY, 0.5, -0.25, 0.9])),
        7 => Value::from(short_text(rng)),
        8 => {
            let n = pick(rng, &[0usize, 1, 65, 513, 5000]);
            Value::from(text_of_len(rng, n))
        }
        9 => Value::Binary(bytes(rng, 40)),
        10 => Value::from(
            pick(
                rng,
                &["0", "1", "2", "17", "-1", "x", "", "18446744073709551616"],
            )
            .to_string(),
        ),
        11 => Value::Ext((rng.next_u64() as i8).max(0), bytes(rng, 8)),
        12 | 13 => {
            let n = if rng.chance(0.05) {
                300
            } else {
                rng.below(6) as usize
            };
            Value::Array((0..n).map(|_| random_value(rng, depth - 1)).collect())
        }
        _ => {
            let n = rng.below(5) as usize;
            Value::Map(
                (0..n)
                    .map(|_| (random_value(rng, 0), random_value(rng, depth - 1)))
                    .collect(),
            )
        }
    }
}

fn nested(depth: usize, leaf: Value) -> Value {
    let mut v = leaf;
    for _ in 0..depth {
        v = Value::Array(vec![v]);
    }
    v
}

// ---- the message types -----------------------------------------------------

fn meta(rng: &mut Rng) -> Meta {
    Meta {
        stage: pick(rng, &["greeting", "question", "feedback", ""]).to_string(),
        question: rng.chance(0.5).then(|| rng.below(20)),
        action: rng.chance(0.5).then(|| short_text(rng)),
        recipe: rng.chance(0.5).then(|| "tiramisu".to_string()),
    }
}

fn finite(rng: &mut Rng) -> f64 {
    let x = rng.f64() * 1e6;
    pick(rng, &[0.0, -0.0, 1.5e9, f64::MAX, f64::MIN_POSITIVE, x])
}

fn edge_text(rng: &mut Rng) -> String {
    let n = pick(rng, &[0usize, 1, 7, MAX_TEXT_BYTES - 1, MAX_TEXT_BYTES]);
    text_of_len(rng, n)
}

/// One valid message of every shim type, with random field values.
fn shim_messages(rng: &mut Rng) -> Vec<ShimMessage> {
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
fn daemon_messages(rng: &mut Rng) -> Vec<DaemonMessage> {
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
fn self_equal<T: PartialEq>(x: &T) -> bool {
    x == x
}

fn check_shim_round_trip(b: &[u8]) {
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

fn check_daemon_round_trip(b: &[u8]) {
    if let Ok(m) = decode_daemon(b) {
        let again = decode_daemon(&encode(&m)).expect("a decoded command re-encodes validly");
        assert_eq!(again, m);
    }
}

fn check_error(e: &DecodeError, len: usize) {
    assert_one_line("wire", &e.to_string());
    match e {
        DecodeError::Empty => assert_eq!(len, 0),
        DecodeError::TooLarge(n) => assert!(*n == len && len > MAX_MESSAGE_BYTES),
        _ => assert!(len > 0 && len <= MAX_MESSAGE_BYTES),
    }
}

// ---- wire: random bytes ------------------------------------------------------

#[test]
fn wire_random_bytes_never_panic_and_what_decodes_round_trips() {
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

// ---- wire: structured maps with an oracle --------------------------------------

#[derive(Clone, Copy, PartialEq, Debug)]
enum Verdict {
    Valid,
    Invalid,
    /// Accepted or not by serde's rules in ways the protocol does not fix
    /// (a bin holding UTF-8 for a string, an ext value): no expectation.
    Either,
}

fn worst(a: Verdict, b: Verdict) -> Verdict {
    use Verdict::*;
    match (a, b) {
        (Invalid, _) | (_, Invalid) => Invalid,
        (Either, _) | (_, Either) => Either,
        _ => Valid,
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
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
type MessageType = (&'static str, &'static [(&'static str, Kind, bool)]);

const SHIM: &[MessageType] = &[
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

const DAEMON: &[MessageType] = &[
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
fn wrong_type(rng: &mut Rng) -> Value {
    match rng.below(4) {
        0 => Value::Boolean(true),
        1 => Value::Array(vec![Value::from(1)]),
        2 => map(vec![("x", Value::from(1))]),
        _ => Value::Nil,
    }
}

fn field_value(rng: &mut Rng, kind: Kind) -> (Value, Verdict) {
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
fn structured_message(rng: &mut Rng, types: &[MessageType]) -> (Vec<u8>, Verdict) {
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
fn wire_structured_maps_follow_the_protocol_rules() {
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

fn show(b: &[u8]) -> String {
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

// ---- wire: round trips and mutations --------------------------------------------

#[test]
fn every_message_type_round_trips_as_a_map() {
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

fn write_value_is_map(b: &[u8]) -> bool {
    let mut r = b;
    rmpv::decode::read_value(&mut r).is_ok_and(|v| v.is_map()) && r.is_empty()
}

fn mutate(rng: &mut Rng, b: &[u8]) -> Vec<u8> {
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
fn mutated_valid_messages_never_panic() {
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
fn deep_wide_and_huge_inputs_are_refused_cheaply() {
    // Deep nesting inside an event value.
    for depth in [MAX_DEPTH * 2, 1_000, 30_000] {
        let m = map(vec![
            ("type", s("event")),
            ("key", s("FaceDetected")),
            ("value", nested(depth, Value::Nil)),
            ("ts", Value::F64(1.0)),
        ]);
        let b = write_value(&m);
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

// ---- perception ----------------------------------------------------------------

const PERSON_IDS: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "18446744073709551615",
    "18446744073709551616",
    "-1",
    "",
    "1a",
    "007",
];

/// A value shaped like what a key carries, or not.
fn perception_value(rng: &mut Rng, key: &str) -> Value {
    if rng.chance(0.4) {
        return random_value(rng, 3);
    }
    let num = |rng: &mut Rng| -> Value {
        match rng.below(6) {
            0 => Value::F64(f64::NAN),
            1 => Value::from(rng.below(3)),
            2 => Value::F32(rng.f64() as f32),
            _ => Value::F64(rng.f64() * 4.0 - 2.0),
        }
    };
    let id = |rng: &mut Rng| -> Value {
        if rng.chance(0.7) {
            Value::from(rng.below(12))
        } else {
            match rng.below(20) {
                0 => Value::from("1".repeat(100_000)),
                1 => Value::from(u64::MAX),
                2 => Value::from(-5),
                3 => Value::F64(1.0),
                _ => s(pick(rng, PERSON_IDS)),
            }
        }
    };
    if key.ends_with("GazeDirection") || key.ends_with("SmileProperties") {
        Value::Array((0..pick(rng, &[2, 2, 2, 1, 3])).map(|_| num(rng)).collect())
    } else if key.ends_with("HeadAngles") {
        Value::Array((0..pick(rng, &[3, 3, 2, 4])).map(|_| num(rng)).collect())
    } else if (key.ends_with("Robot") && key.contains("Person/")) || key.ends_with("IsFaceDetected")
    {
        if rng.chance(0.5) {
            Value::Boolean(rng.chance(0.5))
        } else {
            num(rng)
        }
    } else if key.ends_with("Score") {
        num(rng)
    } else if key.ends_with("PeopleList") {
        let n = pick(rng, &[0, 1, 2, 3, 9, 1000]);
        Value::Array((0..n).map(|_| id(rng)).collect())
    } else if key == "FaceDetected" {
        if rng.chance(0.2) {
            Value::Array(vec![])
        } else {
            let faces = (0..rng.below(3)).map(|_| random_value(rng, 2));
            let mut info: Vec<Value> = faces.collect();
            info.push(random_value(rng, 1));
            Value::Array(vec![random_value(rng, 0), Value::Array(info)])
        }
    } else if key == "WordRecognized" {
        let n = pick(rng, &[0, 1, 2, 4, 64, 65]);
        Value::Array(
            (0..n)
                .map(|i| {
                    if i % 2 == 0 {
                        Value::from(short_text(rng))
                    } else {
                        num(rng)
                    }
                })
                .collect(),
        )
    } else {
        id(rng)
    }
}

fn check_summary(s: &PerceptionSummary, samples: u32) {
    assert_eq!(s.samples, samples, "{s:?}");
    let gaze: u32 = s.gaze_counts.iter().sum();
    let smile: u32 = s.smile_counts.iter().sum();
    assert!(gaze <= s.samples && smile <= s.samples, "{s:?}");
    assert!((0.0..=1.0).contains(&s.absent_fraction), "{s:?}");
    assert!(s.duration_s.is_finite() && s.duration_s >= 0.0, "{s:?}");
}

#[test]
fn perception_takes_any_value_and_drops_leave_no_trace() {
    let mut rng = Rng::seeded(0x5045_5243);
    let mut counts = [0u32; 3];
    let mut p = Perception::new(PerceptionConfig::default());
    let mut small = Perception::new(PerceptionConfig {
        max_people: 2,
        max_id_len: 3,
        ..PerceptionConfig::default()
    });
    let keys: Vec<&str> = perception::KEYS
        .iter()
        .copied()
        .chain(["WordRecognized", perception::PERSON_PREFIX])
        .collect();
    let fields: Vec<&str> = perception::PERSON_FIELDS
        .iter()
        .copied()
        .chain(["Unknown"])
        .collect();
    let mut now = Duration::ZERO;
    let mut window: Option<u32> = None;
    for i in 0..20_000u32 {
        let mut key = pick(&mut rng, &keys).to_string();
        if key.ends_with('/') {
            if rng.chance(0.02) {
                // A person id that never ends.
                key.push_str(&"7".repeat(10_000));
            } else {
                key.push_str(pick(&mut rng, PERSON_IDS));
            }
            key.push('/');
            key.push_str(pick(&mut rng, &fields));
        }
        let value = perception_value(&mut rng, &key);
        for est in [&mut p, &mut small] {
            let before = est.clone();
            let r = est.ingest(&key, &value, now);
            counts[match r {
                Ingest::Used => 0,
                Ingest::Ignored => 1,
                Ingest::Dropped(_) => 2,
            }] += 1;
            if r != Ingest::Used {
                assert!(
                    *est == before,
                    "iteration {i}: {r:?} for {key} = {value} changed the state"
                );
            }
        }
        if let Some(h) = word_hypotheses(&value) {
            assert!((1..=32).contains(&h.len()));
            assert!(h
                .iter()
                .all(|(p, c)| p.len() <= 512 && (0.0..=1.0).contains(c)));
        }
        match rng.below(8) {
            0 => {
                p.begin_window(now);
                small.begin_window(now);
                window = Some(0);
            }
            1 => {
                let a = p.end_window(now);
                let b = small.end_window(now);
                let n = window.take().unwrap_or(0);
                check_summary(&a, n);
                check_summary(&b, n);
            }
            _ => {
                p.sample(now);
                small.sample(now);
                if let Some(n) = window.as_mut() {
                    *n += 1;
                }
            }
        }
        now += Duration::from_millis(pick(&mut rng, &[0, 10, 100, 2_500, 86_400_000]));
    }
    // Every outcome happened often.
    assert!(counts.iter().all(|&n| n > 2_000), "{counts:?}");
}

// ---- TOML loaders --------------------------------------------------------------------

type Loader = fn(&Source) -> Result<(), AssetError>;

fn loader(rel: &str) -> Loader {
    if rel.starts_with("assets/user-models/") {
        |s| UserModel::load(s).map(drop)
    } else if rel == "assets/reward.toml" {
        |s| Reward::load(s).map(drop)
    } else if rel == "assets/engagement.toml" {
        |s| EngagementParams::load(s).map(drop)
    } else if rel.starts_with("assets/personalities/") {
        |s| PersonalityProfile::load(s).map(drop)
    } else if rel.starts_with("assets/recipes/") {
        |s| Recipe::load(s).map(drop)
    } else {
        panic!("no loader for {rel}: add it here")
    }
}

fn config_loader(text: &str, name: &str) -> Result<(), AssetError> {
    Config::from_str_over_defaults(name, text).map(drop)
}

fn shipped_config_text() -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/config/sar-adapt.toml");
    std::fs::read_to_string(p).expect("shipped config")
}

/// Edits TOML text the way a hand edit or a bad copy would.
fn mutate_toml(rng: &mut Rng, text: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for _ in 0..1 + rng.below(3) {
        if lines.is_empty() {
            lines.push(String::new());
        }
        let i = rng.below(lines.len() as u32) as usize;
        match rng.below(12) {
            0 => {
                lines.remove(i);
            }
            1 => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
            2 | 3 => {
                // Replace the value after `=` with something hostile.
                if let Some(eq) = lines[i].find('=') {
                    let hostile = pick(
                        rng,
                        &[
                            "nan",
                            "inf",
                            "-inf",
                            "-1",
                            "1e309",
                            "0",
                            "99999999999999999999",
                            "-9223372036854775808",
                            "\"\"",
                            "\"x\"",
                            "[]",
                            "{}",
                            "true",
                            "[1, \"a\"]",
                            "1979-05-27T07:32:00Z",
                            "0.5",
                            "1.0000001",
                            "\"a\\nb\"",
                            "\"a\\rb\"",
                            "\"{name}\"",
                            "\"\\\\vol=100\\\\\"",
                        ],
                    )
                    .to_string();
                    lines[i] = format!("{}= {hostile}", &lines[i][..eq]);
                }
            }
            4 => {
                let n = pick(rng, &[301usize, 5_000, 70_000]);
                if let Some(eq) = lines[i].find('=') {
                    lines[i] = format!("{}= \"{}\"", &lines[i][..eq], "a".repeat(n));
                }
            }
            5 => lines.insert(
                i,
                pick(
                    rng,
                    &[
                        "unknown_key = 1",
                        "[unknown]",
                        "[[questions]]",
                        "x.y.z = 2",
                        "=",
                    ],
                )
                .to_string(),
            ),
            6 => {
                // Cut at a character boundary.
                let l = &lines[i];
                let cut = l
                    .char_indices()
                    .map(|(j, _)| j)
                    .nth(rng.below(l.chars().count() as u32 + 1) as usize)
                    .unwrap_or(l.len());
                lines[i] = l[..cut].to_string();
            }
            7 => lines.truncate(i),
            8 => {
                let j = rng.below(lines.len() as u32) as usize;
                lines.swap(i, j);
            }
            9 => lines[i].push_str(pick(
                rng,
                &["\u{0}", "\u{feff}", "é", "\"", "'", "[", "]", "#", "\\"],
            )),
            10 => {
                // Bump a number by a lot or a little.
                let l = lines[i].clone();
                if let Some(d) = l.find(|c: char| c.is_ascii_digit()) {
                    let ins = pick(rng, &["9", "0.", "-", "e9", "_"]).to_string();
                    lines[i] = format!("{}{ins}{}", &l[..d], &l[d..]);
                }
            }
            _ => {
                // A deep inline array.
                if let Some(eq) = lines[i].find('=') {
                    let d = pick(rng, &[10usize, 200, 5_000]);
                    lines[i] = format!("{}= {}{}", &lines[i][..eq], "[".repeat(d), "]".repeat(d));
                }
            }
        }
    }
    let mut out = lines.join("\n");
    if rng.chance(0.5) {
        out.push('\n');
    }
    out
}

#[test]
fn mutated_shipped_toml_never_panics_and_errors_are_one_line() {
    let mut rng = Rng::seeded(0x544f_4d4c);
    let dir = std::env::temp_dir().join(format!("sar-adapt-properties-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("mutated.toml");
    let shown = file.display().to_string();
    let (mut ok, mut refused) = (0u32, 0u32);
    let mut texts: Vec<(String, String)> = assets::BUILTIN
        .iter()
        .map(|(rel, text)| (rel.to_string(), text.to_string()))
        .collect();
    texts.push(("assets/config/sar-adapt.toml".into(), shipped_config_text()));
    assert!(texts.len() >= 9);
    for (rel, text) in &texts {
        // The shipped file itself loads.
        let load = |t: &str| -> Result<(), AssetError> {
            if rel.contains("/config/") {
                config_loader(t, &shown)
            } else {
                std::fs::write(&file, t).unwrap();
                loader(rel)(&Source::Path(file.clone()))
            }
        };
        load(text).unwrap_or_else(|e| panic!("{rel} as shipped: {e}"));
        for i in 0..250 {
            let m = mutate_toml(&mut rng, text);
            match load(&m) {
                Ok(()) => ok += 1,
                Err(e) => {
                    refused += 1;
                    let line = e.to_string();
                    assert_one_line(&format!("{rel} mutation {i}"), &line);
                    assert!(line.starts_with(&shown), "{rel} mutation {i}: {line}");
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(refused > 1_000 && ok > 50, "ok {ok}, refused {refused}");
}

#[test]
fn random_text_into_every_toml_loader() {
    let mut rng = Rng::seeded(0x5241_4e44);
    let dir = std::env::temp_dir().join(format!("sar-adapt-properties-r{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("random.toml");
    let source = Source::Path(file.clone());
    let alphabet: Vec<char> = "ab=[]{}\"'.,#\n \\0123456789-+eE_:tTzZnafi\u{0}é\r"
        .chars()
        .collect();
    for i in 0..600 {
        let n = rng.below(120) as usize;
        let t: String = (0..n).map(|_| pick(&mut rng, &alphabet)).collect();
        if let Err(e) = config_loader(&t, "random.toml") {
            assert_one_line(&format!("config {i} {t:?}"), &e.to_string());
        }
        std::fs::write(&file, &t).unwrap();
        for (rel, _) in assets::BUILTIN {
            if let Err(e) = loader(rel)(&source) {
                assert_one_line(&format!("{rel} {i} {t:?}"), &e.to_string());
            }
        }
    }
    // Over the size limit: refused with one line naming the limit.
    std::fs::write(&file, "#".repeat(assets::MAX_TOML_BYTES as usize + 1)).unwrap();
    let e = Recipe::load(&source).unwrap_err().to_string();
    assert!(e.contains("limit"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

// ---- Q-tables -------------------------------------------------------------------

fn shipped_qtables() -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/qtables");
    let mut out: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "qtable"))
        .map(|p| {
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    out.sort();
    assert!(out.len() >= 2, "shipped Q-tables missing");
    out
}

fn sample_qtable() -> QTable {
    let prov = Provenance {
        user_model: "props".into(),
        hyperparameters: Hyperparameters {
            epochs: 1,
            episodes: 2,
            questions: 3,
            alpha: 0.5,
            gamma: 0.5,
            epsilon: 0.1,
            epsilon_decay: 0.99,
            seed: 42,
        },
        sar_adapt_version: sar_adapt::VERSION.into(),
        commit: None,
    };
    QTable::from_values(prov, (0..270).map(|i| (i as f32 * 0.1).cos()).collect()).unwrap()
}

fn fix_crc(b: &mut [u8]) {
    if b.len() >= 14 {
        let n = b.len() - 14;
        b[6..10].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = crc32fast::hash(&b[..10 + n]);
        b[10 + n..].copy_from_slice(&crc.to_le_bytes());
    }
}

#[test]
fn qtable_loader_refuses_random_and_corrupted_files() {
    let mut rng = Rng::seeded(0x5154_424c);
    let mut files = shipped_qtables();
    files.push(("sample".into(), sample_qtable().to_bytes()));
    let originals: Vec<QTable> = files
        .iter()
        .map(|(p, b)| QTable::from_bytes(b).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .collect();
    // Random bytes, some behind a valid header.
    for i in 0..20_000u32 {
        let mut b = bytes(&mut rng, 300);
        if i % 2 == 0 {
            let mut h = b"SARQ\x01\x00".to_vec();
            h.extend_from_slice(&(b.len() as u32).to_le_bytes());
            h.append(&mut b);
            h.extend_from_slice(&rng.next_u64().to_le_bytes()[..4]);
            b = h;
        }
        match QTable::from_bytes(&b) {
            Ok(_) => panic!("random bytes accepted as a Q-table: {b:02x?}"),
            Err(e) => assert_one_line("qtable", &e.to_string()),
        }
        if i % 4 == 0 {
            fix_crc(&mut b);
            if let Ok(t) = QTable::from_bytes(&b) {
                panic!("random payload accepted as a Q-table: {t:?}");
            }
        }
    }
    // Mutations of real files: refused unless the bytes are a valid file's.
    let (mut refused, mut reaccepted, mut fixed_ok) = (0u32, 0u32, 0u32);
    for _ in 0..6_000 {
        let k = rng.below(files.len() as u32) as usize;
        let (path, b) = &files[k];
        let m = if rng.chance(0.1) {
            b[..rng.below(b.len() as u32) as usize].to_vec()
        } else {
            mutate(&mut rng, b)
        };
        match QTable::from_bytes(&m) {
            Ok(t) => {
                assert_eq!(&m, b, "{}: a corrupted copy was accepted", path.display());
                assert_eq!(t, originals[k]);
                reaccepted += 1;
            }
            Err(e) => {
                assert_one_line("qtable", &e.to_string());
                refused += 1;
            }
        }
        // With the length and CRC fixed up, the payload decoder and the
        // checks decide: what passes must be a table that writes and loads.
        let mut f = m.clone();
        fix_crc(&mut f);
        if let Ok(t) = QTable::from_bytes(&f) {
            fixed_ok += 1;
            assert!(t.values().iter().all(|v| v.is_finite()));
            let again =
                QTable::from_bytes(&t.to_bytes()).expect("a loaded table writes a valid file");
            assert_eq!(again, t);
        }
    }
    assert!(
        refused > 5_000,
        "refused {refused}, re-accepted {reaccepted}"
    );
    assert!(fixed_ok > 0, "no CRC-fixed mutation reached a valid table");
}

// ---- answers ------------------------------------------------------------------------

#[test]
fn answers_from_random_phrases_are_options_or_none() {
    let mut rng = Rng::seeded(0x414e_5357);
    let recipes: Vec<Recipe> = Recipe::builtin_ids()
        .into_iter()
        .map(|id| Recipe::builtin(id).unwrap().unwrap())
        .collect();
    let words: Vec<String> = recipes
        .iter()
        .flat_map(|r| r.questions.iter())
        .flat_map(|q| Language::ALL.iter().flat_map(|&l| q.vocabulary(l)))
        .chain(
            [
                "la", "seconda", "the", "third", "one", "due", "etti", "mezzo", "chilo", "e",
                "and", "half", "a", "non", "si", "no", "<...>", "1.500", "200g", "ÈÀ", "\u{0}",
                "---",
            ]
            .map(String::from),
        )
        .collect();
    let mut understood = 0;
    for i in 0..4_000 {
        let n = 1 + rng.below(4) as usize;
        let phrases: Vec<(String, f32)> = (0..n)
            .map(|_| {
                let k = rng.below(7) as usize;
                let p: Vec<String> = (0..k).map(|_| pick(&mut rng, &words)).collect();
                let conf = pick(&mut rng, &[0.9f32, 0.5, 0.1, f32::NAN, 2.0, -1.0]);
                (p.join(" "), conf)
            })
            .collect();
        let lang = pick(&mut rng, Language::ALL);
        for (p, _) in &phrases {
            if let Some(x) = words::parse_number(lang, p) {
                assert!(x <= words::MAX_NUMBER, "{p:?} -> {x}");
            }
            if let Some(g) = words::parse_grams(lang, p) {
                assert!(g <= words::MAX_NUMBER, "{p:?} -> {g}");
            }
        }
        let _ = answer::yes_no(lang, &phrases, 0.3);
        for r in &recipes {
            for q in &r.questions {
                if let Some(c) = answer::match_answer(q, lang, &phrases, 0.3) {
                    assert!(c < q.choices.len(), "iteration {i}: {phrases:?} -> {c}");
                    understood += 1;
                }
            }
        }
    }
    // Very long phrases are bounded, not slow.
    let long = "duecento ".repeat(100_000);
    let q = &recipes[0].questions[0];
    let _ = answer::match_answer(q, Language::It, &[(long.clone(), 1.0)], 0.3);
    let _ = words::parse_number(Language::It, &long);
    assert!(understood > 500, "only {understood} phrases understood");
}

// ---- the ZMTP gate ----------------------------------------------------------

/// The bytes a ZMTP 3.0 NULL-mechanism PUSH peer sends first.
fn zmtp_handshake() -> Vec<u8> {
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
fn zmtp_stream(rng: &mut Rng) -> Vec<u8> {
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
fn gate_verdict(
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
fn the_zmtp_gate_passes_real_streams_and_its_verdict_does_not_depend_on_the_split() {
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

// ---- fuzz seeds -------------------------------------------------------------------------

/// The seed inputs of each fuzz target, checked here against the decoders
/// they target; written under `$SAR_WRITE_FUZZ_SEEDS/<target>/` when set.
#[test]
fn fuzz_seeds_are_valid_inputs() {
    let mut rng = Rng::seeded(0x5345_4544);
    let mut seeds: Vec<(&str, String, Vec<u8>)> = Vec::new();
    // Wire: one real message of every type, twice with different values.
    for round in 0..2 {
        for (i, m) in shim_messages(&mut rng).into_iter().enumerate() {
            let b = encode(&m);
            if b.len() <= 4096 {
                assert_eq!(decode_shim(&b), Ok(m));
                seeds.push(("wire_shim", format!("shim-{i}-{round}"), b));
            }
        }
        for (i, m) in daemon_messages(&mut rng).into_iter().enumerate() {
            let b = encode(&m);
            if b.len() <= 4096 {
                assert_eq!(decode_daemon(&b), Ok(m));
                seeds.push(("wire_daemon", format!("daemon-{i}-{round}"), b));
            }
        }
    }
    // Small readable ones too (the random ones above are often near the limits).
    let events: Vec<(&str, Value)> = vec![
        (
            "WordRecognized",
            Value::Array(vec![s("<...> duecento grammi <...>"), Value::F64(0.61)]),
        ),
        (
            "FaceDetected",
            Value::Array(vec![
                Value::Array(vec![Value::from(1), Value::from(2)]),
                Value::Array(vec![Value::Array(vec![]), Value::Array(vec![])]),
            ]),
        ),
        (
            "PeoplePerception/PeopleList",
            Value::Array(vec![Value::from(17)]),
        ),
        (
            "PeoplePerception/Person/17/GazeDirection",
            Value::Array(vec![Value::F64(0.1), Value::F64(-0.2)]),
        ),
        (
            "PeoplePerception/Person/17/HeadAngles",
            Value::Array(vec![Value::F64(0.1), Value::F64(0.2), Value::F64(0.0)]),
        ),
        (
            "PeoplePerception/Person/17/SmileProperties",
            Value::Array(vec![Value::F64(0.8), Value::F64(0.9)]),
        ),
        (
            "PeoplePerception/Person/17/IsLookingAtRobot",
            Value::from(1),
        ),
        (
            "PeoplePerception/Person/17/LookingAtRobotScore",
            Value::F64(0.7),
        ),
        (
            "PeoplePerception/Person/17/IsFaceDetected",
            Value::Boolean(true),
        ),
        ("GazeAnalysis/PersonStartsLookingAtRobot", Value::from(17)),
        ("FaceCharacteristics/PersonSmiling", Value::from(17)),
        ("PeoplePerception/JustLeft", Value::from(17)),
    ];
    for (i, (k, v)) in events.iter().enumerate() {
        let m = ShimMessage::Event {
            key: k.to_string(),
            value: v.clone(),
            ts: 1.7e9,
        };
        let b = encode(&m);
        assert_eq!(decode_shim(&b), Ok(m));
        seeds.push(("wire_shim", format!("event-{i}"), b));
    }
    for (i, m) in [
        ShimMessage::Hello {
            protocol: wire::PROTOCOL_VERSION,
            software: "sar_shim 0.1 (NAOqi 2.5.10)".into(),
            capabilities: vec!["tablet".into()],
        },
        ShimMessage::Heartbeat { seq: 1, ts: 1.7e9 },
        ShimMessage::Reply {
            id: 3,
            ok: true,
            error: None,
            elapsed_ms: 1200.0,
            code: None,
            missing: vec!["animations/Stand/Gestures/Hey_9".into()],
        },
        ShimMessage::Reply {
            id: 4,
            ok: false,
            error: Some("unsupported".into()),
            elapsed_ms: 0.0,
            code: Some("unsupported".into()),
            missing: vec![],
        },
    ]
    .into_iter()
    .enumerate()
    {
        seeds.push(("wire_shim", format!("small-{i}"), encode(&m)));
    }
    for (i, m) in [
        DaemonMessage::Hello {
            protocol: wire::PROTOCOL_VERSION,
            software: "sar-adapt 0.1.0".into(),
        },
        DaemonMessage::Heartbeat { seq: 2, ts: 1.7e9 },
        DaemonMessage::Say {
            id: 1,
            text: "Ciao!".into(),
            volume: 80,
            speed: 100,
            pitch: 100,
            meta: Some(Meta {
                stage: "greeting".into(),
                question: Some(0),
                action: Some("neutral".into()),
                recipe: Some("tiramisu".into()),
            }),
        },
        DaemonMessage::Animate {
            id: 2,
            animation: "animations/Stand/Gestures/Hey_1".into(),
            kind: AnimationKind::Path,
            meta: None,
        },
        DaemonMessage::Animate {
            id: 3,
            animation: "happy".into(),
            kind: AnimationKind::Tag,
            meta: None,
        },
        DaemonMessage::SetVocabulary {
            id: 4,
            words: vec!["si".into(), "no".into()],
            word_spotting: true,
        },
        DaemonMessage::StopAll { id: 5 },
        DaemonMessage::Tablet {
            id: 6,
            text: Some("Tiramisù".into()),
            image: Some("tiramisu.png".into()),
            options: vec!["uova".into(), "zucchero".into()],
        },
        DaemonMessage::SetLanguage {
            id: 7,
            language: "Italian".into(),
        },
        DaemonMessage::CheckAnimations {
            id: 8,
            paths: vec!["animations/Stand/Gestures/Hey_1".into()],
        },
        DaemonMessage::Session {
            id: 9,
            active: true,
        },
    ]
    .into_iter()
    .enumerate()
    {
        seeds.push(("wire_daemon", format!("small-{i}"), encode(&m)));
    }
    // Perception: [config byte] then [ctrl][aux][value] records (see
    // tests/fuzz/fuzz_targets/perception.rs); key index 7 + field, aux & 15 = id 1.
    let mut stream = vec![0u8];
    let push = |stream: &mut Vec<u8>, ctrl: u8, aux: u8, v: Value| {
        stream.push(ctrl);
        stream.push(aux);
        stream.extend(write_value(&v));
    };
    push(
        &mut stream,
        1 | (2 << 4),
        0x11,
        Value::Array(vec![Value::from(1)]),
    ); // PeopleList, begin
    push(
        &mut stream,
        7 | (1 << 4),
        0x11,
        Value::Array(vec![Value::F64(0.0), Value::F64(0.5)]),
    ); // gaze down, sample
    push(
        &mut stream,
        11 | (1 << 4),
        0x11,
        Value::Array(vec![Value::F64(0.8), Value::F64(0.9)]),
    ); // smile, sample
    push(&mut stream, 9 | (1 << 4), 0x11, Value::Boolean(true)); // looking, sample
    push(
        &mut stream,
        14,
        0x21,
        Value::Array(vec![s("si"), Value::F64(0.7)]),
    ); // WordRecognized
    push(
        &mut stream,
        3 << 4,
        0x31,
        Value::Array(vec![
            Value::Array(vec![]),
            Value::Array(vec![Value::Array(vec![]), Value::Array(vec![])]),
        ]),
    ); // FaceDetected, end
    seeds.push(("perception", "session".into(), stream));
    for (i, (_, v)) in events.iter().enumerate() {
        let mut b = vec![(i as u8) << 1, (i as u8) | (1 << 4), 0x11];
        b.extend(write_value(v));
        seeds.push(("perception", format!("value-{i}"), b));
    }
    // Q-tables.
    for (p, b) in shipped_qtables() {
        assert!(QTable::from_bytes(&b).is_ok());
        seeds.push((
            "qtable",
            p.file_name().unwrap().to_string_lossy().into_owned(),
            b,
        ));
    }
    seeds.push(("qtable", "sample.qtable".into(), sample_qtable().to_bytes()));
    // TOML.
    let config = shipped_config_text();
    assert!(Config::from_str_over_defaults("c", &config).is_ok());
    seeds.push(("toml_config", "sar-adapt.toml".into(), config.into_bytes()));
    for (i, t) in [
        "[daemon]\nrate_hz = 20.0\n",
        "[perception]\nmax_people = 4\n",
        "",
    ]
    .iter()
    .enumerate()
    {
        assert!(Config::from_str_over_defaults("c", t).is_ok(), "{t}");
        seeds.push((
            "toml_config",
            format!("small-{i}.toml"),
            t.as_bytes().to_vec(),
        ));
    }
    for (rel, text) in assets::BUILTIN {
        let pick_byte: u8 = if rel.contains("user-models") {
            0
        } else if rel.ends_with("reward.toml") {
            1
        } else if rel.ends_with("engagement.toml") {
            2
        } else if rel.contains("personalities") {
            3
        } else {
            4
        };
        let source = Source::Builtin { name: rel, text };
        loader(rel)(&source).unwrap_or_else(|e| panic!("{e}"));
        let mut b = vec![pick_byte];
        b.extend_from_slice(text.as_bytes());
        let name = rel.trim_start_matches("assets/").replace('/', "-");
        seeds.push(("toml_assets", name, b));
    }
    // Answers: [pick byte: recipe (bit 0, in builtin_ids order), language
    // (bit 1), question (the rest)] then `|`-separated phrases (see
    // tests/fuzz/fuzz_targets/answer.rs): every option phrase, numbers, yes/no.
    let ids = Recipe::builtin_ids();
    for (ri, id) in ids.iter().enumerate().take(2) {
        let r = Recipe::builtin(id).unwrap().unwrap();
        for (i, q) in r.questions.iter().enumerate().take(64) {
            for (li, &lang) in Language::ALL.iter().enumerate() {
                let mut b = vec![(ri as u8) | ((li as u8) << 1) | ((i as u8) << 2)];
                b.extend(q.vocabulary(lang).join("|").into_bytes());
                seeds.push(("answer", format!("vocabulary-{id}-{i}-{}", lang.code()), b));
            }
        }
    }
    for (i, t) in [
        "la seconda|the third one",
        "<...> due etti <...>|mezzo chilo",
        "two hundred and fifty grams|1.500",
        "non sono pronto|sì, va bene|not ready",
    ]
    .iter()
    .enumerate()
    {
        let mut b = vec![(i as u8) << 1];
        b.extend_from_slice(t.as_bytes());
        seeds.push(("answer", format!("phrases-{i}"), b));
    }
    assert!(seeds.len() > 40);
    if let Ok(dir) = std::env::var("SAR_WRITE_FUZZ_SEEDS") {
        for (target, name, b) in &seeds {
            let d = Path::new(&dir).join(target);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(name), b).unwrap();
        }
    }
}

// ---- bugs found by these tests and the fuzzers ----------------------------------------
//
// Each was reported with its minimal input and fixed in src/ (91d8512,
// 1aba44b, 0dec635); these keep them fixed.

/// Fixed in 91d8512 (found by these tests and the wire fuzzers):
/// `wire::one_line` cut the decoder's error text with
/// `String::truncate(200)`, which panics when byte 200 falls inside a
/// multi-byte character. serde's message echoes the unknown `type` (or an
/// unknown field name), so one 192-byte frame from any peer panicked the
/// decoder, i.e. the daemon's events reader task.
#[test]
fn regression_wire_error_cut_inside_a_character() {
    // {"type": "a" x 182 + "é"}: "unknown variant `" is 17 bytes, so the
    // two bytes of "é" sit at 199..201.
    let tag = format!("{}é", "a".repeat(182));
    let frame = write_value(&map(vec![("type", Value::from(tag.as_str()))]));
    assert_eq!(frame.len(), 192);
    for decoder in [
        |b: &[u8]| decode_shim(b).map(drop),
        |b: &[u8]| decode_daemon(b).map(drop),
    ] {
        let r = std::panic::catch_unwind(|| decoder(&frame));
        match r {
            Ok(Err(DecodeError::Malformed(e))) => assert_one_line("wire", &e),
            other => panic!("expected a Malformed error, got {other:?}"),
        }
    }
    // The same through an unknown field name.
    let key = format!("{}é", "a".repeat(184));
    let frame = write_value(&map(vec![
        ("type", s("stop_all")),
        (key.as_str(), Value::from(1)),
    ]));
    assert!(std::panic::catch_unwind(|| decode_daemon(&frame)).is_ok_and(|r| r.is_err()));
}

/// Protocol strictness (wire.rs documents "one MessagePack map with a
/// `type` key", anything else a DecodeError): serde's internally tagged
/// enums alone also take a msgpack array (tag first, fields by position),
/// an integer `type` (the variant index) and a bin `type`; these were
/// accepted until 1aba44b.
#[test]
fn regression_wire_refuses_messages_that_are_not_a_map_with_a_string_type() {
    let heartbeat = |tag: Value| {
        write_value(&map(vec![
            ("type", tag),
            ("seq", Value::from(1)),
            ("ts", Value::F64(2.0)),
        ]))
    };
    let array = write_value(&Value::Array(vec![
        s("heartbeat"),
        Value::from(1),
        Value::F64(2.0),
    ]));
    let int_tag = heartbeat(Value::from(1)); // variant 1 = heartbeat
    let bin_tag = heartbeat(Value::Binary(b"heartbeat".to_vec()));
    let daemon_say_array = write_value(&Value::Array(vec![
        s("say"),
        Value::from(1),
        s("Ciao"),
        s("Italian"),
        Value::from(80),
        Value::from(100),
        Value::from(100),
        Value::Nil,
    ]));
    let mut accepted = Vec::new();
    for (name, b) in [
        ("array", &array),
        ("integer type", &int_tag),
        ("bin type", &bin_tag),
    ] {
        if decode_shim(b).is_ok() {
            accepted.push(format!("shim {name}"));
        }
    }
    if decode_daemon(&daemon_say_array).is_ok() {
        accepted.push("daemon say as array".into());
    }
    assert!(accepted.is_empty(), "accepted: {accepted:?}");
}

/// "One-line errors": a TOML key or a config value holding a carriage
/// return or an escape sequence was echoed raw in the error (TOML keys until
/// 91d8512, `Endpoint::parse` values until 1aba44b), so a file
/// could rewrite the caregiver's terminal line or forge a log line.
#[test]
fn regression_asset_errors_have_no_control_characters() {
    let mut bad = Vec::new();
    for text in [
        "\"a\\rb\" = 1",
        "\"\\u001b[2J\" = 1",
        "[endpoints]\nevents = \"tcp://1.2.3.4:5\\r\\u001b\"",
    ] {
        let e = Config::from_str_over_defaults("c.toml", text)
            .unwrap_err()
            .to_string();
        if e.chars().any(char::is_control) {
            bad.push(e);
        }
    }
    let e = UserModel::load(&Source::Builtin {
        name: "u.toml",
        text: "\"x\\ry\" = 1",
    })
    .unwrap_err()
    .to_string();
    if e.chars().any(char::is_control) {
        bad.push(e);
    }
    assert!(bad.is_empty(), "control characters in errors: {bad:?}");
}

/// Same class as the one above, fixed in 0dec635 (found by these tests): a
/// Q-table whose schema labels hold control characters (the CRC is not a
/// signature: anyone can write a valid one) got an error that echoed them
/// raw (`QTableError::Schema` and `Payload` carried file text unfiltered).
/// Minimal input: the sample table with two bytes of the `robot` gaze
/// label replaced by `\r` and ESC, CRC fixed up.
#[test]
fn regression_qtable_errors_have_no_control_characters() {
    let b = sample_qtable().to_bytes();
    let i = b
        .windows(5)
        .position(|w| w == b"robot")
        .expect("the gaze label");
    let mut m = b.clone();
    m[i + 1] = b'\r';
    m[i + 2] = 0x1b;
    fix_crc(&mut m);
    let e = QTable::from_bytes(&m)
        .expect_err("a schema mismatch")
        .to_string();
    assert_one_line("qtable schema", &e);
}

/// Found by the `qtable` fuzz target (2026-12-13, session 2): a file with a
/// valid CRC whose provenance said `epsilon: NaN` was accepted (and failed
/// the target's write-and-reload equality, NaN != NaN). No trainer writes
/// that; such a file is refused, as are names with control characters.
#[test]
fn regression_qtable_provenance_nan_or_control_characters() {
    let good = QTable::from_bytes(&shipped_qtables()[0].1).expect("shipped table");
    let mut cases = Vec::new();
    for v in [f64::NAN, f64::INFINITY, -0.5, 1.5] {
        let mut t = good.clone();
        t.provenance.hyperparameters.epsilon = v;
        cases.push(t);
    }
    let mut t = good.clone();
    t.provenance.hyperparameters.alpha = 0.0;
    cases.push(t);
    let mut t = good.clone();
    t.provenance.user_model = "mci\u{1b}[2J".into();
    cases.push(t);
    let mut t = good.clone();
    t.provenance.sar_adapt_version = "9".repeat(300);
    cases.push(t);
    for t in cases {
        let e = QTable::from_bytes(&t.to_bytes()).expect_err("refused");
        let text = e.to_string();
        assert!(text.starts_with("provenance: "), "{text}");
        assert_one_line("qtable provenance", &text);
    }
    // The shipped tables themselves pass.
    for (p, b) in shipped_qtables() {
        QTable::from_bytes(&b).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}
