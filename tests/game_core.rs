//! The game, the estimator and the renderer driven tick by tick, without
//! sockets: a scripted robot that finishes every command at once and a
//! scripted user.

use sar_adapt::engagement::EngagementParams;
use sar_adapt::game::{Ctx, Effect, Game, Profile, Setup, Timing};
use sar_adapt::perception::{Perception, PerceptionConfig};
use sar_adapt::personality::{Personality, PersonalityProfile};
use sar_adapt::qtable::QTable;
use sar_adapt::recipe::{Language, Recipe};
use sar_adapt::session::Record;
use sar_adapt::wire::DaemonMessage;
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

/// Runs a whole game: answers each question with `answer(q)` (None = silence).
fn play(
    p: Personality,
    lang: Language,
    answer: impl Fn(usize, &Recipe) -> Option<String>,
) -> (Vec<DaemonMessage>, Vec<Record>, Game) {
    let mut w = world(p);
    let s = setup(p, lang);
    let recipe = s.recipe.clone();
    let mut g = Game::new(s, timing(), &mut ctx!(w));
    let mut sent = Vec::new();
    let mut records = Vec::new();
    let mut effects = Vec::new();
    for _ in 0..20_000 {
        w.now += Duration::from_millis(100);
        // A user who looks at the robot and smiles.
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
        w.perception.sample(w.now);
        effects.extend(g.tick(&mut ctx!(w)));
        let mut said = Vec::new();
        for e in effects.drain(..) {
            match e {
                Effect::Send(m) => {
                    if let DaemonMessage::Say { id, meta, .. } = &m {
                        said.push((*id, meta.clone()));
                    }
                    sent.push(m);
                }
                Effect::Record(r) => records.push(*r),
            }
        }
        for (id, meta) in said {
            g.on_reply(id, true);
            let Some(meta) = meta else { continue };
            let words = match meta.stage.as_str() {
                "ready" => Some(if lang == Language::It {
                    "sì".to_string()
                } else {
                    "yes".to_string()
                }),
                "question" => meta.question.and_then(|q| answer(q as usize, &recipe)),
                _ => None,
            };
            if let Some(wd) = words {
                w.now += Duration::from_millis(300);
                effects.extend(g.on_words(&[(wd, 0.8)], &mut ctx!(w)));
            }
        }
        if g.finished() {
            break;
        }
    }
    (sent, records, g)
}

fn right(q: usize, r: &Recipe, lang: Language) -> String {
    let question = &r.questions[q];
    question.option_phrases(question.correct, lang)[0].clone()
}

