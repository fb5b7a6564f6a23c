//! Spoken forms, both ways: normalising what the speech recogniser heard,
//! number words (generated and read: [`number_words`] and
//! [`parse_number`], so the two cannot drift apart; a test checks every
//! number round-trips), quantities with units ("due etti" = 200 g), and
//! positions ("la seconda", "the third one", "option two").
//!
//! The recipes use these to build each question's vocabulary
//! ([`crate::game::recipe`]) and [`crate::game::answer`] to understand
//! what was said; this module knows neither. Everything is pure and total,
//! bounded by [`MAX_PHRASE_CHARS`] and [`MAX_TOKENS`].

use crate::game::language::Language;

/// Longest phrase looked at (characters); the rest is ignored.
pub const MAX_PHRASE_CHARS: usize = 400;
/// Most words looked at in one phrase.
pub const MAX_TOKENS: usize = 32;
/// Largest number understood.
pub const MAX_NUMBER: u32 = 10_000;

// ---- normalisation -------------------------------------------------------

fn fold(c: char) -> char {
    match c {
        'à' | 'á' | 'â' | 'ã' | 'ä' | 'å' => 'a',
        'ç' => 'c',
        'è' | 'é' | 'ê' | 'ë' => 'e',
        'ì' | 'í' | 'î' | 'ï' => 'i',
        'ñ' => 'n',
        'ò' | 'ó' | 'ô' | 'õ' | 'ö' | 'ø' => 'o',
        'ù' | 'ú' | 'û' | 'ü' => 'u',
        'ý' | 'ÿ' => 'y',
        _ => c,
    }
}

/// Lower case, accents folded (é -> e), word-spotting wrappers (`<...>`)
/// and punctuation removed, digits split from letters ("200g" -> "200 g"),
/// thousands separators dropped ("1.500" -> "1500"), single spaces.
pub fn normalize(text: &str) -> String {
    let chars: Vec<char> = text.chars().take(MAX_PHRASE_CHARS).collect();
    let mut out = String::new();
    let mut depth = 0usize;
    let mut last: Option<char> = None; // last char pushed, None after a space
    for (i, &ch) in chars.iter().enumerate() {
        match ch {
            '<' => {
                depth += 1;
                space(&mut out, &mut last);
                continue;
            }
            '>' => {
                depth = depth.saturating_sub(1);
                space(&mut out, &mut last);
                continue;
            }
            _ if depth > 0 => continue,
            '\u{300}'..='\u{36f}' => continue, // combining accents
            '.' | ',' | '\'' | '’'
                if last.is_some_and(|c| c.is_ascii_digit())
                    && chars
                        .get(i + 1..i + 4)
                        .is_some_and(|d| d.iter().all(char::is_ascii_digit))
                    && !chars.get(i + 4).is_some_and(char::is_ascii_digit) =>
            {
                continue
            }
            _ => {}
        }
        for lc in ch.to_lowercase() {
            let f = fold(lc);
            if f.is_alphanumeric() {
                if let Some(prev) = last {
                    if prev.is_ascii_digit() != f.is_ascii_digit() {
                        out.push(' ');
                    }
                }
                out.push(f);
                last = Some(f);
            } else {
                space(&mut out, &mut last);
            }
        }
    }
    while out.ends_with(' ') {
        out.pop();
    }
    out
}

fn space(out: &mut String, last: &mut Option<char>) {
    if last.is_some() {
        out.push(' ');
    }
    *last = None;
}

pub(crate) fn tokens(norm: &str) -> Vec<&str> {
    norm.split(' ')
        .filter(|t| !t.is_empty())
        .take(MAX_TOKENS)
        .collect()
}

// ---- numbers -------------------------------------------------------------

const IT_UNITS: [&str; 20] = [
    "zero",
    "uno",
    "due",
    "tre",
    "quattro",
    "cinque",
    "sei",
    "sette",
    "otto",
    "nove",
    "dieci",
    "undici",
    "dodici",
    "tredici",
    "quattordici",
    "quindici",
    "sedici",
    "diciassette",
    "diciotto",
    "diciannove",
];
const IT_TENS: [&str; 10] = [
    "",
    "",
    "venti",
    "trenta",
    "quaranta",
    "cinquanta",
    "sessanta",
    "settanta",
    "ottanta",
    "novanta",
];
const EN_ONES: [&str; 20] = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
];
const EN_TENS: [&str; 10] = [
    "", "", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety",
];

