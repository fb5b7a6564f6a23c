//! The simulated Pepper: a stand-in for the Python NAOqi shim, with a
//! simulated person in front of the robot, so that the daemon, the game and
//! the learned policy can be run end to end on a laptop and in tests.
//!
//! This module is the pure core ([`SimulatedPepper`]): it is handed the daemon's
//! commands and the time, and returns exactly what the shim would send
//! (replies, ALMemory events, hello). It never reads a clock, touches a
//! socket or a file (except loading the recipes the daemon names), and all
//! its randomness comes from one seeded [`Rng`], so a seed and a command
//! script give the same event stream every time. [`shell`] puts it on the
//! two ZeroMQ pipes of [`crate::wire`].
//!
//! Its `impl` is split by job: this file holds the type, its public face
//! and the command dispatch; `schedule.rs` the scaled time and the agenda
//! of timed jobs; `speech.rs` the robot (replies, the speech queue,
//! `stop_all`, NAOqi going down); `person.rs` the person (questions,
//! feedback, answers); `frames.rs` the NAOqi-shaped perception frames;
//! `tests.rs` the tests.
//!
//! # Why a simulated *person* and not just a fake robot
//!
//! The daemon only sees what NAOqi would show it: raw gaze angles, smile
//! degrees, face detections and recognised words. To test the whole chain
//! (perception estimator -> engagement -> Q-table -> feedback) the sim must
//! produce those raw values *from* a known state, and remember that state
//! ([`Truth`]) so that the daemon's session file can be compared with it.
//! The person follows a user model ([`UserModel`], the one the trainer
//! uses): a hidden engagement level drawn from `initial`, moved after each
//! feedback utterance by `transitions[level][action]`, and per question an
//! observation (gaze class, smile class, right or wrong) drawn for the
//! hidden level.
//!
//! # The robot
//!
//! - `say`: speaks for [`SAY_MS_PER_CHAR`] per character at speed 100 %
//!   (divided by `speed / 100` and by the time scale), one utterance at a
//!   time; a `say` arriving while another is spoken waits (as in
//!   ALTextToSpeech). The reply is sent when speech ends.
//! - `animate`: 2 to 4 s (scaled), in parallel with speech.
//! - `set_vocabulary`, `tablet`, `session`: about 20 ms (scaled).
//! - `set_language`: the language later utterances are spoken and answered
//!   in (`Italian`, `English`; another is refused, as NAOqi refuses a
//!   language that is not installed); a `say` before any `set_language` is
//!   counted as unexpected and spoken in Italian.
//! - `check_animations`: replies with the paths the sim was told are
//!   missing ([`SimulatedPepper::set_missing_animations`]); an `animate` of such a
//!   path fails as ALAnimationPlayer does (and is counted).
//! - `stop_all`: replies at once; the utterance being spoken is cut (its
//!   reply is `ok`), queued ones are dropped (reply `ok = false`, error
//!   `stopped`), running animations end (`ok`).
//!
//! Faults ([`Faults`]): chosen `set_vocabulary` calls are refused with code
//! `grammar`; an [`Outage`] kills the simulated NAOqi part way into an
//! utterance: it and everything in flight are answered `naoqi_down`, then
//! every command at once, with no events, no answers and no heartbeats,
//! until NAOqi is back (a new instance) and the shim says hello. Every
//! utterance is logged with the instance that said it ([`Utterance`]).
//!
//! Every command gets exactly one reply. Memory stays bounded whatever the
//! daemon sends: at most [`MAX_QUEUED`] utterances wait (more are refused
//! with `ok = false`, error `queue full`) and at most [`MAX_RECIPES`]
//! recipe names are remembered.
//!
//! # The person
//!
//! Perception runs in frames of about 100 ms (scaled, with 10 % jitter, at
//! least [`MIN_FRAME`] apart in real time so a high time scale cannot flood
//! the daemon): `FaceDetected` every other frame (`[]` during a dropout:
//! about 2 % of the time the face is lost for about 0.5 s),
//! `PeoplePerception/PeopleList` every 30 frames, and, while a question
//! runs (from its `say` to the feedback `say`), per frame the
//! `HeadAngles`, `GazeDirection`, `IsLookingAtRobot` and
//! `LookingAtRobotScore` of person [`PERSON_ID`], and every other frame
//! `SmileProperties`. A look is split as people split it: the head turns
//! [`HEAD_SHARE`] of the way (`HeadAngles`), the eyes the rest
//! (`GazeDirection`, relative to the face, the noisier reading); each angle
//! is signed as the simulated NAOqi reports it ([`GazeSigns`]). During a
//! calibration (`meta.stage` `calibration/<target>`) the person looks at the
//! target named once its prompt has been said. The
//! question's gaze class is shown in [`SHOWN_SHARE`] of the gaze samples,
//! a uniformly random class (a glance) otherwise; its smile class in 90 %
//! of the smile samples, the next lower class otherwise, so the daemon's
//! estimator (majority gaze; smile by share of samples) recovers the drawn
//! classes.
//!
//! Answers: when the question has been spoken, the person says nothing
//! for this attempt with probability `response.silent[level]`; otherwise,
//! after a delay with mean `response.delay_s[level]` (a sum of two
//! exponentials, at least [`MIN_DELAY_S`], at most [`MAX_DELAY_FACTOR`]
//! times the mean, divided by the time scale), `WordRecognized` with a
//! vocabulary phrase naming the right option (or a wrong one). If no `say`
//! follows within [`REACTION_WAIT_S`] (scaled), the person says it again,
//! once. Any `say` cancels an answer not yet given. "Are you ready?" is
//! answered yes.

