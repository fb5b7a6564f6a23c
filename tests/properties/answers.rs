//! Spoken answers and number words.

use super::*;

#[test]
pub(crate) fn answers_from_random_phrases_are_options_or_none() {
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
