//! The cooking game as a pure state machine: the paper's five stages
//! (introduction, recipe instruction, questions, answer state with the
//! adaptive feedback, ending feedback) driven by inputs and time, producing
//! robot commands and session records. No sockets, clocks or files: the
//! daemon and the tests drive it tick by tick.
//!
//! # Flow
//!
//! ```text
//! greeting -> "ready?" (yes/no by voice; asked twice) -> instruction (each
//! ingredient and weight, tablet) -> 8 x [question (vocabulary set,
//! perception window opens) -> listen (answer by voice; silence: repeat
//! once, then wrong) -> decide (perception summary + answer -> State ->
//! greedy action of the profile's Q-table) -> feedback voiced by the
//! personality] -> ending (score) -> goodbye
//! ```
//!
//! Every robot command has an id; the game waits for the reply of the
//! utterance it is speaking (or `command_timeout`) before the next step.
//! When the robot is lost (the shim stops heartbeating) the game pauses; when
//! it is back it says so and repeats the interrupted step; after
//! `pause_timeout` it ends the session cleanly.

use crate::answer;
use crate::engagement::EngagementParams;
use crate::model::{Action, Answer, Engagement, State};
use crate::perception::{self, Perception};
use crate::personality::{Personality, PersonalityProfile, PhrasePicker, Rendered, Stage};
use crate::qtable::QTable;
use crate::recipe::{Language, Recipe};
use crate::rng::Rng;
use crate::session::{AnswerRecord, Record, StateRecord};
use crate::wire::{AnimationKind, DaemonMessage, Meta};
use std::time::Duration;

/// Which user profile (and so which Q-table) a session uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    Healthy,
    Mci,
}

impl Profile {
    pub const ALL: [Profile; 2] = [Profile::Healthy, Profile::Mci];

    pub fn label(self) -> &'static str {
        match self {
            Profile::Healthy => "healthy",
            Profile::Mci => "mci",
        }
    }

    pub fn from_label(s: &str) -> Option<Profile> {
        Profile::ALL
            .into_iter()
            .find(|p| p.label().eq_ignore_ascii_case(s.trim()))
    }
}

/// What a session is, fixed at its start.
#[derive(Debug, Clone)]
pub struct Setup {
    pub session_id: String,
    pub personality: Personality,
    pub profile: Profile,
    pub recipe: Recipe,
    pub language: Language,
    pub seed: u64,
    /// Whether the robot has a tablet (the shim's hello said so).
    pub tablet: bool,
}

/// Timeouts and thresholds (already divided by the time scale).
#[derive(Debug, Clone)]
pub struct Timing {
    pub answer_timeout: Duration,
    pub ready_timeout: Duration,
    pub command_timeout: Duration,
    pub pause_timeout: Duration,
    pub repeat_on_timeout: bool,
    pub min_confidence: f32,
    pub tablet: bool,
    pub word_spotting: bool,
}

/// Everything a step may read: time, perception, the policy in force.
pub struct Ctx<'a> {
    pub now: Duration,
    /// Wall-clock seconds since the Unix epoch (for records only).
    pub wall: f64,
    pub perception: &'a mut Perception,
    pub table: &'a QTable,
    pub personality: &'a PersonalityProfile,
    pub engagement: &'a EngagementParams,
}

/// What the game asks the shell to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    Send(DaemonMessage),
    Record(Box<Record>),
}

/// A decision taken after an answer (also in the `question` record).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub question: usize,
    pub state: State,
    pub q_values: [f32; 3],
    pub action: Action,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Greeting,
    AskReady {
        attempt: u8,
    },
    ListenReady {
        attempt: u8,
        until: Option<Duration>,
    },
    Instruction {
        step: usize,
    },
    Ask {
        q: usize,
        attempt: u8,
    },
    Listen {
        q: usize,
        attempt: u8,
        until: Option<Duration>,
    },
    Ending {
        step: u8,
    },
    Finish {
        reason: &'static str,
    },
    Done,
}

#[derive(Debug, Clone)]
struct Wait {
    id: u64,
    deadline: Duration,
    /// The phase to go back to if the robot is lost before the reply.
    resume: Phase,
}

/// One game session.
pub struct Game {
    setup: Setup,
    timing: Timing,
    phase: Phase,
    waiting: Option<Wait>,
    next_id: u64,
    picker: PhrasePicker,
    rng: Rng,
    prev_level: Engagement,
    score: u32,
    asked_at: Duration,
    listen_from: Duration,
    paused_since: Option<Duration>,
    started: Duration,
    decisions: Vec<Decision>,
    timeouts: u32,
    /// Whether `session` and `set_language` went out since the robot was
    /// last connected.
    robot_taken: bool,
    out: Vec<Effect>,
}