mod frames;
mod person;
mod schedule;
pub mod shell;
mod speech;
#[cfg(test)]
mod tests;

pub use shell::{run, SimOptions, SimSummary};

use crate::game::language::Language;
use crate::game::recipe::Recipe;
use crate::game::words;
use crate::learn::usermodel::{CompiledUser, UserModel};
use crate::model::{Action, Answer, Engagement, Gaze, Observation, Smile};
use crate::rng::Rng;
use crate::wire::{DaemonMessage, Meta, ShimMessage, PROTOCOL_VERSION};
use log::{info, warn};
use rmpv::Value;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

/// The simulated person's ALPeoplePerception id.
pub const PERSON_ID: u64 = 12345;
/// Speech time per character at speed 100 %, in milliseconds.
pub const SAY_MS_PER_CHAR: f64 = 65.0;
/// Share of gaze samples that show the question's gaze class.
pub const SHOWN_SHARE: f64 = 0.75;
/// Standard deviation of the head pose's noise (`HeadAngles`, radians).
pub const HEAD_NOISE_SD: f64 = 0.05;
/// Standard deviation of the eyes' noise (`GazeDirection`, radians): eyes
/// are small in Pepper's camera, so their estimate is the noisier.
pub const EYE_NOISE_SD: f64 = 0.10;
/// The head turns this share of a look (uniform), the eyes the rest.
pub const HEAD_SHARE: (f64, f64) = (0.6, 0.85);
/// Shortest answer delay (seconds, before scaling).
pub const MIN_DELAY_S: f64 = 0.5;
/// Longest answer delay as a multiple of the model's mean.
pub const MAX_DELAY_FACTOR: f64 = 3.0;
/// Seconds (before scaling) the person waits for the robot to react to an
/// answer before saying it again.
pub const REACTION_WAIT_S: f64 = 3.0;
/// Nominal perception frame (seconds, before scaling).
pub const FRAME_S: f64 = 0.1;
/// Shortest real time between two perception frames.
pub const MIN_FRAME: Duration = Duration::from_millis(10);
/// Time (before scaling) to set a vocabulary or show a tablet page.
pub const QUICK_S: f64 = 0.02;

/// Most utterances waiting to be spoken.
pub const MAX_QUEUED: usize = 256;
/// Most recipe names looked up (loaded or not).
pub const MAX_RECIPES: usize = 32;

/// Probability per frame that a face dropout starts (about 2 % of the time
/// lost with dropouts of about 0.5 s).
const DROPOUT_START: f64 = 0.004;
/// PeopleList every this many frames (about 3 s).
const PEOPLE_EVERY: u64 = 30;
/// Frames later than this (the shell stalled, the machine slept) are not
/// replayed: the stream resumes at the present.
const MAX_LAG: Duration = Duration::from_secs(1);
/// Smile degree noise.
const SMILE_NOISE_SD: f64 = 0.06;