fn it_below100(n: u32) -> String {
    let n = (n % 100) as usize;
    if n < 20 {
        return IT_UNITS[n].to_string();
    }
    let (t, u) = (IT_TENS[n / 10], n % 10);
    match u {
        0 => t.to_string(),
        // venti + uno = ventuno, venti + otto = ventotto
        1 | 8 => format!("{}{}", &t[..t.len() - 1], IT_UNITS[u]),
        3 => format!("{t}tré"),
        _ => format!("{t}{}", IT_UNITS[u]),
    }
}

fn it_below1000(n: u32) -> String {
    let (h, r) = ((n / 100 % 10) as usize, n % 100);
    if h == 0 {
        return it_below100(r);
    }
    let hundreds = if h == 1 {
        "cento".to_string()
    } else {
        format!("{}cento", IT_UNITS[h])
    };
    match r {
        0 => hundreds,
        // cento + ottanta = centottanta, cento + otto = centotto
        8 | 80..=89 => format!("{}{}", &hundreds[..hundreds.len() - 1], it_below100(r)),
        _ => format!("{hundreds}{}", it_below100(r)),
    }
}

fn it_words(n: u32) -> String {
    if n == 0 {
        return "zero".into();
    }
    let (th, r) = (n / 1000, n % 1000);
    let thousands = match th {
        0 => String::new(),
        1 => "mille".into(),
        _ => format!("{}mila", it_below100(th)),
    };
    if r == 0 {
        thousands
    } else {
        format!("{thousands}{}", it_below1000(r))
    }
}

fn en_below100(n: u32) -> String {
    let n = (n % 100) as usize;
    if n < 20 {
        EN_ONES[n].to_string()
    } else if n.is_multiple_of(10) {
        EN_TENS[n / 10].to_string()
    } else {
        format!("{} {}", EN_TENS[n / 10], EN_ONES[n % 10])
    }
}

fn en_below1000(n: u32) -> String {
    let (h, r) = (n / 100 % 10, n % 100);
    match (h, r) {
        (0, _) => en_below100(r),
        (_, 0) => format!("{} hundred", EN_ONES[h as usize]),
        _ => format!("{} hundred and {}", EN_ONES[h as usize], en_below100(r)),
    }
}

fn en_words(n: u32) -> String {
    let (th, r) = (n / 1000, n % 1000);
    if th == 0 {
        return en_below1000(r);
    }
    let thousands = format!("{} thousand", en_below100(th));
    match r {
        0 => thousands,
        1..=99 => format!("{thousands} and {}", en_below100(r)),
        _ => format!("{thousands} {}", en_below1000(r)),
    }
}

/// `n` in words, the usual spelling first: Italian "duecentocinquanta";
/// English "two hundred and fifty", then "two hundred fifty". Empty above
/// [`MAX_NUMBER`].
pub fn number_words(lang: Language, n: u32) -> Vec<String> {
    if n > MAX_NUMBER {
        return Vec::new();
    }
    match lang {
        Language::It => vec![it_words(n)],
        Language::En => {
            let w = en_words(n);
            let short = w.replace(" and ", " ");
            if short == w {
                vec![w]
            } else {
                vec![w, short]
            }
        }
    }
}

fn digits(t: &str) -> Option<u32> {
    if t.is_empty() || t.len() > 6 || !t.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    t.parse::<u32>().ok().filter(|n| *n <= MAX_NUMBER)
}

/// 0..=99 from one Italian word ("ventitre", "ventotto", "ventiotto").
fn it_parse_below100(s: &str) -> Option<u32> {
    if let Some(i) = IT_UNITS.iter().position(|u| *u == s) {
        return Some(i as u32);
    }
    for (t, full) in IT_TENS.iter().enumerate().skip(2) {
        if s == *full {
            return Some(t as u32 * 10);
        }
        let elided = &full[..full.len() - 1];
        let rest = s.strip_prefix(full).or_else(|| s.strip_prefix(elided));
        if let Some(rest) = rest {
            if let Some(u) = IT_UNITS[1..10].iter().position(|u| *u == rest) {
                return Some(t as u32 * 10 + u as u32 + 1);
            }
        }
    }
    None
}

