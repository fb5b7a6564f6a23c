//! The reports people read (`sar-adapt report`): one picture per session in
//! the session's language, and a study report over many sessions (a
//! participant's, or a directory's) as a self-contained HTML page that
//! prints (A4, one block per page area) with its pictures inline as SVG.
//!
//! Pure: sessions ([`crate::study::dataset::Session`]) and a time zone in, text out.
//! The engagement shown is always the robot's estimate (from gaze, smile
//! and answers), and says so.

use crate::session::Record;
use crate::study::dataset::{level, Session};
use crate::svg::esc;
use std::fmt::Write as _;

/// A report's language.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lang {
    It,
    En,
}

impl Lang {
    pub fn from_code(s: &str) -> Lang {
        if s.eq_ignore_ascii_case("it") {
            Lang::It
        } else {
            Lang::En
        }
    }
    pub fn code(self) -> &'static str {
        match self {
            Lang::It => "it",
            Lang::En => "en",
        }
    }
}

/// One text in both languages.
fn t(l: Lang, it: &'static str, en: &'static str) -> &'static str {
    match l {
        Lang::It => it,
        Lang::En => en,
    }
}

fn action_name(l: Lang, a: &str) -> String {
    match (l, a) {
        (Lang::It, "enthusiastic") => "entusiasta".into(),
        (Lang::It, "neutral") => "neutro".into(),
        (Lang::It, "stimulating") => "stimolante".into(),
        _ => a.to_string(),
    }
}

fn condition_name(l: Lang, c: &str) -> String {
    match (l, c) {
        (Lang::It, "learned") => "tabella appresa".into(),
        (Lang::En, "learned") => "learned table".into(),
        (Lang::It, "rule") => "regola fissa".into(),
        (Lang::En, "rule") => "fixed rule".into(),
        (Lang::It, "random") => "casuale".into(),
        (_, a) => format!("{} {}", t(l, "sempre", "always"), action_name(l, a)),
    }
}

fn personality_name(l: Lang, p: &str) -> String {
    match (l, p) {
        (Lang::It, "extrovert") => "estroverso".into(),
        (Lang::It, "introvert") => "introverso".into(),
        _ => p.to_string(),
    }
}

fn profile_name(l: Lang, p: &str) -> String {
    match (l, p) {
        (Lang::It, "healthy") => "sano".into(),
        (_, "mci") => "MCI".into(),
        _ => p.to_string(),
    }
}

/// Why a session stopped, as a sentence part.
pub fn reason_text(l: Lang, r: Option<&str>) -> String {
    match r {
        Some("completed") => t(l, "sessione completata", "session completed"),
        Some("not_ready") => t(
            l,
            "interrotta: la persona non era pronta",
            "stopped: the person was not ready",
        ),
        Some("no_answer") => t(
            l,
            "interrotta: nessuna risposta",
            "stopped: no answers came",
        ),
        Some("cannot_listen") => t(
            l,
            "interrotta: il robot non riusciva ad ascoltare",
            "stopped: the robot could not listen",
        ),
        Some("robot_lost") => t(
            l,
            "interrotta: il robot non rispondeva",
            "stopped: the robot was lost",
        ),
        Some("robot_unable") => t(
            l,
            "interrotta: il robot non poteva parlare",
            "stopped: the robot could not speak",
        ),
        Some("stopped") => t(l, "fermata dall'operatore", "stopped by the operator"),
        Some("caregiver_stopped") => t(
            l,
            "fermata dal caregiver dal tablet",
            "stopped by the caregiver at the tablet",
        ),
        Some(_) => t(l, "interrotta", "stopped"),
        None => t(
            l,
            "incompleta (manca il record di fine)",
            "incomplete (no end record)",
        ),
    }
    .to_string()
}

fn level_name(l: Lang, e: &str) -> &'static str {
    match e {
        "high" => t(l, "alto", "high"),
        "medium" => t(l, "medio", "medium"),
        _ => t(l, "basso", "low"),
    }
}

/// Local time: seconds since the epoch -> the reader's wall clock.
pub trait Clock {
    /// (year, month 1-12, day, weekday 0=Monday, hour, minute, offset label).
    fn local(&self, t: f64) -> (i32, u8, u8, u8, u8, u8, String);
}

/// The machine's time zone (UTC when it cannot be read), via the `time` crate.
pub struct LocalClock;

