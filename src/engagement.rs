//! The engagement level: one documented function of gaze, smile, answer and
//! the previous level, used by the trainer, the simulator and the daemon.
//!
//! ```text
//! score = w_gaze[gaze] + w_smile[smile] + w_answer[answer] + w_previous[previous level]
//! level = low    if score <  cut.medium
//!         medium if cut.medium <= score < cut.high
//!         high   if score >= cut.high
//! ```
//!
//! The previous level's weight gives the estimate inertia: one glance away
//! does not drop an engaged user to low. Weights and cut points are data
//! (`assets/engagement.toml`) so facilitators can tune them; the first
//! question of a session uses `initial_level` as its previous level.

use crate::assets::{self, AssetError, Checker, Source};
use crate::model::{Answer, Engagement, Gaze, Observation, PerLevel, Smile, State};
use serde::Deserialize;

/// Weights per gaze class.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GazeWeights {
    pub robot: f64,
    pub tablet: f64,
    pub up: f64,
    pub left: f64,
    pub right: f64,
}

/// Weights per smile class.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SmileWeights {
    pub none: f64,
    pub smiling: f64,
    pub broad: f64,
}

/// Weights per answer.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AnswerWeights {
    pub right: f64,
    pub wrong: f64,
}

/// Cut points on the score.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Cuts {
    /// Scores at or above this are at least medium.
    pub medium: f64,
    /// Scores at or above this are high.
    pub high: f64,
}

/// The engagement function's parameters (`assets/engagement.toml`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EngagementParams {
    pub gaze: GazeWeights,
    pub smile: SmileWeights,
    pub answer: AnswerWeights,
    pub previous: PerLevel<f64>,
    pub cut: Cuts,
    pub initial_level: Engagement,
}

impl EngagementParams {
    /// The shipped parameters.
    pub fn builtin() -> Result<Self, AssetError> {
        Self::load(&builtin_source()?)
    }

    /// Loads and checks a parameter file.
    pub fn load(source: &Source) -> Result<Self, AssetError> {
        let p: EngagementParams = assets::load(source)?;
        p.check(&source.display())?;
        Ok(p)
    }

    fn check(&self, file: &str) -> Result<(), AssetError> {
        let mut c = Checker::new(file);
        for (k, v) in [
            ("gaze.robot", self.gaze.robot),
            ("gaze.tablet", self.gaze.tablet),
            ("gaze.up", self.gaze.up),
            ("gaze.left", self.gaze.left),
            ("gaze.right", self.gaze.right),
            ("smile.none", self.smile.none),
            ("smile.smiling", self.smile.smiling),
            ("smile.broad", self.smile.broad),
            ("answer.right", self.answer.right),
            ("answer.wrong", self.answer.wrong),
            ("previous.low", self.previous.low),
            ("previous.medium", self.previous.medium),
            ("previous.high", self.previous.high),
            ("cut.medium", self.cut.medium),
            ("cut.high", self.cut.high),
        ] {
            c.range(k, v, -100.0, 100.0);
        }
        if self.cut.medium.is_finite()
            && self.cut.high.is_finite()
            && self.cut.high <= self.cut.medium
        {
            c.fail("cut.high", "must be greater than cut.medium");
        }
        c.finish()
    }

    fn gaze_weight(&self, g: Gaze) -> f64 {
        match g {
            Gaze::Robot => self.gaze.robot,
            Gaze::Tablet => self.gaze.tablet,
            Gaze::Up => self.gaze.up,
            Gaze::Left => self.gaze.left,
            Gaze::Right => self.gaze.right,
        }
    }

    fn smile_weight(&self, s: Smile) -> f64 {
        match s {
            Smile::None => self.smile.none,
            Smile::Smiling => self.smile.smiling,
            Smile::Broad => self.smile.broad,
        }
    }

    /// The score before the cut points.
    pub fn score(&self, obs: Observation, previous: Engagement) -> f64 {
        let answer = match obs.answer {
            Answer::Right => self.answer.right,
            Answer::Wrong => self.answer.wrong,
        };
        self.gaze_weight(obs.gaze)
            + self.smile_weight(obs.smile)
            + answer
            + self.previous.get(previous)
    }

    /// The engagement level after an observation.
    pub fn level(&self, obs: Observation, previous: Engagement) -> Engagement {
        let s = self.score(obs, previous);
        if s >= self.cut.high {
            Engagement::High
        } else if s >= self.cut.medium {
            Engagement::Medium
        } else {
            Engagement::Low
        }
    }

    /// The full state after an observation.
    pub fn state(&self, obs: Observation, previous: Engagement) -> State {
        State::new(obs, self.level(obs, previous))
    }

    /// The function as a lookup table indexed by
    /// `observation.index() * 3 + previous.index()`, for the trainer's inner loop.
    pub fn table(&self) -> [Engagement; Observation::COUNT * Engagement::COUNT] {
        let mut t = [Engagement::Low; Observation::COUNT * Engagement::COUNT];
        for (i, slot) in t.iter_mut().enumerate() {
            if let (Some(obs), Some(prev)) = (
                Observation::from_index(i / Engagement::COUNT),
                Engagement::from_index(i % Engagement::COUNT),
            ) {
                *slot = self.level(obs, prev);
            }
        }
        t
    }
}

fn builtin_source() -> Result<Source, AssetError> {
    assets::builtin("engagement.toml")
        .ok_or_else(|| AssetError::new("assets/engagement.toml", None, "not built in"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> EngagementParams {
        EngagementParams::builtin().expect("shipped engagement.toml is valid")
    }

    #[test]
    fn attentive_smiling_right_answer_is_high_and_looking_away_is_low() {
        let p = params();
        let best = Observation {
            gaze: Gaze::Robot,
            smile: Smile::Broad,
            answer: Answer::Right,
        };
        let worst = Observation {
            gaze: Gaze::Left,
            smile: Smile::None,
            answer: Answer::Wrong,
        };
        assert_eq!(p.level(best, Engagement::Medium), Engagement::High);
        assert_eq!(p.level(worst, Engagement::Medium), Engagement::Low);
    }

    #[test]
    fn level_is_monotone_in_previous_level() {
        let p = params();
        for i in 0..Observation::COUNT {
            let obs = Observation::from_index(i).unwrap();
            let l = p.level(obs, Engagement::Low);
            let m = p.level(obs, Engagement::Medium);
            let h = p.level(obs, Engagement::High);
            assert!(l <= m && m <= h, "{obs:?}");
        }
    }

    #[test]
    fn every_level_is_reachable() {
        let t = params().table();
        for e in Engagement::ALL {
            assert!(t.contains(e), "{e} unreachable");
        }
    }

    #[test]
    fn table_matches_function() {
        let p = params();
        let t = p.table();
        for i in 0..Observation::COUNT {
            for e in Engagement::ALL {
                let obs = Observation::from_index(i).unwrap();
                assert_eq!(t[i * 3 + e.index()], p.level(obs, *e));
            }
        }
    }

    #[test]
    fn cut_order_is_checked() {
        let text = assets::builtin("engagement.toml").unwrap().read().unwrap();
        let bad = text.replace("high = 3.6", "high = -5.0");
        assert_ne!(bad, text, "test expects `high = 3.6` under [cut]");
        let src = Source::Builtin {
            name: "bad.toml",
            text: Box::leak(bad.into_boxed_str()),
        };
        let e = EngagementParams::load(&src).unwrap_err().to_string();
        assert!(e.contains("cut.high"), "{e}");
    }
}
