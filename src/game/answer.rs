//! Understanding a spoken answer: from NAOqi's `WordRecognized`
//! hypotheses to the option the user chose, or to yes/no.
//!
//! The speech recogniser hands over `[(phrase, confidence), ...]`, best
//! first, with word-spotting wrappers (`"<...> duecento grammi <...>"`),
//! in whatever case and accents the engine likes. Older adults answer in
//! their own words: "duecento", "due etti", "la seconda", "i pomodori",
//! "two hundred and fifty grams", "the first one". This module turns that
//! into an option index, and prefers "not understood" (`None`, so the robot
//! asks again) over a guess: a wrong "wrong!" is worse for the user than
//! a repeated question.
//!
//! Everything here is pure and total: any input, however long or strange,
//! gives an answer without panicking, in time bounded by
//! [`MAX_HYPOTHESES`] and the limits of [`crate::game::words`].
//!
//! Order of interpretation for one hypothesis:
//! 1. the whole phrase is one of an option's phrases (text, synonym,
//!    number in words or digits);
//! 2. the phrase is an explicit position: "la seconda", "the third one",
//!    "option two", "numero tre", "l'ultima";
//! 3. the phrase mentions exactly one option (a synonym or, for weights, a
//!    quantity such as "due etti" = 200 g) among filler words; mentions of
//!    two different options are ambiguous;
//! 4. the phrase is a bare number 1 to 4 that is no option's weight
//!    ("due" = the second option).
//!
//! The spoken forms themselves (normalising, number words both ways,
//! quantities, positions) are [`crate::game::words`], which the recipe's
//! vocabulary is built from too; this module only matches them.

use crate::game::language::Language;
use crate::game::recipe::{Question, QuestionKind};
use crate::game::words::{
    cardinal, explicit_position, grams_tokens, normalize, strip_fillers, tokens,
};

/// Most hypotheses looked at.
pub const MAX_HYPOTHESES: usize = 16;

// ---- matching ------------------------------------------------------------

/// Whole-word occurrences of `needle` in `hay`: (start, end) token spans.
fn occurrences(hay: &[&str], needle: &[&str]) -> Vec<(usize, usize)> {
    if needle.is_empty() || needle.len() > hay.len() {
        return Vec::new();
    }
    (0..=hay.len() - needle.len())
        .filter(|&i| hay[i..i + needle.len()] == *needle)
        .map(|i| (i, i + needle.len()))
        .collect()
}

/// Quantities in a phrase, longest first from the left: (start, end, grams).
fn quantities(lang: Language, t: &[&str]) -> Vec<(usize, usize, u32)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let longest = (i + 1..=t.len().min(i + 12))
            .rev()
            .find_map(|j| grams_tokens(lang, &t[i..j]).map(|g| (j, g)));
        match longest {
            Some((j, g)) => {
                out.push((i, j, g));
                i = j;
            }
            None => i += 1,
        }
    }
    out
}

/// Understands one phrase as an option of `question`.
pub fn understand(question: &Question, lang: Language, phrase: &str) -> Option<usize> {
    let norm = normalize(phrase);
    let t = tokens(&norm);
    if t.is_empty() {
        return None;
    }
    let n = question.choices.len();
    let phrases: Vec<Vec<String>> = (0..n)
        .map(|i| {
            question
                .option_phrases(i, lang)
                .iter()
                .map(|p| normalize(p))
                .collect()
        })
        .collect();
    let joined = t.join(" ");
    // 1. The whole phrase names an option.
    if let Some(i) = phrases.iter().position(|ps| ps.contains(&joined)) {
        return Some(i);
    }
    // 2. An explicit position.
    let stripped = strip_fillers(lang, &t);
    if let Some(p) = explicit_position(lang, &stripped, n) {
        return Some(p);
    }
    // 3. Mentions of exactly one option.
    let mut hits: Vec<(usize, usize, usize)> = Vec::new(); // (start, end, option)
    for (i, ps) in phrases.iter().enumerate() {
        for p in ps {
            let needle = tokens(p);
            for (s, e) in occurrences(&t, &needle) {
                hits.push((s, e, i));
            }
        }
    }
    if question.kind == QuestionKind::Weight {
        for (s, e, g) in quantities(lang, &t) {
            for (i, c) in question.choices.iter().enumerate() {
                if c.grams == Some(g) {
                    hits.push((s, e, i));
                }
            }
        }
    }
    // A mention inside a longer mention of another option does not count
    // ("zucchero" inside "zucchero a velo").
    let kept: Vec<usize> = hits
        .iter()
        .filter(|(s, e, i)| {
            !hits
                .iter()
                .any(|(s2, e2, i2)| i2 != i && s2 <= s && e <= e2 && e2 - s2 > e - s)
        })
        .map(|h| h.2)
        .collect();
    if let Some(&first) = kept.first() {
        return kept.iter().all(|i| *i == first).then_some(first);
    }
    // 4. A bare number as a position.
    match stripped.as_slice() {
        [w] => cardinal(lang, w).filter(|p| *p < n),
        _ => None,
    }
}