impl Clock for LocalClock {
    fn local(&self, t: f64) -> (i32, u8, u8, u8, u8, u8, String) {
        let utc = time::OffsetDateTime::from_unix_timestamp(t.max(0.0) as i64)
            .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
        let off = time::UtcOffset::local_offset_at(utc).unwrap_or(time::UtcOffset::UTC);
        let d = utc.to_offset(off);
        let (h, m, _) = off.as_hms();
        let label = if off.is_utc() {
            "UTC".to_string()
        } else {
            format!(
                "UTC{}{:02}:{:02}",
                if off.is_negative() { '-' } else { '+' },
                h.unsigned_abs(),
                m.unsigned_abs()
            )
        };
        (
            d.year(),
            d.month() as u8,
            d.day(),
            d.weekday().number_days_from_monday(),
            d.hour(),
            d.minute(),
            label,
        )
    }
}

/// A fixed offset in minutes (tests, and readers in another zone).
pub struct FixedClock(pub i32);

impl Clock for FixedClock {
    fn local(&self, t: f64) -> (i32, u8, u8, u8, u8, u8, String) {
        let off = time::UtcOffset::from_whole_seconds(self.0 * 60).unwrap_or(time::UtcOffset::UTC);
        let utc = time::OffsetDateTime::from_unix_timestamp(t.max(0.0) as i64)
            .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
        let d = utc.to_offset(off);
        let (h, m, _) = off.as_hms();
        (
            d.year(),
            d.month() as u8,
            d.day(),
            d.weekday().number_days_from_monday(),
            d.hour(),
            d.minute(),
            if self.0 == 0 {
                "UTC".into()
            } else {
                format!(
                    "UTC{}{:02}:{:02}",
                    if self.0 < 0 { '-' } else { '+' },
                    h.unsigned_abs(),
                    m.unsigned_abs()
                )
            },
        )
    }
}

/// "martedì 15 dicembre 2026, 20:19 (UTC+01:00)" / "Tuesday 15 December 2026, 20:19 (UTC+01:00)".
pub fn date_time(l: Lang, clock: &dyn Clock, at: f64) -> String {
    let (y, mo, d, wd, h, mi, off) = clock.local(at);
    const MESI: [&str; 12] = [
        "gennaio",
        "febbraio",
        "marzo",
        "aprile",
        "maggio",
        "giugno",
        "luglio",
        "agosto",
        "settembre",
        "ottobre",
        "novembre",
        "dicembre",
    ];
    const MONTHS: [&str; 12] = [
        "January",
        "February",
        "March",
        "April",
        "May",
        "June",
        "July",
        "August",
        "September",
        "October",
        "November",
        "December",
    ];
    const GIORNI: [&str; 7] = [
        "lunedì",
        "martedì",
        "mercoledì",
        "giovedì",
        "venerdì",
        "sabato",
        "domenica",
    ];
    const DAYS: [&str; 7] = [
        "Monday",
        "Tuesday",
        "Wednesday",
        "Thursday",
        "Friday",
        "Saturday",
        "Sunday",
    ];
    let m = (mo.clamp(1, 12) - 1) as usize;
    let w = (wd % 7) as usize;
    match l {
        Lang::It => format!("{} {d} {} {y}, {h:02}:{mi:02} ({off})", GIORNI[w], MESI[m]),
        Lang::En => format!("{} {d} {} {y}, {h:02}:{mi:02} ({off})", DAYS[w], MONTHS[m]),
    }
}

/// Short date "15/12/2026 20:19".
pub fn short_date(clock: &dyn Clock, at: f64) -> String {
    let (y, mo, d, _, h, mi, _) = clock.local(at);
    format!("{d:02}/{mo:02}/{y} {h:02}:{mi:02}")
}

/// The dish's name in `l` (its id when the recipe is not built in).
pub fn dish(l: Lang, recipe: &str) -> String {
    match crate::game::recipe::Recipe::builtin(recipe) {
        Some(Ok(r)) => r
            .title
            .get(match l {
                Lang::It => crate::game::language::Language::It,
                Lang::En => crate::game::language::Language::En,
            })
            .clone(),
        _ => recipe.to_string(),
    }
}