#[test]
fn a_whole_game_has_five_stages_eight_decisions_and_complete_records() {
    for p in [Personality::Extrovert, Personality::Introvert] {
        for lang in [Language::It, Language::En] {
            let (sent, records, g) = play(p, lang, |q, r| Some(right(q, r, lang)));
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
                matches!(records.last(), Some(Record::End { reason, score: 8, questions: 8, .. }) if reason == "completed")
            );
            assert_eq!(
                records
                    .iter()
                    .filter(|r| matches!(r, Record::Question { .. }))
                    .count(),
                8
            );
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

#[test]
fn a_lost_robot_pauses_resumes_and_times_out_cleanly() {
    let mut w = world(Personality::Extrovert);
    let mut g = Game::new(
        setup(Personality::Extrovert, Language::It),
        timing(),
        &mut ctx!(w),
    );
    let mut last_say = None;
    for _ in 0..5 {
        w.now += Duration::from_millis(100);
        for e in g.tick(&mut ctx!(w)) {
            if let Effect::Send(DaemonMessage::Say { id, .. }) = e {
                last_say = Some(id);
            }
        }
    }
    assert!(last_say.is_some(), "greeting said");
    let _ = g.on_link(false, &mut ctx!(w));
    assert!(g.paused());
    // Replies from before the loss do not move a paused game.
    w.now += Duration::from_secs(1);
    assert!(g.tick(&mut ctx!(w)).is_empty());
    let back = g.on_link(true, &mut ctx!(w));
    assert!(!g.paused());
    assert!(back.iter().any(|e| matches!(e, Effect::Send(DaemonMessage::Say { meta: Some(m), .. }) if m.stage == "resumed")));
    let _ = g.on_link(false, &mut ctx!(w));
    w.now += Duration::from_secs(61);
    let out = g.tick(&mut ctx!(w));
    assert!(g.finished());
    assert!(out.iter().any(|e| matches!(e, Effect::Record(r) if matches!(**r, Record::End { ref reason, .. } if reason == "robot_lost"))));
}

#[test]
fn stop_ends_the_session_with_stop_all_and_an_end_record() {
    let mut w = world(Personality::Introvert);
    let mut g = Game::new(
        setup(Personality::Introvert, Language::It),
        timing(),
        &mut ctx!(w),
    );
    w.now += Duration::from_millis(100);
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

/// Plays the introduction only: `ready` answers "are you ready?" (None = silence).
fn intro(ready: Option<&str>) -> (Vec<Record>, Game) {
    let mut w = world(Personality::Extrovert);
    let mut g = Game::new(
        setup(Personality::Extrovert, Language::En),
        timing(),
        &mut ctx!(w),
    );
    let mut records = Vec::new();
    for _ in 0..2_000 {
        w.now += Duration::from_millis(100);
        let mut effects = g.tick(&mut ctx!(w));
        while let Some(e) = effects.pop() {
            match e {
                Effect::Send(DaemonMessage::Say { id, meta, .. }) => {
                    g.on_reply(id, true);
                    if meta.is_some_and(|m| m.stage == "ready") {
                        if let Some(word) = ready {
                            effects.extend(g.on_words(&[(word.to_string(), 0.9)], &mut ctx!(w)));
                        }
                    }
                }
                Effect::Record(r) => records.push(*r),
                _ => {}
            }
        }
        if g.finished() {
            break;
        }
    }
    (records, g)
}

#[test]
fn a_user_who_is_not_ready_or_silent_gets_a_goodbye_and_a_clean_end() {
    for (word, reason) in [(Some("no"), "not_ready"), (None, "no_answer")] {
        let (records, g) = intro(word);
        assert!(g.finished(), "{reason}");
        assert!(g.decisions().is_empty());
        assert!(
            matches!(records.last(), Some(Record::End { reason: r, questions: 0, .. }) if r == reason),
            "{reason}: {:?}",
            records.last()
        );
    }
    let (_, g) = intro(Some("yes"));
    assert!(
        !g.finished() || !g.decisions().is_empty(),
        "a ready user plays on"
    );
}

#[test]
fn the_language_is_set_once_per_session_and_after_a_resume() {
    for lang in [Language::It, Language::En] {
        let (sent, _, g) = play(Personality::Extrovert, lang, |q, r| Some(right(q, r, lang)));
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
    // After a loss and a resume: set again, before the "welcome back".
    let mut w = world(Personality::Extrovert);
    let mut g = Game::new(
        setup(Personality::Extrovert, Language::En),
        timing(),
        &mut ctx!(w),
    );
    w.now += Duration::from_millis(100);
    let _ = g.tick(&mut ctx!(w));
    let _ = g.on_link(false, &mut ctx!(w));
    let back: Vec<DaemonMessage> = g
        .on_link(true, &mut ctx!(w))
        .into_iter()
        .filter_map(|e| match e {
            Effect::Send(m) => Some(m),
            Effect::Record(_) => None,
        })
        .collect();
    let set = back
        .iter()
        .position(
            |m| matches!(m, DaemonMessage::SetLanguage { language, .. } if language == "English"),
        )
        .expect("set_language after the resume");
    let resumed = back
        .iter()
        .position(|m| matches!(m, DaemonMessage::Say { meta: Some(m), .. } if m.stage == "resumed"))
        .unwrap();
    assert!(set < resumed);
    assert!(back
        .iter()
        .any(|m| matches!(m, DaemonMessage::Session { active: true, .. })));
}