/// The truth about one question, as the sim drew it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Truth {
    /// Session number, counted from 0 (a new `greeting` starts the next).
    pub session: u32,
    /// Question index (0-based, as in `meta.question`).
    pub question: usize,
    /// Hidden engagement level while the question was asked.
    pub hidden: Engagement,
    /// Gaze class shown during the question.
    pub gaze: Gaze,
    /// Smile class shown during the question.
    pub smile: Smile,
    /// Whether the person's answer names the right option (if they answer).
    pub right: bool,
    /// The robot's action in the feedback that followed.
    pub action_after: Option<Action>,
    /// How many times the question was asked.
    pub attempts: u32,
    /// Whether the person spoke an answer (`false`: silent every time).
    pub answered: bool,
}

/// How the simulated NAOqi reports angles: each published angle is the
/// person's (negative yaw their left, positive pitch down) times its sign:
/// `[head yaw, head pitch, eye yaw, eye pitch]`. NAOqi's documentation does
/// not settle the signs, so tests run the calibration against both.
pub type GazeSigns = [f64; 4];

/// Faults the simulated robot injects.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// `set_vocabulary` calls (counted from 1) answered `ok = false`, code
    /// `grammar`: the shim's workaround failed.
    pub grammar: BTreeSet<u64>,
    /// NAOqi goes down while an utterance is said.
    pub outage: Option<Outage>,
}

/// NAOqi dies `after` (a share of its length) into the `nth` (from 1)
/// utterance of `stage`, and is back `down_s` (scaled) later: meanwhile
/// every command is answered `naoqi_down`, no event or heartbeat comes, and
/// the utterance cut is answered `naoqi_down`; then the shim says hello.
#[derive(Debug, Clone, PartialEq)]
pub struct Outage {
    pub stage: String,
    pub nth: u32,
    pub after: f64,
    pub down_s: f64,
}

impl Outage {
    /// `STAGE[:N][@SHARE][/SECONDS]`, e.g. `instruction:3@0.5/4`.
    pub fn parse(s: &str) -> Result<Outage, String> {
        let (rest, down_s) = match s.split_once('/') {
            Some((r, d)) => (
                r,
                d.parse::<f64>()
                    .map_err(|_| format!("`{d}`: not seconds"))?,
            ),
            None => (s, 3.0),
        };
        let (rest, after) = match rest.split_once('@') {
            Some((r, a)) => (
                r,
                a.parse::<f64>()
                    .map_err(|_| format!("`{a}`: not a share"))?,
            ),
            None => (rest, 0.5),
        };
        let (stage, nth) = match rest.split_once(':') {
            Some((st, n)) => (
                st,
                n.parse::<u32>()
                    .map_err(|_| format!("`{n}`: not a count"))?,
            ),
            None => (rest, 1),
        };
        if stage.is_empty()
            || nth == 0
            || !(0.0..=1.0).contains(&after)
            || !(0.0..=600.0).contains(&down_s)
        {
            return Err(format!("`{s}`: expected STAGE[:N][@SHARE 0..1][/SECONDS]"));
        }
        Ok(Outage {
            stage: stage.to_string(),
            nth,
            after,
            down_s,
        })
    }
}

/// One utterance as the simulated NAOqi said it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Utterance {
    /// Which NAOqi said it (1, then 2 after an outage, ...).
    pub naoqi: u32,
    pub stage: String,
    pub question: Option<u32>,
    pub text: String,
    /// Said to its end (`false`: cut by an outage or `stop_all`).
    pub completed: bool,
}

/// What the sim did, for logs, summaries and tests.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct SimCounters {
    /// Commands received (hello and heartbeat not counted).
    pub commands: u64,
    /// Replies sent.
    pub replies: u64,
    /// ALMemory events sent.
    pub events: u64,
    /// Answers spoken (`WordRecognized`), repeats included.
    pub answers: u64,
    /// Attempts the person stayed silent.
    pub silences: u64,
    /// Goodbye utterances finished (`meta.stage == "goodbye"`).
    pub goodbyes: u32,
    /// Commands whose context made no sense (logged, otherwise ignored).
    pub unexpected: u64,
    /// Commands answered `naoqi_down`, and outages.
    pub naoqi_down: u64,
    pub outages: u32,
    /// Vocabularies refused with `grammar`.
    pub grammar: u64,
    /// `animate` commands naming a path that is not installed.
    pub missing_animations_run: u64,
}

