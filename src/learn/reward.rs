//! The reward function (`assets/reward.toml`), as data: the paper calls
//! its reward weights its weakest point, to be tuned with facilitators.
//!
//! ```text
//! r = engagement[next level] + right_answer * [next answer right]
//!     + step_penalty + consecutive_low * [previous and next level both low]
//! ```
//!
//! After the last question there is no answer, so the final decision of a
//! session is rewarded by the engagement terms only.

use crate::assets::{self, AssetError, Checker, Source};
use crate::model::PerLevel;
use crate::model::{Answer, Engagement};
use serde::Deserialize;

/// Reward weights.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Reward {
    /// The paper's constant per-step penalty (-0.05).
    pub step_penalty: f64,
    /// Added when the next answer is right.
    pub right_answer: f64,
    /// Added when the user stays in low engagement (previous and next low).
    pub consecutive_low: f64,
    /// Weight of the next engagement level.
    pub engagement: PerLevel<f64>,
}

impl Reward {
    /// Loads the shipped file, or `path`.
    pub fn resolve(path: Option<&str>) -> Result<Self, AssetError> {
        let source = match path {
            Some(p) => Source::Path(p.into()),
            None => assets::builtin("reward.toml")
                .ok_or_else(|| AssetError::new("assets/reward.toml", None, "not built in"))?,
        };
        Self::load(&source)
    }

    /// Loads and checks a reward file.
    pub fn load(source: &Source) -> Result<Self, AssetError> {
        let r: Reward = assets::load(source)?;
        let file = source.display();
        let mut c = Checker::new(&file);
        for (k, v) in [
            ("step_penalty", r.step_penalty),
            ("right_answer", r.right_answer),
            ("consecutive_low", r.consecutive_low),
            ("engagement.low", r.engagement.low),
            ("engagement.medium", r.engagement.medium),
            ("engagement.high", r.engagement.high),
        ] {
            c.range(k, v, -100.0, 100.0);
        }
        c.finish()?;
        Ok(r)
    }

    /// Reward for moving from `previous` to `next` with `answer` at the next
    /// question (`None` after the last question).
    pub fn reward(&self, previous: Engagement, next: Engagement, answer: Option<Answer>) -> f64 {
        let mut r = self.engagement.get(next) + self.step_penalty;
        if answer == Some(Answer::Right) {
            r += self.right_answer;
        }
        if previous == Engagement::Low && next == Engagement::Low {
            r += self.consecutive_low;
        }
        r
    }

    /// The reward as a table indexed `[previous][next][answer kind]`, where
    /// answer kind is 0 right, 1 wrong, 2 none (after the last question).
    pub fn table(&self) -> [[[f64; 3]; 3]; 3] {
        let mut t = [[[0.0; 3]; 3]; 3];
        for p in Engagement::ALL {
            for n in Engagement::ALL {
                for (k, a) in [Some(Answer::Right), Some(Answer::Wrong), None]
                    .into_iter()
                    .enumerate()
                {
                    t[p.index()][n.index()][k] = self.reward(*p, *n, a);
                }
            }
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_reward_has_the_papers_step_penalty_and_punishes_staying_low() {
        let r = Reward::resolve(None).unwrap();
        assert_eq!(r.step_penalty, -0.05);
        let stay_low = r.reward(Engagement::Low, Engagement::Low, Some(Answer::Wrong));
        let fall_low = r.reward(Engagement::Medium, Engagement::Low, Some(Answer::Wrong));
        assert!(stay_low < fall_low);
        assert!(
            r.reward(Engagement::Low, Engagement::High, None)
                > r.reward(Engagement::Low, Engagement::Medium, None)
        );
    }

    #[test]
    fn bad_reward_file_is_refused_with_field() {
        let dir = std::env::temp_dir().join(format!("sar-reward-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.toml");
        std::fs::write(&p, "step_penalty = -0.05\nright_answer = 0.3\nconsecutive_low = inf\n[engagement]\nlow=-1\nmedium=0.4\nhigh=1\n").unwrap();
        let e = Reward::resolve(p.to_str()).unwrap_err().to_string();
        assert!(e.contains("consecutive_low"), "{e}");
        std::fs::write(&p, "step_penalty = -0.05\nright_answer = 0.3\nconsecutive_low = -0.5\n[engagement]\nlow=-1\nhigh=1\n").unwrap();
        let e = Reward::resolve(p.to_str()).unwrap_err().to_string();
        assert!(e.contains("missing field `medium`"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
