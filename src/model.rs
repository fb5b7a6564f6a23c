//! The state space and the action set: the one definition shared by the
//! trainer, the simulator and the daemon, so that the policy learned is the
//! policy run.
//!
//! A [`State`] is what the robot knows about the user after an answer:
//! where they looked ([`Gaze`]), how they smiled ([`Smile`]), whether the
//! answer was right ([`Answer`]) and the estimated [`Engagement`] level. The
//! paper's 5 x 3 x 2 x 3 = 90 states get a dense index
//! (`((gaze * 3 + smile) * 2 + answer) * 3 + engagement`) so that a Q-table
//! is a flat array of `90 * 3` values. The [`Schema`] written into every
//! Q-table file is derived from these enums, so a file made for another
//! encoding is refused rather than misread.

use serde::{Deserialize, Serialize};
use std::fmt;

macro_rules! label_enum {
    ($(#[$doc:meta])* $name:ident, $dim:literal, [$($variant:ident => $label:literal),+ $(,)?]) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(rename_all = "lowercase")]
        pub enum $name { $($variant),+ }

        impl $name {
            /// Every value, in index order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// Number of values.
            pub const COUNT: usize = [$($label),+].len();
            /// The dimension's name in the schema.
            pub const DIMENSION: &'static str = $dim;
            /// Labels in index order, as written in files and configs.
            pub const LABELS: &'static [&'static str] = &[$($label),+];

            /// Dense index of this value.
            pub fn index(self) -> usize { self as usize }

            /// The value with this dense index.
            pub fn from_index(i: usize) -> Option<Self> { Self::ALL.get(i).copied() }

            /// Label used in files, configs and logs.
            pub fn label(self) -> &'static str { Self::LABELS[self.index()] }

            /// Parses a label (case-insensitive).
            pub fn from_label(s: &str) -> Option<Self> {
                Self::LABELS.iter().position(|l| l.eq_ignore_ascii_case(s)).and_then(Self::from_index)
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result { f.write_str(self.label()) }
        }
    };
}

label_enum!(
    /// Where the user looked while answering (the paper's gaze direction).
    Gaze, "gaze", [Robot => "robot", Tablet => "tablet", Up => "up", Left => "left", Right => "right"]
);
label_enum!(
    /// How the user smiled.
    Smile, "smile", [None => "none", Smiling => "smiling", Broad => "broad"]
);
label_enum!(
    /// Whether the answer to the question was right.
    Answer, "answer", [Right => "right", Wrong => "wrong"]
);
label_enum!(
    /// The estimated engagement level (see [`crate::engagement`]).
    Engagement, "engagement", [Low => "low", Medium => "medium", High => "high"]
);
label_enum!(
    /// The robot's three behaviours (paper: a0, a1, a2).
    Action, "action", [Enthusiastic => "enthusiastic", Neutral => "neutral", Stimulating => "stimulating"]
);

impl Engagement {
    /// Numeric value used for means: low = 0, medium = 1, high = 2.
    pub fn value(self) -> f64 {
        self.index() as f64
    }
}

impl Action {
    /// The paper's name for the action (`a0`, `a1`, `a2`).
    pub fn paper_name(self) -> &'static str {
        ["a0", "a1", "a2"][self.index()]
    }
}

/// What the robot can observe of one answer, before the engagement level is
/// estimated: the first three dimensions of a [`State`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Observation {
    pub gaze: Gaze,
    pub smile: Smile,
    pub answer: Answer,
}

impl Observation {
    /// Number of distinct observations (5 x 3 x 2).
    pub const COUNT: usize = Gaze::COUNT * Smile::COUNT * Answer::COUNT;

    /// Dense index: `(gaze * 3 + smile) * 2 + answer`.
    pub fn index(self) -> usize {
        (self.gaze.index() * Smile::COUNT + self.smile.index()) * Answer::COUNT
            + self.answer.index()
    }

    /// Inverse of [`Observation::index`].
    pub fn from_index(i: usize) -> Option<Self> {
        if i >= Self::COUNT {
            return None;
        }
        let answer = Answer::from_index(i % Answer::COUNT)?;
        let rest = i / Answer::COUNT;
        let smile = Smile::from_index(rest % Smile::COUNT)?;
        let gaze = Gaze::from_index(rest / Smile::COUNT)?;
        Some(Observation {
            gaze,
            smile,
            answer,
        })
    }
}

/// The MDP state: an observation plus the estimated engagement level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct State {
    pub gaze: Gaze,
    pub smile: Smile,
    pub answer: Answer,
    pub engagement: Engagement,
}

impl State {
    /// Number of states (90).
    pub const COUNT: usize = Observation::COUNT * Engagement::COUNT;

    /// Builds a state from an observation and a level.
    pub fn new(obs: Observation, engagement: Engagement) -> Self {
        State {
            gaze: obs.gaze,
            smile: obs.smile,
            answer: obs.answer,
            engagement,
        }
    }

    /// The observed part of the state.
    pub fn observation(self) -> Observation {
        Observation {
            gaze: self.gaze,
            smile: self.smile,
            answer: self.answer,
        }
    }

    /// Dense index in `0..90`.
    pub fn index(self) -> usize {
        self.observation().index() * Engagement::COUNT + self.engagement.index()
    }

    /// Inverse of [`State::index`]; `None` out of range.
    pub fn from_index(i: usize) -> Option<Self> {
        if i >= Self::COUNT {
            return None;
        }
        let engagement = Engagement::from_index(i % Engagement::COUNT)?;
        let obs = Observation::from_index(i / Engagement::COUNT)?;
        Some(State::new(obs, engagement))
    }