type Key = (Duration, u64);

#[derive(Debug, Clone)]
struct Speech {
    id: u64,
    text: String,
    volume: u8,
    speed: u16,
    pitch: u16,
    meta: Option<Meta>,
    language: Language,
    animation: Option<String>,
    received: Duration,
    /// Agenda key of its end, once it is being spoken.
    end: Option<Key>,
    /// Its entry in the utterance log, once it is being spoken.
    logged: Option<usize>,
}

#[derive(Debug, Clone)]
enum Job {
    /// The utterance being spoken ends.
    SpeechEnd,
    /// A quick command (vocabulary, tablet) is done (or failed with `fail`).
    Done {
        id: u64,
        received: Duration,
        fail: Option<&'static str>,
    },
    /// An animation ends.
    AnimationEnd {
        id: u64,
        received: Duration,
    },
    /// The person speaks (cancelled if `token` is no longer current).
    Speak {
        token: u64,
        hyps: Vec<(String, f64)>,
        truth: Option<usize>,
        again: bool,
    },
    /// One perception frame.
    Frame {
        n: u64,
    },
    /// NAOqi goes down, and comes back.
    NaoqiDown,
    NaoqiUp,
}

#[derive(Debug, Clone)]
struct Active {
    question: usize,
    truth: usize,
}

/// The simulated robot and person (pure core).
pub struct SimulatedPepper {
    model: UserModel,
    compiled: CompiledUser,
    /// The person's decisions: hidden level, observations, answers, timings.
    rng: Rng,
    /// The per-frame sensor noise, apart from `rng`: how many frames fit
    /// in a wait depends on the wall clock, so noise drawn from `rng` would
    /// change the person's later decisions with the timing. Restarted at
    /// each question, so a seed gives the same readings from its start.
    noise: Rng,
    seed: u64,
    scale: f64,
    wall_base: f64,
    clock: Duration,
    started: bool,
    seq: u64,
    agenda: BTreeMap<Key, Job>,
    speaking: Option<Speech>,
    queue: VecDeque<Speech>,
    last_animation: Option<String>,
    vocabulary: Vec<String>,
    word_spotting: bool,
    hidden: Engagement,
    session: u32,
    greeted: bool,
    active: Option<Active>,
    truths: Vec<Truth>,
    token: u64,
    dropout_until: Option<Duration>,
    recipes: BTreeMap<String, Option<Recipe>>,
    transcript: Vec<String>,
    counters: SimCounters,
    signs: GazeSigns,
    faults: Faults,
    vocabularies: u64,
    stage_counts: BTreeMap<String, u32>,
    naoqi: u32,
    down: bool,
    outage_done: bool,
    utterances: Vec<Utterance>,
    /// Where the person looks during a calibration (after its prompt).
    calibration: Option<Gaze>,
    /// The language set by `set_language`.
    language: Option<Language>,
    /// Animation paths this robot lacks.
    missing: BTreeSet<String>,
}

/// The stream of [`Rng::stream`] the sensor noise comes from.
pub(super) const NOISE_STREAM: u64 = 0x6e6f_6973_6500_0000;

fn level(i: usize) -> Engagement {
    Engagement::from_index(i).unwrap_or(Engagement::Medium)
}

/// Where each gaze class looks: (yaw, pitch) in radians.
pub fn gaze_center(g: Gaze) -> (f64, f64) {
    match g {
        Gaze::Robot => (0.0, 0.0),
        Gaze::Tablet => (0.0, 0.45),
        Gaze::Up => (0.0, -0.45),
        Gaze::Left => (-0.6, 0.0),
        Gaze::Right => (0.6, 0.0),
    }
}

/// One reading of a person looking at `g`: the head turns part of the way
/// (its share drawn from [`HEAD_SHARE`]), the eyes, relative to the face,
/// the rest; both with noise, signed by `signs` as the NAOqi publishes them.
/// Returns `HeadAngles` `[yaw, pitch, roll]` and `GazeDirection` `[yaw, pitch]`.
pub fn gaze_reading(rng: &mut Rng, g: Gaze, signs: GazeSigns) -> ([f64; 3], [f64; 2]) {
    let (ty, tp) = gaze_center(g);
    let share = HEAD_SHARE.0 + (HEAD_SHARE.1 - HEAD_SHARE.0) * rng.f64();
    let c = |x: f64| x.clamp(-3.1, 3.1);
    let hy = c(rng.normal(share * ty, HEAD_NOISE_SD));
    let hp = c(rng.normal(share * tp, HEAD_NOISE_SD));
    let roll = c(rng.normal(0.0, 0.03));
    let ey = c(rng.normal((1.0 - share) * ty, EYE_NOISE_SD));
    let ep = c(rng.normal((1.0 - share) * tp, EYE_NOISE_SD));
    (
        [signs[0] * hy, signs[1] * hp, roll],
        [signs[2] * ey, signs[3] * ep],
    )
}

