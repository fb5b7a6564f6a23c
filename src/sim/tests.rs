//! Tests of the simulated Pepper's pure core.

use super::*;
use crate::game::answer;
use crate::model::PerLevel;
use crate::wire::AnimationKind;

const RECIPE: &str = "pasta-al-pomodoro";

fn healthy() -> UserModel {
    UserModel::resolve("healthy").expect("shipped model")
}

/// The healthy model, never silent.
fn talkative() -> UserModel {
    let mut m = healthy();
    m.response.silent = PerLevel {
        low: 0.0,
        medium: 0.0,
        high: 0.0,
    };
    m
}

fn recipe() -> Recipe {
    Recipe::resolve(RECIPE).expect("shipped recipe")
}

fn meta(stage: &str, q: Option<u32>, action: Option<&str>) -> Option<Meta> {
    Some(Meta {
        stage: stage.into(),
        question: q,
        action: action.map(str::to_string),
        recipe: Some(RECIPE.into()),
    })
}

fn say(id: u64, text: &str, speed: u16, meta: Option<Meta>) -> DaemonMessage {
    DaemonMessage::Say {
        id,
        text: text.into(),
        volume: 80,
        speed,
        pitch: 100,
        meta,
    }
}

fn ms_(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// Ticks from `from` to `to` in 1 ms steps, collecting the output.
fn run(
    s: &mut SimulatedPepper,
    from: Duration,
    to: Duration,
    log: &mut Vec<(Duration, ShimMessage)>,
) {
    let mut t = from;
    while t <= to {
        for m in s.tick(t) {
            log.push((t, m));
        }
        t += ms_(1);
    }
}

fn cmd(
    s: &mut SimulatedPepper,
    m: DaemonMessage,
    t: Duration,
    log: &mut Vec<(Duration, ShimMessage)>,
) {
    for out in s.on_command(&m, t) {
        log.push((t, out));
    }
}

fn replies(log: &[(Duration, ShimMessage)]) -> Vec<(Duration, u64, bool, f64)> {
    log.iter()
        .filter_map(|(t, m)| match m {
            ShimMessage::Reply {
                id, ok, elapsed_ms, ..
            } => Some((*t, *id, *ok, *elapsed_ms)),
            _ => None,
        })
        .collect()
}

fn words(log: &[(Duration, ShimMessage)]) -> Vec<(Duration, Vec<(String, f32)>)> {
    log.iter()
        .filter_map(|(t, m)| match m {
            ShimMessage::Event { key, value, .. } if key == "WordRecognized" => {
                let v = value.as_array()?;
                let hyps = v
                    .chunks(2)
                    .filter_map(|c| {
                        Some((c.first()?.as_str()?.to_string(), c.get(1)?.as_f64()? as f32))
                    })
                    .collect();
                Some((*t, hyps))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn replies_come_when_the_robot_finished_and_speech_takes_time_per_character() {
    let mut s = SimulatedPepper::new(&talkative(), 1, 1.0, 0.0);
    let mut log = Vec::new();
    run(&mut s, ms_(0), ms_(0), &mut log);
    let short_text = "Ciao!";
    let long_text = "Domanda uno: quale ingrediente si usa per primo, aglio oppure olio?";
    cmd(
        &mut s,
        DaemonMessage::SetVocabulary {
            id: 1,
            words: vec!["aglio".into()],
            word_spotting: false,
        },
        ms_(0),
        &mut log,
    );
    cmd(
        &mut s,
        DaemonMessage::Animate {
            id: 2,
            animation: "animations/Stand/Gestures/Hey_1".into(),
            kind: AnimationKind::Path,
            meta: None,
        },
        ms_(0),
        &mut log,
    );
    cmd(
        &mut s,
        say(3, short_text, 100, meta("greeting", None, None)),
        ms_(0),
        &mut log,
    );
    // Arrives while the first is spoken: queued.
    cmd(
        &mut s,
        say(4, long_text, 100, meta("question", Some(0), None)),
        ms_(10),
        &mut log,
    );
    run(&mut s, ms_(1), ms_(8000), &mut log);
    cmd(
        &mut s,
        say(
            5,
            long_text,
            200,
            meta("feedback", Some(0), Some("neutral")),
        ),
        ms_(8000),
        &mut log,
    );
    run(&mut s, ms_(8001), ms_(14000), &mut log);
    let r = replies(&log);
    let at = |id: u64| {
        r.iter()
            .find(|x| x.1 == id)
            .copied()
            .unwrap_or_else(|| panic!("no reply to {id}: {r:?}"))
    };
    for id in 1..=5 {
        assert_eq!(
            r.iter().filter(|x| x.1 == id).count(),
            1,
            "exactly one reply to {id}"
        );
    }
    let ns = short_text.chars().count() as f64;
    let nl = long_text.chars().count() as f64;
    assert!((at(1).3 - 20.0).abs() < 1e-6, "vocabulary {:?}", at(1));
    assert!(
        (2000.0..=4000.0).contains(&at(2).3),
        "animation {:?}",
        at(2)
    );
    assert!((at(3).3 - ns * 65.0).abs() < 1e-6, "{:?}", at(3));
    // The queued utterance starts when the first ends.
    assert!(
        (at(4).3 - ((ns + nl) * 65.0 - 10.0)).abs() < 1e-6,
        "{:?}",
        at(4)
    );
    // Twice the speed, half the time.
    assert!((at(5).3 - nl * 65.0 / 2.0).abs() < 1e-6, "{:?}", at(5));
    assert!(at(5).0.as_secs_f64() * 1000.0 >= 8000.0 + nl * 32.5);

    // The time scale divides every duration.
    let mut fast = SimulatedPepper::new(&talkative(), 1, 4.0, 0.0);
    let mut log = Vec::new();
    cmd(&mut fast, say(1, long_text, 100, None), ms_(0), &mut log);
    run(&mut fast, ms_(0), ms_(3000), &mut log);
    let r = replies(&log);
    assert_eq!(r.len(), 1);
    assert!((r[0].3 - nl * 65.0 / 4.0).abs() < 1e-6, "{r:?}");
}

#[test]
fn stop_all_cuts_the_speech_and_every_command_gets_one_reply() {
    let mut s = SimulatedPepper::new(&talkative(), 1, 1.0, 0.0);
    let mut log = Vec::new();
    cmd(
        &mut s,
        say(
            1,
            &"parola ".repeat(40),
            100,
            meta("instruction", None, None),
        ),
        ms_(0),
        &mut log,
    );
    cmd(&mut s, say(2, "dopo", 100, None), ms_(0), &mut log);
    cmd(
        &mut s,
        DaemonMessage::Animate {
            id: 3,
            animation: "x".into(),
            kind: AnimationKind::Tag,
            meta: None,
        },
        ms_(0),
        &mut log,
    );
    run(&mut s, ms_(0), ms_(1000), &mut log);
    assert!(replies(&log).is_empty());
    cmd(
        &mut s,
        DaemonMessage::StopAll { id: 4 },
        ms_(1000),
        &mut log,
    );
    let r = replies(&log);
    assert_eq!(r.len(), 4, "{r:?}");
    assert!(r.iter().all(|x| x.0 == ms_(1000)), "all at once: {r:?}");
    assert!(
        r.iter()
            .any(|x| x.1 == 1 && x.2 && (x.3 - 1000.0).abs() < 1e-6),
        "cut say ok: {r:?}"
    );
    assert!(
        r.iter().any(|x| x.1 == 2 && !x.2),
        "queued say dropped: {r:?}"
    );
    assert!(r.iter().any(|x| x.1 == 4 && x.2 && x.3 == 0.0));
    run(&mut s, ms_(1001), ms_(60_000), &mut log);
    assert_eq!(replies(&log).len(), 4, "nothing replied twice");

    // A flood of utterances is bounded; each still gets one reply.
    let mut log = Vec::new();
    for id in 100..(100 + MAX_QUEUED as u64 + 50) {
        cmd(&mut s, say(id, "ciao", 100, None), ms_(60_000), &mut log);
    }
    let refused = replies(&log).iter().filter(|x| !x.2).count();
    assert_eq!(
        refused, 49,
        "one speaks, {MAX_QUEUED} wait, the rest are refused"
    );
    run(&mut s, ms_(60_000), ms_(140_000), &mut log);
    assert_eq!(replies(&log).len(), MAX_QUEUED + 50);
}

/// The gaze class of one sample, by the estimator's thresholds.
fn gaze_class(yaw: f64, pitch: f64, looking: bool, score: f64) -> Option<Gaze> {
    if looking || score >= 0.6 {
        Some(Gaze::Robot)
    } else if pitch >= 0.30 {
        Some(Gaze::Tablet)
    } else if pitch <= -0.30 {
        Some(Gaze::Up)
    } else if yaw <= -0.35 {
        Some(Gaze::Left)
    } else if yaw >= 0.35 {
        Some(Gaze::Right)
    } else {
        None
    }
}

fn smile_class(degree: f64, confidence: f64) -> Option<Smile> {
    if confidence < 0.4 {
        None
    } else if degree >= 0.7 {
        Some(Smile::Broad)
    } else if degree >= 0.35 {
        Some(Smile::Smiling)
    } else {
        Some(Smile::None)
    }
}

fn pair(v: &Value) -> (f64, f64) {
    let a = v.as_array().expect("an array");
    (
        a[0].as_f64().expect("number"),
        a[1].as_f64().expect("number"),
    )
}

#[test]
fn perception_shows_the_drawn_classes() {
    let mut s = SimulatedPepper::new(&talkative(), 11, 1.0, 1.7e9);
    let mut perception = crate::game::perception::Perception::new(
        crate::game::perception::PerceptionConfig::default(),
    );
    let mut t = ms_(0);
    let (mut matched_gaze, mut matched_smile, mut estimator_gaze, mut estimator_smile) =
        (0, 0, 0, 0);
    let (mut shown, mut samples) = (0usize, 0usize);
    let questions = 60;
    for k in 0..questions {
        let q = (k % 8) as u32;
        let mut log = Vec::new();
        perception.begin_window(t);
        cmd(
            &mut s,
            say(
                2 * k as u64 + 1,
                "Quale ingrediente viene prima?",
                100,
                meta("question", Some(q), None),
            ),
            t,
            &mut log,
        );
        let end = t + ms_(4000);
        let mut counts_g = [0usize; 5];
        let mut counts_s = [0usize; 3];
        while t < end {
            for m in s.tick(t) {
                if let ShimMessage::Event { key, value, .. } = &m {
                    perception.ingest(key, value, t);
                }
                log.push((t, m));
            }
            if t.as_millis().is_multiple_of(100) {
                perception.sample(t);
            }
            t += ms_(1);
        }
        let summary = perception.end_window(t);
        let truth = s.truth().last().cloned().expect("a truth per question");
        assert_eq!(truth.question, q as usize);
        // Replay the samples with the thresholds.
        let events: Vec<(&String, &Value)> = log
            .iter()
            .filter_map(|(_, m)| match m {
                ShimMessage::Event { key, value, .. } => Some((key, value)),
                _ => None,
            })
            .collect();
        for (i, (key, value)) in events.iter().enumerate() {
            if key.ends_with("/GazeDirection") {
                // Where the person looks: the head's pose plus the eyes.
                let (ey, ep) = pair(value);
                assert!(events[i - 1].0.ends_with("/HeadAngles"));
                let (hy, hp) = pair(events[i - 1].1);
                let (yaw, pitch) = (hy + ey, hp + ep);
                let looking = events[i + 1].1.as_bool().expect("IsLookingAtRobot follows");
                let score = events[i + 2].1.as_f64().expect("the score follows");
                if let Some(g) = gaze_class(yaw, pitch, looking, score) {
                    counts_g[g.index()] += 1;
                    samples += 1;
                    shown += usize::from(g == truth.gaze);
                }
            } else if key.ends_with("/SmileProperties") {
                let (d, c) = pair(value);
                if let Some(m) = smile_class(d, c) {
                    counts_s[m.index()] += 1;
                }
            }
        }
        let majority = (0..5)
            .max_by_key(|i| (counts_g[*i], std::cmp::Reverse(*i)))
            .and_then(Gaze::from_index);
        matched_gaze += usize::from(majority == Some(truth.gaze));
        let n: usize = counts_s.iter().sum();
        let smile = if counts_s[2] as f64 >= 0.2 * n as f64 {
            Smile::Broad
        } else if (counts_s[1] + counts_s[2]) as f64 >= 0.2 * n as f64 {
            Smile::Smiling
        } else {
            Smile::None
        };
        matched_smile += usize::from(n > 0 && smile == truth.smile);
        estimator_gaze += usize::from(summary.gaze == truth.gaze);
        estimator_smile += usize::from(summary.smile == truth.smile);
        let action = ["enthusiastic", "neutral", "stimulating"][k % 3];
        cmd(
            &mut s,
            say(
                2 * k as u64 + 2,
                "Bene.",
                100,
                meta("feedback", Some(q), Some(action)),
            ),
            t,
            &mut log,
        );
    }
    let share = shown as f64 / samples as f64;
    assert!(
        (0.72..0.9).contains(&share),
        "drawn class in {share:.3} of the samples"
    );
    assert!(
        matched_gaze >= questions * 95 / 100,
        "gaze matched {matched_gaze}/{questions}"
    );
    assert!(
        matched_smile >= questions * 95 / 100,
        "smile matched {matched_smile}/{questions}"
    );
    assert!(
        estimator_gaze >= questions * 9 / 10,
        "estimator gaze {estimator_gaze}/{questions}"
    );
    assert!(
        estimator_smile >= questions * 9 / 10,
        "estimator smile {estimator_smile}/{questions}"
    );
    let classes: BTreeSet<Gaze> = s.truth().iter().map(|t| t.gaze).collect();
    assert!(classes.len() >= 3, "varied gaze classes: {classes:?}");
}

#[test]
fn answers_follow_the_reply_within_bounds_and_name_the_right_option() {
    let model = healthy();
    let scale = 10.0;
    let mut s = SimulatedPepper::new(&model, 5, scale, 0.0);
    let r = recipe();
    let mut t = ms_(0);
    let (mut rights, mut wrongs, mut silences) = (0, 0, 0);
    let n = 200;
    let mut id = 0;
    for k in 0..n {
        let q = k % 8;
        let question = &r.questions[q];
        let mut log = Vec::new();
        id += 1;
        cmd(
            &mut s,
            DaemonMessage::SetVocabulary {
                id,
                words: question.vocabulary(Language::It),
                word_spotting: k % 2 == 0,
            },
            t,
            &mut log,
        );
        id += 1;
        let qid = id;
        cmd(
            &mut s,
            say(
                qid,
                question.prompt(Language::It),
                100,
                meta("question", Some(q as u32), None),
            ),
            t,
            &mut log,
        );
        let truth = s.truth().last().cloned().expect("truth");
        let mean = model.response.delay_s.get(truth.hidden);
        let end = t + secs(
            (say_seconds(question.prompt(Language::It), 100) + MAX_DELAY_FACTOR * mean + 0.1)
                / scale,
        );
        run(&mut s, t, end, &mut log);
        t = end + ms_(1);
        let reply = replies(&log)
            .into_iter()
            .find(|x| x.1 == qid)
            .expect("question replied");
        let w = words(&log);
        // The answer, and perhaps its repeat when nobody reacted.
        assert!(w.len() <= 2, "{w:?}");
        if let [(a, _), (b, _)] = w.as_slice() {
            assert_eq!(b.saturating_sub(*a), secs(REACTION_WAIT_S / scale), "{w:?}");
        }
        match w.first() {
            None => silences += 1,
            Some((at, hyps)) => {
                assert!(*at >= reply.0, "answer before the question ended");
                let d = at.saturating_sub(reply.0).as_secs_f64() * scale;
                assert!(
                    d >= MIN_DELAY_S - 0.011 && d <= MAX_DELAY_FACTOR * mean + 0.011,
                    "delay {d} for mean {mean}"
                );
                let chosen = answer::match_answer(question, Language::It, hyps, 0.0);
                if truth.right {
                    assert_eq!(
                        chosen,
                        Some(question.correct),
                        "{hyps:?} should name the right option"
                    );
                    rights += 1;
                } else {
                    assert!(
                        chosen.is_some() && chosen != Some(question.correct),
                        "{hyps:?} should name a wrong option"
                    );
                    wrongs += 1;
                }
                let c = hyps[0].1;
                assert!((0.05..=0.99).contains(&c));
                assert!(s.truth().last().is_some_and(|tr| tr.answered));
            }
        }
        id += 1;
        cmd(
            &mut s,
            say(
                id,
                "Ok.",
                100,
                meta("feedback", Some(q as u32), Some("stimulating")),
            ),
            t,
            &mut log,
        );
    }
    assert!(
        rights > wrongs && wrongs > 0,
        "rights {rights} wrongs {wrongs}"
    );
    assert!(silences < n / 5, "silences {silences}");
}

#[test]
fn an_ignored_answer_is_said_again_once_and_ready_is_answered_yes() {
    let mut s = SimulatedPepper::new(&talkative(), 3, 1.0, 0.0);
    let mut log = Vec::new();
    cmd(
        &mut s,
        DaemonMessage::SetVocabulary {
            id: 1,
            words: answer::yes_no_vocabulary(Language::It),
            word_spotting: true,
        },
        ms_(0),
        &mut log,
    );
    cmd(
        &mut s,
        say(2, "Sei pronto?", 100, meta("ready", None, None)),
        ms_(0),
        &mut log,
    );
    run(&mut s, ms_(0), ms_(20_000), &mut log);
    let w = words(&log);
    assert_eq!(w.len(), 2, "said again once when nobody reacts: {w:?}");
    assert_eq!(
        answer::yes_no(Language::It, &w[0].1, 0.4),
        Some(true),
        "{w:?}"
    );
    let gap = w[1].0.saturating_sub(w[0].0).as_secs_f64();
    assert!((gap - REACTION_WAIT_S).abs() < 0.002, "{gap}");

    // A reaction in time: no repeat.
    let mut s = SimulatedPepper::new(&talkative(), 3, 1.0, 0.0);
    let mut log = Vec::new();
    cmd(
        &mut s,
        say(1, "Sei pronto?", 100, meta("ready", None, None)),
        ms_(0),
        &mut log,
    );
    let mut t = ms_(0);
    while words(&log).is_empty() {
        t += ms_(1);
        run(&mut s, t, t, &mut log);
        assert!(t < ms_(10_000));
    }
    cmd(
        &mut s,
        say(
            2,
            "Benissimo, cominciamo.",
            100,
            meta("instruction", None, None),
        ),
        t + ms_(500),
        &mut log,
    );
    run(&mut s, t + ms_(500), ms_(20_000), &mut log);
    assert_eq!(words(&log).len(), 1);
}

fn script(seed: u64) -> Vec<(Duration, ShimMessage)> {
    script_waiting(seed, 1500)
}

/// The script of [`script`], waiting `wait_ms` after each command.
fn script_waiting(seed: u64, wait_ms: u64) -> Vec<(Duration, ShimMessage)> {
    let r = recipe();
    let mut s = SimulatedPepper::new(&healthy(), seed, 5.0, 100.0);
    let mut log = Vec::new();
    let mut t = ms_(0);
    let mut id = 0;
    let next = |s: &mut SimulatedPepper, m: DaemonMessage, t: &mut Duration, log: &mut Vec<_>| {
        cmd(s, m, *t, log);
        let to = *t + ms_(wait_ms);
        run(s, *t, to, log);
        *t = to + ms_(1);
    };
    id += 1;
    next(
        &mut s,
        say(
            id,
            "Ciao! Io sono Pepper.",
            100,
            meta("greeting", None, None),
        ),
        &mut t,
        &mut log,
    );
    id += 1;
    next(
        &mut s,
        say(id, "Sei pronto?", 100, meta("ready", None, None)),
        &mut t,
        &mut log,
    );
    for q in 0..4 {
        id += 1;
        let question = &r.questions[q];
        next(
            &mut s,
            DaemonMessage::SetVocabulary {
                id,
                words: question.vocabulary(Language::It),
                word_spotting: true,
            },
            &mut t,
            &mut log,
        );
        id += 1;
        next(
            &mut s,
            DaemonMessage::Animate {
                id,
                animation: "animations/Stand/Gestures/Explain_1".into(),
                kind: AnimationKind::Path,
                meta: None,
            },
            &mut t,
            &mut log,
        );
        id += 1;
        next(
            &mut s,
            say(
                id,
                question.prompt(Language::It),
                110,
                meta("question", Some(q as u32), None),
            ),
            &mut t,
            &mut log,
        );
        id += 1;
        next(
            &mut s,
            say(
                id,
                "Bravo!",
                120,
                meta("feedback", Some(q as u32), Some("enthusiastic")),
            ),
            &mut t,
            &mut log,
        );
    }
    log
}

#[test]
fn an_injected_outage_fails_everything_until_naoqi_is_back_with_a_hello() {
    let faults = Faults {
        grammar: BTreeSet::from([2]),
        outage: Some(Outage::parse("instruction:2@0.5/2").unwrap()),
    };
    let mut s = SimulatedPepper::new(&talkative(), 3, 1.0, 0.0).with_faults(faults);
    let mut log = Vec::new();
    run(&mut s, ms_(0), ms_(0), &mut log);
    let vocab = |id| DaemonMessage::SetVocabulary {
        id,
        words: vec!["aglio".into()],
        word_spotting: false,
    };
    cmd(&mut s, vocab(1), ms_(0), &mut log);
    cmd(&mut s, vocab(2), ms_(0), &mut log);
    cmd(
        &mut s,
        say(3, "Prima frase.", 100, meta("instruction", None, None)),
        ms_(0),
        &mut log,
    );
    cmd(
        &mut s,
        say(
            4,
            "Seconda frase, piu lunga.",
            100,
            meta("instruction", None, None),
        ),
        ms_(0),
        &mut log,
    );
    run(&mut s, ms_(1), ms_(1700), &mut log);
    let code = |log: &[(Duration, ShimMessage)], want: u64| {
        log.iter().find_map(|(_, m)| match m {
            ShimMessage::Reply { id, ok, code, .. } if *id == want => Some((*ok, code.clone())),
            _ => None,
        })
    };
    assert_eq!(code(&log, 1), Some((true, None)));
    assert_eq!(code(&log, 2), Some((false, Some("grammar".into()))));
    assert_eq!(code(&log, 3), Some((true, None)));
    // The second utterance was cut half way: not executed.
    assert!(!s.naoqi_up());
    assert_eq!(code(&log, 4), Some((false, Some("naoqi_down".into()))));
    // While down: every command fails at once, no events, no hello.
    let before = log.len();
    cmd(
        &mut s,
        say(5, "Niente.", 100, meta("greeting", None, None)),
        ms_(1800),
        &mut log,
    );
    cmd(
        &mut s,
        DaemonMessage::Hello {
            protocol: PROTOCOL_VERSION,
            software: "d".into(),
        },
        ms_(1800),
        &mut log,
    );
    run(&mut s, ms_(1800), ms_(2200), &mut log);
    assert_eq!(code(&log, 5), Some((false, Some("naoqi_down".into()))));
    assert!(
        log[before..]
            .iter()
            .all(|(_, m)| matches!(m, ShimMessage::Reply { .. })),
        "only the reply while down"
    );
    // Back: a hello, events again; the utterance log says who said what.
    run(&mut s, ms_(2201), ms_(4500), &mut log);
    assert!(s.naoqi_up());
    assert!(log
        .iter()
        .any(|(_, m)| matches!(m, ShimMessage::Hello { .. })));
    let u = s.utterances();
    assert_eq!(u.len(), 2);
    assert!(u[0].completed && u[0].naoqi == 1);
    assert!(!u[1].completed && u[1].naoqi == 1);
    cmd(
        &mut s,
        say(6, "Di nuovo.", 100, meta("instruction", None, None)),
        ms_(4500),
        &mut log,
    );
    run(&mut s, ms_(4501), ms_(6000), &mut log);
    assert_eq!(code(&log, 6), Some((true, None)));
    assert_eq!(s.utterances()[2].naoqi, 2);
    assert_eq!(s.counters().outages, 1);
    assert!(Outage::parse("question:0").is_err() && Outage::parse("x@2").is_err());
}

#[test]
fn head_and_eyes_are_published_apart_and_add_up_to_the_look() {
    let mut rng = Rng::seeded(4);
    for g in Gaze::ALL.iter().copied() {
        let (cy, cp) = gaze_center(g);
        let n = 2000;
        let (mut hy, mut hp, mut sy, mut sp) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let (h, e) = gaze_reading(&mut rng, g, [1.0, -1.0, 1.0, -1.0]);
            hy += h[0];
            hp += -h[1];
            sy += h[0] + e[0];
            sp += -(h[1] + e[1]);
        }
        let n = n as f64;
        // The head does most of the turn, not all of it; the sum is the look.
        if cy != 0.0 {
            assert!(
                (hy / n / cy - 0.725).abs() < 0.05,
                "{g}: head share {}",
                hy / n / cy
            );
        }
        if cp != 0.0 {
            assert!(
                (hp / n / cp - 0.725).abs() < 0.05,
                "{g}: head share {}",
                hp / n / cp
            );
        }
        assert!(
            (sy / n - cy).abs() < 0.01 && (sp / n - cp).abs() < 0.01,
            "{g}"
        );
    }
}

#[test]
fn same_seed_same_event_stream() {
    let a = script(42);
    assert!(a.len() > 200, "{} messages", a.len());
    assert_eq!(a, script(42));
    assert_ne!(a, script(43));
}

#[test]
fn the_persons_answers_do_not_depend_on_how_many_frames_were_sent() {
    // Over a network the number of perception frames between two
    // commands depends on the wall clock; what the person does must not.
    let (a, b) = (script_waiting(42, 1500), script_waiting(42, 2300));
    let frames = |l: &[(Duration, ShimMessage)]| {
        l.iter()
            .filter(|(_, m)| matches!(m, ShimMessage::Event { key, .. } if key == "FaceDetected"))
            .count()
    };
    assert!(
        frames(&b) > frames(&a) + 100,
        "{} {}",
        frames(&a),
        frames(&b)
    );
    // (Each answer is raised twice, as NAOqi does; the copy can fall
    // after the end of a short wait.)
    let heard = |l: &[(Duration, ShimMessage)]| -> Vec<Vec<(String, f32)>> {
        let mut v: Vec<_> = words(l).into_iter().map(|(_, w)| w).collect();
        v.dedup();
        v
    };
    assert!(heard(&a).len() >= 4, "{:?}", heard(&a));
    assert_eq!(heard(&a), heard(&b));
    assert_ne!(heard(&a), heard(&script_waiting(43, 1500)));
}

#[test]
fn hidden_engagement_moves_per_the_transition_table() {
    let model = healthy();
    let mut s = SimulatedPepper::new(&model, 9, 1.0, 0.0);
    let mut id = 0;
    let n = 60_000;
    for k in 0..n {
        // Empty utterances take no time, so nothing else runs.
        id += 1;
        let _ = s.on_command(
            &say(id, "", 100, meta("question", Some((k % 8) as u32), None)),
            ms_(0),
        );
        id += 1;
        let action = Action::ALL[k % 3];
        let _ = s.on_command(
            &say(
                id,
                "",
                100,
                meta("feedback", Some((k % 8) as u32), Some(action.label())),
            ),
            ms_(0),
        );
    }
    let tr = s.truth();
    assert_eq!(tr.len(), n);
    let mut counts = [[[0usize; 3]; 3]; 3];
    for w in tr.windows(2) {
        let a = w[0].action_after.expect("feedback recorded");
        counts[w[0].hidden.index()][a.index()][w[1].hidden.index()] += 1;
    }
    let mut checked = 0;
    for e in Engagement::ALL {
        for a in Action::ALL {
            let c = counts[e.index()][a.index()];
            let total: usize = c.iter().sum();
            if total < 150 {
                continue;
            }
            checked += 1;
            let d = model.transitions.at(*e).get(*a);
            for (next, p) in [(0, d.low), (1, d.medium), (2, d.high)] {
                let f = c[next] as f64 / total as f64;
                let tol = 3.5 * (p * (1.0 - p) / total as f64).sqrt() + 0.005;
                assert!(
                    (f - p).abs() <= tol,
                    "{e} --{a}--> {next}: {f:.3} vs {p} (n {total})"
                );
            }
        }
    }
    assert!(
        checked >= 6,
        "only {checked} (level, action) pairs seen often enough"
    );

    // A new greeting starts a new session from the initial distribution.
    let mut s = SimulatedPepper::new(&model, 10, 1.0, 0.0);
    let mut firsts = [0usize; 3];
    let sessions = 4000;
    for k in 0..sessions {
        let _ = s.on_command(&say(3 * k, "", 100, meta("greeting", None, None)), ms_(0));
        let _ = s.on_command(
            &say(3 * k + 1, "", 100, meta("question", Some(0), None)),
            ms_(0),
        );
        let _ = s.on_command(
            &say(
                3 * k + 2,
                "",
                100,
                meta("feedback", Some(0), Some("neutral")),
            ),
            ms_(0),
        );
    }
    for t in s.truth() {
        firsts[t.hidden.index()] += 1;
    }
    assert_eq!(
        s.truth().last().map(|t| t.session),
        Some(sessions as u32 - 1)
    );
    for (i, p) in [model.initial.low, model.initial.medium, model.initial.high]
        .into_iter()
        .enumerate()
    {
        let f = firsts[i] as f64 / sessions as f64;
        assert!((f - p).abs() < 0.03, "initial {i}: {f} vs {p}");
    }
}

#[test]
fn malformed_or_unexpected_commands_never_panic_and_all_get_replies() {
    let mut s = SimulatedPepper::new(&healthy(), 77, 3.0, 0.0);
    s.set_missing_animations(["animations/Stand/Gestures/Gone_1".to_string()]);
    let mut rng = Rng::seeded(1234);
    let stages = [
        "question", "feedback", "ready", "goodbye", "greeting", "resumed", "", "zzz",
    ];
    let recipes = [
        Some(RECIPE.to_string()),
        Some("no-such-recipe".into()),
        Some(String::new()),
        None,
    ];
    let mut ids = Vec::new();
    let mut t = ms_(0);
    let mut log = Vec::new();
    for id in 0..3000u64 {
        let m = match rng.below(8) {
            0..=2 => {
                let meta = (rng.below(5) > 0).then(|| Meta {
                    stage: stages[rng.below(stages.len() as u32) as usize].into(),
                    question: [None, Some(0), Some(7), Some(99), Some(u32::MAX)]
                        [rng.below(5) as usize],
                    action: [None, Some("neutral".to_string()), Some("bogus".into())]
                        [rng.below(3) as usize]
                        .clone(),
                    recipe: recipes[rng.below(4) as usize].clone(),
                });
                DaemonMessage::Say {
                    id,
                    text: ["", "ciao", "\\vol=90\\ Brava!", "\\\\\\", &"x".repeat(4000)]
                        [rng.below(5) as usize]
                        .into(),
                    volume: rng.below(256) as u8,
                    speed: [0, 50, 100, 400, u16::MAX][rng.below(5) as usize],
                    pitch: rng.below(65536) as u16,
                    meta,
                }
            }
            3 => DaemonMessage::SetVocabulary {
                id,
                words: (0..rng.below(4)).map(|i| format!("w{i}")).collect(),
                word_spotting: rng.chance(0.5),
            },
            4 => DaemonMessage::StopAll { id },
            5 => match rng.below(4) {
                0 => DaemonMessage::Tablet {
                    id,
                    text: rng.chance(0.5).then(|| "a\nb".into()),
                    image: None,
                    options: vec!["x".into()],
                },
                1 => DaemonMessage::SetLanguage {
                    id,
                    language: ["Italian", "English", "Klingon", ""][rng.below(4) as usize].into(),
                },
                2 => DaemonMessage::CheckAnimations {
                    id,
                    paths: vec!["animations/Stand/Gestures/Gone_1".into(), String::new()],
                },
                _ => DaemonMessage::Session {
                    id,
                    active: rng.chance(0.5),
                },
            },
            6 => DaemonMessage::Animate {
                id,
                animation: ["", "animations/Stand/Gestures/Gone_1"][rng.below(2) as usize].into(),
                kind: AnimationKind::Tag,
                meta: None,
            },
            _ => {
                if rng.chance(0.5) {
                    DaemonMessage::Hello {
                        protocol: rng.below(3),
                        software: "d".into(),
                    }
                } else {
                    DaemonMessage::Heartbeat { seq: id, ts: -1.0 }
                }
            }
        };
        if m.id().is_some() {
            ids.push(id);
        }
        // Time jitters, sometimes backwards.
        t = if rng.chance(0.1) {
            t.saturating_sub(ms_(50))
        } else {
            t + ms_(u64::from(rng.below(400)))
        };
        cmd(&mut s, m, t, &mut log);
        if rng.chance(0.3) {
            for m in s.tick(t) {
                log.push((t, m));
            }
        }
    }
    // Long enough for the longest utterance (4000 characters at speed 50).
    for m in s.tick(t + Duration::from_secs(3600)) {
        log.push((t, m));
    }
    // Random bytes through the decoder, as the shell does.
    let mut other = SimulatedPepper::new(&healthy(), 78, 1.0, 0.0);
    for _ in 0..2000 {
        let n = rng.below(64) as usize;
        let b: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
        if let Ok(m) = crate::wire::decode_daemon(&b) {
            let _ = other.on_command(&m, t);
        }
    }
    let mut replied: BTreeMap<u64, usize> = BTreeMap::new();
    for (_, m) in &log {
        if let ShimMessage::Reply { id, .. } = m {
            *replied.entry(*id).or_default() += 1;
        }
    }
    for id in ids {
        assert_eq!(replied.get(&id), Some(&1), "command {id}");
    }
    assert!(s.counters().unexpected > 0);
    assert!(s.counters().missing_animations_run > 0);
}

#[test]
fn language_is_set_once_and_missing_animations_are_reported() {
    let mut s = SimulatedPepper::new(&talkative(), 3, 10.0, 0.0);
    s.set_missing_animations(["animations/Stand/Gestures/Gone_1".to_string()]);
    let mut log = Vec::new();
    cmd(
        &mut s,
        DaemonMessage::SetLanguage {
            id: 1,
            language: "English".into(),
        },
        ms_(0),
        &mut log,
    );
    cmd(
        &mut s,
        DaemonMessage::SetLanguage {
            id: 2,
            language: "Klingon".into(),
        },
        ms_(1),
        &mut log,
    );
    cmd(
        &mut s,
        DaemonMessage::CheckAnimations {
            id: 3,
            paths: vec![
                "animations/Stand/Gestures/Hey_1".into(),
                "animations/Stand/Gestures/Gone_1".into(),
            ],
        },
        ms_(2),
        &mut log,
    );
    cmd(
        &mut s,
        DaemonMessage::Animate {
            id: 4,
            animation: "animations/Stand/Gestures/Gone_1".into(),
            kind: AnimationKind::Path,
            meta: None,
        },
        ms_(3),
        &mut log,
    );
    cmd(
        &mut s,
        say(5, "Are you ready?", 100, meta("ready", None, None)),
        ms_(4),
        &mut log,
    );
    run(&mut s, ms_(5), ms_(5000), &mut log);
    let reply = |i: u64| {
        log.iter()
            .find_map(|(_, m)| match m {
                ShimMessage::Reply {
                    id,
                    ok,
                    code,
                    missing,
                    ..
                } if *id == i => Some((*ok, code.clone(), missing.clone())),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no reply to {i}"))
    };
    assert!(reply(1).0);
    assert!(!reply(2).0);
    assert_eq!(reply(2).1.as_deref(), Some("failed"));
    assert_eq!(
        reply(3),
        (
            true,
            None,
            vec!["animations/Stand/Gestures/Gone_1".to_string()]
        )
    );
    assert!(!reply(4).0);
    assert_eq!(s.counters().missing_animations_run, 1);
    // The ready question is answered in the language set (English), not
    // the Italian a say without set_language falls back to.
    let w = words(&log);
    assert!(
        !w.is_empty() && w.iter().all(|x| x.1[0].0 == "yes"),
        "{w:?}"
    );
    assert_eq!(s.counters().unexpected, 1, "only the Klingon language");
}

#[test]
fn naoqi_layouts() {
    let mut s = SimulatedPepper::new(&talkative(), 2, 1.0, 1_700_000_000.25);
    let mut log = Vec::new();
    run(&mut s, ms_(0), ms_(500), &mut log);
    let keys: Vec<&str> = log
        .iter()
        .filter_map(|(_, m)| match m {
            ShimMessage::Event { key, .. } => Some(key.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(keys[0], "PeoplePerception/JustArrived");
    assert!(keys.contains(&"PeoplePerception/PeopleList"));
    let face = log.iter().find_map(|(_, m)| match m {
        ShimMessage::Event { key, value, ts }
            if key == "FaceDetected" && value.as_array().is_some_and(|a| !a.is_empty()) =>
        {
            Some((value.clone(), *ts))
        }
        _ => None,
    });
    let (face, ts) = face.expect("a face");
    let a = face.as_array().expect("array");
    assert_eq!(a.len(), 5);
    assert_eq!(
        a[0].as_array().map(|t| t[0].as_i64()),
        Some(Some(ts.floor() as i64))
    );
    let infos = a[1].as_array().expect("faces and reco info");
    assert_eq!(infos.len(), 2, "one FaceInfo then TimeFilteredRecoInfo");
    let fi = infos[0].as_array().expect("FaceInfo");
    assert_eq!(fi[0].as_array().map(|v| v.len()), Some(5));
    assert_eq!(fi[1].as_array().map(|v| v.len()), Some(9));
    // Gaze only during a question.
    assert!(!keys.iter().any(|k| k.ends_with("GazeDirection")));
    assert!(matches!(
        SimulatedPepper::hello(),
        ShimMessage::Hello {
            protocol: PROTOCOL_VERSION,
            ..
        }
    ));
    assert_eq!(
        spoken_text("\\vol=90\\ \\rspd=110\\ Bravissimo!"),
        "Bravissimo!"
    );
}