    /// The state with index `i % 90`: a total version of
    /// [`State::from_index`] for indices the code itself computed.
    pub fn nth(i: usize) -> State {
        let i = i % Self::COUNT;
        let e = Engagement::ALL[i % Engagement::COUNT];
        let o = i / Engagement::COUNT;
        let answer = Answer::ALL[o % Answer::COUNT];
        let rest = o / Answer::COUNT;
        State {
            gaze: Gaze::ALL[rest / Smile::COUNT],
            smile: Smile::ALL[rest % Smile::COUNT],
            answer,
            engagement: e,
        }
    }

    /// Every state in index order.
    pub fn all() -> impl Iterator<Item = State> {
        (0..Self::COUNT).filter_map(State::from_index)
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "gaze={} smile={} answer={} engagement={}",
            self.gaze, self.smile, self.answer, self.engagement
        )
    }
}

/// One dimension of the state space, as recorded in a Q-table file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dimension {
    pub name: String,
    pub labels: Vec<String>,
}

/// The state-space encoding and the action labels. Two schemas are equal
/// only if every dimension has the same name, order and labels.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Schema {
    pub dimensions: Vec<Dimension>,
    pub actions: Vec<String>,
}

fn dim(name: &str, labels: &[&str]) -> Dimension {
    Dimension {
        name: name.to_string(),
        labels: labels.iter().map(|s| s.to_string()).collect(),
    }
}

impl Schema {
    /// The schema of this build: the one every Q-table must match.
    pub fn current() -> Self {
        Schema {
            dimensions: vec![
                dim(Gaze::DIMENSION, Gaze::LABELS),
                dim(Smile::DIMENSION, Smile::LABELS),
                dim(Answer::DIMENSION, Answer::LABELS),
                dim(Engagement::DIMENSION, Engagement::LABELS),
            ],
            actions: Action::LABELS.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Number of states the schema describes.
    pub fn state_count(&self) -> usize {
        self.dimensions.iter().map(|d| d.labels.len()).product()
    }

    /// Describes the first difference from `other`, if any.
    pub fn difference(&self, other: &Schema) -> Option<String> {
        if self.dimensions.len() != other.dimensions.len() {
            return Some(format!(
                "{} state dimensions, expected {}",
                self.dimensions.len(),
                other.dimensions.len()
            ));
        }
        for (a, b) in self.dimensions.iter().zip(&other.dimensions) {
            if a.name != b.name {
                return Some(format!("dimension `{}`, expected `{}`", a.name, b.name));
            }
            if a.labels != b.labels {
                return Some(format!(
                    "dimension `{}` has labels [{}], expected [{}]",
                    a.name,
                    a.labels.join(", "),
                    b.labels.join(", ")
                ));
            }
        }
        if self.actions != other.actions {
            return Some(format!(
                "actions [{}], expected [{}]",
                self.actions.join(", "),
                other.actions.join(", ")
            ));
        }
        None
    }
}

// ---- containers keyed by the state space ----------------------------------

/// A value per engagement level.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PerLevel<T> {
    pub low: T,
    pub medium: T,
    pub high: T,
}

impl<T: Copy> PerLevel<T> {
    pub fn get(&self, e: Engagement) -> T {
        match e {
            Engagement::Low => self.low,
            Engagement::Medium => self.medium,
            Engagement::High => self.high,
        }
    }
}

impl<T: Clone> PerLevel<T> {
    /// Borrowing access for non-`Copy` values.
    pub fn at(&self, e: Engagement) -> &T {
        match e {
            Engagement::Low => &self.low,
            Engagement::Medium => &self.medium,
            Engagement::High => &self.high,
        }
    }
}

/// A value per robot action.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PerAction<T> {
    pub enthusiastic: T,
    pub neutral: T,
    pub stimulating: T,
}

impl<T> PerAction<T> {
    pub fn get(&self, a: Action) -> &T {
        match a {
            Action::Enthusiastic => &self.enthusiastic,
            Action::Neutral => &self.neutral,
            Action::Stimulating => &self.stimulating,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_index_round_trips_and_is_dense() {
        let mut seen = [false; State::COUNT];
        for g in Gaze::ALL {
            for s in Smile::ALL {
                for a in Answer::ALL {
                    for e in Engagement::ALL {
                        let st = State {
                            gaze: *g,
                            smile: *s,
                            answer: *a,
                            engagement: *e,
                        };
                        let i = st.index();
                        assert!(i < State::COUNT);
                        assert!(!seen[i], "index {i} used twice");
                        seen[i] = true;
                        assert_eq!(State::from_index(i), Some(st));
                    }
                }
            }
        }
        assert!(seen.iter().all(|x| *x));
        assert_eq!(State::from_index(State::COUNT), None);
        for i in 0..State::COUNT {
            assert_eq!(Some(State::nth(i)), State::from_index(i));
        }
        assert_eq!(State::COUNT, 90);
    }

    #[test]
    fn labels_parse_back() {
        for a in Action::ALL {
            assert_eq!(Action::from_label(a.label()), Some(*a));
        }
        assert_eq!(Gaze::from_label("TABLET"), Some(Gaze::Tablet));
        assert_eq!(Gaze::from_label("down"), None);
    }

    #[test]
    fn schema_difference_names_the_dimension() {
        let a = Schema::current();
        let mut b = a.clone();
        b.dimensions[1].labels.pop();
        let d = a.difference(&b).unwrap_or_default();
        assert!(d.contains("smile"), "{d}");
        assert_eq!(a.difference(&a.clone()), None);
        assert_eq!(a.state_count(), 90);
    }
}
