//! The robot's two personalities (`assets/personalities/*.toml`) and the
//! pure renderer that turns "action a0 after a right answer" into words, a
//! voice and a gesture.
//!
//! The paper (section 2.1) gives Pepper an extroverted and an introverted
//! personality, chosen by the caregiver and fixed for the session: the
//! extrovert speaks louder, faster and higher and gestures more widely and
//! more often. Each personality performs the three learned actions its own
//! way: enthusiastic (a0) is louder, faster and higher than its base voice
//! with the widest gestures, neutral (a1) is its base voice with basic
//! gestures, stimulating (a2) calls attention back with "closer"
//! gestures. What is said, how and with which gesture is data, so that
//! facilitators can tune it without a rebuild; the loader refuses a file
//! that breaks these rules, because the Q-table was learned for actions
//! that mean what the paper says they mean.
//!
//! Rendering is deterministic: the caller passes a random `u64` per
//! utterance and a [`PhrasePicker`] that remembers the last variant of
//! each slot, so the robot never says the same sentence twice in a row and
//! a session can be replayed exactly from its log.
//!
//! Voices use NAOqi's inline tags ([`tagged_text`]) rather than
//! `ALTextToSpeech.setParameter`, so one utterance's voice cannot leak into
//! the next even if the daemon crashes between them.

use crate::assets::{self, AssetError, Checker, Source};
use crate::game::language::{Language, PerLang};
use crate::model::Action;
use crate::model::PerAction;
use crate::rng::splitmix64;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

/// The paper's two robot personalities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Personality {
    Extrovert,
    Introvert,
}

impl Personality {
    /// Both personalities.
    pub const ALL: &'static [Personality] = &[Personality::Extrovert, Personality::Introvert];

    /// Label used in files, configs and phrase ids.
    pub fn label(self) -> &'static str {
        match self {
            Personality::Extrovert => "extrovert",
            Personality::Introvert => "introvert",
        }
    }

    /// Parses a label (case-insensitive).
    pub fn from_label(s: &str) -> Option<Personality> {
        Personality::ALL
            .iter()
            .copied()
            .find(|p| p.label().eq_ignore_ascii_case(s))
    }
}

impl fmt::Display for Personality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

/// Valid range of `\vol=` (percent).
pub const VOLUME_RANGE: (u8, u8) = (0, 100);
/// Valid range of `\rspd=` (percent of normal speed).
pub const SPEED_RANGE: (u16, u16) = (50, 400);
/// Valid range of `\vct=` (percent of normal pitch).
pub const PITCH_RANGE: (u16, u16) = (50, 200);

/// A voice in NAOqi inline-tag units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Voice {
    /// `\vol=`, 0..=100.
    pub volume: u8,
    /// `\rspd=`, 50..=400.
    pub speed: u16,
    /// `\vct=`, 50..=200.
    pub pitch: u16,
}

impl Voice {
    /// NAOqi's defaults.
    pub const DEFAULT: Voice = Voice {
        volume: 80,
        speed: 100,
        pitch: 100,
    };

    /// The voice with every value clamped into NAOqi's ranges.
    pub fn clamped(self) -> Voice {
        Voice {
            volume: self.volume.clamp(VOLUME_RANGE.0, VOLUME_RANGE.1),
            speed: self.speed.clamp(SPEED_RANGE.0, SPEED_RANGE.1),
            pitch: self.pitch.clamp(PITCH_RANGE.0, PITCH_RANGE.1),
        }
    }

    /// True if louder, faster and higher than `other`.
    pub fn exceeds(&self, other: &Voice) -> bool {
        self.volume > other.volume && self.speed > other.speed && self.pitch > other.pitch
    }
}

/// `text` prefixed with the voice's inline tags, values clamped to NAOqi's
/// ranges: `\vol=90\ \rspd=110\ \vct=115\ text`. Backslashes and carets in
/// `text` become spaces, so text from a file or a user cannot add its own
/// speech-engine markup.
pub fn tagged_text(voice: &Voice, text: &str) -> String {
    let v = voice.clamped();
    let clean: String = text
        .chars()
        .map(|c| if c == '\\' || c == '^' { ' ' } else { c })
        .collect();
    format!(
        "\\vol={}\\ \\rspd={}\\ \\vct={}\\ {}",
        v.volume,
        v.speed,
        v.pitch,
        clean.trim()
    )
}

/// How one personality performs one action.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionStyle {
    /// The voice; `None` means the base voice (required for a0, not
    /// allowed to differ from the base for a1).
    #[serde(default)]
    pub voice: Option<Voice>,
    /// Chance that a phrase comes with a gesture.
    pub animation_probability: f64,
    /// ALAnimationPlayer paths to choose from.
    pub animations: Vec<String>,
}

/// Feedback variants after a right and after a wrong answer.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outcomes {
    pub right: PerLang<Vec<String>>,
    pub wrong: PerLang<Vec<String>>,
}

impl Outcomes {
    /// The variants for `right` in `lang`.
    pub fn get(&self, right: bool, lang: Language) -> &[String] {
        if right {
            self.right.get(lang)
        } else {
            self.wrong.get(lang)
        }
    }
}