/// 1..=999 from one Italian word.
fn it_parse_below1000(s: &str) -> Option<u32> {
    let Some(idx) = s.find("cento") else {
        return it_parse_below100(s).filter(|n| *n >= 1);
    };
    let (a, b) = (&s[..idx], &s[idx + 5..]);
    let h = if a.is_empty() {
        1
    } else {
        IT_UNITS[2..10].iter().position(|u| *u == a)? as u32 + 2
    };
    let r = if b.is_empty() {
        0
    } else {
        let r = it_parse_below100(b).or_else(|| {
            // "centottanta": cento + (o)ttanta
            b.starts_with("tt")
                .then(|| it_parse_below100(&format!("o{b}")))
                .flatten()
        })?;
        if r == 0 {
            return None;
        }
        r
    };
    Some(h * 100 + r)
}

/// 0..=10000 from one Italian word ("millecinquecento", "duemila").
fn it_parse_word(s: &str) -> Option<u32> {
    if s == "zero" {
        return Some(0);
    }
    let n = if let Some(idx) = s.find("mila") {
        let th = it_parse_below100(&s[..idx]).filter(|t| (2..=10).contains(t))?;
        let rest = &s[idx + 4..];
        let r = if rest.is_empty() {
            0
        } else {
            it_parse_below1000(rest)?
        };
        th * 1000 + r
    } else if let Some(rest) = s.strip_prefix("mille") {
        if rest.is_empty() {
            1000
        } else {
            1000 + it_parse_below1000(rest)?
        }
    } else {
        it_parse_below1000(s)?
    };
    (n <= MAX_NUMBER).then_some(n)
}

fn it_parse_tokens(t: &[&str]) -> Option<u32> {
    // Words may come split ("due cento", "mille e cinquecento"): join them.
    if t.first() == Some(&"e") || t.last() == Some(&"e") {
        return None;
    }
    let joined: String = t.iter().filter(|w| **w != "e").copied().collect();
    if joined.is_empty() || joined.len() > 80 {
        return None;
    }
    it_parse_word(&joined)
}

fn en_below100_at(t: &[&str], i: usize) -> Option<(u32, usize)> {
    let w = *t.get(i)?;
    if let Some(v) = EN_ONES.iter().position(|x| *x == w) {
        return Some((v as u32, i + 1));
    }
    let tens = EN_TENS.iter().skip(2).position(|x| *x == w)? as u32 + 2;
    if let Some(next) = t.get(i + 1) {
        if let Some(u) = EN_ONES[1..10].iter().position(|x| x == next) {
            return Some((tens * 10 + u as u32 + 1, i + 2));
        }
    }
    Some((tens * 10, i + 1))
}

fn en_below1000_at(t: &[&str], i: usize) -> Option<(u32, usize)> {
    let (v, j) = if t.get(i) == Some(&"a") && matches!(t.get(i + 1), Some(&"hundred" | &"thousand"))
    {
        (1, i + 1)
    } else {
        en_below100_at(t, i)?
    };
    if t.get(j) != Some(&"hundred") {
        return Some((v, j));
    }
    if v == 0 {
        return None;
    }
    // "two hundred", also "fifteen hundred".
    let h = v * 100;
    match en_below100_at(t, j + 1) {
        Some((0, _)) => None,
        Some((r, k)) => Some((h + r, k)),
        None => Some((h, j + 1)),
    }
}

fn en_parse_tokens(t: &[&str]) -> Option<u32> {
    if t.first() == Some(&"and") || t.last() == Some(&"and") {
        return None;
    }
    let t: Vec<&str> = t.iter().filter(|w| **w != "and").copied().collect();
    if t.as_slice() == ["zero"] {
        return Some(0);
    }
    let (first, mut i) = en_below1000_at(&t, 0)?;
    let mut total = first;
    if t.get(i) == Some(&"thousand") {
        if !(1..=10).contains(&first) {
            return None;
        }
        total = first * 1000;
        i += 1;
        if i < t.len() {
            let (r, j) = en_below1000_at(&t, i)?;
            if r == 0 || r >= 1000 {
                return None;
            }
            total += r;
            i = j;
        }
    }
    (i == t.len() && (1..=MAX_NUMBER).contains(&total)).then_some(total)
}