impl Game {
    /// Starts a session: the `start` record and the greeting come on the first tick.
    pub fn new(setup: Setup, timing: Timing, ctx: &mut Ctx) -> Game {
        let mut g = Game {
            rng: Rng::seeded(setup.seed),
            prev_level: ctx.engagement.initial_level,
            setup,
            timing,
            phase: Phase::Greeting,
            waiting: None,
            next_id: 1,
            picker: PhrasePicker::default(),
            score: 0,
            asked_at: ctx.now,
            listen_from: ctx.now,
            paused_since: None,
            started: ctx.now,
            decisions: Vec::new(),
            timeouts: 0,
            robot_taken: false,
            out: Vec::new(),
        };
        g.out.push(Effect::Record(Box::new(Record::Start {
            session: g.setup.session_id.clone(),
            at: ctx.wall,
            personality: g.setup.personality.label().to_string(),
            profile: g.setup.profile.label().to_string(),
            recipe: g.setup.recipe.id.clone(),
            language: g.setup.language.code().to_string(),
            qtable_crc32: format!("{:08x}", ctx.table.checksum()),
            qtable_source: ctx.table.provenance.user_model.clone(),
            sar_adapt_version: crate::VERSION.to_string(),
        })));
        g
    }

    /// Whether the session has ended.
    pub fn finished(&self) -> bool {
        self.phase == Phase::Done
    }

    /// Whether the game is paused because the robot is lost.
    pub fn paused(&self) -> bool {
        self.paused_since.is_some()
    }

    /// The decisions taken so far.
    pub fn decisions(&self) -> &[Decision] {
        &self.decisions
    }

    /// Questions answered right so far.
    pub fn score(&self) -> u32 {
        self.score
    }

    /// Command timeouts so far.
    pub fn timeouts(&self) -> u32 {
        self.timeouts
    }

    /// A short description of where the game is, for STATUS= and logs.
    pub fn status(&self) -> String {
        let p = match &self.phase {
            Phase::Greeting | Phase::AskReady { .. } | Phase::ListenReady { .. } => {
                "introduction".to_string()
            }
            Phase::Instruction { .. } => "recipe instruction".to_string(),
            Phase::Ask { q, .. } | Phase::Listen { q, .. } => {
                format!("question {}/{}", q + 1, self.total())
            }
            Phase::Ending { .. } | Phase::Finish { .. } => "ending".to_string(),
            Phase::Done => "done".to_string(),
        };
        if self.paused() {
            format!("{p} (paused: robot lost)")
        } else {
            p
        }
    }

    fn total(&self) -> usize {
        self.setup.recipe.questions.len()
    }

    fn effects(&mut self) -> Vec<Effect> {
        std::mem::take(&mut self.out)
    }

    fn id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    fn meta(&self, stage: &str, q: Option<usize>, action: Option<Action>) -> Option<Meta> {
        Some(Meta {
            stage: stage.to_string(),
            question: q.map(|q| q as u32),
            action: action.map(|a| a.label().to_string()),
            recipe: Some(self.setup.recipe.id.clone()),
        })
    }

    /// Sends an utterance (and its animation) and waits for the speech to end.
    fn speak(&mut self, ctx: &Ctx, r: Rendered, meta: Option<Meta>, resume: Phase) {
        if let Some(anim) = r.animation.clone() {
            let id = self.id();
            let kind = if anim.starts_with("animations/") {
                AnimationKind::Path
            } else {
                AnimationKind::Tag
            };
            self.out.push(Effect::Send(DaemonMessage::Animate {
                id,
                animation: anim,
                kind,
                meta: meta.clone(),
            }));
        }
        let id = self.id();
        self.out.push(Effect::Send(DaemonMessage::Say {
            id,
            text: r.text,
            volume: r.voice.volume,
            speed: r.voice.speed,
            pitch: r.voice.pitch,
            meta,
        }));
        self.waiting = Some(Wait {
            id,
            deadline: ctx.now + self.timing.command_timeout,
            resume,
        });
    }

    fn stage(&mut self, ctx: &Ctx, stage: Stage, vars: &[(&str, String)]) -> Rendered {
        let draw = self.rng.next_u64();
        ctx.personality
            .stage(stage, self.setup.language, vars, &mut self.picker, draw)
    }

    fn vocabulary(&mut self, words: Vec<String>) {
        let id = self.id();
        self.out.push(Effect::Send(DaemonMessage::SetVocabulary {
            id,
            words,
            word_spotting: self.timing.word_spotting,
        }));
    }

