//! The simulated Pepper: a stand-in for the Python NAOqi shim, with a
//! simulated person in front of the robot, so that the daemon, the game and
//! the learned policy can be run end to end on a laptop and in tests.
//!
//! This module is the pure core ([`SimUser`]): it is handed the daemon's
//! commands and the time, and returns exactly what the shim would send
//! (replies, ALMemory events, hello). It never reads a clock, touches a
//! socket or a file (except loading the recipes the daemon names), and all
//! its randomness comes from one seeded [`Rng`], so a seed and a command
//! script give the same event stream every time. [`shell`] puts it on the
//! two ZeroMQ pipes of [`crate::wire`].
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
//!   missing ([`SimUser::set_missing_animations`]); an `animate` of such a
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

pub mod shell;

pub use shell::{run, SimOptions, SimSummary};

use crate::answer;
use crate::model::{Action, Answer, Engagement, Gaze, Observation, Smile};
use crate::recipe::{Language, Recipe};
use crate::rng::Rng;
use crate::usermodel::{CompiledUser, UserModel};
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
pub struct SimUser {
    model: UserModel,
    compiled: CompiledUser,
    rng: Rng,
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

impl SimUser {
    /// A person following `model`, with randomness from `seed`. Every
    /// simulated duration is divided by `time_scale` (1 = real time);
    /// event timestamps are `wall_base` plus the time passed in (seconds).
    pub fn new(model: &UserModel, seed: u64, time_scale: f64, wall_base: f64) -> SimUser {
        let compiled = model.compile();
        let mut rng = Rng::seeded(seed);
        let hidden = level(compiled.initial(&mut rng));
        let scale = if time_scale.is_finite() && time_scale > 0.0 {
            time_scale
        } else {
            1.0
        };
        SimUser {
            model: model.clone(),
            compiled,
            rng,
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
    pub fn with_gaze_signs(mut self, signs: GazeSigns) -> SimUser {
        self.signs = signs.map(|x| if x < 0.0 { -1.0 } else { 1.0 });
        self
    }

    /// Faults to inject.
    pub fn with_faults(mut self, faults: Faults) -> SimUser {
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
    /// first call to [`SimUser::tick`] this is `Some(0)`.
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

    // ---- time and scheduling ---------------------------------------------

    fn scaled(&self, s: f64) -> Duration {
        secs(s / self.scale)
    }

    fn ts(&self, t: Duration) -> f64 {
        self.wall_base + t.as_secs_f64()
    }

    fn schedule(&mut self, at: Duration, job: Job) -> Key {
        let key = (at, self.seq);
        self.seq += 1;
        self.agenda.insert(key, job);
        key
    }

    fn advance(&mut self, now: Duration, out: &mut Vec<ShimMessage>) {
        // Time never runs backwards, whatever the caller passes.
        self.clock = self.clock.max(now);
        if !self.started {
            self.started = true;
            let t = self.clock;
            self.event(
                out,
                t,
                "PeoplePerception/JustArrived".into(),
                Value::from(PERSON_ID),
            );
            self.event(
                out,
                t,
                "PeoplePerception/PeopleList".into(),
                Value::Array(vec![Value::from(PERSON_ID)]),
            );
            self.schedule(t, Job::Frame { n: 0 });
        }
        while let Some((&key, _)) = self.agenda.first_key_value() {
            if key.0 > self.clock {
                break;
            }
            let Some(job) = self.agenda.remove(&key) else {
                break;
            };
            self.run_job(key, job, out);
        }
    }

    fn run_job(&mut self, key: Key, job: Job, out: &mut Vec<ShimMessage>) {
        let t = key.0;
        match job {
            Job::SpeechEnd => {
                if self.speaking.as_ref().and_then(|s| s.end) != Some(key) {
                    return;
                }
                if let Some(s) = self.speaking.take() {
                    if let Some(u) = s.logged.and_then(|i| self.utterances.get_mut(i)) {
                        u.completed = true;
                    }
                    self.reply(out, s.id, true, None, t.saturating_sub(s.received));
                    self.on_speech_done(t, &s);
                }
                self.start_next_speech(t);
            }
            Job::Done {
                id,
                received,
                fail: Some(code),
            } => {
                let e = format!("setVocabulary: the recogniser refused the vocabulary ({code})");
                self.fail(out, id, code, &e, t.saturating_sub(received));
            }
            Job::Done { id, received, .. } | Job::AnimationEnd { id, received } => {
                self.reply(out, id, true, None, t.saturating_sub(received));
            }
            Job::NaoqiDown => self.naoqi_down(t, out),
            Job::NaoqiUp => {
                self.down = false;
                self.naoqi += 1;
                info!("NAOqi {} is up (fault injected)", self.naoqi);
                self.transcript
                    .push(format!("  -- NAOqi {} is up", self.naoqi));
                out.push(Self::hello());
                self.event(
                    out,
                    t,
                    "PeoplePerception/PeopleList".into(),
                    Value::Array(vec![Value::from(PERSON_ID)]),
                );
            }
            Job::Speak {
                token,
                hyps,
                truth,
                again,
            } => {
                if token != self.token {
                    return;
                }
                self.speak(out, t, &hyps, truth);
                if !again {
                    self.schedule(
                        t + self.scaled(REACTION_WAIT_S),
                        Job::Speak {
                            token,
                            hyps,
                            truth,
                            again: true,
                        },
                    );
                }
            }
            Job::Frame { n } => self.frame(t, n, out),
        }
    }

    // ---- the robot ---------------------------------------------------------

    fn reply(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        ok: bool,
        error: Option<String>,
        elapsed: Duration,
    ) {
        self.counters.replies += 1;
        let code = if ok { None } else { Some("failed".to_string()) };
        out.push(ShimMessage::Reply {
            id,
            ok,
            error,
            code,
            elapsed_ms: ms(elapsed),
            missing: Vec::new(),
        });
    }

    /// A reply with `ok = false` and a protocol-2 `code`.
    fn fail(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        code: &str,
        error: &str,
        elapsed: Duration,
    ) {
        self.counters.replies += 1;
        if code == "naoqi_down" {
            self.counters.naoqi_down += 1;
        }
        out.push(ShimMessage::Reply {
            id,
            ok: false,
            error: Some(error.to_string()),
            code: Some(code.to_string()),
            elapsed_ms: ms(elapsed),
            missing: Vec::new(),
        });
    }

    /// The injected outage begins: everything in flight fails, not executed.
    fn naoqi_down(&mut self, t: Duration, out: &mut Vec<ShimMessage>) {
        self.down = true;
        self.counters.outages += 1;
        info!("NAOqi {} goes down (fault injected)", self.naoqi);
        self.transcript
            .push(format!("  -- NAOqi {} goes down", self.naoqi));
        if let Some(s) = self.speaking.take() {
            if let Some(k) = s.end {
                self.agenda.remove(&k);
            }
            self.fail(
                out,
                s.id,
                "naoqi_down",
                "NAOqi connection lost",
                t.saturating_sub(s.received),
            );
        }
        while let Some(s) = self.queue.pop_front() {
            self.fail(
                out,
                s.id,
                "naoqi_down",
                "NAOqi connection lost",
                t.saturating_sub(s.received),
            );
        }
        let keys: Vec<Key> = self
            .agenda
            .iter()
            .filter(|(_, j)| {
                matches!(
                    j,
                    Job::AnimationEnd { .. } | Job::Done { .. } | Job::Speak { .. }
                )
            })
            .map(|(k, _)| *k)
            .collect();
        for k in keys {
            match self.agenda.remove(&k) {
                Some(Job::AnimationEnd { id, received }) | Some(Job::Done { id, received, .. }) => {
                    self.fail(
                        out,
                        id,
                        "naoqi_down",
                        "NAOqi connection lost",
                        t.saturating_sub(received),
                    );
                }
                _ => {}
            }
        }
        self.last_animation = None;
        // What the person says now is not heard; they answer the question again.
        self.token += 1;
        let down = self.faults.outage.as_ref().map(|o| o.down_s).unwrap_or(3.0);
        self.schedule(t + self.scaled(down), Job::NaoqiUp);
    }

    fn reply_failed(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        error: String,
        elapsed: Duration,
    ) {
        self.fail(out, id, "failed", &error, elapsed);
    }

    fn event(&mut self, out: &mut Vec<ShimMessage>, t: Duration, key: String, value: Value) {
        self.counters.events += 1;
        out.push(ShimMessage::Event {
            key,
            value,
            ts: self.ts(t),
        });
    }

    fn start_next_speech(&mut self, t: Duration) {
        if self.speaking.is_some() {
            return;
        }
        let Some(mut s) = self.queue.pop_front() else {
            return;
        };
        let d = say_seconds(&s.text, s.speed);
        s.end = Some(self.schedule(t + self.scaled(d), Job::SpeechEnd));
        let stage = s.meta.as_ref().map(|m| m.stage.clone()).unwrap_or_default();
        s.logged = Some(self.utterances.len());
        self.utterances.push(Utterance {
            naoqi: self.naoqi,
            stage: stage.clone(),
            question: s.meta.as_ref().and_then(|m| m.question),
            text: spoken_text(&s.text),
            completed: false,
        });
        let n = {
            let c = self.stage_counts.entry(stage.clone()).or_insert(0);
            *c += 1;
            *c
        };
        if let Some(o) = self.faults.outage.clone() {
            if !self.outage_done && o.stage == stage && o.nth == n {
                self.outage_done = true;
                self.schedule(t + self.scaled(d * o.after), Job::NaoqiDown);
            }
        }
        let anim = s
            .animation
            .as_ref()
            .map(|a| format!(" ({a})"))
            .unwrap_or_default();
        let text = spoken_text(&s.text);
        let stage = s.meta.as_ref().map(|m| m.stage.as_str()).unwrap_or("-");
        info!("Pepper says ({stage}): \"{text}\"");
        self.transcript.push(format!(
            "  Pepper [vol {} spd {} pitch {}]{anim}: \"{}\"",
            s.volume,
            s.speed,
            s.pitch,
            short(&text, 72)
        ));
        self.speaking = Some(s);
    }

    fn stop_all(&mut self, id: u64, t: Duration, out: &mut Vec<ShimMessage>) {
        if let Some(s) = self.speaking.take() {
            if let Some(k) = s.end {
                self.agenda.remove(&k);
            }
            self.transcript
                .push("  Pepper (stops speaking)".to_string());
            self.reply(out, s.id, true, None, t.saturating_sub(s.received));
        }
        while let Some(s) = self.queue.pop_front() {
            self.reply(
                out,
                s.id,
                false,
                Some("stopped".into()),
                t.saturating_sub(s.received),
            );
        }
        let anims: Vec<Key> = self
            .agenda
            .iter()
            .filter(|(_, j)| matches!(j, Job::AnimationEnd { .. }))
            .map(|(k, _)| *k)
            .collect();
        for k in anims {
            if let Some(Job::AnimationEnd { id, received }) = self.agenda.remove(&k) {
                self.reply(out, id, true, None, t.saturating_sub(received));
            }
        }
        self.last_animation = None;
        // The person does not answer a robot that went quiet mid-sentence.
        self.token += 1;
        self.reply(out, id, true, None, Duration::ZERO);
    }

    // ---- the person --------------------------------------------------------

    /// A `say` arrived: the person's context changes now (not when it is spoken).
    fn on_say_received(&mut self, meta: Option<&Meta>) {
        // Whatever the robot says next, an answer not yet given is dropped.
        self.token += 1;
        let Some(meta) = meta else { return };
        match meta.stage.as_str() {
            "question" => match meta.question {
                Some(q) => self.begin_question(q as usize),
                None => {
                    self.counters.unexpected += 1;
                    warn!("a question without `meta.question`");
                }
            },
            "feedback" => {
                self.active = None;
                self.on_feedback(meta);
            }
            "resumed" => {}
            st if st.starts_with("calibration/") => self.active = None,
            "greeting" => {
                if self.greeted {
                    self.session += 1;
                    self.hidden = level(self.compiled.initial(&mut self.rng));
                }
                self.greeted = true;
                self.active = None;
            }
            _ => self.active = None,
        }
    }

    fn begin_question(&mut self, q: usize) {
        if let Some(a) = &self.active {
            if a.question == q {
                if let Some(tr) = self.truths.get_mut(a.truth) {
                    tr.attempts += 1;
                }
                self.transcript.push(format!("  -- q{} asked again", q + 1));
                return;
            }
        }
        let l = self.hidden;
        let i = self.compiled.observe(l.index(), &mut self.rng);
        let obs = Observation::from_index(i).unwrap_or(Observation {
            gaze: Gaze::Robot,
            smile: Smile::None,
            answer: Answer::Right,
        });
        let truth = Truth {
            session: self.session,
            question: q,
            hidden: l,
            gaze: obs.gaze,
            smile: obs.smile,
            right: obs.answer == Answer::Right,
            action_after: None,
            attempts: 1,
            answered: false,
        };
        self.transcript.push(format!(
            "  -- q{}: user {} (gaze {}, smile {}, will answer {})",
            q + 1,
            truth.hidden,
            truth.gaze,
            truth.smile,
            if truth.right { "right" } else { "wrong" }
        ));
        self.truths.push(truth);
        self.active = Some(Active {
            question: q,
            truth: self.truths.len() - 1,
        });
    }

    fn on_feedback(&mut self, meta: &Meta) {
        let Some(action) = meta.action.as_deref().and_then(Action::from_label) else {
            self.counters.unexpected += 1;
            warn!("feedback without a known `meta.action` ({:?})", meta.action);
            return;
        };
        let q = meta.question.map(|q| q as usize);
        let session = self.session;
        if let Some(tr) =
            self.truths.iter_mut().rev().find(|tr| {
                tr.session == session && Some(tr.question) == q && tr.action_after.is_none()
            })
        {
            tr.action_after = Some(action);
        }
        let before = self.hidden;
        self.hidden = level(self.compiled.transition(
            before.index(),
            action.index(),
            &mut self.rng,
        ));
        self.transcript
            .push(format!("  -- {action}: user {before} -> {}", self.hidden));
    }

    /// An utterance was spoken to its end.
    fn on_speech_done(&mut self, t: Duration, s: &Speech) {
        let Some(meta) = &s.meta else { return };
        match meta.stage.as_str() {
            "question" => {
                let Some(a) = self.active.clone() else { return };
                if meta.question.map(|q| q as usize) != Some(a.question) {
                    return;
                }
                let l = self
                    .truths
                    .get(a.truth)
                    .map(|tr| tr.hidden)
                    .unwrap_or(self.hidden);
                if self.rng.chance(self.model.response.silent.get(l)) {
                    self.counters.silences += 1;
                    info!("user stays silent");
                    self.transcript.push("  User  : (silence)".to_string());
                    return;
                }
                let mean = self.model.response.delay_s.get(l).max(0.0);
                let u1 = self.rng.f64();
                let u2 = self.rng.f64();
                let d = -(mean / 2.0) * ((1.0 - u1).ln() + (1.0 - u2).ln());
                let d = d.clamp(MIN_DELAY_S, (MAX_DELAY_FACTOR * mean).max(MIN_DELAY_S));
                let right = self.truths.get(a.truth).map(|tr| tr.right).unwrap_or(true);
                let hyps =
                    self.answer_hypotheses(meta.recipe.as_deref(), a.question, right, s.language);
                let token = self.token;
                self.schedule(
                    t + self.scaled(d),
                    Job::Speak {
                        token,
                        hyps,
                        truth: Some(a.truth),
                        again: false,
                    },
                );
            }
            "ready" => {
                let yes = match s.language {
                    Language::It => "sì",
                    Language::En => "yes",
                };
                let conf = self.confidence();
                let d = 0.8 + 1.2 * self.rng.f64();
                let token = self.token;
                self.schedule(
                    t + self.scaled(d),
                    Job::Speak {
                        token,
                        hyps: vec![(yes.to_string(), conf)],
                        truth: None,
                        again: false,
                    },
                );
            }
            "goodbye" => self.counters.goodbyes += 1,
            st if st.starts_with("calibration/") => {
                // The person follows the prompt; the closing words end it.
                let target = st.trim_start_matches("calibration/");
                self.calibration = match target {
                    "intro" => Some(Gaze::Robot),
                    t => Gaze::from_label(t),
                };
                if target == "thanks" {
                    self.counters.goodbyes += 1;
                }
            }
            _ => {}
        }
    }

    fn confidence(&mut self) -> f64 {
        self.rng
            .normal(self.model.response.asr_confidence, 0.1)
            .clamp(0.05, 0.99)
    }

    fn recipe(&mut self, id: &str) -> Option<&Recipe> {
        if !self.recipes.contains_key(id) {
            if self.recipes.len() >= MAX_RECIPES {
                return None;
            }
            let r = match Recipe::resolve(id) {
                Ok(r) => Some(r),
                Err(e) => {
                    warn!(
                        "cannot load recipe `{}` to know the answers: {e}",
                        short(id, 64)
                    );
                    None
                }
            };
            self.recipes.insert(id.to_string(), r);
        }
        self.recipes.get(id).and_then(|r| r.as_ref())
    }

    fn pick<'a>(&mut self, v: &'a [String]) -> Option<&'a String> {
        if v.is_empty() {
            return None;
        }
        v.get(self.rng.below(v.len().min(u32::MAX as usize) as u32) as usize)
    }

    /// The recognised hypotheses for an answer to question `q`, best first.
    fn answer_hypotheses(
        &mut self,
        recipe: Option<&str>,
        q: usize,
        right: bool,
        lang: Language,
    ) -> Vec<(String, f64)> {
        let vocab: BTreeSet<String> = self
            .vocabulary
            .iter()
            .map(|w| answer::normalize(w))
            .collect();
        let question = recipe
            .and_then(|id| self.recipe(id))
            .and_then(|r| r.questions.get(q))
            .cloned();
        let phrase = match &question {
            Some(question) => {
                let n = question.choices.len();
                let option = if right || n < 2 {
                    question.correct
                } else {
                    let k = self.rng.below((n - 1) as u32) as usize;
                    if k >= question.correct {
                        k + 1
                    } else {
                        k
                    }
                };
                let phrases = question.option_phrases(option, lang);
                let heard: Vec<String> = phrases
                    .iter()
                    .filter(|p| vocab.contains(&answer::normalize(p)))
                    .cloned()
                    .collect();
                let pool = if heard.is_empty() { phrases } else { heard };
                self.pick(&pool).cloned()
            }
            None => {
                self.counters.unexpected += 1;
                let v = self.vocabulary.clone();
                self.pick(&v).cloned()
            }
        };
        let phrase = phrase.unwrap_or_else(|| match lang {
            Language::It => "non lo so".to_string(),
            Language::En => "I don't know".to_string(),
        });
        let conf = self.confidence();
        let mut hyps = vec![(phrase.clone(), conf)];
        if self.rng.chance(0.3) {
            let others: Vec<String> = self
                .vocabulary
                .iter()
                .filter(|w| **w != phrase)
                .cloned()
                .collect();
            if let Some(w) = self.pick(&others).cloned() {
                let c = conf * (0.4 + 0.4 * self.rng.f64());
                hyps.push((w, c));
            }
        }
        hyps
    }

    fn speak(
        &mut self,
        out: &mut Vec<ShimMessage>,
        t: Duration,
        hyps: &[(String, f64)],
        truth: Option<usize>,
    ) {
        if self.down {
            return;
        }
        let mut value = Vec::with_capacity(hyps.len() * 2);
        for (p, c) in hyps {
            let p = if self.word_spotting {
                format!("<...> {p} <...>")
            } else {
                p.clone()
            };
            value.push(Value::from(p));
            value.push(Value::from(*c));
        }
        if let Some((p, c)) = hyps.first() {
            info!("user says \"{p}\" (conf {c:.2})");
            self.transcript
                .push(format!("  User  : \"{}\" (conf {c:.2})", short(p, 60)));
        }
        if let Some(tr) = truth.and_then(|i| self.truths.get_mut(i)) {
            tr.answered = true;
        }
        self.counters.answers += 1;
        self.event(out, t, "WordRecognized".into(), Value::Array(value));
    }

    // ---- perception ----------------------------------------------------

    fn in_dropout(&mut self, t: Duration) -> bool {
        if let Some(u) = self.dropout_until {
            if t < u {
                return true;
            }
            self.dropout_until = None;
        }
        if self.rng.chance(DROPOUT_START) {
            let d = 0.35 + 0.3 * self.rng.f64();
            self.dropout_until = Some(t + self.scaled(d));
            return true;
        }
        false
    }

    fn frame(&mut self, t: Duration, n: u64, out: &mut Vec<ShimMessage>) {
        if self.clock.saturating_sub(t) > MAX_LAG {
            let now = self.clock;
            self.schedule(now, Job::Frame { n });
            return;
        }
        if self.down {
            // No NAOqi, no ALMemory.
            let step = self.scaled(FRAME_S).max(MIN_FRAME);
            self.schedule(t + step, Job::Frame { n: n + 1 });
            return;
        }
        let lost = self.in_dropout(t);
        if n.is_multiple_of(2) {
            let v = if lost {
                Value::Array(Vec::new())
            } else {
                self.face_value(self.ts(t))
            };
            self.event(out, t, "FaceDetected".into(), v);
        }
        if n.is_multiple_of(PEOPLE_EVERY) {
            self.event(
                out,
                t,
                "PeoplePerception/PeopleList".into(),
                Value::Array(vec![Value::from(PERSON_ID)]),
            );
        }
        let shown = self
            .active
            .as_ref()
            .and_then(|a| self.truths.get(a.truth))
            .map(|tr| (tr.gaze, tr.smile, true))
            .or(self.calibration.map(|g| (g, Smile::None, false)));
        if let (Some((gaze, smile, glances)), false) = (shown, lost) {
            let g = if !glances || self.rng.chance(SHOWN_SHARE) {
                gaze
            } else {
                Gaze::ALL[self.rng.below(Gaze::COUNT as u32) as usize % Gaze::COUNT]
            };
            let (head, eyes) = gaze_reading(&mut self.rng, g, self.signs);
            self.event(
                out,
                t,
                person_key("HeadAngles"),
                Value::Array(head.iter().map(|v| Value::from(*v)).collect()),
            );
            let (yaw, pitch) = (eyes[0], eyes[1]);
            let score = if g == Gaze::Robot {
                self.rng.normal(0.85, 0.07)
            } else {
                self.rng.normal(0.15, 0.08)
            };
            let score = score.clamp(0.0, 1.0);
            self.event(
                out,
                t,
                person_key("GazeDirection"),
                Value::Array(vec![yaw.into(), pitch.into()]),
            );
            self.event(
                out,
                t,
                person_key("IsLookingAtRobot"),
                Value::from(score >= 0.7),
            );
            self.event(
                out,
                t,
                person_key("LookingAtRobotScore"),
                Value::from(score),
            );
            if n % 2 == 1 {
                let s = if self.rng.chance(0.9) {
                    smile
                } else {
                    lower(smile)
                };
                let degree = self
                    .rng
                    .normal(smile_center(s), SMILE_NOISE_SD)
                    .clamp(0.0, 1.0);
                let confidence = if self.rng.chance(0.08) {
                    0.1 + 0.25 * self.rng.f64()
                } else {
                    self.rng.normal(0.8, 0.06).clamp(0.0, 1.0)
                };
                self.event(
                    out,
                    t,
                    person_key("SmileProperties"),
                    Value::Array(vec![degree.into(), confidence.into()]),
                );
            }
        }
        let jitter = 0.9 + 0.2 * self.rng.f64();
        let step = self.scaled(FRAME_S * jitter).max(MIN_FRAME);
        self.schedule(t + step, Job::Frame { n: n + 1 });
    }

    /// A plausible `FaceDetected` value with one face (NAOqi layout).
    fn face_value(&mut self, ts: f64) -> Value {
        let sec = ts.floor();
        let usec = ((ts - sec) * 1e6).clamp(0.0, 999_999.0) as i64;
        let alpha = self.rng.normal(0.0, 0.03);
        let beta = self.rng.normal(-0.05, 0.03);
        let size = self.rng.normal(0.2, 0.01).clamp(0.05, 0.5);
        let pts = |k: usize, x: f64, y: f64| -> Value {
            Value::Array(
                (0..k)
                    .map(|i| {
                        Value::from(if i % 2 == 0 {
                            x + 0.01 * i as f64
                        } else {
                            y - 0.005 * i as f64
                        })
                    })
                    .collect(),
            )
        };
        let shape = Value::Array(vec![
            Value::from(0),
            alpha.into(),
            beta.into(),
            size.into(),
            size.into(),
        ]);
        let extra = Value::Array(vec![
            Value::from(3),
            Value::from(0.0),
            Value::from(""),
            pts(8, alpha + 0.04, beta - 0.03),
            pts(8, alpha - 0.04, beta - 0.03),
            pts(6, alpha + 0.05, beta - 0.05),
            pts(6, alpha - 0.05, beta - 0.05),
            pts(6, alpha, beta),
            pts(8, alpha, beta + 0.04),
        ]);
        let face = Value::Array(vec![shape, extra]);
        let reco = Value::Array(vec![Value::from(0), Value::Array(Vec::new())]);
        let pose = |z: f64| {
            Value::Array(
                [0.05, 0.0, z, 0.0, 0.12, 0.0]
                    .iter()
                    .map(|v| Value::from(*v))
                    .collect(),
            )
        };
        Value::Array(vec![
            Value::Array(vec![Value::from(sec as i64), Value::from(usec)]),
            Value::Array(vec![face, reco]),
            pose(0.45),
            pose(1.12),
            Value::from(0),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engagement::PerLevel;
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
    fn run(s: &mut SimUser, from: Duration, to: Duration, log: &mut Vec<(Duration, ShimMessage)>) {
        let mut t = from;
        while t <= to {
            for m in s.tick(t) {
                log.push((t, m));
            }
            t += ms_(1);
        }
    }

    fn cmd(s: &mut SimUser, m: DaemonMessage, t: Duration, log: &mut Vec<(Duration, ShimMessage)>) {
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
        let mut s = SimUser::new(&talkative(), 1, 1.0, 0.0);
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
        let mut fast = SimUser::new(&talkative(), 1, 4.0, 0.0);
        let mut log = Vec::new();
        cmd(&mut fast, say(1, long_text, 100, None), ms_(0), &mut log);
        run(&mut fast, ms_(0), ms_(3000), &mut log);
        let r = replies(&log);
        assert_eq!(r.len(), 1);
        assert!((r[0].3 - nl * 65.0 / 4.0).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn stop_all_cuts_the_speech_and_every_command_gets_one_reply() {
        let mut s = SimUser::new(&talkative(), 1, 1.0, 0.0);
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
        let mut s = SimUser::new(&talkative(), 11, 1.0, 1.7e9);
        let mut perception =
            crate::perception::Perception::new(crate::perception::PerceptionConfig::default());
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
        let mut s = SimUser::new(&model, 5, scale, 0.0);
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
        let mut s = SimUser::new(&talkative(), 3, 1.0, 0.0);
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
        let mut s = SimUser::new(&talkative(), 3, 1.0, 0.0);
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
        let r = recipe();
        let mut s = SimUser::new(&healthy(), seed, 5.0, 100.0);
        let mut log = Vec::new();
        let mut t = ms_(0);
        let mut id = 0;
        let next = |s: &mut SimUser, m: DaemonMessage, t: &mut Duration, log: &mut Vec<_>| {
            cmd(s, m, *t, log);
            let to = *t + ms_(1500);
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
        let mut s = SimUser::new(&talkative(), 3, 1.0, 0.0).with_faults(faults);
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
    fn hidden_engagement_moves_per_the_transition_table() {
        let model = healthy();
        let mut s = SimUser::new(&model, 9, 1.0, 0.0);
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
        let mut s = SimUser::new(&model, 10, 1.0, 0.0);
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
        let mut s = SimUser::new(&healthy(), 77, 3.0, 0.0);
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
                        language: ["Italian", "English", "Klingon", ""][rng.below(4) as usize]
                            .into(),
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
                    animation: ["", "animations/Stand/Gestures/Gone_1"][rng.below(2) as usize]
                        .into(),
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
        let mut other = SimUser::new(&healthy(), 78, 1.0, 0.0);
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
        let mut s = SimUser::new(&talkative(), 3, 10.0, 0.0);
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
        let mut s = SimUser::new(&talkative(), 2, 1.0, 1_700_000_000.25);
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
            SimUser::hello(),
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
}