fn usable(phrases: &[(String, f32)], min_confidence: f32) -> impl Iterator<Item = &str> {
    phrases
        .iter()
        .take(MAX_HYPOTHESES)
        .filter(move |(_, c)| c.is_finite() && *c >= min_confidence)
        .map(|(p, _)| p.as_str())
}

/// The option chosen in `phrases` (NAOqi's `WordRecognized` hypotheses,
/// best first): the first hypothesis at or above `min_confidence` that is
/// understood. `None` if none is.
pub fn match_answer(
    question: &Question,
    lang: Language,
    phrases: &[(String, f32)],
    min_confidence: f32,
) -> Option<usize> {
    usable(phrases, min_confidence).find_map(|p| understand(question, lang, p))
}

const IT_YES: &[&str] = &[
    "si",
    "certo",
    "certamente",
    "pronto",
    "pronta",
    "pronti",
    "va bene",
    "ok",
    "okay",
    "d accordo",
    "sicuro",
    "andiamo",
    "volentieri",
    "cominciamo",
    "iniziamo",
];
const IT_NO: &[&str] = &[
    "no",
    "non ancora",
    "non sono pronto",
    "non sono pronta",
    "non adesso",
    "non ora",
    "aspetta",
    "dopo",
    "piu tardi",
    "non voglio",
    "basta",
];
const EN_YES: &[&str] = &[
    "yes",
    "yeah",
    "yep",
    "sure",
    "ready",
    "okay",
    "ok",
    "of course",
    "let s go",
    "alright",
    "all right",
    "certainly",
];
const EN_NO: &[&str] = &[
    "no",
    "nope",
    "not yet",
    "not ready",
    "not now",
    "wait",
    "later",
    "i don t want",
    "stop",
];

fn says_any(t: &[&str], list: &[&str]) -> bool {
    list.iter().any(|p| !occurrences(t, &tokens(p)).is_empty())
}

fn yes_no_one(lang: Language, phrase: &str) -> Option<bool> {
    let norm = normalize(phrase);
    let t = tokens(&norm);
    let (yes, no) = match lang {
        Language::It => (IT_YES, IT_NO),
        Language::En => (EN_YES, EN_NO),
    };
    // A refusal wins: "non sono pronto" contains "pronto".
    if says_any(&t, no) {
        Some(false)
    } else if says_any(&t, yes) {
        Some(true)
    } else {
        None
    }
}

/// Yes or no to "are you ready?": the first hypothesis at or above
/// `min_confidence` that says either. A refusal wins over a yes in the same
/// phrase ("non sono pronto", "not ready").
pub fn yes_no(lang: Language, phrases: &[(String, f32)], min_confidence: f32) -> Option<bool> {
    usable(phrases, min_confidence).find_map(|p| yes_no_one(lang, p))
}