    /// The robot is taken over for the session (and the session's language
    /// set): at the start, before the greeting, and after every resume,
    /// since NAOqi may have restarted in between. The shim runs every later
    /// command after these.
    fn take_robot(&mut self) {
        self.robot_taken = true;
        let id = self.id();
        self.out
            .push(Effect::Send(DaemonMessage::Session { id, active: true }));
        let id = self.id();
        self.out.push(Effect::Send(DaemonMessage::SetLanguage {
            id,
            language: self.setup.language.naoqi_name().to_string(),
        }));
    }

    /// `text` (a title or a question) and its `options` on the tablet page.
    fn tablet(&mut self, text: String, options: Vec<String>) {
        if self.timing.tablet && self.setup.tablet {
            let id = self.id();
            self.out.push(Effect::Send(DaemonMessage::Tablet {
                id,
                text: Some(text),
                image: None,
                options,
            }));
        }
    }

    /// A reply from the robot.
    pub fn on_reply(&mut self, id: u64, _ok: bool) {
        if self.waiting.as_ref().map(|w| w.id) == Some(id) {
            self.waiting = None;
        }
    }

    /// The link to the robot came up or went down.
    pub fn on_link(&mut self, up: bool, ctx: &mut Ctx) -> Vec<Effect> {
        if self.phase == Phase::Done {
            return self.effects();
        }
        if !up && self.paused_since.is_none() {
            self.paused_since = Some(ctx.now);
            self.robot_taken = false;
            if let Some(w) = self.waiting.take() {
                self.phase = w.resume;
            }
            self.phase = match std::mem::replace(&mut self.phase, Phase::Done) {
                Phase::Listen { q, attempt, .. } => Phase::Ask { q, attempt },
                Phase::ListenReady { attempt, .. } => Phase::AskReady { attempt },
                p => p,
            };
        } else if up && self.paused_since.is_some() {
            self.paused_since = None;
            self.take_robot();
            let r = self.stage(ctx, Stage::Resumed, &[]);
            let resume = self.phase.clone();
            let meta = self.meta("resumed", None, None);
            self.speak(ctx, r, meta, resume);
        }
        self.effects()
    }

    /// Words recognised (WordRecognized hypotheses, best first).
    pub fn on_words(&mut self, hyps: &[(String, f32)], ctx: &mut Ctx) -> Vec<Effect> {
        if self.paused() {
            return self.effects();
        }
        match self.phase.clone() {
            Phase::ListenReady { .. } => {
                match answer::yes_no(self.setup.language, hyps, self.timing.min_confidence) {
                    Some(true) => self.phase = Phase::Instruction { step: 0 },
                    Some(false) => {
                        self.goodbye_before_start(ctx, "not_ready");
                    }
                    None => {}
                }
            }
            Phase::Listen { q, attempt, .. } => {
                let Some(question) = self.setup.recipe.questions.get(q) else {
                    return self.effects();
                };
                if let Some(opt) = answer::match_answer(
                    question,
                    self.setup.language,
                    hyps,
                    self.timing.min_confidence,
                ) {
                    let heard = hyps
                        .iter()
                        .find(|(_, c)| *c >= self.timing.min_confidence)
                        .cloned();
                    self.decide(ctx, q, Some(opt), heard, attempt as u32 + 1, false);
                }
            }
            _ => {}
        }
        self.advance(ctx);
        self.effects()
    }

    /// The user is not ready (or did not answer): say goodbye, then end.
    fn goodbye_before_start(&mut self, ctx: &Ctx, reason: &'static str) {
        let r = self.stage(ctx, Stage::NotReadyGoodbye, &[]);
        let meta = self.meta("not_ready", None, None);
        self.speak(ctx, r, meta, Phase::Finish { reason });
        self.phase = Phase::Finish { reason };
    }

    /// Stops the session now (SIGTERM): stop speaking, write the end.
    pub fn stop(&mut self, ctx: &mut Ctx) -> Vec<Effect> {
        if self.phase != Phase::Done {
            let id = self.id();
            self.out.push(Effect::Send(DaemonMessage::StopAll { id }));
            self.end(ctx, "stopped");
        }
        self.effects()
    }

    fn end(&mut self, ctx: &Ctx, reason: &str) {
        self.waiting = None;
        self.phase = Phase::Done;
        // The robot goes back to how it was before the session.
        let id = self.id();
        self.out
            .push(Effect::Send(DaemonMessage::Session { id, active: false }));
        self.out.push(Effect::Record(Box::new(Record::End {
            session: self.setup.session_id.clone(),
            at: ctx.wall,
            reason: reason.to_string(),
            score: self.score,
            questions: self.decisions.len() as u32,
            duration_s: (ctx.now.saturating_sub(self.started)).as_secs_f64(),
        })));
    }