/// The typical smile degree of each smile class.
pub fn smile_center(s: Smile) -> f64 {
    match s {
        Smile::None => 0.1,
        Smile::Smiling => 0.5,
        Smile::Broad => 0.85,
    }
}

fn lower(s: Smile) -> Smile {
    match s {
        Smile::Broad => Smile::Smiling,
        Smile::Smiling | Smile::None => Smile::None,
    }
}

/// The text without NAOqi inline tags (`\vol=90\`, `\pau=300\`).
pub fn spoken_text(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut in_tag = false;
    for ch in text.chars() {
        if ch == '\\' {
            in_tag = !in_tag;
        } else if !in_tag {
            out.push(ch);
        }
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// How long the simulated robot speaks `text` at `speed` % (before the
/// time scale).
pub fn say_seconds(text: &str, speed: u16) -> f64 {
    let chars = spoken_text(text).chars().count() as f64;
    let speed = f64::from(speed.clamp(50, 400));
    chars * SAY_MS_PER_CHAR / 1000.0 * 100.0 / speed
}

fn short(s: &str, max: usize) -> String {
    let s = s.replace(['\n', '\r'], " / ");
    if s.chars().count() <= max {
        s
    } else {
        let mut t: String = s.chars().take(max.saturating_sub(3)).collect();
        t.push_str("...");
        t
    }
}

fn secs(d: f64) -> Duration {
    Duration::try_from_secs_f64(d).unwrap_or(Duration::ZERO)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

fn person_key(leaf: &str) -> String {
    format!("PeoplePerception/Person/{PERSON_ID}/{leaf}")
}

impl SimulatedPepper {
    /// A person following `model`, with randomness from `seed`. Every
    /// simulated duration is divided by `time_scale` (1 = real time);
    /// event timestamps are `wall_base` plus the time passed in (seconds).
    pub fn new(model: &UserModel, seed: u64, time_scale: f64, wall_base: f64) -> SimulatedPepper {
        let compiled = model.compile();
        let mut rng = Rng::seeded(seed);
        let hidden = level(compiled.initial(&mut rng));
        let scale = if time_scale.is_finite() && time_scale > 0.0 {
            time_scale
        } else {
            1.0
        };
        SimulatedPepper {
            model: model.clone(),
            compiled,
            rng,
            noise: Rng::stream(seed, NOISE_STREAM),
            seed,
            scale,
            wall_base: if wall_base.is_finite() {
                wall_base
            } else {
                0.0
            },
            clock: Duration::ZERO,
            started: false,
            seq: 0,
            agenda: BTreeMap::new(),
            speaking: None,
            queue: VecDeque::new(),
            last_animation: None,
            vocabulary: Vec::new(),
            word_spotting: false,
            hidden,
            session: 0,
            greeted: false,
            active: None,
            truths: Vec::new(),
            token: 0,
            dropout_until: None,
            recipes: BTreeMap::new(),
            transcript: Vec::new(),
            counters: SimCounters::default(),
            signs: [1.0; 4],
            faults: Faults::default(),
            vocabularies: 0,
            stage_counts: BTreeMap::new(),
            naoqi: 1,
            down: false,
            outage_done: false,
            utterances: Vec::new(),
            calibration: None,
            language: None,
            missing: BTreeSet::new(),
        }
    }

    /// Animation paths this simulated robot does not have installed.
    pub fn set_missing_animations<I: IntoIterator<Item = String>>(&mut self, paths: I) {
        self.missing = paths.into_iter().collect();
    }

    /// How the simulated NAOqi signs the angles it publishes.
    pub fn with_gaze_signs(mut self, signs: GazeSigns) -> SimulatedPepper {
        self.signs = signs.map(|x| if x < 0.0 { -1.0 } else { 1.0 });
        self
    }

    /// Faults to inject.
    pub fn with_faults(mut self, faults: Faults) -> SimulatedPepper {
        self.faults = faults;
        self
    }

    /// Whether the simulated NAOqi is up (the shim heartbeats only then).
    pub fn naoqi_up(&self) -> bool {
        !self.down
    }

    /// Every utterance started so far, in order.
    pub fn utterances(&self) -> &[Utterance] {
        &self.utterances
    }

    /// Makes a recipe known without loading it by id (a recipe from a file
    /// the daemon was given by path).
    pub fn add_recipe(&mut self, recipe: Recipe) {
        self.recipes.insert(recipe.id.clone(), Some(recipe));
    }

    /// The shim's hello.
    pub fn hello() -> ShimMessage {
        ShimMessage::Hello {
            protocol: PROTOCOL_VERSION,
            software: format!("sar-adapt sim {}", crate::VERSION),
            capabilities: vec!["tablet".to_string()],
        }
    }

    /// The truth about every question asked so far.
    pub fn truth(&self) -> &[Truth] {
        &self.truths
    }

    /// The person's hidden engagement level now.
    pub fn hidden(&self) -> Engagement {
        self.hidden
    }

    /// What the sim did so far.
    pub fn counters(&self) -> &SimCounters {
        &self.counters
    }

    /// Transcript lines produced since the last call.
    pub fn take_transcript(&mut self) -> Vec<String> {
        std::mem::take(&mut self.transcript)
    }

    /// When something is next due (`None`: nothing scheduled). Before the
    /// first call to [`SimulatedPepper::tick`] this is `Some(0)`.
    pub fn next_due(&self) -> Option<Duration> {
        if !self.started {
            return Some(Duration::ZERO);
        }
        self.agenda.keys().next().map(|k| k.0)
    }

    /// Advances time to `now` (since the sim started) and returns what is
    /// due, in time order. The first call makes the person arrive.
    pub fn tick(&mut self, now: Duration) -> Vec<ShimMessage> {
        let mut out = Vec::new();
        self.advance(now, &mut out);
        out
    }

    /// Handles one command from the daemon at `now`: returns anything due
    /// by then followed by what the command causes at once (hello, the
    /// reply to `stop_all`). Replies to the rest come from later ticks.
    pub fn on_command(&mut self, msg: &DaemonMessage, now: Duration) -> Vec<ShimMessage> {
        let mut out = Vec::new();
        self.advance(now, &mut out);
        let t = self.clock;
        if let Some(id) = msg.id() {
            self.counters.commands += 1;
            if self.down {
                // A shim without NAOqi answers at once: not executed.
                self.fail(
                    &mut out,
                    id,
                    "naoqi_down",
                    "NAOqi not connected",
                    Duration::ZERO,
                );
                return out;
            }
        }
        if self.down && matches!(msg, DaemonMessage::Hello { .. }) {
            // A shim without NAOqi does not say hello.
            return out;
        }
        match msg {
            DaemonMessage::Hello { protocol, software } => {
                if *protocol != PROTOCOL_VERSION {
                    warn!(
                        "daemon `{}` speaks protocol {protocol}, we speak {PROTOCOL_VERSION}",
                        short(software, 60)
                    );
                }
                out.push(Self::hello());
                self.event(
                    &mut out,
                    t,
                    "PeoplePerception/PeopleList".into(),
                    Value::Array(vec![Value::from(PERSON_ID)]),
                );
            }
            DaemonMessage::Heartbeat { .. } => {}
            DaemonMessage::Say {
                id,
                text,
                volume,
                speed,
                pitch,
                meta,
            } => {
                let lang = self.language.unwrap_or_else(|| {
                    self.counters.unexpected += 1;
                    warn!("say {id} before any set_language: speaking Italian");
                    Language::It
                });
                self.on_say_received(meta.as_ref());
                let speech = Speech {
                    id: *id,
                    text: text.clone(),
                    volume: *volume,
                    speed: *speed,
                    pitch: *pitch,
                    meta: meta.clone(),
                    language: lang,
                    animation: self.last_animation.take(),
                    received: t,
                    end: None,
                    logged: None,
                };
                if self.queue.len() >= MAX_QUEUED {
                    self.counters.unexpected += 1;
                    warn!("say {id}: {MAX_QUEUED} utterances already waiting, refused");
                    self.reply(
                        &mut out,
                        *id,
                        false,
                        Some("queue full".into()),
                        Duration::ZERO,
                    );
                } else {
                    self.queue.push_back(speech);
                    self.start_next_speech(t);
                }
            }
            DaemonMessage::Animate { id, animation, .. } if self.missing.contains(animation) => {
                self.counters.missing_animations_run += 1;
                warn!("animate {id}: {} is not installed", short(animation, 80));
                let error = format!(
                    "ALAnimationPlayer::run: no animation at {}",
                    short(animation, 200)
                );
                self.reply_failed(&mut out, *id, error, Duration::ZERO);
            }
            DaemonMessage::Animate { id, animation, .. } => {
                let d = 2.0 + 2.0 * self.rng.f64();
                self.last_animation = Some(animation.clone());
                self.schedule(
                    t + self.scaled(d),
                    Job::AnimationEnd {
                        id: *id,
                        received: t,
                    },
                );
            }
            DaemonMessage::SetVocabulary {
                id,
                words,
                word_spotting,
            } => {
                if self.language.is_none() {
                    // The recogniser is in whatever language the robot had.
                    self.counters.unexpected += 1;
                    warn!("set_vocabulary {id} before any set_language");
                }
                self.vocabularies += 1;
                let fail = if self.faults.grammar.contains(&self.vocabularies) {
                    // The recogniser keeps what it had: it is not listening for these.
                    self.counters.grammar += 1;
                    warn!(
                        "set_vocabulary {id} (call {}): refused with `grammar` (fault injected)",
                        self.vocabularies
                    );
                    Some("grammar")
                } else {
                    self.vocabulary = words.clone();
                    self.word_spotting = *word_spotting;
                    None
                };
                self.schedule(
                    t + self.scaled(QUICK_S),
                    Job::Done {
                        id: *id,
                        received: t,
                        fail,
                    },
                );
            }
            DaemonMessage::SetLanguage { id, language } => match Language::from_code(language) {
                Some(l) => {
                    self.language = Some(l);
                    self.schedule(
                        t + self.scaled(QUICK_S),
                        Job::Done {
                            id: *id,
                            received: t,
                            fail: None,
                        },
                    );
                }
                None => {
                    self.counters.unexpected += 1;
                    let error = format!(
                        "ALTextToSpeech::setLanguage: language {} is not installed",
                        short(language, 30)
                    );
                    warn!("set_language {id}: {error}");
                    self.reply_failed(&mut out, *id, error, Duration::ZERO);
                }
            },
            DaemonMessage::CheckAnimations { id, paths } => {
                let missing: Vec<String> = paths
                    .iter()
                    .filter(|p| self.missing.contains(*p))
                    .cloned()
                    .collect();
                self.counters.replies += 1;
                out.push(ShimMessage::Reply {
                    id: *id,
                    ok: true,
                    error: None,
                    elapsed_ms: 0.0,
                    code: None,
                    missing,
                });
            }
            DaemonMessage::Session { id, .. } => {
                self.schedule(
                    t + self.scaled(QUICK_S),
                    Job::Done {
                        id: *id,
                        received: t,
                        fail: None,
                    },
                );
            }
            DaemonMessage::Tablet {
                id, text, image, ..
            } => {
                let shown = match (text, image) {
                    (Some(x), _) => short(x.lines().next().unwrap_or(""), 60),
                    (None, Some(i)) => format!("image {}", short(i, 50)),
                    (None, None) => "(cleared)".to_string(),
                };
                self.transcript.push(format!("  [tablet] {shown}"));
                self.schedule(
                    t + self.scaled(QUICK_S),
                    Job::Done {
                        id: *id,
                        received: t,
                        fail: None,
                    },
                );
            }
            DaemonMessage::StopAll { id } => self.stop_all(*id, t, &mut out),
            // ALMemory.raiseEvent: nothing here reads the tablet's state,
            // so it is acknowledged like NAOqi's quick calls.
            DaemonMessage::Publish { id, .. } => {
                self.schedule(
                    t + self.scaled(QUICK_S),
                    Job::Done {
                        id: *id,
                        received: t,
                        fail: None,
                    },
                );
            }
        }
        out
    }
}