fn action_colour(a: &str) -> &'static str {
    match a {
        "enthusiastic" => "#d95f02",
        "stimulating" => "#7570b3",
        _ => "#5f5f5f",
    }
}

/// The picture of one session, in the session's language.
pub fn session_svg(s: &Session, clock: &dyn Clock) -> Result<String, String> {
    let l = Lang::from_code(&s.language());
    let qs: Vec<&Record> = s.questions.iter().collect();
    if qs.is_empty() {
        return Err("the session has no question records".into());
    }
    let (recipe, personality, profile) = match &s.start {
        Some(Record::Start {
            recipe,
            personality,
            profile,
            ..
        }) => (recipe.clone(), personality.clone(), profile.clone()),
        _ => ("?".into(), "?".into(), "?".into()),
    };
    let study = s.study();
    let n = qs.len().max(8);
    let (w, h) = (960.0, 560.0);
    let (left, right, top, bottom) = (150.0, w - 30.0, 130.0, 330.0);
    let x = |i: usize| left + (i as f64 + 0.5) * (right - left) / n as f64;
    let y = |e: &str| match e {
        "high" => top,
        "medium" => (top + bottom) / 2.0,
        _ => bottom,
    };
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Arial, sans-serif" role="img">"#
    );
    let _ = writeln!(o, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let title = format!(
        "{} · {}",
        dish(l, &recipe),
        s.at().map(|a| date_time(l, clock, a)).unwrap_or_default()
    );
    let _ = writeln!(
        o,
        r#"<text x="30" y="36" font-size="22" font-weight="bold">{}</text>"#,
        esc(&title)
    );
    let mut who = Vec::new();
    if let Some(p) = &study.participant {
        who.push(format!(
            "{} {p}{}",
            t(l, "Partecipante", "Participant"),
            study
                .participant_session
                .map(|n| format!(" ({} {n})", t(l, "sessione", "session")))
                .unwrap_or_default()
        ));
    }
    who.push(format!(
        "{} {}",
        t(l, "robot", "robot"),
        personality_name(l, &personality)
    ));
    who.push(format!(
        "{} {}",
        t(l, "profilo", "profile"),
        profile_name(l, &profile)
    ));
    who.push(format!(
        "{}: {}",
        t(l, "condizione", "condition"),
        condition_name(l, &s.condition())
    ));
    let _ = writeln!(
        o,
        r##"<text x="30" y="64" font-size="16" fill="#333">{}</text>"##,
        esc(&who.join(" · "))
    );
    let (score, asked) = match &s.end {
        Some(Record::End {
            score, questions, ..
        }) => (*score, *questions),
        _ => (s.score(), s.answered().count() as u32),
    };
    let mut line = vec![
        format!(
            "{} {score} {} {asked}",
            t(l, "Punteggio", "Score"),
            t(l, "su", "of")
        ),
        reason_text(l, s.end_reason().as_deref()),
    ];
    let (rep, tout) = (s.repeats(), s.timeouts());
    line.push(match l {
        Lang::It => format!(
            "{rep} {} · {tout} {}",
            if rep == 1 {
                "domanda ripetuta"
            } else {
                "domande ripetute"
            },
            "senza risposta in tempo"
        ),
        Lang::En => format!(
            "{rep} {} repeated · {tout} not answered in time",
            if rep == 1 { "question" } else { "questions" }
        ),
    });
    let unans = qs.len() - s.answered().count();
    if unans > 0 {
        line.push(format!(
            "{unans} {}",
            t(
                l,
                "non poste (il robot non poteva ascoltare)",
                "not asked (the robot could not listen)"
            )
        ));
    }
    if !s.corrupt_lines.is_empty() || s.torn {
        line.push(
            t(
                l,
                "record danneggiati: vedi note",
                "damaged records: see notes",
            )
            .into(),
        );
    }
    let _ = writeln!(
        o,
        r##"<text x="30" y="92" font-size="16" fill="#333">{}</text>"##,
        esc(&line.join(" · "))
    );
    // The estimated engagement axis.
    for lvl in ["high", "medium", "low"] {
        let _ = writeln!(
            o,
            r##"<line x1="{left}" y1="{0}" x2="{right}" y2="{0}" stroke="#ccc"/><text x="{1}" y="{2}" font-size="15" text-anchor="end">{3}</text>"##,
            y(lvl),
            left - 12.0,
            y(lvl) + 5.0,
            esc(level_name(l, lvl))
        );
    }
    let _ = writeln!(
        o,
        r#"<text x="34" y="{0}" font-size="15" transform="rotate(-90 34 {0})" text-anchor="middle">{1}</text>"#,
        (top + bottom) / 2.0,
        esc(t(l, "Coinvolgimento stimato", "Estimated engagement"))
    );
    let pts: Vec<String> = qs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| match r {
            Record::Question { state, .. } => {
                Some(format!("{:.1},{:.1}", x(i), y(&state.engagement)))
            }
            _ => None,
        })
        .collect();
    let _ = writeln!(
        o,
        r##"<polyline fill="none" stroke="#1b6ca8" stroke-width="3" points="{}"/>"##,
        pts.join(" ")
    );
    let qlabel = t(l, "D", "Q");
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="14" text-anchor="end">{}</text>"#,
        left - 12.0,
        bottom + 34.0,
        esc(t(l, "domanda", "question"))
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="14" text-anchor="end">{}</text>"#,
        left - 12.0,
        bottom + 96.0,
        esc(t(l, "risposta del robot", "robot's feedback"))
    );
    for (i, r) in qs.iter().enumerate() {
        let cx = x(i);
        match r {
            Record::Question {
                index,
                state,
                action,
                answer,
                ..
            } => {
                let cy = y(&state.engagement);
                let (fill, mark, sym) = if answer.right {
                    ("#1a9641", t(l, "giusta", "right"), "&#10003;")
                } else if answer.timed_out {
                    ("#d7191c", t(l, "nessuna risposta", "no answer"), "&#8211;")
                } else {
                    ("#d7191c", t(l, "sbagliata", "wrong"), "&#10007;")
                };
                let _ = writeln!(
                    o,
                    r#"<circle cx="{cx}" cy="{cy}" r="13" fill="{fill}"/><text x="{cx}" y="{}" font-size="16" fill="white" text-anchor="middle">{sym}</text>"#,
                    cy + 6.0
                );
                let _ = writeln!(
                    o,
                    r#"<text x="{cx}" y="{}" font-size="15" font-weight="bold" text-anchor="middle">{qlabel}{}</text>"#,
                    bottom + 34.0,
                    index + 1
                );
                let _ = writeln!(
                    o,
                    r#"<text x="{cx}" y="{}" font-size="13" text-anchor="middle" fill="{fill}">{}</text>"#,
                    bottom + 54.0,
                    esc(mark)
                );
                if answer.asked > 1 {
                    let _ = writeln!(
                        o,
                        r##"<text x="{cx}" y="{}" font-size="12" text-anchor="middle" fill="#555">{}</text>"##,
                        bottom + 71.0,
                        esc(t(l, "ripetuta", "repeated"))
                    );
                }
                let _ = writeln!(
                    o,
                    r#"<rect x="{}" y="{}" width="86" height="26" rx="5" fill="{}"/><text x="{cx}" y="{}" font-size="13" fill="white" text-anchor="middle">{}</text>"#,
                    cx - 43.0,
                    bottom + 78.0,
                    action_colour(action),
                    bottom + 96.0,
                    esc(&action_name(l, action))
                );
            }
            Record::Unanswerable { index, .. } => {
                let _ = writeln!(
                    o,
                    r##"<text x="{cx}" y="{}" font-size="15" font-weight="bold" text-anchor="middle" fill="#888">{qlabel}{}</text><text x="{cx}" y="{}" font-size="12" text-anchor="middle" fill="#888">{}</text>"##,
                    bottom + 34.0,
                    index + 1,
                    bottom + 54.0,
                    esc(t(l, "non posta", "not asked"))
                );
            }
            _ => {}
        }
    }
    let legend = [
        t(
            l,
            "Verde: risposta giusta. Rosso: risposta sbagliata o nessuna risposta in tempo.",
            "Green: right answer. Red: wrong answer, or no answer in time.",
        ),
        t(
            l,
            "Il coinvolgimento è stimato dal robot (sguardo, sorriso, risposte): non è una misura clinica.",
            "Engagement is the robot's estimate (gaze, smile, answers), not a clinical measure.",
        ),
        t(
            l,
            "Riquadri: la risposta del robot dopo ogni risposta (arancio entusiasta, grigio neutro, viola stimolante).",
            "Boxes: the robot's feedback after each answer (orange enthusiastic, grey neutral, purple stimulating).",
        ),
    ];
    for (i, text) in legend.iter().enumerate() {
        let _ = writeln!(
            o,
            r##"<text x="30" y="{}" font-size="14" fill="#333">{}</text>"##,
            h - 64.0 + 20.0 * i as f64,
            esc(text)
        );
    }
    o.push_str("</svg>\n");
    Ok(o)
}