    /// Advances time.
    pub fn tick(&mut self, ctx: &mut Ctx) -> Vec<Effect> {
        if let Some(since) = self.paused_since {
            if ctx.now.saturating_sub(since) >= self.timing.pause_timeout {
                self.end(ctx, "robot_lost");
            }
            return self.effects();
        }
        if let Some(w) = &self.waiting {
            if ctx.now >= w.deadline {
                self.timeouts += 1;
                self.waiting = None;
            }
        }
        match self.phase.clone() {
            Phase::ListenReady {
                attempt,
                until: Some(until),
            } if ctx.now >= until && self.waiting.is_none() => {
                if attempt == 0 {
                    self.phase = Phase::AskReady { attempt: 1 };
                } else {
                    self.goodbye_before_start(ctx, "no_answer");
                }
            }
            Phase::Listen {
                q,
                attempt,
                until: Some(until),
            } if ctx.now >= until && self.waiting.is_none() => {
                if attempt == 0 && self.timing.repeat_on_timeout {
                    self.phase = Phase::Ask { q, attempt: 1 };
                } else {
                    self.decide(ctx, q, None, None, attempt as u32 + 1, true);
                }
            }
            _ => {}
        }
        self.advance(ctx);
        self.effects()
    }

    /// Runs the next step if the robot is idle.
    fn advance(&mut self, ctx: &mut Ctx) {
        if self.waiting.is_some() || self.paused() {
            return;
        }
        let lang = self.setup.language;
        match self.phase.clone() {
            Phase::Greeting => {
                if !self.robot_taken {
                    self.take_robot();
                }
                let r = self.stage(ctx, Stage::Greeting, &[]);
                let meta = self.meta("greeting", None, None);
                self.speak(ctx, r, meta, Phase::Greeting);
                self.phase = Phase::AskReady { attempt: 0 };
            }
            Phase::AskReady { attempt } => {
                self.vocabulary(answer::yes_no_vocabulary(lang));
                let r = self.stage(ctx, Stage::AskReady, &[]);
                let meta = self.meta("ready", None, None);
                self.speak(ctx, r, meta, Phase::AskReady { attempt });
                self.phase = Phase::ListenReady {
                    attempt,
                    until: None,
                };
            }
            Phase::ListenReady {
                attempt,
                until: None,
            } => {
                self.phase = Phase::ListenReady {
                    attempt,
                    until: Some(ctx.now + self.timing.ready_timeout),
                };
            }
            Phase::Instruction { step } => {
                let n = self.setup.recipe.ingredients.len();
                if step == 0 {
                    let list: Vec<String> = self
                        .setup
                        .recipe
                        .ingredients
                        .iter()
                        .map(|i| {
                            format!(
                                "{}: {}",
                                i.name(lang),
                                crate::recipe::grams_text(lang, i.grams)
                            )
                        })
                        .collect();
                    let title = self.setup.recipe.title(lang).to_string();
                    self.tablet(title.clone(), list);
                    let r = self.stage(ctx, Stage::InstructionIntro, &[("title", title)]);
                    let meta = self.meta("instruction", None, None);
                    self.speak(ctx, r, meta, Phase::Instruction { step });
                    self.phase = Phase::Instruction { step: 1 };
                } else if step <= n {
                    let ing = &self.setup.recipe.ingredients[step - 1];
                    let vars = [
                        ("name", ing.name(lang).to_string()),
                        ("grams", ing.grams.to_string()),
                    ];
                    let r = self.stage(ctx, Stage::Ingredient, &vars);
                    let meta = self.meta("instruction", None, None);
                    self.speak(ctx, r, meta, Phase::Instruction { step });
                    self.phase = Phase::Instruction { step: step + 1 };
                } else {
                    self.phase = Phase::Ask { q: 0, attempt: 0 };
                    self.advance(ctx);
                }
            }
            Phase::Ask { q, attempt } => {
                let Some(question) = self.setup.recipe.questions.get(q).cloned() else {
                    self.phase = Phase::Ending { step: 0 };
                    return self.advance(ctx);
                };
                self.vocabulary(question.vocabulary(lang));
                if attempt == 0 {
                    ctx.perception.begin_window(ctx.now);
                    self.asked_at = ctx.now;
                }
                let options = question.options(lang);
                self.tablet(question.prompt(lang).to_string(), options.clone());
                let stage = if attempt == 0 {
                    Stage::QuestionIntro
                } else {
                    Stage::RepeatQuestion
                };
                let intro = self.stage(
                    ctx,
                    stage,
                    &[
                        ("n", (q + 1).to_string()),
                        ("total", self.total().to_string()),
                    ],
                );
                let or = match lang {
                    Language::It => "oppure",
                    Language::En => "or",
                };
                let opts = match options.split_last() {
                    Some((last, rest)) if !rest.is_empty() => {
                        format!("{} {or} {last}", rest.join(", "))
                    }
                    _ => options.join(", "),
                };
                let text = format!("{} {} {}?", intro.text, question.prompt(lang), opts);
                let r = Rendered { text, ..intro };
                let meta = self.meta("question", Some(q), None);
                self.speak(ctx, r, meta, Phase::Ask { q, attempt });
                self.phase = Phase::Listen {
                    q,
                    attempt,
                    until: None,
                };
            }
            Phase::Listen {
                q,
                attempt,
                until: None,
            } => {
                self.listen_from = ctx.now;
                self.phase = Phase::Listen {
                    q,
                    attempt,
                    until: Some(ctx.now + self.timing.answer_timeout),
                };
            }
            Phase::Ending { step: 0 } => {
                let vars = [
                    ("score", self.score.to_string()),
                    ("total", self.total().to_string()),
                ];
                let r = self.stage(ctx, Stage::Ending, &vars);
                let meta = self.meta("ending", None, None);
                self.speak(ctx, r, meta, Phase::Ending { step: 0 });
                self.phase = Phase::Ending { step: 1 };
            }
            Phase::Ending { .. } => {
                let r = self.stage(ctx, Stage::ThanksGoodbye, &[]);
                let meta = self.meta("goodbye", None, None);
                self.speak(ctx, r, meta, Phase::Ending { step: 1 });
                self.phase = Phase::Finish {
                    reason: "completed",
                };
            }
            Phase::Finish { reason } => self.end(ctx, reason),
            Phase::ListenReady { .. } | Phase::Listen { .. } | Phase::Done => {}
        }
    }