fn parse_number_tokens(lang: Language, t: &[&str]) -> Option<u32> {
    match t {
        [] => None,
        [one] if one.bytes().all(|b| b.is_ascii_digit()) => digits(one),
        _ if t.len() > 12 => None,
        _ => match lang {
            Language::It => it_parse_tokens(t),
            Language::En => en_parse_tokens(t),
        },
    }
}

/// A number from 0 to 10000 in words or digits, and nothing else:
/// "duecentocinquanta", "mille e cinquecento", "two hundred and fifty",
/// "fifteen hundred", "1.500". `None` for anything else.
pub fn parse_number(lang: Language, text: &str) -> Option<u32> {
    let norm = normalize(text);
    parse_number_tokens(lang, &tokens(&norm))
}

/// Grams from a quantity: a number with an optional unit. Italian:
/// "duecento grammi", "due etti", "un etto", "mezzo chilo", "un chilo e
/// mezzo"; English: "two hundred grams", "a kilo", "half a kilo".
pub(crate) fn grams_tokens(lang: Language, t: &[&str]) -> Option<u32> {
    if let Some(n) = parse_number_tokens(lang, t) {
        return Some(n);
    }
    // (number tokens, unit grams, extra half units)
    let (units, halves): (&[(&str, u32)], &[&str]) = match lang {
        Language::It => (
            &[
                ("grammi", 1),
                ("grammo", 1),
                ("gr", 1),
                ("g", 1),
                ("etti", 100),
                ("etto", 100),
                ("chili", 1000),
                ("chilo", 1000),
                ("chilogrammi", 1000),
                ("chilogrammo", 1000),
                ("kg", 1000),
                ("kilo", 1000),
            ],
            &["e", "mezzo"],
        ),
        Language::En => (
            &[
                ("grams", 1),
                ("gram", 1),
                ("grammes", 1),
                ("g", 1),
                ("kilos", 1000),
                ("kilo", 1000),
                ("kilograms", 1000),
                ("kilogram", 1000),
                ("kg", 1000),
            ],
            &["and", "a", "half"],
        ),
    };
    let (t, half_after) = if t.len() > halves.len() && t.ends_with(halves) {
        (&t[..t.len() - halves.len()], true)
    } else {
        (t, false)
    };
    let (last, number) = t.split_last()?;
    let mult = units.iter().find(|(u, _)| u == last)?.1;
    // Twice the amount, so that "mezzo" and "e mezzo" stay integers.
    let twice: u64 = match (lang, number) {
        (Language::It, ["un" | "uno" | "una"]) | (Language::En, ["a" | "one"]) => 2,
        (Language::It, ["mezzo"]) | (Language::En, ["half", "a"]) => 1,
        _ => 2 * u64::from(parse_number_tokens(lang, number)?),
    } + u64::from(half_after);
    if twice == 0 || (mult == 1 && half_after) {
        return None;
    }
    let g2 = twice * u64::from(mult);
    (g2.is_multiple_of(2) && g2 / 2 <= u64::from(MAX_NUMBER)).then_some((g2 / 2) as u32)
}

/// Grams from a spoken quantity ("due etti" = 200, "half a kilo" = 500,
/// "250 grammi" = 250).
pub fn parse_grams(lang: Language, text: &str) -> Option<u32> {
    let norm = normalize(text);
    grams_tokens(lang, &tokens(&norm))
}

// ---- positions -----------------------------------------------------------

const IT_ORD: [[&str; 2]; 4] = [
    ["prima", "primo"],
    ["seconda", "secondo"],
    ["terza", "terzo"],
    ["quarta", "quarto"],
];
const EN_ORD: [&str; 4] = ["first", "second", "third", "fourth"];

