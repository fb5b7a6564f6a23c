//! The game, the estimator and the renderer driven without sockets, on a
//! discrete-event clock: a scripted robot that takes time to speak (and can
//! fail, or lose NAOqi) and a scripted user.

use sar_adapt::engagement::EngagementParams;
use sar_adapt::game::language::Language;
use sar_adapt::game::perception::{Perception, PerceptionConfig};
use sar_adapt::game::personality::{Personality, PersonalityProfile};
use sar_adapt::game::recipe::Recipe;
use sar_adapt::game::{BargeIn, Ctx, Effect, Game, Profile, Setup, Timing};
use sar_adapt::learn::qtable::QTable;
use sar_adapt::session::Record;
use sar_adapt::wire::{DaemonMessage, Meta, ReplyCode};
use std::collections::BTreeMap;
use std::time::Duration;

struct World {
    perception: Perception,
    table: QTable,
    personality: PersonalityProfile,
    engagement: EngagementParams,
    now: Duration,
}

fn world(p: Personality) -> World {
    World {
        perception: Perception::new(PerceptionConfig::default()),
        table: QTable::from_bytes(
            &std::fs::read(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/assets/qtables/mci.qtable"
            ))
            .unwrap(),
        )
        .unwrap(),
        personality: PersonalityProfile::builtin(p).unwrap(),
        engagement: EngagementParams::builtin().unwrap(),
        now: Duration::ZERO,
    }
}

/// The shim timeout the daemon would use (real seconds).
const SHIM_TIMEOUT: Duration = Duration::from_secs(3);

fn timing() -> Timing {
    Timing {
        answer_timeout: Duration::from_secs(10),
        ready_timeout: Duration::from_secs(10),
        command_timeout: Duration::from_secs(30),
        pause_timeout: Duration::from_secs(60),
        repeat_on_timeout: true,
        min_confidence: 0.4,
        tablet: true,
        word_spotting: true,
        barge_in: BargeIn::Ignore,
        retry_after: SHIM_TIMEOUT.mul_f64(1.5),
        hold_retry: SHIM_TIMEOUT * 2,
        cannot_listen_limit: 2,
    }
}

fn setup(p: Personality, lang: Language) -> Setup {
    Setup {
        session_id: "test-001".into(),
        personality: p,
        profile: Profile::Mci,
        recipe: Recipe::resolve("pasta-al-pomodoro").unwrap(),
        language: lang,
        seed: 7,
        tablet: true,
        study: Default::default(),
    }
}

macro_rules! ctx {
    ($w:expr) => {
        Ctx {
            now: $w.now,
            wall: 1.0e9,
            perception: &mut $w.perception,
            table: &$w.table,
            personality: &$w.personality,
            engagement: &$w.engagement,
        }
    };
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// How NAOqi answers while it is down.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum ShimKind {
    /// Protocol 2: `naoqi_down` for every command (the one being said too).
    Proto2,
    /// No codes: the call in flight and every command fail with `failed`.
    Codeless,
}

/// NAOqi dies while the robot says the first utterance `at` picks, `cut`
/// into it; the shim falls silent (the daemon notices after the shim
/// timeout) and is back `down` later with a hello.
struct Outage {
    at: Pick,
    cut: Duration,
    down: Duration,
    shim: ShimKind,
    /// The shim keeps heartbeating (the link never goes down) and says no hello.
    silent_hello: bool,
}

/// The words for question `q` (None: silence).
type Answerer = Box<dyn Fn(usize, &Recipe) -> Option<String>>;
/// The robot's reply to a command (`n`: how many of its kind came before).
type Replier = Box<dyn FnMut(&DaemonMessage, usize) -> Result<(), ReplyCode>>;
/// Picks the utterance an outage cuts.
type Pick = fn(&Meta, &str) -> bool;

/// What the scripted user and robot do.
struct Script {
    lang: Language,
    personality: Personality,
    timing: Timing,
    /// The words for question `q` (None: silence).
    answer: Answerer,
    /// Answer each question while it is being said, instead of after it
    /// ("ready?" is always answered after it).
    barge: bool,
    /// The reply to a command that is not lost to an outage (`n`: how many
    /// commands of its kind came before).
    outcome: Replier,
    outage: Option<Outage>,
    /// The person looks at the robot and smiles (perception values each tick).
    person: bool,
    /// A face is seen, but no gaze direction or flag comes.
    face_only: bool,
}