/// Default gestures for stage phrases.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gestures {
    pub animation_probability: f64,
    pub animations: Vec<String>,
    /// What runs instead of a gesture when none of a list's animations is
    /// installed on the robot: an ALAnimationPlayer tag (`runTag`, NAOqi
    /// picks an installed animation with it) or a path.
    #[serde(default = "default_fallback")]
    pub fallback: String,
}

/// The fallback gesture when a personality file names none.
pub const DEFAULT_FALLBACK: &str = "explain";

fn default_fallback() -> String {
    DEFAULT_FALLBACK.to_string()
}

/// A runTag tag: 1 to 32 lowercase letters and spaces.
fn valid_tag(tag: &str) -> bool {
    !tag.is_empty()
        && tag.len() <= 32
        && tag.chars().all(|c| c.is_ascii_lowercase() || c == ' ')
        && !tag.starts_with(' ')
        && !tag.ends_with(' ')
}

/// The variants of one stage phrase, with optional gestures of its own.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StagePhrases {
    pub it: Vec<String>,
    pub en: Vec<String>,
    /// Gestures for this stage instead of `stage_gestures.animations`.
    #[serde(default)]
    pub animations: Vec<String>,
    /// Chance of a gesture instead of `stage_gestures.animation_probability`.
    #[serde(default)]
    pub animation_probability: Option<f64>,
}

impl StagePhrases {
    /// The variants in `lang`.
    pub fn get(&self, lang: Language) -> &[String] {
        match lang {
            Language::It => &self.it,
            Language::En => &self.en,
        }
    }
}

macro_rules! stages {
    ($($variant:ident => $field:ident, [$($allowed:literal),*], [$($required:literal),*];)+) => {
        /// A fixed moment of the game with its own phrases.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Stage { $($variant),+ }

        impl Stage {
            /// Every stage, in game order.
            pub const ALL: &'static [Stage] = &[$(Stage::$variant),+];

            /// Label used in files and phrase ids.
            pub fn label(self) -> &'static str {
                match self { $(Stage::$variant => stringify!($field)),+ }
            }

            /// Placeholders the stage's phrases may use.
            pub fn allowed_placeholders(self) -> &'static [&'static str] {
                match self { $(Stage::$variant => &[$($allowed),*]),+ }
            }

            /// Placeholders every variant must use.
            pub fn required_placeholders(self) -> &'static [&'static str] {
                match self { $(Stage::$variant => &[$($required),*]),+ }
            }
        }

        /// The stage phrases, one table per stage.
        #[derive(Debug, Clone, PartialEq, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct Stages { $(pub $field: StagePhrases),+ }

        impl Stages {
            /// The phrases of `stage`.
            pub fn get(&self, stage: Stage) -> &StagePhrases {
                match stage { $(Stage::$variant => &self.$field),+ }
            }

            fn get_mut(&mut self, stage: Stage) -> &mut StagePhrases {
                match stage { $(Stage::$variant => &mut self.$field),+ }
            }
        }
    };
}

stages! {
    Greeting => greeting, [], [];
    AskReady => ask_ready, [], [];
    NotReadyGoodbye => not_ready_goodbye, [], [];
    InstructionIntro => instruction_intro, ["title"], ["title"];
    Ingredient => ingredient, ["name", "grams"], ["name", "grams"];
    QuestionIntro => question_intro, ["n", "total"], [];
    RepeatQuestion => repeat_question, [], [];
    NoAnswer => no_answer, [], [];
    Ending => ending, ["score", "total"], ["score", "total"];
    ThanksGoodbye => thanks_goodbye, [], [];
    Paused => paused, [], [];
    Resumed => resumed, [], [];
    CannotListen => cannot_listen, [], [];
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

/// Fewest feedback variants per action, outcome and language.
pub const MIN_FEEDBACK_VARIANTS: usize = 3;
/// Longest phrase accepted (characters).
pub const MAX_PHRASE_CHARS: usize = 300;

/// A checked personality file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonalityProfile {
    pub personality: Personality,
    #[serde(default)]
    pub description: String,
    pub base_voice: Voice,
    pub actions: PerAction<ActionStyle>,
    pub feedback: PerAction<Outcomes>,
    pub stage_gestures: Gestures,
    pub stages: Stages,
}

/// One utterance, ready for the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// Plain text, without tags.
    pub text: String,
    pub voice: Voice,
    /// An ALAnimationPlayer path to run with the text, if any.
    pub animation: Option<String>,
    /// Which variant was said, e.g. `extrovert/enthusiastic/right/it/2`.
    pub phrase_id: String,
}

impl Rendered {
    /// The text with the voice's inline tags, for `ALTextToSpeech.say`.
    pub fn tagged(&self) -> String {
        tagged_text(&self.voice, &self.text)
    }
}

/// Remembers the last variant said per slot, so that no slot repeats
/// itself twice in a row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PhrasePicker {
    last: BTreeMap<String, usize>,
}

/// Slots remembered at most; beyond this the memory starts afresh (callers
/// use a few dozen slots).
const MAX_SLOTS: usize = 4096;

impl PhrasePicker {
    pub fn new() -> Self {
        Self::default()
    }

