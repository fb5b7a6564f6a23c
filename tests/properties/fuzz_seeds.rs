//! The fuzz corpora's seeds, regenerated and checked.

use super::*;

/// The seed inputs of each fuzz target, checked here against the decoders
/// they target; written under `$SAR_WRITE_FUZZ_SEEDS/<target>/` when set.
#[test]
pub(crate) fn fuzz_seeds_are_valid_inputs() {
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
