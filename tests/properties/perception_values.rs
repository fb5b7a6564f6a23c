//! Perception: any key and value, and drops that leave no trace.

use super::*;

pub(crate) const PERSON_IDS: &[&str] = &[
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
pub(crate) fn perception_value(rng: &mut Rng, key: &str) -> Value {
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

pub(crate) fn check_summary(s: &PerceptionSummary, samples: u32) {
    assert_eq!(s.samples, samples, "{s:?}");
    let gaze: u32 = s.gaze_counts.iter().sum();
    let smile: u32 = s.smile_counts.iter().sum();
    assert!(gaze <= s.samples && smile <= s.samples, "{s:?}");
    assert!((0.0..=1.0).contains(&s.absent_fraction), "{s:?}");
    assert!(s.duration_s.is_finite() && s.duration_s >= 0.0, "{s:?}");
}

#[test]
pub(crate) fn perception_takes_any_value_and_drops_leave_no_trace() {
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