fn ordinal(lang: Language, w: &str, n: usize) -> Option<usize> {
    match lang {
        Language::It => {
            if w == "ultima" || w == "ultimo" {
                return n.checked_sub(1);
            }
            IT_ORD.iter().position(|o| o.contains(&w))
        }
        Language::En => {
            if w == "last" {
                return n.checked_sub(1);
            }
            EN_ORD.iter().position(|o| *o == w)
        }
    }
}

/// A cardinal 1..=4 as a 0-based position ("due" -> 1).
pub(crate) fn cardinal(lang: Language, w: &str) -> Option<usize> {
    let n = match (lang, w) {
        (Language::It, "un" | "una") => 1,
        _ => parse_number_tokens(lang, &[w])?,
    };
    (1..=4).contains(&n).then(|| n as usize - 1)
}

fn fillers(lang: Language) -> &'static [&'static str] {
    match lang {
        Language::It => &[
            "la", "il", "lo", "l", "le", "i", "e", "risposta", "credo", "penso", "che", "sia",
            "forse", "allora", "direi", "dico", "ehm", "eh", "uhm", "mmm", "mm", "beh", "boh",
            "io", "scelgo", "quella", "quello", "questa", "questo", "giusta", "me", "per",
        ],
        Language::En => &[
            "the", "a", "an", "answer", "is", "i", "think", "it", "its", "s", "maybe", "um", "uh",
            "er", "erm", "hmm", "mm", "well", "say", "choose", "pick", "go", "for", "with", "that",
            "please", "my", "guess", "right", "correct",
        ],
    }
}

pub(crate) fn strip_fillers<'a>(lang: Language, t: &[&'a str]) -> Vec<&'a str> {
    let f = fillers(lang);
    t.iter().filter(|w| !f.contains(w)).copied().collect()
}

/// An explicit position among `n` options: "la seconda", "the third one",
/// "option two", "numero tre", "l'ultima", "2nd".
pub(crate) fn explicit_position(lang: Language, t: &[&str], n: usize) -> Option<usize> {
    let option_words: &[&str] = match lang {
        Language::It => &["opzione", "numero", "scelta", "alternativa"],
        Language::En => &["option", "number", "choice", "one"],
    };
    let p = match t {
        [w] => ordinal(lang, w, n),
        [a, b] => {
            // "la seconda opzione", "the first one"
            let by_suffix = option_words
                .contains(b)
                .then(|| ordinal(lang, a, n))
                .flatten();
            // "option two", "numero tre", "number three"
            let by_prefix = (option_words.contains(a) && *a != "one")
                .then(|| ordinal(lang, b, n).or_else(|| cardinal(lang, b)))
                .flatten();
            // "2nd", "2a"
            let by_digits = (a.bytes().all(|c| c.is_ascii_digit())
                && matches!(*b, "st" | "nd" | "rd" | "th" | "a" | "o"))
            .then(|| cardinal(lang, a))
            .flatten();
            by_suffix.or(by_prefix).or(by_digits)
        }
        _ => None,
    }?;
    (p < n).then_some(p)
}