// ---- across sessions ---------------------------------------------------------

/// A condition's colour in the trend charts.
fn condition_colour(i: usize) -> &'static str {
    [
        "#1b6ca8", "#d95f02", "#1a9641", "#7570b3", "#e7298a", "#666666",
    ][i % 6]
}

/// The trends across sessions: score, mean estimated engagement and mean
/// response time per session, coloured by condition.
pub fn trends_svg(sessions: &[Session], l: Lang) -> String {
    let conds = conditions(sessions);
    let (w, ph) = (960.0, 190.0);
    let h = 70.0 + 3.0 * ph + 40.0;
    let (left, right) = (110.0, w - 50.0);
    let n = sessions.len().max(1);
    let x = |i: usize| {
        if n == 1 {
            (left + right) / 2.0
        } else {
            left + 20.0 + i as f64 * (right - left - 20.0) / (n - 1) as f64
        }
    };
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Arial, sans-serif" role="img">"#
    );
    let _ = writeln!(o, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        o,
        r#"<text x="30" y="32" font-size="20" font-weight="bold">{}</text>"#,
        esc(t(l, "Andamento tra le sessioni", "Across sessions"))
    );
    // Legend of the conditions.
    let mut lx = 30.0;
    for (i, c) in conds.iter().enumerate() {
        let name = condition_name(l, c);
        let _ = writeln!(
            o,
            r#"<circle cx="{}" cy="54" r="7" fill="{}"/><text x="{}" y="59" font-size="15">{}</text>"#,
            lx + 7.0,
            condition_colour(i),
            lx + 20.0,
            esc(&name)
        );
        lx += 40.0 + 9.0 * name.chars().count() as f64;
    }
    type Metric<'a> = (&'a str, f64, Box<dyn Fn(&Session) -> Option<f64>>);
    let max_rt = sessions
        .iter()
        .filter_map(|s| s.mean_response_time())
        .fold(1.0f64, f64::max)
        .ceil();
    let max_q = sessions
        .iter()
        .map(|s| s.answered().count().max(8))
        .max()
        .unwrap_or(8) as f64;
    let metrics: Vec<Metric> = vec![
        (
            t(l, "Punteggio (risposte giuste)", "Score (right answers)"),
            max_q,
            Box::new(|s: &Session| Some(s.score() as f64)),
        ),
        (
            t(
                l,
                "Coinvolgimento stimato medio (0 basso, 1 medio, 2 alto)",
                "Mean estimated engagement (0 low, 1 medium, 2 high)",
            ),
            2.0,
            Box::new(|s: &Session| s.mean_engagement()),
        ),
        (
            t(
                l,
                "Tempo medio di risposta (secondi)",
                "Mean response time (seconds)",
            ),
            max_rt,
            Box::new(|s: &Session| s.mean_response_time()),
        ),
    ];
    for (k, (name, max, f)) in metrics.iter().enumerate() {
        let top = 80.0 + k as f64 * ph + 44.0;
        let bottom = 80.0 + (k + 1) as f64 * ph - 22.0;
        let yv = |v: f64| bottom - (v / max.max(1e-9)).clamp(0.0, 1.0) * (bottom - top);
        let _ = writeln!(
            o,
            r#"<text x="30" y="{}" font-size="16" font-weight="bold">{}</text>"#,
            top - 18.0,
            esc(name)
        );
        for tick in [0.0, max / 2.0, *max] {
            let _ = writeln!(
                o,
                r##"<line x1="{left}" y1="{0:.1}" x2="{right}" y2="{0:.1}" stroke="#ddd"/><text x="{1}" y="{2:.1}" font-size="13" text-anchor="end">{3}</text>"##,
                yv(tick),
                left - 8.0,
                yv(tick) + 4.0,
                trim(tick)
            );
        }
        let pts: Vec<(usize, f64)> = sessions
            .iter()
            .enumerate()
            .filter_map(|(i, s)| f(s).map(|v| (i, v)))
            .collect();
        let line: Vec<String> = pts
            .iter()
            .map(|(i, v)| format!("{:.1},{:.1}", x(*i), yv(*v)))
            .collect();
        let _ = writeln!(
            o,
            r##"<polyline fill="none" stroke="#bbb" stroke-width="2" points="{}"/>"##,
            line.join(" ")
        );
        for (i, v) in pts {
            let ci = conds
                .iter()
                .position(|c| *c == sessions[i].condition())
                .unwrap_or(0);
            let _ = writeln!(
                o,
                r#"<circle cx="{:.1}" cy="{:.1}" r="7" fill="{}"><title>{}</title></circle>"#,
                x(i),
                yv(v),
                condition_colour(ci),
                trim(v)
            );
        }
    }
    // Session numbers along the bottom.
    let every = n.div_ceil(20).max(1);
    for i in (0..n).step_by(every) {
        let _ = writeln!(
            o,
            r#"<text x="{:.1}" y="{}" font-size="13" text-anchor="middle">{}</text>"#,
            x(i),
            h - 30.0,
            i + 1
        );
    }
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="14" text-anchor="middle">{}</text>"#,
        (left + right) / 2.0,
        h - 10.0,
        esc(t(
            l,
            "sessione (in ordine di data)",
            "session (in date order)"
        ))
    );
    o.push_str("</svg>\n");
    o
}

