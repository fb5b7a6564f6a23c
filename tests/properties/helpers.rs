//! Generators and helpers shared by the sections.

use super::*;

pub(crate) fn pick<T: Clone>(rng: &mut Rng, xs: &[T]) -> T {
    xs[rng.below(xs.len() as u32) as usize].clone()
}

pub(crate) fn bytes(rng: &mut Rng, max_len: u32) -> Vec<u8> {
    let n = rng.below(max_len + 1) as usize;
    (0..n).map(|_| rng.next_u64() as u8).collect()
}

pub(crate) fn write_value(v: &Value) -> Vec<u8> {
    let mut b = Vec::new();
    rmpv::encode::write_value(&mut b, v).expect("encoding into a Vec");
    b
}

pub(crate) fn s(x: &str) -> Value {
    Value::from(x)
}

pub(crate) fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(entries.into_iter().map(|(k, v)| (s(k), v)).collect())
}

/// A string of `n` bytes (ASCII, with an occasional two-byte letter when
/// `n` allows it).
pub(crate) fn text_of_len(rng: &mut Rng, n: usize) -> String {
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

pub(crate) fn short_text(rng: &mut Rng) -> String {
    let n = rng.below(24) as usize;
    text_of_len(rng, n)
}

/// One line, and no control character (a `\r` or an escape sequence from
/// the input could rewrite a terminal line or forge a log line).
pub(crate) fn assert_one_line(what: &str, s: &str) {
    assert!(
        !s.chars().any(char::is_control),
        "{what}: error is not one printable line: {s:?}"
    );
}

/// A random rmpv value: every msgpack type, NaN and infinities, long
/// strings, big arrays, nesting up to `depth`.
pub(crate) fn random_value(rng: &mut Rng, depth: u32) -> Value {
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

pub(crate) fn nested(depth: usize, leaf: Value) -> Value {
    let mut v = leaf;
    for _ in 0..depth {
        v = Value::Array(vec![v]);
    }
    v
}