impl Script {
    fn new(p: Personality, lang: Language) -> Script {
        Script {
            lang,
            personality: p,
            timing: timing(),
            answer: Box::new(move |q, r| Some(right(q, r, lang))),
            barge: false,
            outcome: Box::new(|_, _| Ok(())),
            outage: None,
            person: true,
            face_only: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Ev {
    Tick,
    Reply(u64, Result<(), ReplyCode>),
    Words(String),
    LinkDown,
    LinkUp,
}

/// What happened, in order.
#[derive(Debug, Clone, PartialEq)]
enum Log {
    Sent(Duration, DaemonMessage),
    Replied(Duration, u64, Result<(), ReplyCode>),
    Heard(Duration, String),
}

struct Run {
    sent: Vec<DaemonMessage>,
    records: Vec<Record>,
    log: Vec<Log>,
    /// Utterances said to their end by a running NAOqi: (stage, question, text).
    completed: Vec<(String, Option<u32>, String)>,
    /// Utterances cut by the outage.
    cut: Vec<String>,
    game: Game,
}

/// Plays a whole game on the discrete-event clock.
fn run(mut s: Script) -> Run {
    let mut w = world(s.personality);
    let st = setup(s.personality, s.lang);
    let recipe = st.recipe.clone();
    let mut g = Game::new(st, s.timing.clone(), &mut ctx!(w));
    let mut agenda: BTreeMap<(Duration, u64), Ev> = BTreeMap::new();
    let mut seq = 0u64;
    let mut at = |agenda: &mut BTreeMap<(Duration, u64), Ev>, t: Duration, e: Ev| {
        seq += 1;
        agenda.insert((t, seq), e);
    };
    at(&mut agenda, ms(100), Ev::Tick);
    let mut out = Out::default();
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    // In flight: id -> (meta, text, started).
    let mut speaking: BTreeMap<u64, (Option<Meta>, String)> = BTreeMap::new();
    let mut down: Option<(Duration, Duration)> = None; // (from, until)
    let mut outage_done = false;
    let mut effects: Vec<Effect> = g.tick(&mut ctx!(w));
    let mut steps = 0;
    while let Some(((t, _), ev)) = agenda.pop_first() {
        steps += 1;
        assert!(steps < 200_000, "runaway game: {}", g.status());
        w.now = t;
        let is_down = |now: Duration, d: &Option<(Duration, Duration)>| {
            d.is_some_and(|(a, b)| now >= a && now < b)
        };
        match ev {
            Ev::Tick => {
                if s.person {
                    let _ = w.perception.ingest(
                        "PeoplePerception/Person/1/IsLookingAtRobot",
                        &rmpv::Value::Boolean(true),
                        w.now,
                    );
                    let _ = w.perception.ingest(
                        "PeoplePerception/Person/1/SmileProperties",
                        &rmpv::Value::Array(vec![0.9.into(), 0.9.into()]),
                        w.now,
                    );
                }
                if s.face_only {
                    let _ = w.perception.ingest(
                        "PeoplePerception/Person/1/IsFaceDetected",
                        &rmpv::Value::Boolean(true),
                        w.now,
                    );
                }
                w.perception.sample(w.now);
                effects.extend(g.tick(&mut ctx!(w)));
                at(&mut agenda, t + ms(100), Ev::Tick);
            }
            Ev::Reply(id, r) => {
                let Some((meta, text)) = speaking.remove(&id).or(Some((None, String::new())))
                else {
                    continue;
                };
                // A reply due while NAOqi is down never comes as `ok`.
                let r = if r.is_ok() && is_down(t, &down) {
                    continue;
                } else {
                    r
                };
                out.log.push(Log::Replied(t, id, r));
                if r.is_ok() && !text.is_empty() {
                    if let Some(m) = &meta {
                        out.completed
                            .push((m.stage.clone(), m.question, text.clone()));
                        let words = match m.stage.as_str() {
                            "ready" => Some(yes(s.lang)),
                            "question" if !s.barge => {
                                m.question.and_then(|q| (s.answer)(q as usize, &recipe))
                            }
                            _ => None,
                        };
                        if let Some(wd) = words {
                            at(&mut agenda, t + ms(300), Ev::Words(wd));
                        }
                    }
                }
                effects.extend(g.on_reply(id, r, &mut ctx!(w)));
            }
            Ev::Words(wd) => {
                if is_down(t, &down) {
                    continue;
                }
                out.log.push(Log::Heard(t, wd.clone()));
                effects.extend(g.on_words(&[(wd, 0.8)], &mut ctx!(w)));
            }
            Ev::LinkDown => effects.extend(g.on_link(false, &mut ctx!(w))),
            Ev::LinkUp => effects.extend(g.on_link(true, &mut ctx!(w))),
        }
        // The robot: every command sent now gets its reply later.
        while !effects.is_empty() {
            for e in std::mem::take(&mut effects) {
                match e {
                    Effect::Record(r) => out.records.push(*r),
                    Effect::Send(m) => {
                        out.log.push(Log::Sent(t, m.clone()));
                        out.sent.push(m.clone());
                        let Some(id) = m.id() else { continue };
                        let kind = match &m {
                            DaemonMessage::Say { .. } => "say",
                            DaemonMessage::SetVocabulary { .. } => "vocabulary",
                            DaemonMessage::Tablet { .. } => "tablet",
                            DaemonMessage::Animate { .. } => "animate",
                            _ => "other",
                        };
                        let n = *counts.entry(kind).and_modify(|n| *n += 1).or_insert(0);
                        if is_down(t, &down) {
                            let code = match s.outage.as_ref().map(|o| o.shim) {
                                Some(ShimKind::Codeless) => ReplyCode::Failed,
                                _ => ReplyCode::NaoqiDown,
                            };
                            at(&mut agenda, t + ms(1), Ev::Reply(id, Err(code)));
                            continue;
                        }
                        let took = match &m {
                            DaemonMessage::Say { text, .. } => ms(400 + 20 * text.len() as u64),
                            DaemonMessage::Animate { .. } => ms(1500),
                            _ => ms(30),
                        };
                        let outcome = (s.outcome)(&m, n);
                        if let DaemonMessage::Say { text, meta, .. } = &m {
                            speaking.insert(id, (meta.clone(), text.clone()));
                            let stage = meta.as_ref().map(|m| m.stage.as_str()).unwrap_or("");
                            if s.barge && outcome.is_ok() {
                                let words = match stage {
                                    "question" => meta
                                        .as_ref()
                                        .and_then(|m| m.question)
                                        .and_then(|q| (s.answer)(q as usize, &recipe)),
                                    _ => None,
                                };
                                if let Some(wd) = words {
                                    at(&mut agenda, t + took / 2, Ev::Words(wd));
                                }
                            }
                            if let (Some(o), Some(mt)) = (&s.outage, meta) {
                                if !outage_done && (o.at)(mt, text) {
                                    outage_done = true;
                                    let from = t + o.cut;
                                    down = Some((from, from + o.down));
                                    out.cut.push(text.clone());
                                    // The call in flight fails as NAOqi goes.
                                    let code = match o.shim {
                                        ShimKind::Proto2 => ReplyCode::NaoqiDown,
                                        ShimKind::Codeless => ReplyCode::Failed,
                                    };
                                    at(&mut agenda, from, Ev::Reply(id, Err(code)));
                                    if !o.silent_hello {
                                        at(&mut agenda, from + SHIM_TIMEOUT, Ev::LinkDown);
                                        at(&mut agenda, from + o.down, Ev::LinkUp);
                                    }
                                    continue;
                                }
                            }
                        }
                        let due = if outcome.is_ok() { t + took } else { t + ms(5) };
                        at(&mut agenda, due, Ev::Reply(id, outcome));
                    }
                }
            }
        }
        if g.finished() {
            break;
        }
    }
    Run {
        sent: out.sent,
        records: out.records,
        log: out.log,
        completed: out.completed,
        cut: out.cut,
        game: g,
    }
}

#[derive(Default)]
struct Out {
    sent: Vec<DaemonMessage>,
    records: Vec<Record>,
    log: Vec<Log>,
    completed: Vec<(String, Option<u32>, String)>,
    cut: Vec<String>,
}

fn yes(lang: Language) -> String {
    if lang == Language::It {
        "sì".to_string()
    } else {
        "yes".to_string()
    }
}

fn right(q: usize, r: &Recipe, lang: Language) -> String {
    let question = &r.questions[q];
    question.option_phrases(question.correct, lang)[0].clone()
}

/// Runs a whole game with right answers (the common case).
fn play(
    p: Personality,
    lang: Language,
    answer: impl Fn(usize, &Recipe) -> Option<String> + 'static,
) -> (Vec<DaemonMessage>, Vec<Record>, Game) {
    let mut s = Script::new(p, lang);
    s.answer = Box::new(answer);
    let r = run(s);
    (r.sent, r.records, r.game)
}

fn questions(records: &[Record]) -> Vec<&Record> {
    records
        .iter()
        .filter(|r| matches!(r, Record::Question { .. }))
        .collect()
}

fn end_reason(records: &[Record]) -> String {
    match records.last() {
        Some(Record::End { reason, .. }) => reason.clone(),
        other => panic!("last record {other:?}"),
    }
}

#[test]
fn a_whole_game_has_five_stages_eight_decisions_and_complete_records() {
    for p in [Personality::Extrovert, Personality::Introvert] {
        for lang in [Language::It, Language::En] {
            let (sent, records, g) = play(p, lang, move |q, r| Some(right(q, r, lang)));
            assert!(g.finished(), "{p:?} {lang:?}: {}", g.status());
            assert_eq!(g.decisions().len(), 8);
            assert_eq!(g.score(), 8, "every right answer understood");
            let stages: Vec<String> = sent
                .iter()
                .filter_map(|m| match m {
                    DaemonMessage::Say { meta: Some(m), .. } => Some(m.stage.clone()),
                    _ => None,
                })
                .collect();
            for s in [
                "greeting",
                "ready",
                "instruction",
                "question",
                "feedback",
                "ending",
                "goodbye",
            ] {
                assert!(stages.iter().any(|x| x == s), "no {s} stage");
            }
            assert!(sent
                .iter()
                .any(|m| matches!(m, DaemonMessage::Tablet { .. })));
            assert!(
                sent.iter()
                    .filter(|m| matches!(m, DaemonMessage::SetVocabulary { .. }))
                    .count()
                    >= 9
            );
            assert!(matches!(records.first(), Some(Record::Start { .. })));
            assert!(
                matches!(records.last(), Some(Record::End { reason, score: 8, questions: 8, unanswerable: 0, .. }) if reason == "completed")
            );
            assert_eq!(questions(&records).len(), 8);
            // Each decision was taken on a window of samples.
            for r in questions(&records) {
                if let Record::Question {
                    perception,
                    perception_empty,
                    ..
                } = r
                {
                    assert!(
                        !perception_empty && perception.samples > 0,
                        "{perception:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn each_action_is_the_greedy_action_of_the_estimated_state() {
    let w = world(Personality::Extrovert);
    let (sent, records, g) = play(Personality::Extrovert, Language::It, |q, r| {
        // Alternate right and wrong answers.
        let question = &r.questions[q];
        let opt = if q % 2 == 0 {
            question.correct
        } else {
            (question.correct + 1) % question.options(Language::It).len()
        };
        Some(question.option_phrases(opt, Language::It)[0].clone())
    });
    for d in g.decisions() {
        assert_eq!(d.action, w.table.greedy(d.state));
        assert_eq!(d.q_values, w.table.q(d.state));
        assert_eq!(
            d.state.answer == sar_adapt::model::Answer::Right,
            d.question % 2 == 0
        );
    }
    // The feedback said after each answer carries the chosen action.
    let actions: Vec<String> = sent
        .iter()
        .filter_map(|m| match m {
            DaemonMessage::Say { meta: Some(m), .. } if m.stage == "feedback" => m.action.clone(),
            _ => None,
        })
        .collect();
    let decided: Vec<String> = g
        .decisions()
        .iter()
        .map(|d| d.action.label().to_string())
        .collect();
    assert_eq!(actions, decided);
    assert_eq!(records.len(), 10);
}

#[test]
fn silence_repeats_the_question_once_then_counts_wrong() {
    let (sent, records, g) = play(Personality::Introvert, Language::En, |_, _| None);
    assert!(g.finished());
    assert_eq!(g.score(), 0);
    let asks = sent
        .iter()
        .filter(|m| matches!(m, DaemonMessage::Say { meta: Some(m), .. } if m.stage == "question"))
        .count();
    assert_eq!(asks, 16, "each question asked twice");
    for r in &records {
        if let Record::Question { answer, .. } = r {
            assert!(answer.timed_out && !answer.right && answer.asked == 2);
        }
    }
}

#[test]
fn extrovert_voice_exceeds_introvert_voice() {
    let voices = |p| {
        let (sent, _, _) = play(p, Language::It, |q, r| Some(right(q, r, Language::It)));
        let v: Vec<(u8, u16, u16)> = sent
            .iter()
            .filter_map(|m| match m {
                DaemonMessage::Say {
                    volume,
                    speed,
                    pitch,
                    meta: Some(m),
                    ..
                } if m.stage == "feedback" => Some((*volume, *speed, *pitch)),
                _ => None,
            })
            .collect();
        let n = v.len() as f64;
        (
            v.iter().map(|x| x.0 as f64).sum::<f64>() / n,
            v.iter().map(|x| x.1 as f64).sum::<f64>() / n,
            v.iter().map(|x| x.2 as f64).sum::<f64>() / n,
        )
    };
    let (e, i) = (
        voices(Personality::Extrovert),
        voices(Personality::Introvert),
    );
    assert!(
        e.0 > i.0 && e.1 > i.1 && e.2 > i.2,
        "extrovert {e:?} vs introvert {i:?}"
    );
}

/// Ticks a game by hand, replying `ok` to nothing.
fn bare(p: Personality) -> (World, Game) {
    let mut w = world(p);
    let g = Game::new(setup(p, Language::It), timing(), &mut ctx!(w));
    (w, g)
}

#[test]
fn a_lost_robot_pauses_resumes_and_times_out_cleanly() {
    let (mut w, mut g) = bare(Personality::Extrovert);
    // The id of the `set_language` among `effects`, if one was sent.
    let language = |effects: &[Effect]| {
        effects.iter().find_map(|e| match e {
            Effect::Send(DaemonMessage::SetLanguage { id, .. }) => Some(*id),
            _ => None,
        })
    };
    let says = |effects: &[Effect]| {
        effects
            .iter()
            .filter_map(|e| match e {
                Effect::Send(DaemonMessage::Say { id, meta, .. }) => {
                    Some((*id, meta.as_ref().map(|m| m.stage.clone())))
                }
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    w.now += ms(100);
    let first = g.tick(&mut ctx!(w));
    let set = language(&first).expect("the language is set first");
    assert!(says(&first).is_empty(), "nothing is said before its reply");
    let greeting = g.on_reply(set, Ok(()), &mut ctx!(w));
    let said = says(&greeting)
        .first()
        .map(|(id, _)| *id)
        .expect("greeting said");
    let _ = g.on_link(false, &mut ctx!(w));
    assert!(g.paused());
    // Replies from before the loss do not move a paused game.
    w.now += Duration::from_secs(1);
    assert!(g.on_reply(said, Ok(()), &mut ctx!(w)).is_empty());
    assert!(g.tick(&mut ctx!(w)).is_empty());
    let back = g.on_link(true, &mut ctx!(w));
    assert!(!g.paused());
    let set = language(&back).expect("the language is set again after the resume");
    let back = g.on_reply(set, Ok(()), &mut ctx!(w));
    assert!(says(&back)
        .iter()
        .any(|(_, s)| s.as_deref() == Some("resumed")));
    let _ = g.on_link(false, &mut ctx!(w));
    w.now += Duration::from_secs(61);
    let out = g.tick(&mut ctx!(w));
    assert!(g.finished());
    assert!(out.iter().any(|e| matches!(e, Effect::Record(r) if matches!(**r, Record::End { ref reason, .. } if reason == "robot_lost"))));
}

#[test]
fn a_language_the_robot_cannot_set_is_retried_once_then_ends_the_session_unsaid() {
    for code in [ReplyCode::Failed, ReplyCode::Unsupported] {
        let mut s = Script::new(Personality::Introvert, Language::It);
        s.outcome = Box::new(move |m, _| match m {
            DaemonMessage::SetLanguage { .. } => Err(code),
            _ => Ok(()),
        });
        let r = run(s);
        assert_eq!(end_reason(&r.records), "robot_unable", "{code:?}");
        let tries = r
            .sent
            .iter()
            .filter(|m| matches!(m, DaemonMessage::SetLanguage { .. }))
            .count();
        assert_eq!(
            tries,
            if code == ReplyCode::Failed { 2 } else { 1 },
            "{code:?}"
        );
        assert!(
            !r.sent
                .iter()
                .any(|m| matches!(m, DaemonMessage::Say { .. })),
            "{code:?}: nothing said in a language the robot may not speak"
        );
        assert!(matches!(
            r.sent.last(),
            Some(DaemonMessage::Session { active: false, .. })
        ));
    }
}

#[test]
fn stop_ends_the_session_with_stop_all_and_an_end_record() {
    let (mut w, mut g) = bare(Personality::Introvert);
    w.now += ms(100);
    let _ = g.tick(&mut ctx!(w));
    let out = g.stop(&mut ctx!(w));
    assert!(out
        .iter()
        .any(|e| matches!(e, Effect::Send(DaemonMessage::StopAll { .. }))));
    assert!(out.iter().any(|e| matches!(e, Effect::Record(r) if matches!(**r, Record::End { ref reason, .. } if reason == "stopped"))));
    assert!(g.finished());
    assert!(
        g.stop(&mut ctx!(w)).is_empty(),
        "stopping twice writes nothing more"
    );
}

#[test]
fn same_seed_same_session() {
    let a = play(Personality::Extrovert, Language::It, |q, r| {
        Some(right(q, r, Language::It))
    })
    .0;
    let b = play(Personality::Extrovert, Language::It, |q, r| {
        Some(right(q, r, Language::It))
    })
    .0;
    assert_eq!(a, b);
}

#[test]
fn a_user_who_is_not_ready_or_silent_gets_a_goodbye_and_a_clean_end() {
    for (word, reason) in [(Some("no"), "not_ready"), (None, "no_answer")] {
        let r = run_intro(
            Script::new(Personality::Extrovert, Language::En),
            word.map(str::to_string),
        );
        assert!(r.game.finished(), "{reason}");
        assert!(r.game.decisions().is_empty());
        assert!(
            matches!(r.records.last(), Some(Record::End { reason: x, questions: 0, .. }) if x == reason),
            "{reason}: {:?}",
            r.records.last()
        );
    }
    let r = run_intro(
        Script::new(Personality::Extrovert, Language::En),
        Some("yes".into()),
    );
    assert!(
        !r.game.finished() || !r.game.decisions().is_empty(),
        "a ready user plays on"
    );
}

/// The introduction with `word` as the answer to "ready?" (None: silence).
fn run_intro(s: Script, word: Option<String>) -> Run {
    let mut w = world(s.personality);
    let mut g = Game::new(setup(s.personality, s.lang), s.timing.clone(), &mut ctx!(w));
    let mut records = Vec::new();
    let mut sent = Vec::new();
    for _ in 0..4_000 {
        w.now += ms(100);
        let mut effects: std::collections::VecDeque<Effect> = g.tick(&mut ctx!(w)).into();
        while let Some(e) = effects.pop_front() {
            match e {
                Effect::Send(m) => {
                    sent.push(m.clone());
                    if let Some(id) = m.id() {
                        effects.extend(g.on_reply(id, Ok(()), &mut ctx!(w)));
                    }
                    if let DaemonMessage::Say {
                        meta: Some(meta), ..
                    } = &m
                    {
                        if meta.stage == "ready" {
                            if let Some(wd) = &word {
                                w.now += ms(300);
                                effects.extend(g.on_words(&[(wd.clone(), 0.9)], &mut ctx!(w)));
                            }
                        }
                    }
                }
                Effect::Record(r) => records.push(*r),
            }
        }
        if g.finished() {
            break;
        }
    }
    Run {
        sent,
        records,
        log: Vec::new(),
        completed: Vec::new(),
        cut: Vec::new(),
        game: g,
    }
}

// ---- what a failed command means (issue 10, point 1) ----------------------------

/// The outage picks, one per stage the person must hear.
fn at_greeting(m: &Meta, _: &str) -> bool {
    m.stage == "greeting"
}
fn at_second_ingredient(m: &Meta, t: &str) -> bool {
    // The intro is the first instruction utterance; the ingredients follow.
    m.stage == "instruction" && (t.contains("olio") || t.contains("olive oil"))
}
fn at_third_question(m: &Meta, _: &str) -> bool {
    m.stage == "question" && m.question == Some(2)
}
fn at_fourth_feedback(m: &Meta, _: &str) -> bool {
    m.stage == "feedback" && m.question == Some(3)
}

/// Utterances the person heard, without the "welcome back" ones.
fn heard(r: &Run) -> Vec<(String, Option<u32>, String)> {
    r.completed
        .iter()
        .filter(|(s, ..)| s != "resumed")
        .cloned()
        .collect()
}

#[test]
fn after_naoqi_dies_mid_step_every_utterance_reaches_a_running_robot_exactly_once() {
    let lang = Language::En;
    let base = run(Script::new(Personality::Extrovert, lang));
    let base_stages: Vec<(String, Option<u32>)> =
        heard(&base).into_iter().map(|(s, q, _)| (s, q)).collect();
    assert_eq!(base.cut.len(), 0);
    let picks: [(&str, Pick); 4] = [
        ("greeting", at_greeting),
        ("an ingredient", at_second_ingredient),
        ("a question", at_third_question),
        ("a feedback", at_fourth_feedback),
    ];
    for shim in [ShimKind::Proto2, ShimKind::Codeless] {
        for (name, pick) in picks {
            let mut s = Script::new(Personality::Extrovert, lang);
            s.outage = Some(Outage {
                at: pick,
                cut: ms(300),
                down: Duration::from_secs(8),
                shim,
                silent_hello: false,
            });
            let r = run(s);
            let what = format!("{shim:?} shim, NAOqi killed during {name}");
            assert_eq!(r.cut.len(), 1, "{what}: the outage happened");
            assert!(r.game.finished(), "{what}: {}", r.game.status());
            assert_eq!(end_reason(&r.records), "completed", "{what}");
            let stages: Vec<(String, Option<u32>)> =
                heard(&r).into_iter().map(|(s, q, _)| (s, q)).collect();
            assert_eq!(
                stages, base_stages,
                "{what}: what the person heard, in order, exactly once"
            );
            // The interrupted utterance, word for word, after "welcome back".
            let i = r
                .completed
                .iter()
                .position(|(s, ..)| s == "resumed")
                .unwrap_or_else(|| panic!("{what}: no welcome back"));
            assert_eq!(r.completed[i + 1].2, r.cut[0], "{what}");
            // Nothing said while NAOqi was down counted as said.
            assert_eq!(questions(&r.records).len(), 8, "{what}");
            for q in questions(&r.records) {
                if let Record::Question { answer, .. } = q {
                    assert!(!answer.timed_out && answer.right, "{what}: {answer:?}");
                }
            }
        }
    }
}

#[test]
fn naoqi_down_without_a_new_hello_is_tried_again_after_the_hold() {
    // The shim answers `naoqi_down` but keeps heartbeating and never says
    // hello: the game holds, then tries the step again by itself.
    let mut s = Script::new(Personality::Introvert, Language::It);
    s.outage = Some(Outage {
        at: at_second_ingredient,
        cut: ms(200),
        down: Duration::from_secs(2),
        shim: ShimKind::Proto2,
        silent_hello: true,
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    let ingredient = &r.cut[0];
    let n = r
        .completed
        .iter()
        .filter(|(_, _, t)| t == ingredient)
        .count();
    assert_eq!(n, 1, "the cut ingredient said once, after the hold");
}

#[test]
fn a_say_that_fails_on_a_live_robot_is_retried_once_then_carried_on_from() {
    // Feedback 2's say fails twice (NAOqi raised): retried once, then the
    // game goes on (nothing hangs); the question says of a live robot that
    // fail twice make the question unanswerable instead.
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.outcome = Box::new(|m, _| match m {
        DaemonMessage::Say { meta: Some(m), .. }
            if m.stage == "feedback" && m.question == Some(1) =>
        {
            Err(ReplyCode::Failed)
        }
        DaemonMessage::Say { meta: Some(m), .. }
            if m.stage == "question" && m.question == Some(5) =>
        {
            Err(ReplyCode::Failed)
        }
        _ => Ok(()),
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    let tries = |stage: &str, q: u32| {
        r.sent
            .iter()
            .filter(|m| matches!(m, DaemonMessage::Say { meta: Some(x), .. } if x.stage == stage && x.question == Some(q)))
            .count()
    };
    assert_eq!(tries("feedback", 1), 2, "retried once");
    assert_eq!(tries("question", 5), 2, "retried once");
    assert!(r.records.iter().any(
        |x| matches!(x, Record::Unanswerable { index: 5, reason, .. } if reason == "cannot_say")
    ));
    assert_eq!(questions(&r.records).len(), 7);
}

#[test]
fn gestures_and_pages_that_fail_do_not_hold_the_game_and_a_missing_tablet_is_not_asked_again() {
    let mut s = Script::new(Personality::Extrovert, Language::It);
    s.outcome = Box::new(|m, _| match m {
        DaemonMessage::Animate { .. } => Err(ReplyCode::Failed),
        DaemonMessage::Tablet { .. } => Err(ReplyCode::Unsupported),
        _ => Ok(()),
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    assert_eq!(questions(&r.records).len(), 8);
    let pages = r
        .sent
        .iter()
        .filter(|m| matches!(m, DaemonMessage::Tablet { .. }))
        .count();
    assert_eq!(pages, 1, "after `unsupported` no more tablet pages");
}

// ---- the recogniser's grammar (issue 10, point 4, game side) -------------------

/// Fails question `q`'s vocabulary `times` times with `grammar`.
fn grammar_on(q: usize, times: usize) -> Replier {
    let recipe = Recipe::resolve("pasta-al-pomodoro").unwrap();
    let words = recipe.questions[q].vocabulary(Language::En);
    let mut left = times;
    Box::new(move |m, _| match m {
        DaemonMessage::SetVocabulary { words: w, .. } if *w == words && left > 0 => {
            left -= 1;
            Err(ReplyCode::Grammar)
        }
        _ => Ok(()),
    })
}

#[test]
fn a_question_the_robot_cannot_listen_for_is_not_asked_and_not_counted_wrong() {
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.outcome = grammar_on(2, 2);
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    // Never asked: the person heard no question 3.
    assert!(!r
        .completed
        .iter()
        .any(|(s, q, _)| s == "question" && *q == Some(2)));
    assert!(!r.sent.iter().any(|m| matches!(m, DaemonMessage::Say { meta: Some(x), .. } if x.stage == "question" && x.question == Some(2))));
    // Recorded as unanswerable, not as a wrong answer.
    let un: Vec<&Record> = r
        .records
        .iter()
        .filter(|x| matches!(x, Record::Unanswerable { .. }))
        .collect();
    assert_eq!(un.len(), 1);
    assert!(
        matches!(un[0], Record::Unanswerable { index: 2, reason, code, asked: 0, .. } if reason == "cannot_listen" && code == "grammar")
    );
    let idx: Vec<usize> = questions(&r.records)
        .iter()
        .filter_map(|x| match x {
            Record::Question { index, .. } => Some(*index),
            _ => None,
        })
        .collect();
    assert_eq!(idx, vec![0, 1, 3, 4, 5, 6, 7]);
    assert!(matches!(
        r.records.last(),
        Some(Record::End {
            score: 7,
            questions: 7,
            unanswerable: 1,
            ..
        })
    ));
    // The ending counts out of the questions asked.
    let ending = r
        .completed
        .iter()
        .find(|(s, ..)| s == "ending")
        .map(|x| x.2.clone())
        .unwrap();
    assert!(
        ending.contains("7 out of 7") || ending.contains("7 of 7") || ending.contains("is 7"),
        "{ending}"
    );
}

#[test]
fn a_grammar_failure_is_retried_once_before_the_question_is_given_up() {
    let mut s = Script::new(Personality::Introvert, Language::En);
    s.outcome = grammar_on(4, 1);
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    assert_eq!(questions(&r.records).len(), 8, "the retry worked");
    assert!(!r
        .records
        .iter()
        .any(|x| matches!(x, Record::Unanswerable { .. })));
    // The question was asked only once the vocabulary was in place.
    let q4_vocab =
        Recipe::resolve("pasta-al-pomodoro").unwrap().questions[4].vocabulary(Language::En);
    let mut last_vocab_ok = false;
    let mut ids = BTreeMap::new();
    for l in &r.log {
        match l {
            Log::Sent(_, DaemonMessage::SetVocabulary { id, words, .. }) => {
                ids.insert(*id, *words == q4_vocab);
            }
            Log::Replied(_, id, res) if ids.get(id) == Some(&true) => last_vocab_ok = res.is_ok(),
            Log::Sent(_, DaemonMessage::Say { meta: Some(m), .. })
                if m.stage == "question" && m.question == Some(4) =>
            {
                assert!(
                    last_vocab_ok,
                    "question 5 asked before its vocabulary was set"
                );
            }
            _ => {}
        }
    }
}

#[test]
fn a_robot_that_cannot_listen_at_all_apologises_and_ends_the_session() {
    // Every vocabulary fails: the ready question ends the session at once.
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.outcome = Box::new(|m, _| match m {
        DaemonMessage::SetVocabulary { .. } => Err(ReplyCode::Grammar),
        _ => Ok(()),
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "cannot_listen");
    assert!(r.completed.iter().any(|(s, ..)| s == "cannot_listen"));
    assert!(!r.completed.iter().any(|(s, ..)| s == "ready"));
    // Two questions in a row: the session ends after the second.
    let recipe = Recipe::resolve("pasta-al-pomodoro").unwrap();
    let (a, b) = (
        recipe.questions[1].vocabulary(Language::En),
        recipe.questions[2].vocabulary(Language::En),
    );
    let mut s = Script::new(Personality::Introvert, Language::En);
    s.outcome = Box::new(move |m, _| match m {
        DaemonMessage::SetVocabulary { words, .. } if *words == a || *words == b => {
            Err(ReplyCode::Grammar)
        }
        _ => Ok(()),
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "cannot_listen");
    assert_eq!(questions(&r.records).len(), 1);
    assert_eq!(
        r.records
            .iter()
            .filter(|x| matches!(x, Record::Unanswerable { .. }))
            .count(),
        2
    );
    assert!(matches!(
        r.records.last(),
        Some(Record::End {
            unanswerable: 2,
            ..
        })
    ));
}

// ---- answers before the question has been asked (issue 10, point 2) ------------

/// Whether a feedback was sent while a question was still being said.
fn feedback_over_a_question(r: &Run) -> bool {
    let mut asking: Option<u64> = None;
    for l in &r.log {
        match l {
            Log::Sent(
                _,
                DaemonMessage::Say {
                    id, meta: Some(m), ..
                },
            ) if m.stage == "question" => asking = Some(*id),
            Log::Replied(_, id, _) if Some(*id) == asking => asking = None,
            Log::Sent(_, DaemonMessage::Say { meta: Some(m), .. })
                if m.stage == "feedback" && asking.is_some() =>
            {
                return true
            }
            _ => {}
        }
    }
    false
}

#[test]
fn an_answer_during_the_question_is_ignored_by_default() {
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.barge = true;
    let r = run(s);
    assert!(
        !feedback_over_a_question(&r),
        "feedback spoken over a question"
    );
    assert!(
        r.game.answers_ignored() >= 8,
        "{}",
        r.game.answers_ignored()
    );
    // Heard only during the question: every question timed out (asked twice).
    for q in questions(&r.records) {
        if let Record::Question { answer, .. } = q {
            assert!(answer.timed_out && !answer.barge_in, "{answer:?}");
        }
    }
}

#[test]
fn with_barge_in_wait_the_answer_is_decided_when_the_question_ends() {
    let mut s = Script::new(Personality::Introvert, Language::It);
    s.barge = true;
    s.timing.barge_in = BargeIn::Wait;
    let r = run(s);
    assert!(
        !feedback_over_a_question(&r),
        "feedback spoken over a question"
    );
    assert_eq!(end_reason(&r.records), "completed");
    let qs = questions(&r.records);
    assert_eq!(qs.len(), 8);
    for q in qs {
        if let Record::Question {
            answer,
            response_time_s,
            perception,
            ..
        } = q
        {
            assert!(
                answer.barge_in && answer.right && answer.asked == 1,
                "{answer:?}"
            );
            assert_eq!(*response_time_s, 0.0);
            assert!(perception.samples > 0);
        }
    }
}

#[test]
fn the_response_time_counts_from_the_end_of_the_question() {
    // The scripted user answers 300 ms after each question has been said.
    let r = run(Script::new(Personality::Extrovert, Language::En));
    for q in questions(&r.records) {
        if let Record::Question {
            response_time_s, ..
        } = q
        {
            assert!(
                (response_time_s - 0.3).abs() < 1e-9,
                "response time {response_time_s}"
            );
        }
    }
}

#[test]
fn a_decision_on_a_window_without_gaze_says_so_in_its_record() {
    // A face is seen but no gaze comes: every sample is `unknown`.
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.person = false;
    s.face_only = true;
    let r = run(s);
    let qs = questions(&r.records);
    assert_eq!(qs.len(), 8);
    for q in qs {
        if let Record::Question {
            perception,
            perception_empty,
            state,
            ..
        } = q
        {
            assert!(perception_empty, "{perception:?}");
            assert!(
                perception.samples > 0 && perception.presence,
                "{perception:?}"
            );
            assert_eq!(state.gaze, "up", "the configured fallback");
        }
    }
    // Nobody there at all is an observation (absent counts as looking
    // away), not an empty window.
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.person = false;
    let r = run(s);
    for q in questions(&r.records) {
        if let Record::Question {
            perception,
            perception_empty,
            ..
        } = q
        {
            assert!(
                !perception_empty && perception.absent_fraction == 1.0,
                "{perception:?}"
            );
        }
    }
}

#[test]
fn the_language_is_set_once_per_session_and_after_a_resume() {
    for lang in [Language::It, Language::En] {
        let (sent, _, g) = play(Personality::Extrovert, lang, move |q, r| {
            Some(right(q, r, lang))
        });
        assert!(g.finished());
        let languages: Vec<&str> = sent
            .iter()
            .filter_map(|m| match m {
                DaemonMessage::SetLanguage { language, .. } => Some(language.as_str()),
                _ => None,
            })
            .collect();
        assert_eq!(
            languages,
            vec![lang.naoqi_name()],
            "exactly once, the session's"
        );
        // Before the greeting, after the robot is taken over; given back at the end.
        let first_say = sent
            .iter()
            .position(|m| matches!(m, DaemonMessage::Say { .. }))
            .unwrap();
        let set = sent
            .iter()
            .position(|m| matches!(m, DaemonMessage::SetLanguage { .. }))
            .unwrap();
        let take = sent
            .iter()
            .position(|m| matches!(m, DaemonMessage::Session { active: true, .. }))
            .unwrap();
        assert!(take < set && set < first_say);
        assert!(matches!(
            sent.last(),
            Some(DaemonMessage::Session { active: false, .. })
        ));
        assert_eq!(
            sent.iter()
                .filter(|m| matches!(m, DaemonMessage::Session { .. }))
                .count(),
            2
        );
        // Each question goes to the tablet as its prompt and its options.
        let recipe = Recipe::resolve("pasta-al-pomodoro").unwrap();
        let q0 = &recipe.questions[0];
        assert!(sent.iter().any(|m| matches!(m,
            DaemonMessage::Tablet { text: Some(t), options, .. }
                if t == q0.prompt(lang) && *options == q0.options(lang))));
    }
    // After an outage: the robot taken again and the language set again,
    // its reply awaited, before the "welcome back".
    let mut s = Script::new(Personality::Extrovert, Language::En);
    s.outage = Some(Outage {
        at: at_second_ingredient,
        cut: ms(300),
        down: Duration::from_secs(8),
        shim: ShimKind::Proto2,
        silent_hello: false,
    });
    let r = run(s);
    assert_eq!(end_reason(&r.records), "completed");
    let sets: Vec<usize> = r
        .sent
        .iter()
        .enumerate()
        .filter(|(_, m)| matches!(m, DaemonMessage::SetLanguage { language, .. } if language == "English"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(sets.len(), 2, "at the start and after the resume");
    let resumed = r
        .sent
        .iter()
        .position(|m| matches!(m, DaemonMessage::Say { meta: Some(m), .. } if m.stage == "resumed"))
        .expect("a welcome back");
    assert!(sets[1] < resumed);
    assert_eq!(
        r.sent
            .iter()
            .filter(|m| matches!(m, DaemonMessage::Session { active: true, .. }))
            .count(),
        2
    );
}

#[test]
fn a_caregivers_pause_holds_through_a_lost_robot_and_never_times_out() {
    let (mut w, mut g) = bare(Personality::Extrovert);
    let sends = |effects: &[Effect], f: fn(&DaemonMessage) -> bool| {
        effects.iter().any(|e| matches!(e, Effect::Send(m) if f(m)))
    };
    w.now += ms(100);
    let first = g.tick(&mut ctx!(w));
    let set = first
        .iter()
        .find_map(|e| match e {
            Effect::Send(DaemonMessage::SetLanguage { id, .. }) => Some(*id),
            _ => None,
        })
        .unwrap();
    let greeting = g.on_reply(set, Ok(()), &mut ctx!(w));
    assert!(sends(&greeting, |m| matches!(m, DaemonMessage::Say { .. })));
    // Pause: speech stops, nothing more is said.
    let held = g.hold(&mut ctx!(w));
    assert!(g.held() && g.paused());
    assert!(sends(&held, |m| matches!(m, DaemonMessage::StopAll { .. })));
    assert!(
        g.status().contains("paused by the caregiver"),
        "{}",
        g.status()
    );
    // The robot lost and back meanwhile: still held; far past the pause
    // timeout: still held, not ended.
    let _ = g.on_link(false, &mut ctx!(w));
    w.now += Duration::from_secs(1);
    assert!(g.on_link(true, &mut ctx!(w)).is_empty());
    w.now += Duration::from_secs(3600);
    assert!(g.tick(&mut ctx!(w)).is_empty());
    assert!(!g.finished() && g.held());
    // Resume: "welcome back" after the language is set again.
    let back = g.release(&mut ctx!(w));
    assert!(!g.held() && !g.paused());
    assert!(sends(&back, |m| matches!(
        m,
        DaemonMessage::SetLanguage { .. }
    )));
    // The caregiver's stop ends it with its own reason.
    let out = g.stop_because(&mut ctx!(w), "caregiver_stopped");
    assert!(out.iter().any(|e| matches!(e, Effect::Record(r) if matches!(**r, Record::End { ref reason, .. } if reason == "caregiver_stopped"))));
    assert_eq!(g.end_reason(), Some("caregiver_stopped"));
}