fn trim(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The conditions, in order of first appearance.
pub fn conditions(sessions: &[Session]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for s in sessions {
        let c = s.condition();
        if !v.contains(&c) {
            v.push(c);
        }
    }
    v
}

/// Per condition: sessions, mean score, mean estimated engagement, mean
/// response time, and the share of each action.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionRow {
    pub condition: String,
    pub sessions: usize,
    pub mean_score: f64,
    pub mean_engagement: Option<f64>,
    pub mean_response_time: Option<f64>,
    /// Actions taken (enthusiastic, neutral, stimulating).
    pub actions: [usize; 3],
}

pub fn condition_rows(sessions: &[Session]) -> Vec<ConditionRow> {
    conditions(sessions)
        .into_iter()
        .map(|c| {
            let ss: Vec<&Session> = sessions.iter().filter(|s| s.condition() == c).collect();
            let mean =
                |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            let mut actions = [0; 3];
            for s in &ss {
                for r in s.answered() {
                    if let Record::Question { action, .. } = r {
                        if let Some(a) = crate::model::Action::from_label(action) {
                            actions[a.index()] += 1;
                        }
                    }
                }
            }
            ConditionRow {
                sessions: ss.len(),
                mean_score: mean(ss.iter().map(|s| s.score() as f64).collect()).unwrap_or(0.0),
                mean_engagement: mean(ss.iter().filter_map(|s| s.mean_engagement()).collect()),
                mean_response_time: mean(
                    ss.iter().filter_map(|s| s.mean_response_time()).collect(),
                ),
                actions,
                condition: c,
            }
        })
        .collect()
}

