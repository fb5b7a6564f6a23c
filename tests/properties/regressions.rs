//! Bugs found by these tests and the fuzzers, each kept as a test.

use super::*;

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
pub(crate) fn regression_wire_error_cut_inside_a_character() {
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
pub(crate) fn regression_wire_refuses_messages_that_are_not_a_map_with_a_string_type() {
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
pub(crate) fn regression_asset_errors_have_no_control_characters() {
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
pub(crate) fn regression_qtable_errors_have_no_control_characters() {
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
pub(crate) fn regression_qtable_provenance_nan_or_control_characters() {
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