    /// A variant in `0..variants` for `slot_key`, chosen by `draw`, never
    /// the same as the previous pick for that slot when `variants > 1`.
    /// Returns 0 when `variants` is 0 or 1.
    pub fn pick(&mut self, slot_key: &str, variants: usize, draw: u64) -> usize {
        let idx = if variants <= 1 {
            0
        } else {
            let v = variants as u64;
            match self.last.get(slot_key) {
                Some(&l) if l < variants => {
                    let r = (draw % (v - 1)) as usize;
                    if r >= l {
                        r + 1
                    } else {
                        r
                    }
                }
                _ => (draw % v) as usize,
            }
        };
        if self.last.len() >= MAX_SLOTS && !self.last.contains_key(slot_key) {
            self.last.clear();
        }
        self.last.insert(slot_key.to_string(), idx);
        idx
    }

    /// The last variant picked for `slot_key`.
    pub fn last(&self, slot_key: &str) -> Option<usize> {
        self.last.get(slot_key).copied()
    }
}

/// A uniform number in [0, 1) from a draw.
fn unit(x: u64) -> f64 {
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// Fills `{name}` placeholders from `vars`; a placeholder with no value
/// becomes empty text.
fn fill(template: &str, vars: &[(&str, String)]) -> String {
    let mut out = String::with_capacity(template.len());
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let after = &rest[open + 1..];
        match after.find('}') {
            Some(close) => {
                let key = &after[..close];
                if let Some((_, v)) = vars.iter().find(|(k, _)| *k == key) {
                    out.push_str(v);
                }
                rest = &after[close + 1..];
            }
            None => {
                out.push_str(&rest[open..]);
                rest = "";
            }
        }
    }
    out.push_str(rest);
    // Collapse spaces a missing value may leave.
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The placeholders in `s`, or a description of the first syntax problem.
fn placeholders(s: &str) -> Result<Vec<&str>, String> {
    let mut out = Vec::new();
    let mut rest = s;
    loop {
        let open = rest.find('{');
        let close = rest.find('}');
        match (open, close) {
            (None, None) => return Ok(out),
            (Some(o), Some(c)) if o < c => {
                let key = &rest[o + 1..c];
                if key.is_empty() || !key.chars().all(|ch| ch.is_ascii_lowercase() || ch == '_') {
                    return Err(format!("`{{{key}}}` is not a placeholder name"));
                }
                out.push(key);
                rest = &rest[c + 1..];
            }
            _ => return Err("has an unmatched `{` or `}`".into()),
        }
    }
}

fn valid_animation(path: &str) -> bool {
    path.len() <= 200
        && path.starts_with("animations/")
        && path.split('/').all(|seg| {
            !seg.is_empty()
                && seg != ".."
                && seg
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
        })
}

fn check_animations(c: &mut Checker, field: &str, list: &[String], required: bool) {
    if required && list.is_empty() {
        c.fail(field, "must list at least one animation");
    }
    let mut seen = BTreeSet::new();
    for (i, a) in list.iter().enumerate() {
        if !valid_animation(a) {
            c.fail(
                &format!("{field}[{i}]"),
                format!("\"{a}\" is not an animation path like animations/Stand/Gestures/Hey_1"),
            );
        } else if !seen.insert(a) {
            c.fail(&format!("{field}[{i}]"), format!("\"{a}\" is listed twice"));
        }
    }
}

fn check_voice(c: &mut Checker, field: &str, v: &Voice) {
    c.range(
        &format!("{field}.volume"),
        f64::from(v.volume),
        f64::from(VOLUME_RANGE.0),
        f64::from(VOLUME_RANGE.1),
    );
    c.range(
        &format!("{field}.speed"),
        f64::from(v.speed),
        f64::from(SPEED_RANGE.0),
        f64::from(SPEED_RANGE.1),
    );
    c.range(
        &format!("{field}.pitch"),
        f64::from(v.pitch),
        f64::from(PITCH_RANGE.0),
        f64::from(PITCH_RANGE.1),
    );
}

/// Checks a list of phrase variants.
fn check_phrases(
    c: &mut Checker,
    field: &str,
    list: &[String],
    min: usize,
    allowed: &[&str],
    required: &[&str],
) {
    if list.len() < min {
        c.fail(
            field,
            format!("has {} variants, needs at least {min}", list.len()),
        );
    }
    let mut seen = BTreeSet::new();
    for (i, s) in list.iter().enumerate() {
        let f = format!("{field}[{i}]");
        if s.trim().is_empty() {
            c.fail(&f, "must not be empty");
            continue;
        }
        if s.chars().count() > MAX_PHRASE_CHARS {
            c.fail(&f, format!("is longer than {MAX_PHRASE_CHARS} characters"));
        }
        if s.contains(['\\', '^']) {
            c.fail(
                &f,
                "must not contain `\\` or `^` (NAOqi markup); set the voice instead",
            );
        }
        if !seen.insert(s.trim()) {
            c.fail(&f, "repeats another variant");
        }
        match placeholders(s) {
            Err(e) => c.fail(&f, e),
            Ok(keys) => {
                for k in &keys {
                    if !allowed.contains(k) {
                        let list = if allowed.is_empty() {
                            "none".to_string()
                        } else {
                            allowed
                                .iter()
                                .map(|a| format!("{{{a}}}"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        };
                        c.fail(&f, format!("uses {{{k}}}, allowed here: {list}"));
                    }
                }
                for r in required {
                    if !keys.contains(r) {
                        c.fail(&f, format!("must contain {{{r}}}"));
                    }
                }
            }
        }
    }
}

impl PersonalityProfile {
    /// The shipped profile of `p`.
    pub fn builtin(p: Personality) -> Result<Self, AssetError> {
        let rel = format!("personalities/{}.toml", p.label());
        let source = assets::builtin(&rel)
            .ok_or_else(|| AssetError::new(format!("assets/{rel}"), None, "not built in"))?;
        let profile = Self::load(&source)?;
        if profile.personality != p {
            return Err(AssetError::new(
                source.display(),
                Some("personality".into()),
                format!("is `{}`, expected `{p}`", profile.personality),
            ));
        }
        Ok(profile)
    }

    /// Loads `extrovert`, `introvert` or a path.
    pub fn resolve(name_or_path: &str) -> Result<Self, AssetError> {
        Self::load(&assets::resolve("personalities", name_or_path))
    }

    /// Loads and checks a personality file.
    pub fn load(source: &Source) -> Result<Self, AssetError> {
        let p: PersonalityProfile = assets::load(source)?;
        p.check(&source.display())?;
        Ok(p)
    }

    fn check(&self, file: &str) -> Result<(), AssetError> {
        let mut c = Checker::new(file);
        if self.description.chars().count() > 500 {
            c.fail("description", "is longer than 500 characters");
        }
        check_voice(&mut c, "base_voice", &self.base_voice);
        for a in Action::ALL {
            let style = self.actions.get(*a);
            let base = format!("actions.{a}");
            if let Some(v) = &style.voice {
                check_voice(&mut c, &format!("{base}.voice"), v);
            }
            c.probability(
                &format!("{base}.animation_probability"),
                style.animation_probability,
            );
            check_animations(
                &mut c,
                &format!("{base}.animations"),
                &style.animations,
                true,
            );
        }
        // The actions must mean what the paper says they mean.
        let b = self.base_voice;
        match self.actions.enthusiastic.voice {
            None => c.fail(
                "actions.enthusiastic.voice",
                "is missing: a0 speaks louder, faster and higher than base_voice",
            ),
            Some(v) => {
                for (name, ok, mine, theirs) in [
                    (
                        "volume",
                        v.volume > b.volume,
                        u32::from(v.volume),
                        u32::from(b.volume),
                    ),
                    (
                        "speed",
                        v.speed > b.speed,
                        u32::from(v.speed),
                        u32::from(b.speed),
                    ),
                    (
                        "pitch",
                        v.pitch > b.pitch,
                        u32::from(v.pitch),
                        u32::from(b.pitch),
                    ),
                ] {
                    if !ok {
                        c.fail(
                            &format!("actions.enthusiastic.voice.{name}"),
                            format!("{mine} must be above base_voice.{name} ({theirs}): a0 is louder, faster and higher"),
                        );
                    }
                }
            }
        }
        if let Some(v) = self.actions.neutral.voice {
            if v != b {
                c.fail(
                    "actions.neutral.voice",
                    "differs from base_voice: a1 speaks with the personality's base voice; remove this field",
                );
            }
        }
        for a in Action::ALL {
            for (outcome, right) in [("right", true), ("wrong", false)] {
                for l in Language::ALL {
                    check_phrases(
                        &mut c,
                        &format!("feedback.{a}.{outcome}.{l}"),
                        self.feedback.get(*a).get(right, *l),
                        MIN_FEEDBACK_VARIANTS,
                        &[],
                        &[],
                    );
                }
            }
        }
        c.probability(
            "stage_gestures.animation_probability",
            self.stage_gestures.animation_probability,
        );
        check_animations(
            &mut c,
            "stage_gestures.animations",
            &self.stage_gestures.animations,
            true,
        );
        let fb = &self.stage_gestures.fallback;
        if !valid_tag(fb) && !valid_animation(fb) {
            c.fail(
                "stage_gestures.fallback",
                format!("\"{fb}\" is neither a tag like \"explain\" nor an animation path"),
            );
        }
        for s in Stage::ALL {
            let st = self.stages.get(*s);
            let base = format!("stages.{s}");
            for l in Language::ALL {
                check_phrases(
                    &mut c,
                    &format!("{base}.{l}"),
                    st.get(*l),
                    1,
                    s.allowed_placeholders(),
                    s.required_placeholders(),
                );
            }
            check_animations(&mut c, &format!("{base}.animations"), &st.animations, false);
            if let Some(p) = st.animation_probability {
                c.probability(&format!("{base}.animation_probability"), p);
            }
        }
        c.finish()
    }

    /// Every animation path the profile may send, sorted.
    pub fn animation_paths(&self) -> BTreeSet<String> {
        let mut out = BTreeSet::new();
        for a in Action::ALL {
            out.extend(self.actions.get(*a).animations.iter().cloned());
        }
        out.extend(self.stage_gestures.animations.iter().cloned());
        for s in Stage::ALL {
            out.extend(self.stages.get(*s).animations.iter().cloned());
        }
        if valid_animation(&self.stage_gestures.fallback) {
            out.insert(self.stage_gestures.fallback.clone());
        }
        out
    }

    /// The profile for a robot that lacks the animations in `missing`:
    /// each list keeps its installed animations; a list left with none
    /// gets the fallback gesture (`stage_gestures.fallback`), so no
    /// rendering ever names a missing path. Chances and phrases stay.
    pub fn without_animations(&self, missing: &BTreeSet<String>) -> PersonalityProfile {
        let mut p = self.clone();
        if missing.is_empty() {
            return p;
        }
        let fallback = if missing.contains(&self.stage_gestures.fallback) {
            DEFAULT_FALLBACK.to_string()
        } else {
            self.stage_gestures.fallback.clone()
        };
        let keep = |list: &mut Vec<String>| {
            let before = list.len();
            list.retain(|a| !missing.contains(a));
            if before > 0 && list.is_empty() {
                list.push(fallback.clone());
            }
        };
        keep(&mut p.actions.enthusiastic.animations);
        keep(&mut p.actions.neutral.animations);
        keep(&mut p.actions.stimulating.animations);
        keep(&mut p.stage_gestures.animations);
        for s in Stage::ALL {
            keep(&mut p.stages.get_mut(*s).animations);
        }
        p
    }

    /// The voice of `action`.
    pub fn voice(&self, action: Action) -> Voice {
        self.actions.get(action).voice.unwrap_or(self.base_voice)
    }

    fn gesture(
        &self,
        slot: &str,
        pool: &[String],
        probability: f64,
        picker: &mut PhrasePicker,
        draw: u64,
    ) -> Option<String> {
        if pool.is_empty() || unit(splitmix64(draw ^ 0x5bd1_e995)) >= probability {
            return None;
        }
        let i = picker.pick(slot, pool.len(), splitmix64(draw ^ 0x2545_f491));
        pool.get(i).cloned()
    }

    /// What to say after an answer when the policy chose `action`.
    pub fn feedback(
        &self,
        action: Action,
        right: bool,
        lang: Language,
        picker: &mut PhrasePicker,
        draw: u64,
    ) -> Rendered {
        let outcome = if right { "right" } else { "wrong" };
        let slot = format!("{}/{action}/{outcome}/{lang}", self.personality);
        let variants = self.feedback.get(action).get(right, lang);
        let i = picker.pick(&slot, variants.len(), splitmix64(draw));
        let style = self.actions.get(action);
        let animation = self.gesture(
            &format!("{}/{action}/animation", self.personality),
            &style.animations,
            style.animation_probability,
            picker,
            draw,
        );
        Rendered {
            text: variants
                .get(i)
                .map(|s| s.trim().to_string())
                .unwrap_or_default(),
            voice: self.voice(action),
            animation,
            phrase_id: format!("{slot}/{i}"),
        }
    }

    /// A stage phrase in the base voice, with `vars` filling its
    /// placeholders (e.g. `[("title", "Tiramisù".into())]`).
    pub fn stage(
        &self,
        stage: Stage,
        lang: Language,
        vars: &[(&str, String)],
        picker: &mut PhrasePicker,
        draw: u64,
    ) -> Rendered {
        let slot = format!("{}/stage/{stage}/{lang}", self.personality);
        let st = self.stages.get(stage);
        let variants = st.get(lang);
        let i = picker.pick(&slot, variants.len(), splitmix64(draw));
        let (pool, probability) = if st.animations.is_empty() {
            (
                &self.stage_gestures.animations,
                st.animation_probability
                    .unwrap_or(self.stage_gestures.animation_probability),
            )
        } else {
            (
                &st.animations,
                st.animation_probability
                    .unwrap_or(self.stage_gestures.animation_probability),
            )
        };
        let animation = self.gesture(
            &format!("{}/stage/{stage}/animation", self.personality),
            pool,
            probability,
            picker,
            draw,
        );
        Rendered {
            text: variants.get(i).map(|s| fill(s, vars)).unwrap_or_default(),
            voice: self.base_voice,
            animation,
            phrase_id: format!("{slot}/{i}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn profile(p: Personality) -> PersonalityProfile {
        match PersonalityProfile::builtin(p) {
            Ok(x) => x,
            Err(e) => panic!("{e}"),
        }
    }

    fn shipped_text(p: Personality) -> String {
        assets::builtin(&format!("personalities/{}.toml", p.label()))
            .and_then(|s| s.read().ok())
            .unwrap_or_default()
    }

    fn load_error(text: String) -> String {
        let src = Source::Builtin {
            name: "bad.toml",
            text: Box::leak(text.into_boxed_str()),
        };
        match PersonalityProfile::load(&src) {
            Ok(_) => panic!("accepted"),
            Err(e) => {
                let s = e.to_string();
                assert!(!s.contains('\n'), "{s}");
                s
            }
        }
    }

    fn edited(p: Personality, from: &str, to: &str) -> String {
        let text = shipped_text(p);
        let bad = text.replacen(from, to, 1);
        assert_ne!(bad, text, "test expects `{from}` in {p}.toml");
        load_error(bad)
    }

    fn check_error(p: &PersonalityProfile) -> String {
        match p.check("x.toml") {
            Ok(()) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    }

    fn mean_len(list: &[String]) -> f64 {
        list.iter().map(|s| s.chars().count()).sum::<usize>() as f64 / list.len().max(1) as f64
    }

    #[test]
    fn shipped_profiles_load_complete() {
        for p in Personality::ALL {
            let x = profile(*p);
            assert_eq!(x.personality, *p);
            for a in Action::ALL {
                for right in [true, false] {
                    for l in Language::ALL {
                        assert!(x.feedback.get(*a).get(right, *l).len() >= 3);
                    }
                }
            }
            for s in Stage::ALL {
                for l in Language::ALL {
                    assert!(!x.stages.get(*s).get(*l).is_empty(), "{p} {s} {l}");
                }
            }
        }
        assert_eq!(
            PersonalityProfile::resolve("introvert").map(|p| p.personality),
            Ok(Personality::Introvert)
        );
        assert_eq!(
            Personality::from_label("EXTROVERT"),
            Some(Personality::Extrovert)
        );
        assert_eq!(Personality::from_label("ambivert"), None);
    }

    #[test]
    fn shipped_animations_are_known_pepper_animations() {
        for p in Personality::ALL {
            let x = profile(*p);
            let mut all: Vec<&String> = Action::ALL
                .iter()
                .flat_map(|a| x.actions.get(*a).animations.iter())
                .collect();
            all.extend(x.stage_gestures.animations.iter());
            for s in Stage::ALL {
                all.extend(x.stages.get(*s).animations.iter());
            }
            assert!(all.len() > 10);
            // Every path is in Pepper's animation library as public dumps of
            // ALBehaviorManager.getInstalledBehaviors list it (the fake
            // Pepper's installed behaviours come from the same list).
            let public: BTreeSet<&str> = include_str!("../../tests/python/pepper_behaviors.txt")
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .collect();
            for a in all {
                assert!(
                    public.contains(a.as_str()),
                    "{p}: {a} is not in Pepper's library"
                );
            }
        }
    }

    #[test]
    fn extrovert_is_louder_faster_higher_and_gestures_more() {
        let e = profile(Personality::Extrovert);
        let i = profile(Personality::Introvert);
        assert!(
            e.base_voice.exceeds(&i.base_voice),
            "{:?} vs {:?}",
            e.base_voice,
            i.base_voice
        );
        for x in [&e, &i] {
            assert!(x.voice(Action::Enthusiastic).exceeds(&x.base_voice));
            assert_eq!(x.voice(Action::Neutral), x.base_voice);
            // a2 is slower and clearer than a0.
            assert!(x.voice(Action::Stimulating).speed < x.voice(Action::Enthusiastic).speed);
        }
        for a in Action::ALL {
            assert!(e.voice(*a).exceeds(&i.voice(*a)), "{a}");
            let (pe, pi) = (e.actions.get(*a), i.actions.get(*a));
            assert!(pe.animation_probability > pi.animation_probability, "{a}");
            for right in [true, false] {
                for l in Language::ALL {
                    let le = mean_len(e.feedback.get(*a).get(right, *l));
                    let li = mean_len(i.feedback.get(*a).get(right, *l));
                    assert!(le > li, "{a} {right} {l}: {le} <= {li}");
                }
            }
        }
        assert!(e.stage_gestures.animation_probability > i.stage_gestures.animation_probability);
        // The enthusiastic action gestures most.
        for x in [&e, &i] {
            let p = |a| x.actions.get(a).animation_probability;
            assert!(p(Action::Enthusiastic) > p(Action::Neutral));
        }
    }

    #[test]
    fn bad_values_are_named() {
        let e = edited(
            Personality::Extrovert,
            "base_voice = { volume = 80",
            "base_voice = { volume = 150",
        );
        assert!(
            e.contains("`base_voice.volume`") && e.contains("150"),
            "{e}"
        );
        let e = edited(Personality::Introvert, "speed = 85", "speed = 20");
        assert!(e.contains("`actions.stimulating.voice.speed`"), "{e}");
        let e = edited(
            Personality::Extrovert,
            "\n[actions.enthusiastic]",
            "\ncolour = \"red\"\n[actions.enthusiastic]",
        );
        assert!(e.starts_with("bad.toml:") && e.contains("colour"), "{e}");
        let e = edited(
            Personality::Extrovert,
            "{grams} grammi!",
            "{weight} grammi!",
        );
        assert!(
            e.contains("`stages.ingredient.it[0]`") && e.contains("{weight}"),
            "{e}"
        );
        let e = edited(
            Personality::Introvert,
            "{name}, {grams} grammi.",
            "{name}, grammi.",
        );
        assert!(
            e.contains("`stages.ingredient.it[0]`") && e.contains("{grams}"),
            "{e}"
        );
        let e = edited(
            Personality::Introvert,
            "Gliela ripeto.",
            "Gliela {title} ripeto.",
        );
        assert!(
            e.contains("stages.repeat_question.it[0]") && e.contains("none"),
            "{e}"
        );
        let e = edited(
            Personality::Introvert,
            "\"Giusto.\"",
            "\"Giusto \\\\rspd=400\\\\ .\"",
        );
        assert!(
            e.contains("feedback.neutral.right.it[0]") && e.contains("markup"),
            "{e}"
        );
        let e = edited(
            Personality::Introvert,
            "animation_probability = 0.25",
            "animation_probability = 1.5",
        );
        assert!(e.contains("`actions.neutral.animation_probability`"), "{e}");
    }

    #[test]
    fn missing_language_is_named() {
        let text = shipped_text(Personality::Introvert);
        let table = text.find("[feedback.neutral.wrong]").expect("table");
        let start = table + text[table..].find("\nen = [").expect("en list");
        let end = start + 1 + text[start + 1..].find("\n]").expect("end") + 2;
        let mut bad = text.clone();
        bad.replace_range(start..end, "");
        let e = load_error(bad);
        assert!(e.contains("missing field") && e.contains("en"), "{e}");
    }

    #[test]
    fn the_actions_must_keep_their_meaning() {
        let mut p = profile(Personality::Extrovert);
        p.actions.enthusiastic.voice = Some(p.base_voice);
        let e = check_error(&p);
        assert!(e.contains("`actions.enthusiastic.voice.volume`"), "{e}");
        let mut p = profile(Personality::Extrovert);
        p.actions.neutral.voice = Some(Voice::DEFAULT);
        assert!(check_error(&p).contains("actions.neutral.voice"));
        let mut p = profile(Personality::Introvert);
        p.feedback.stimulating.wrong.en.pop();
        let e = check_error(&p);
        assert!(
            e.contains("feedback.stimulating.wrong.en") && e.contains("at least 3"),
            "{e}"
        );
        let mut p = profile(Personality::Introvert);
        p.actions.neutral.animations.clear();
        assert!(check_error(&p).contains("actions.neutral.animations"));
        let mut p = profile(Personality::Introvert);
        p.stages.greeting.animations = vec!["animations/../../etc/passwd".into()];
        assert!(check_error(&p).contains("stages.greeting.animations[0]"));
        let mut p = profile(Personality::Introvert);
        p.feedback.neutral.right.it[1] = p.feedback.neutral.right.it[0].clone();
        assert!(check_error(&p).contains("repeats"));
    }

    #[test]
    fn picker_never_repeats_and_uses_every_variant() {
        let mut rng = crate::rng::Rng::seeded(3);
        for variants in 2..=5 {
            let mut picker = PhrasePicker::new();
            let mut prev = None;
            let mut seen = vec![0usize; variants];
            for _ in 0..1000 {
                let i = picker.pick("slot", variants, rng.next_u64());
                assert!(i < variants);
                assert_ne!(Some(i), prev, "repeat with {variants} variants");
                seen[i] += 1;
                prev = Some(i);
            }
            assert!(seen.iter().all(|n| *n > 100), "{seen:?}");
        }
        // Even an adversarial draw cannot make it repeat.
        let mut picker = PhrasePicker::new();
        let mut prev = None;
        for _ in 0..1000 {
            let i = picker.pick("s", 3, 0);
            assert_ne!(Some(i), prev);
            prev = Some(i);
        }
        let mut picker = PhrasePicker::new();
        assert_eq!(picker.pick("one", 1, 99), 0);
        assert_eq!(picker.pick("one", 1, 98), 0);
        assert_eq!(picker.pick("none", 0, 98), 0);
        assert_eq!(picker.last("one"), Some(0));
    }

    #[test]
    fn feedback_renders_deterministically_without_repeats() {
        let p = profile(Personality::Extrovert);
        let mut a = PhrasePicker::new();
        let mut b = PhrasePicker::new();
        let mut rng = crate::rng::Rng::seeded(11);
        let mut prev = String::new();
        let mut animated = 0;
        for _ in 0..200 {
            let d = rng.next_u64();
            let r = p.feedback(Action::Enthusiastic, true, Language::It, &mut a, d);
            assert_eq!(
                r,
                p.feedback(Action::Enthusiastic, true, Language::It, &mut b, d)
            );
            assert!(
                r.phrase_id.starts_with("extrovert/enthusiastic/right/it/"),
                "{}",
                r.phrase_id
            );
            assert_ne!(r.phrase_id, prev);
            assert_eq!(r.voice, p.voice(Action::Enthusiastic));
            assert!(p.feedback.enthusiastic.right.it.contains(&r.text));
            if let Some(anim) = &r.animation {
                assert!(p.actions.enthusiastic.animations.contains(anim));
                animated += 1;
            }
            prev = r.phrase_id;
        }
        assert!(animated > 150, "{animated}");
        let i = profile(Personality::Introvert);
        let r = i.feedback(Action::Neutral, false, Language::En, &mut a, 5);
        assert!(r.phrase_id.starts_with("introvert/neutral/wrong/en/"));
        assert_eq!(r.voice, i.base_voice);
    }

    #[test]
    fn stage_phrases_fill_placeholders() {
        let p = profile(Personality::Introvert);
        let mut picker = PhrasePicker::new();
        let vars = [("name", "aglio".to_string()), ("grams", "10".to_string())];
        for d in 0..20u64 {
            let r = p.stage(Stage::Ingredient, Language::It, &vars, &mut picker, d);
            assert!(
                r.text.contains("aglio") && r.text.contains("10 grammi"),
                "{}",
                r.text
            );
            assert!(!r.text.contains('{'));
            assert_eq!(r.voice, p.base_voice);
            assert!(r.phrase_id.starts_with("introvert/stage/ingredient/it/"));
        }
        let r = p.stage(
            Stage::Ending,
            Language::En,
            &[("score", "6".into()), ("total", "8".into())],
            &mut picker,
            1,
        );
        assert!(r.text.contains('6') && r.text.contains('8'), "{}", r.text);
        let r = p.stage(
            Stage::QuestionIntro,
            Language::It,
            &[("n", "3".into()), ("total", "8".into())],
            &mut picker,
            2,
        );
        assert!(r.text.contains('3'), "{}", r.text);
        // A missing value leaves no braces behind.
        let r = p.stage(Stage::InstructionIntro, Language::En, &[], &mut picker, 1);
        assert!(
            !r.text.contains('{') && !r.text.contains("  "),
            "{}",
            r.text
        );
        let e = profile(Personality::Extrovert);
        let r = e.stage(Stage::Greeting, Language::It, &[], &mut picker, 1);
        assert_eq!(
            r.animation.as_deref(),
            Some("animations/Stand/Gestures/Hey_1")
        );
    }

    #[test]
    fn tagged_text_clamps_and_strips_markup() {
        let v = Voice {
            volume: 90,
            speed: 110,
            pitch: 115,
        };
        assert_eq!(
            tagged_text(&v, "Bravissimo!"),
            "\\vol=90\\ \\rspd=110\\ \\vct=115\\ Bravissimo!"
        );
        let wild = Voice {
            volume: 255,
            speed: 10,
            pitch: 999,
        };
        assert_eq!(
            tagged_text(&wild, "x"),
            "\\vol=100\\ \\rspd=50\\ \\vct=200\\ x"
        );
        let wild = Voice {
            volume: 0,
            speed: 1000,
            pitch: 0,
        };
        assert_eq!(
            tagged_text(&wild, "x"),
            "\\vol=0\\ \\rspd=400\\ \\vct=50\\ x"
        );
        let t = tagged_text(&v, "a \\vol=100\\ b ^start(x)");
        assert_eq!(t.matches('\\').count(), 6, "{t}");
        assert!(!t.contains('^'));
    }

    #[test]
    fn missing_animations_are_never_rendered_and_an_empty_list_falls_back() {
        for p in [Personality::Extrovert, Personality::Introvert] {
            let full = profile(p);
            let all = full.animation_paths();
            assert!(!all.is_empty());
            // Nothing missing: the same profile.
            assert_eq!(full.without_animations(&BTreeSet::new()), full);
            // Each path missing in turn, then all of them.
            let mut cases: Vec<BTreeSet<String>> =
                all.iter().map(|a| BTreeSet::from([a.clone()])).collect();
            cases.push(all.clone());
            for missing in cases {
                let q = full.without_animations(&missing);
                let mut picker = PhrasePicker::new();
                for draw in 0..400u64 {
                    let mut rendered = Vec::new();
                    for a in Action::ALL {
                        for right in [true, false] {
                            rendered.push(q.feedback(*a, right, Language::It, &mut picker, draw));
                        }
                    }
                    for st in Stage::ALL {
                        rendered.push(q.stage(*st, Language::En, &[], &mut picker, draw));
                    }
                    for r in rendered {
                        if let Some(a) = r.animation {
                            assert!(!missing.contains(&a), "{p}: rendered missing {a}");
                        }
                    }
                }
                // No list the file gave gestures is left without one.
                for a in Action::ALL {
                    assert!(!q.actions.get(*a).animations.is_empty());
                }
                assert!(!q.stage_gestures.animations.is_empty());
            }
            let none = full.without_animations(&all);
            assert_eq!(
                none.actions.enthusiastic.animations,
                vec![DEFAULT_FALLBACK.to_string()]
            );
        }
    }

    #[test]
    fn the_fallback_gesture_is_a_tag_or_a_path() {
        let text = shipped_text(Personality::Introvert);
        assert!(text.contains("fallback = \"explain\"\n"));
        let with = |fb: &str| {
            text.replace(
                "fallback = \"explain\"\n",
                &format!("fallback = \"{fb}\"\n"),
            )
        };
        let e = load_error(with("Explain Me!"));
        assert!(e.contains("stage_gestures.fallback"), "{e}");
        for ok in [
            "explain",
            "body language",
            "animations/Stand/Gestures/Explain_1",
        ] {
            let src = Source::Builtin {
                name: "ok.toml",
                text: Box::leak(with(ok).into_boxed_str()),
            };
            let p = PersonalityProfile::load(&src).unwrap_or_else(|e| panic!("{ok}: {e}"));
            assert_eq!(p.stage_gestures.fallback, ok);
        }
    }
}