/// The phrases to listen for while waiting for yes or no.
pub fn yes_no_vocabulary(lang: Language) -> Vec<String> {
    let (yes, no): (&[&str], &[&str]) = match lang {
        Language::It => (
            &[
                "sì",
                "certo",
                "pronto",
                "pronta",
                "va bene",
                "ok",
                "d'accordo",
                "andiamo",
            ],
            &[
                "no",
                "non ancora",
                "non sono pronto",
                "non sono pronta",
                "più tardi",
            ],
        ),
        Language::En => (
            &[
                "yes",
                "yeah",
                "sure",
                "ready",
                "okay",
                "of course",
                "let's go",
            ],
            &["no", "not yet", "not ready", "later"],
        ),
    };
    yes.iter().chain(no).map(|s| s.to_string()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::recipe::Recipe;
    use crate::game::words::{parse_grams, parse_number, position_phrases};

    fn recipes() -> Vec<Recipe> {
        Recipe::builtin_ids()
            .into_iter()
            .map(|id| match Recipe::builtin(id) {
                Some(Ok(r)) => r,
                other => panic!("{id}: {other:?}"),
            })
            .collect()
    }

    fn hyp(p: &str, c: f32) -> (String, f32) {
        (p.to_string(), c)
    }

    fn question_with_it_option(text: &str) -> (Question, usize) {
        for r in recipes() {
            for q in r.questions {
                if let Some(i) = q.options(Language::It).iter().position(|o| o == text) {
                    return (q, i);
                }
            }
        }
        panic!("no question with option {text}");
    }

    #[test]
    fn every_vocabulary_phrase_is_understood_in_both_languages() {
        let mut checked = 0;
        for r in recipes() {
            for q in &r.questions {
                for lang in Language::ALL {
                    let mut option_keys = Vec::new();
                    for i in 0..q.choices.len() {
                        for p in q.option_phrases(i, *lang) {
                            let wrapped = format!("<...> {p} <...>");
                            assert_eq!(
                                match_answer(q, *lang, &[hyp(&wrapped, 0.6)], 0.4),
                                Some(i),
                                "{} {lang}: {p}",
                                r.id
                            );
                            option_keys.push(normalize(&p));
                            checked += 1;
                        }
                    }
                    for p in q.vocabulary(*lang) {
                        assert!(
                            match_answer(q, *lang, &[hyp(&p, 0.9)], 0.4).is_some(),
                            "{} {lang}: {p}",
                            r.id
                        );
                    }
                    let phrases = position_phrases(*lang, q.choices.len());
                    assert!(phrases.len() >= 4 * q.choices.len());
                    for (k, p) in phrases.iter().enumerate() {
                        if option_keys.contains(&normalize(p)) {
                            continue; // "cinque" is 5 grams, not a position
                        }
                        let want = if k == phrases.len() - 1 {
                            q.choices.len() - 1
                        } else {
                            k / (phrases.len() / q.choices.len())
                        };
                        assert_eq!(understand(q, *lang, p), Some(want), "{lang}: {p}");
                    }
                }
            }
        }
        assert!(checked > 100, "{checked}");
    }

    #[test]
    fn number_words_answer_weight_questions() {
        let (q, i) = question_with_it_option("800 grammi");
        for (lang, p) in [
            (Language::It, "duecento grammi"),
            (Language::It, "ottocento grammi"),
            (Language::It, "Ottocento, credo."),
            (Language::It, "credo che siano ottocento grammi di pomodori"),
            (Language::It, "otto etti"),
            (Language::It, "la seconda"),
            (Language::It, "due"),
            (Language::En, "eight hundred grams"),
            (Language::En, "I think it's eight hundred"),
            (Language::En, "the second one"),
            (Language::En, "option two"),
        ] {
            let got = match_answer(&q, lang, &[hyp(p, 0.8)], 0.5);
            if p.starts_with("duecento") {
                assert_eq!(got, None, "200 is not an option here");
            } else {
                assert_eq!(got, Some(i), "{lang}: {p}");
            }
        }
        let (q, _) = question_with_it_option("1000 grammi");
        assert_eq!(
            match_answer(&q, Language::It, &[hyp("mille", 0.8)], 0.5),
            q.options(Language::It)
                .iter()
                .position(|o| o == "1000 grammi")
        );
        assert_eq!(
            match_answer(&q, Language::En, &[hyp("one thousand grams", 0.8)], 0.5),
            q.options(Language::En)
                .iter()
                .position(|o| o == "1000 grams")
        );
        assert_eq!(
            match_answer(&q, Language::En, &[hyp("a kilo", 0.8)], 0.5),
            q.options(Language::En)
                .iter()
                .position(|o| o == "1000 grams")
        );
    }

    #[test]
    fn low_confidence_hypotheses_are_ignored() {
        let (q, i) = question_with_it_option("800 grammi");
        let four = q
            .options(Language::It)
            .iter()
            .position(|o| o == "400 grammi")
            .unwrap();
        assert_ne!(four, i);
        let hyps = [hyp("ottocento", 0.3), hyp("quattrocento", 0.6)];
        assert_eq!(match_answer(&q, Language::It, &hyps, 0.5), Some(four));
        assert_eq!(match_answer(&q, Language::It, &hyps, 0.2), Some(i));
        assert_eq!(match_answer(&q, Language::It, &hyps, 0.7), None);
        assert_eq!(
            match_answer(&q, Language::It, &[hyp("ottocento", f32::NAN)], 0.0),
            None
        );
        // An unintelligible best hypothesis gives way to the next one.
        let hyps = [hyp("boh", 0.9), hyp("ottocento", 0.6)];
        assert_eq!(match_answer(&q, Language::It, &hyps, 0.5), Some(i));
    }

    #[test]
    fn wrong_answers_map_to_the_wrong_option() {
        for r in recipes() {
            for q in &r.questions {
                for lang in Language::ALL {
                    for (i, text) in q.options(*lang).iter().enumerate() {
                        let got = match_answer(q, *lang, &[hyp(text, 0.9)], 0.5);
                        assert_eq!(got, Some(i), "{lang}: {text}");
                        assert_eq!(got == Some(q.correct), i == q.correct);
                    }
                }
            }
        }
        let (q, i) = question_with_it_option("pomodori pelati");
        let aglio = q
            .options(Language::It)
            .iter()
            .position(|o| o == "aglio")
            .unwrap();
        assert_ne!(aglio, i);
        assert_eq!(understand(&q, Language::It, "l'aglio"), Some(aglio));
        assert_eq!(understand(&q, Language::It, "i pomodori"), Some(i));
        assert_eq!(understand(&q, Language::En, "Tomatoes!"), Some(i));
        assert_eq!(
            understand(&q, Language::It, "pomodori o aglio"),
            None,
            "ambiguous"
        );
        assert_eq!(understand(&q, Language::It, "non lo so"), None);
        assert_eq!(understand(&q, Language::It, "la quinta"), None);
        assert_eq!(
            understand(&q, Language::It, "l'ultima"),
            Some(q.choices.len() - 1)
        );
        assert_eq!(understand(&q, Language::En, "the 2nd"), Some(1));
    }

    #[test]
    fn yes_and_no() {
        let yn = |lang, p: &str| yes_no(lang, &[hyp(p, 0.8)], 0.5);
        for p in [
            "sì",
            "Si",
            "certo",
            "pronto",
            "pronta",
            "va bene",
            "<...> sì <...>",
            "sì, andiamo",
        ] {
            assert_eq!(yn(Language::It, p), Some(true), "{p}");
        }
        for p in ["no", "No.", "non ancora", "non sono pronta", "più tardi"] {
            assert_eq!(yn(Language::It, p), Some(false), "{p}");
        }
        for p in ["yes", "Yeah", "sure", "I'm ready", "okay", "of course"] {
            assert_eq!(yn(Language::En, p), Some(true), "{p}");
        }
        for p in ["no", "not yet", "I'm not ready", "nope"] {
            assert_eq!(yn(Language::En, p), Some(false), "{p}");
        }
        assert_eq!(yn(Language::It, "pomodori"), None);
        assert_eq!(yn(Language::It, "sicuramente no"), Some(false));
        assert_eq!(yes_no(Language::En, &[hyp("yes", 0.2)], 0.5), None);
        for lang in Language::ALL {
            let v = yes_no_vocabulary(*lang);
            assert!(v.len() >= 8);
            let yes = v.iter().filter(|p| yn(*lang, p) == Some(true)).count();
            let no = v.iter().filter(|p| yn(*lang, p) == Some(false)).count();
            assert_eq!(yes + no, v.len(), "{v:?}");
            assert!(yes >= 4 && no >= 2);
        }
    }

    #[test]
    fn garbage_never_panics() {
        let qs: Vec<Question> = recipes().into_iter().flat_map(|r| r.questions).collect();
        let mut rng = crate::rng::Rng::seeded(7);
        let pieces = [
            "<",
            ">",
            "<...>",
            " ",
            "e",
            "and",
            "cento",
            "mila",
            "mille",
            "hundred",
            "thousand",
            "a",
            "half",
            "mezzo",
            "etti",
            "chilo",
            "9",
            "99999999999999999999",
            ".",
            ",",
            "'",
            "tt",
            "ventitré",
            "la",
            "prima",
            "option",
            "one",
            "\u{301}",
            "İ",
            "ß",
            "ﬁ",
            "😀",
            "\u{0}",
        ];
        for round in 0..3000 {
            let mut s = String::new();
            let len = rng.below(40) as usize;
            for _ in 0..len {
                if rng.chance(0.5) {
                    s.push_str(pieces[rng.below(pieces.len() as u32) as usize]);
                    if rng.chance(0.5) {
                        s.push(' ');
                    }
                } else if let Some(c) = char::from_u32(rng.below(0x11_0000)) {
                    s.push(c);
                }
            }
            if round % 100 == 0 {
                s = s.repeat(50);
            }
            for lang in Language::ALL {
                let _ = parse_number(*lang, &s);
                let _ = parse_grams(*lang, &s);
                let _ = yes_no(*lang, &[(s.clone(), 0.9)], 0.5);
                let q = &qs[round % qs.len()];
                if let Some(i) = match_answer(q, *lang, &[(s.clone(), 0.9)], 0.5) {
                    assert!(i < q.choices.len());
                }
            }
        }
    }
}