    /// The answer state: perception + answer -> State -> greedy action ->
    /// feedback voiced by the personality, and the question record.
    fn decide(
        &mut self,
        ctx: &mut Ctx,
        q: usize,
        option: Option<usize>,
        heard: Option<(String, f32)>,
        asked: u32,
        timed_out: bool,
    ) {
        let Some(question) = self.setup.recipe.questions.get(q).cloned() else {
            return;
        };
        let right = option == Some(question.correct);
        let summary = ctx.perception.end_window(ctx.now);
        let answer = if right { Answer::Right } else { Answer::Wrong };
        let obs = perception::observation(&summary, answer);
        let state = ctx.engagement.state(obs, self.prev_level);
        let q_values = ctx.table.q(state);
        let action = ctx.table.greedy(state);
        self.prev_level = state.engagement;
        if right {
            self.score += 1;
        }
        let draw = self.rng.next_u64();
        let r =
            ctx.personality
                .feedback(action, right, self.setup.language, &mut self.picker, draw);
        let phrase_id = r.phrase_id.clone();
        let meta = self.meta("feedback", Some(q), Some(action));
        let next = if q + 1 < self.total() {
            Phase::Ask {
                q: q + 1,
                attempt: 0,
            }
        } else {
            Phase::Ending { step: 0 }
        };
        self.speak(ctx, r, meta, next.clone());
        self.phase = next;
        self.decisions.push(Decision {
            question: q,
            state,
            q_values,
            action,
        });
        self.out.push(Effect::Record(Box::new(Record::Question {
            session: self.setup.session_id.clone(),
            at: ctx.wall,
            index: q,
            kind: format!("{:?}", question.kind).to_lowercase(),
            perception: summary,
            state: StateRecord {
                gaze: state.gaze.label().into(),
                smile: state.smile.label().into(),
                answer: state.answer.label().into(),
                engagement: state.engagement.label().into(),
                index: state.index(),
            },
            q_values,
            action: action.label().into(),
            phrase_id,
            answer: AnswerRecord {
                option,
                correct_option: question.correct,
                right,
                heard: heard.as_ref().map(|h| h.0.clone()),
                confidence: heard.map(|h| h.1),
                asked,
                timed_out,
            },
            response_time_s: ctx.now.saturating_sub(self.listen_from).as_secs_f64(),
            qtable_crc32: format!("{:08x}", ctx.table.checksum()),
        })));
    }
}