/// For each action: how often it was taken with a next question in the
/// same session, and the estimated engagement at that next question
/// (counts of low, medium, high), plus the mean change in level.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ActionRow {
    pub taken: usize,
    pub followed: [usize; 3],
    pub change_sum: f64,
}

pub fn action_rows(sessions: &[Session]) -> [ActionRow; 3] {
    let mut rows: [ActionRow; 3] = Default::default();
    for s in sessions {
        let qs: Vec<(&str, &str)> = s
            .answered()
            .filter_map(|r| match r {
                Record::Question { action, state, .. } => {
                    Some((action.as_str(), state.engagement.as_str()))
                }
                _ => None,
            })
            .collect();
        for (i, (a, e)) in qs.iter().enumerate() {
            let Some(ai) = crate::model::Action::from_label(a).map(|a| a.index()) else {
                continue;
            };
            rows[ai].taken += 1;
            if let Some((_, next)) = qs.get(i + 1) {
                if let (Some(now), Some(then)) = (level(e), level(next)) {
                    rows[ai].followed[then as usize] += 1;
                    rows[ai].change_sum += then - now;
                }
            }
        }
    }
    rows
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "–".into())
}

/// The study report as one self-contained HTML page (print CSS, the
/// pictures inline).
pub fn study_html(
    sessions: &[Session],
    title: &str,
    problems: &[String],
    l: Lang,
    clock: &dyn Clock,
) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<!DOCTYPE html>
<html lang="{}"><head><meta charset="utf-8"><title>{}</title>
<style>
body {{ font-family: "DejaVu Sans", Arial, sans-serif; font-size: 15px; color: #222; margin: 24px auto; padding: 0 16px; max-width: 960px; }}
h1 {{ font-size: 26px; margin-bottom: 4px; }}
h2 {{ font-size: 20px; margin-top: 28px; border-bottom: 2px solid #ddd; }}
table {{ border-collapse: collapse; margin: 8px 0; width: 100%; font-size: 14px; }}
th, td {{ border: 1px solid #bbb; padding: 4px 6px; text-align: right; vertical-align: top; }}
th {{ background: #f0f0f0; }}
td.l, th.l {{ text-align: left; }}
.note {{ color: #555; }}
.session {{ margin: 18px 0; page-break-inside: avoid; break-inside: avoid; }}
svg {{ max-width: 100%; height: auto; }}
@page {{ size: A4; margin: 12mm; }}
@media print {{ body {{ margin: 0; max-width: none; font-size: 11pt; }} h2 {{ page-break-after: avoid; }} .trends {{ page-break-inside: avoid; }} }}
</style></head><body>
"#,
        l.code(),
        esc(title)
    );
    let _ = writeln!(h, "<h1>{}</h1>", esc(title));
    let _ = writeln!(
        h,
        r#"<p class="note">{} {} · sar-adapt {}. {}</p>"#,
        sessions.len(),
        t(l, "sessioni", "sessions"),
        esc(crate::VERSION),
        esc(t(
            l,
            "Il coinvolgimento è la stima del robot (sguardo, sorriso, risposte), non una misura clinica.",
            "Engagement is the robot's estimate (gaze, smile, answers), not a clinical measure."
        ))
    );
    // Sessions table.
    let _ = writeln!(h, "<h2>{}</h2>", t(l, "Sessioni", "Sessions"));
    let _ = writeln!(
        h,
        "<table><tr><th>#</th><th class=l>{}</th><th class=l>{}</th><th class=l>{}</th><th class=l>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th class=l>{}</th></tr>",
        t(l, "Data", "Date"),
        t(l, "Partecipante", "Participant"),
        t(l, "Condizione", "Condition"),
        t(l, "Piatto", "Dish"),
        t(l, "Punteggio", "Score"),
        t(l, "Coinv. stimato medio", "Mean est. engagement"),
        t(l, "Tempo medio di risposta (s)", "Mean response time (s)"),
        t(l, "Ripetute", "Repeats"),
        t(l, "Senza risposta", "Timeouts"),
        t(l, "Come è finita", "How it ended")
    );
    for (i, s) in sessions.iter().enumerate() {
        let recipe = match &s.start {
            Some(Record::Start { recipe, .. }) => dish(l, recipe),
            _ => "?".into(),
        };
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td>{} / {}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=l>{}</td></tr>",
            i + 1,
            esc(&s.at().map(|a| short_date(clock, a)).unwrap_or_default()),
            esc(&s.participant().unwrap_or_else(|| "–".into())),
            esc(&condition_name(l, &s.condition())),
            esc(&recipe),
            s.score(),
            s.answered().count(),
            opt(s.mean_engagement(), 2),
            opt(s.mean_response_time(), 1),
            s.repeats(),
            s.timeouts(),
            esc(&reason_text(l, s.end_reason().as_deref()))
        );
    }
    h.push_str("</table>\n");
    let _ = writeln!(h, "<div class=trends>{}</div>", trends_svg(sessions, l));
    // Conditions side by side.
    let _ = writeln!(
        h,
        "<h2>{}</h2>",
        t(l, "Condizioni a confronto", "Conditions side by side")
    );
    let _ = writeln!(
        h,
        "<table><tr><th class=l>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th></tr>",
        t(l, "Condizione", "Condition"),
        t(l, "Sessioni", "Sessions"),
        t(l, "Punteggio medio", "Mean score"),
        t(l, "Coinv. stimato medio", "Mean est. engagement"),
        t(l, "Tempo medio di risposta (s)", "Mean response time (s)"),
        action_name(l, "enthusiastic"),
        action_name(l, "neutral"),
        action_name(l, "stimulating")
    );
    for r in condition_rows(sessions) {
        let total = r.actions.iter().sum::<usize>().max(1) as f64;
        let _ = writeln!(
            h,
            "<tr><td class=l>{}</td><td>{}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{:.0}%</td><td>{:.0}%</td><td>{:.0}%</td></tr>",
            esc(&condition_name(l, &r.condition)),
            r.sessions,
            r.mean_score,
            opt(r.mean_engagement, 2),
            opt(r.mean_response_time, 1),
            100.0 * r.actions[0] as f64 / total,
            100.0 * r.actions[1] as f64 / total,
            100.0 * r.actions[2] as f64 / total
        );
    }
    h.push_str("</table>\n");
    // Actions and what followed.
    let _ = writeln!(
        h,
        "<h2>{}</h2><p class=note>{}</p>",
        t(
            l,
            "Le risposte del robot e il coinvolgimento che le ha seguite",
            "The robot's actions and the engagement that followed"
        ),
        t(
            l,
            "Per ogni tipo di risposta del robot: il coinvolgimento stimato alla domanda successiva della stessa sessione.",
            "For each kind of feedback: the estimated engagement at the next question of the same session."
        )
    );
    let _ = writeln!(
        h,
        "<table><tr><th class=l>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th></tr>",
        t(l, "Risposta del robot", "Robot's feedback"),
        t(l, "Volte", "Times"),
        t(l, "poi basso", "then low"),
        t(l, "poi medio", "then medium"),
        t(l, "poi alto", "then high"),
        t(l, "variazione media del livello", "mean change of level")
    );
    for (i, r) in action_rows(sessions).iter().enumerate() {
        let f = r.followed.iter().sum::<usize>();
        let pct = |k: usize| {
            if f == 0 {
                "–".to_string()
            } else {
                format!("{:.0}%", 100.0 * r.followed[k] as f64 / f as f64)
            }
        };
        let _ = writeln!(
            h,
            "<tr><td class=l>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&action_name(l, crate::model::Action::ALL[i].label())),
            r.taken,
            pct(0),
            pct(1),
            pct(2),
            if f == 0 {
                "–".into()
            } else {
                format!("{:+.2}", r.change_sum / f as f64)
            }
        );
    }
    h.push_str("</table>\n");
    let _ = writeln!(
        h,
        "<h2>{}</h2>",
        t(l, "Le singole sessioni", "Each session")
    );
    for s in sessions {
        if let Ok(svg) = session_svg(s, clock) {
            let _ = writeln!(h, "<div class=session>{svg}</div>");
        }
    }
    if !problems.is_empty() {
        let _ = writeln!(
            h,
            "<h2>{}</h2><ul>",
            t(l, "Note sui dati", "Notes on the data")
        );
        for p in problems {
            let _ = writeln!(h, "<li>{}</li>", esc(p));
        }
        h.push_str("</ul>\n");
    }
    h.push_str("</body></html>\n");
    h
}

/// One session as a printable page.
pub fn session_html(s: &Session, clock: &dyn Clock) -> Result<String, String> {
    let svg = session_svg(s, clock)?;
    Ok(format!(
        "<!DOCTYPE html>\n<html lang=\"{}\"><head><meta charset=\"utf-8\"><title>{}</title><style>body {{ margin: 0; }} svg {{ width: 100%; height: auto; }} @page {{ size: A4 landscape; margin: 10mm; }}</style></head><body>\n{svg}</body></html>\n",
        Lang::from_code(&s.language()).code(),
        esc(&s.id)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_read_in_the_sessions_language_and_zone() {
        // 2024-05-01T14:03:07Z, a Wednesday; Rome is UTC+2 in May.
        let t = 1714572187.5;
        assert_eq!(
            date_time(Lang::It, &FixedClock(120), t),
            "mercoledì 1 maggio 2024, 16:03 (UTC+02:00)"
        );
        assert_eq!(
            date_time(Lang::En, &FixedClock(0), t),
            "Wednesday 1 May 2024, 14:03 (UTC)"
        );
        assert_eq!(dish(Lang::It, "tiramisu"), "Tiramisù");
        assert_eq!(reason_text(Lang::En, None), "incomplete (no end record)");
    }
}