/// The position phrases [`crate::game::answer::match_answer`] understands for `n` options, as
/// vocabulary for the speech recogniser.
pub fn position_phrases(lang: Language, n: usize) -> Vec<String> {
    let n = n.min(4);
    let mut out = Vec::new();
    for p in 0..n {
        match lang {
            Language::It => {
                out.push(format!("la {}", IT_ORD[p][0]));
                out.push(format!("opzione {}", IT_UNITS[p + 1]));
                out.push(format!("numero {}", IT_UNITS[p + 1]));
                out.push(IT_UNITS[p + 1].to_string());
            }
            Language::En => {
                out.push(format!("the {}", EN_ORD[p]));
                out.push(format!("the {} one", EN_ORD[p]));
                out.push(format!("option {}", EN_ONES[p + 1]));
                out.push(format!("number {}", EN_ONES[p + 1]));
                out.push(EN_ONES[p + 1].to_string());
            }
        }
    }
    if n > 0 {
        out.push(match lang {
            Language::It => "l'ultima".to_string(),
            Language::En => "the last one".to_string(),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_strips_wrappers_case_accents_and_punctuation() {
        assert_eq!(
            normalize("<...> Duecento  GRAMMI! <...>"),
            "duecento grammi"
        );
        assert_eq!(normalize("Sì, è così."), "si e cosi");
        assert_eq!(normalize("L'OLIO d’oliva"), "l olio d oliva");
        assert_eq!(normalize("200g"), "200 g");
        assert_eq!(normalize("1.500 grammi"), "1500 grammi");
        assert_eq!(normalize("1,5 chili"), "1 5 chili");
        assert_eq!(normalize("Cafe\u{301}"), "cafe");
        assert_eq!(normalize("   "), "");
    }

    #[test]
    fn every_number_round_trips_in_both_languages() {
        for lang in Language::ALL {
            for n in 0..=MAX_NUMBER {
                let words = number_words(*lang, n);
                assert!(!words.is_empty(), "{n}");
                for w in &words {
                    assert_eq!(parse_number(*lang, w), Some(n), "{lang} {w}");
                }
                assert_eq!(parse_number(*lang, &n.to_string()), Some(n));
            }
        }
        assert!(number_words(Language::It, 10_001).is_empty());
    }

    #[test]
    fn number_spellings() {
        let it = |s| parse_number(Language::It, s);
        let en = |s| parse_number(Language::En, s);
        assert_eq!(number_words(Language::It, 250), vec!["duecentocinquanta"]);
        assert_eq!(number_words(Language::It, 23), vec!["ventitré"]);
        assert_eq!(number_words(Language::It, 180), vec!["centottanta"]);
        assert_eq!(number_words(Language::It, 1500), vec!["millecinquecento"]);
        assert_eq!(number_words(Language::It, 2021), vec!["duemilaventuno"]);
        assert_eq!(
            number_words(Language::En, 250),
            vec!["two hundred and fifty", "two hundred fifty"]
        );
        assert_eq!(it("duecento"), Some(200));
        assert_eq!(it("Duecentocinquanta"), Some(250));
        assert_eq!(it("mille"), Some(1000));
        assert_eq!(it("mille e cinquecento"), Some(1500));
        assert_eq!(it("due cento cinquanta"), Some(250));
        assert_eq!(it("centoottanta"), Some(180));
        assert_eq!(it("ventiotto"), Some(28));
        assert_eq!(it("diecimila"), Some(10_000));
        assert_eq!(en("two hundred and fifty"), Some(250));
        assert_eq!(en("two hundred fifty"), Some(250));
        assert_eq!(en("one thousand five hundred"), Some(1500));
        assert_eq!(en("fifteen hundred"), Some(1500));
        assert_eq!(en("a hundred"), Some(100));
        assert_eq!(en("a thousand and twenty"), Some(1020));
        assert_eq!(en("twenty-five"), Some(25));
        assert_eq!(en("1,500"), Some(1500));
        for bad in [
            "",
            "e",
            "duecento duecento",
            "tre due",
            "diecimilauno",
            "centomila",
            "pomodori",
            "10001",
        ] {
            assert_eq!(it(bad), None, "{bad}");
        }
        for bad in [
            "and",
            "two three",
            "twenty twenty",
            "hundred",
            "eleven thousand",
            "one thousand zero",
            "ten thousand and one",
        ] {
            assert_eq!(en(bad), None, "{bad}");
        }
    }

    #[test]
    fn quantities_with_units() {
        assert_eq!(parse_grams(Language::It, "due etti"), Some(200));
        assert_eq!(parse_grams(Language::It, "un etto"), Some(100));
        assert_eq!(parse_grams(Language::It, "mezzo chilo"), Some(500));
        assert_eq!(parse_grams(Language::It, "dieci chili"), Some(10_000));
        assert_eq!(parse_grams(Language::It, "un chilo e mezzo"), Some(1500));
        assert_eq!(parse_grams(Language::It, "250 grammi"), Some(250));
        assert_eq!(parse_grams(Language::En, "half a kilo"), Some(500));
        assert_eq!(parse_grams(Language::En, "a kilo"), Some(1000));
        assert_eq!(parse_grams(Language::En, "two hundred grams"), Some(200));
        assert_eq!(parse_grams(Language::It, "grammi"), None);
        assert_eq!(parse_grams(Language::It, "undici chili"), None);
        assert_eq!(parse_grams(Language::En, "five grams and a half"), None);
    }
}
