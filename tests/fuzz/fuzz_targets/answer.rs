//! Spoken answers: any UTF-8 text through `answer::match_answer` (and so
//! `understand`), `yes_no`, `parse_number` and `parse_grams`.
//!
//! Input layout: one byte picks the shipped recipe (bit 0), the language
//! (bit 1) and the question (the rest); the remaining bytes, as UTF-8, are
//! split on `|` into hypotheses whose confidences cycle through in-range,
//! out-of-range and NaN values. (One question per input keeps the rate up:
//! every question of both recipes in both languages per input ran at under
//! 100 exec/s.)
//!
//! Checked: no panic; a matched option exists; numbers are in 0..=10000.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sar_adapt::game::answer::{match_answer, yes_no, MAX_HYPOTHESES};
use sar_adapt::game::language::Language;
use sar_adapt::game::recipe::Recipe;
use sar_adapt::game::words::{parse_grams, parse_number, MAX_NUMBER};
use std::sync::OnceLock;

const CONFIDENCES: [f32; 6] = [0.9, 0.5, 0.2, f32::NAN, 1.5, -1.0];

fn recipes() -> &'static [Recipe] {
    static R: OnceLock<Vec<Recipe>> = OnceLock::new();
    R.get_or_init(|| {
        Recipe::builtin_ids()
            .into_iter()
            .map(|id| Recipe::builtin(id).expect("shipped").expect("valid"))
            .collect()
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    let rs = recipes();
    let recipe = &rs[usize::from(pick & 1) % rs.len()];
    let lang = Language::ALL[usize::from(pick >> 1) & 1];
    let q = &recipe.questions[usize::from(pick >> 2) % recipe.questions.len()];
    let phrases: Vec<(String, f32)> = text
        .split('|')
        .zip(CONFIDENCES.iter().cycle())
        .map(|(p, &c)| (p.to_string(), c))
        .collect();
    for (p, _) in phrases.iter().take(MAX_HYPOTHESES) {
        if let Some(n) = parse_number(lang, p) {
            assert!(n <= MAX_NUMBER, "{p:?} -> {n}");
        }
        if let Some(g) = parse_grams(lang, p) {
            assert!(g <= MAX_NUMBER, "{p:?} -> {g} g");
        }
    }
    let _ = yes_no(lang, &phrases, 0.3);
    if let Some(i) = match_answer(q, lang, &phrases, 0.3) {
        assert!(i < q.choices.len());
    }
});
