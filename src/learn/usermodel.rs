//! Simulated users (`assets/user-models/*.toml`): how a healthy or MCI
//! user's hidden engagement reacts to the robot's actions, and what the
//! robot then observes (gaze, smile, right or wrong answer).
//!
//! [`UserModel`] is the checked file; [`CompiledUser`] turns it into alias
//! tables so that the trainer's inner loop draws an observation or a
//! transition with one random number and no allocation.

use crate::assets::{self, AssetError, Checker, Source};
use crate::model::{Action, Answer, Engagement, Gaze, Observation, Smile};
use crate::model::{PerAction, PerLevel};
use crate::rng::{Alias, Rng};
use serde::Deserialize;

/// A distribution over engagement levels.
pub type LevelDist = PerLevel<f64>;

/// A gaze distribution.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GazeDist {
    pub robot: f64,
    pub tablet: f64,
    pub up: f64,
    pub left: f64,
    pub right: f64,
}

impl GazeDist {
    pub fn get(&self, g: Gaze) -> f64 {
        match g {
            Gaze::Robot => self.robot,
            Gaze::Tablet => self.tablet,
            Gaze::Up => self.up,
            Gaze::Left => self.left,
            Gaze::Right => self.right,
        }
    }
}

/// A smile distribution.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SmileDist {
    pub none: f64,
    pub smiling: f64,
    pub broad: f64,
}

impl SmileDist {
    pub fn get(&self, s: Smile) -> f64 {
        match s {
            Smile::None => self.none,
            Smile::Smiling => self.smiling,
            Smile::Broad => self.broad,
        }
    }
}

/// What a user at one hidden engagement level shows.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LevelBehaviour {
    pub p_right: f64,
    pub gaze: GazeDist,
    pub smile: SmileDist,
}

/// How the simulated Pepper voices the user (not used in training).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Response {
    /// Mean seconds from the end of a question to the spoken answer.
    pub delay_s: PerLevel<f64>,
    /// Probability of no answer within the timeout.
    pub silent: PerLevel<f64>,
    /// Mean speech-recognition confidence of an answer.
    pub asr_confidence: f64,
}

/// Where a fitted model came from (`[provenance]`, written by
/// `sar-adapt fit`; designed models have none).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FitProvenance {
    /// `em-iohmm`: expectation-maximisation for an input-output HMM.
    pub method: String,
    pub sar_adapt_version: String,
    /// Sessions and questions the model was fitted to.
    pub sessions: u64,
    pub questions: u64,
    /// Log-likelihood of those sessions under the model (natural log).
    pub log_likelihood: f64,
    pub iterations: u64,
    pub converged: bool,
    pub restarts: u64,
    /// Restarts that ended at the best log-likelihood.
    pub restarts_at_best: u64,
    /// Dirichlet pseudo-count added to every expected count.
    pub pseudo_count: f64,
    pub seed: u64,
    /// Expected number of observed transitions per (level, action).
    pub support: PerLevel<PerAction<f64>>,
}

/// A simulated user model, as in the file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UserModel {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub initial: LevelDist,
    pub levels: PerLevel<LevelBehaviour>,
    pub transitions: PerLevel<PerAction<LevelDist>>,
    pub response: Response,
    /// Present in a fitted model.
    #[serde(default)]
    pub provenance: Option<FitProvenance>,
}

fn level_entries(d: &LevelDist) -> [(&'static str, f64); 3] {
    [("low", d.low), ("medium", d.medium), ("high", d.high)]
}

impl UserModel {
    /// Loads `healthy`, `mci` or a path.
    pub fn resolve(name_or_path: &str) -> Result<Self, AssetError> {
        Self::load(&assets::resolve("user-models", name_or_path))
    }

    /// Loads and checks a user-model file.
    pub fn load(source: &Source) -> Result<Self, AssetError> {
        let m: UserModel = assets::load(source)?;
        m.check(&source.display())?;
        Ok(m)
    }

    fn check(&self, file: &str) -> Result<(), AssetError> {
        let mut c = Checker::new(file);
        if self.name.trim().is_empty() || self.name.len() > 64 {
            c.fail("name", "must be 1 to 64 characters");
        }
        c.distribution("initial", &level_entries(&self.initial));
        for e in Engagement::ALL {
            let l = self.levels.at(*e);
            let base = format!("levels.{e}");
            c.probability(&format!("{base}.p_right"), l.p_right);
            let g: Vec<(&str, f64)> = Gaze::ALL
                .iter()
                .map(|g| (g.label(), l.gaze.get(*g)))
                .collect();
            c.distribution(&format!("{base}.gaze"), &g);
            let s: Vec<(&str, f64)> = Smile::ALL
                .iter()
                .map(|s| (s.label(), l.smile.get(*s)))
                .collect();
            c.distribution(&format!("{base}.smile"), &s);
            for a in Action::ALL {
                let d = self.transitions.at(*e).get(*a);
                c.distribution(&format!("transitions.{e}.{a}"), &level_entries(d));
            }
            c.range(
                &format!("response.delay_s.{e}"),
                self.response.delay_s.get(*e),
                0.0,
                60.0,
            );
            c.probability(
                &format!("response.silent.{e}"),
                self.response.silent.get(*e),
            );
        }
        c.probability("response.asr_confidence", self.response.asr_confidence);
        if let Some(p) = &self.provenance {
            for (k, v) in [
                ("provenance.method", &p.method),
                ("provenance.sar_adapt_version", &p.sar_adapt_version),
            ] {
                if v.is_empty() || v.len() > 64 || v.chars().any(char::is_control) {
                    c.fail(k, "must be 1 to 64 printable characters");
                }
            }
            if p.sessions == 0 || p.questions < p.sessions {
                c.fail(
                    "provenance.questions",
                    "a fit needs at least one session and a question per session",
                );
            }
            if !(p.log_likelihood.is_finite() && p.log_likelihood <= 0.0) {
                c.fail(
                    "provenance.log_likelihood",
                    format!(
                        "{} is not a log-likelihood (finite, <= 0)",
                        p.log_likelihood
                    ),
                );
            }
            if p.restarts_at_best > p.restarts || p.restarts == 0 {
                c.fail(
                    "provenance.restarts_at_best",
                    "must be between 1 and `restarts`",
                );
            }
            c.range("provenance.pseudo_count", p.pseudo_count, 0.0, 100.0);
            for e in Engagement::ALL {
                for a in Action::ALL {
                    c.range(
                        &format!("provenance.support.{e}.{a}"),
                        *p.support.at(*e).get(*a),
                        0.0,
                        1e12,
                    );
                }
            }
        }
        c.finish()
    }

    /// Probability of observation `obs` from a user at hidden level `e`.
    pub fn observation_probability(&self, e: Engagement, obs: Observation) -> f64 {
        let l = self.levels.at(e);
        let pa = match obs.answer {
            Answer::Right => l.p_right,
            Answer::Wrong => 1.0 - l.p_right,
        };
        l.gaze.get(obs.gaze) * l.smile.get(obs.smile) * pa
    }

    /// The alias-table form for simulation.
    pub fn compile(&self) -> CompiledUser {
        let initial = Alias::new(&[self.initial.low, self.initial.medium, self.initial.high]);
        let mut observe = [Alias::new(&[1.0; Observation::COUNT]); 3];
        let mut transition = [[Alias::new(&[1.0, 0.0, 0.0]); 3]; 3];
        for e in Engagement::ALL {
            let mut w = [0f64; Observation::COUNT];
            for (i, slot) in w.iter_mut().enumerate() {
                if let Some(obs) = Observation::from_index(i) {
                    *slot = self.observation_probability(*e, obs);
                }
            }
            observe[e.index()] = Alias::new(&w);
            for a in Action::ALL {
                let d = self.transitions.at(*e).get(*a);
                transition[e.index()][a.index()] = Alias::new(&[d.low, d.medium, d.high]);
            }
        }
        CompiledUser {
            initial,
            observe,
            transition,
        }
    }
}

/// A user model as alias tables: the simulator's and trainer's fast path.
#[derive(Debug, Clone)]
pub struct CompiledUser {
    initial: Alias<3>,
    observe: [Alias<{ Observation::COUNT }>; 3],
    transition: [[Alias<3>; 3]; 3],
}

impl CompiledUser {
    /// Hidden engagement at the first question.
    #[inline(always)]
    pub fn initial(&self, rng: &mut Rng) -> usize {
        self.initial.sample(rng)
    }

    /// Observation index drawn for hidden level `e`.
    #[inline(always)]
    pub fn observe(&self, e: usize, rng: &mut Rng) -> usize {
        self.observe[e].sample(rng)
    }

    /// Next hidden level after action `a` at hidden level `e`.
    #[inline(always)]
    pub fn transition(&self, e: usize, a: usize, rng: &mut Rng) -> usize {
        self.transition[e][a].sample(rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(name: &str) -> String {
        assets::builtin(&format!("user-models/{name}.toml"))
            .expect("shipped")
            .read()
            .expect("readable")
    }

    fn load_text(t: String) -> Result<UserModel, AssetError> {
        UserModel::load(&Source::Builtin {
            name: "test.toml",
            text: Box::leak(t.into_boxed_str()),
        })
    }

    #[test]
    fn shipped_models_load_and_differ_as_documented() {
        let h = UserModel::resolve("healthy").expect("healthy");
        let m = UserModel::resolve("mci").expect("mci");
        for e in Engagement::ALL {
            assert!(
                m.levels.at(*e).p_right < h.levels.at(*e).p_right,
                "MCI answers right less often"
            );
        }
        // MCI responds more to stimulation when low.
        let low = Engagement::Low;
        assert!(m.transitions.at(low).stimulating.low < m.transitions.at(low).enthusiastic.low);
        // Healthy users respond better to enthusiasm when engaged.
        let hi = Engagement::High;
        assert!(h.transitions.at(hi).enthusiastic.high > h.transitions.at(hi).stimulating.high);
        // MCI disengages faster.
        for a in Action::ALL {
            assert!(
                m.transitions.at(Engagement::Medium).get(*a).low
                    > h.transitions.at(Engagement::Medium).get(*a).low
            );
        }
    }

    #[test]
    fn observation_probabilities_sum_to_one() {
        let h = UserModel::resolve("healthy").unwrap();
        for e in Engagement::ALL {
            let s: f64 = (0..Observation::COUNT)
                .map(|i| h.observation_probability(*e, Observation::from_index(i).unwrap()))
                .sum();
            assert!((s - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_files_get_one_line_errors_naming_the_field() {
        let t = text("healthy");
        let cases = [
            (
                t.replace("p_right = 0.60", "p_right = 1.60"),
                "levels.low.p_right",
            ),
            (
                t.replace("neutral      = { low = 0.75", "neutral      = { low = 0.85"),
                "transitions.low.neutral",
            ),
            (
                t.replace("[initial]\nlow = 0.10\n", "[initial]\n"),
                "missing field `low`",
            ),
            (
                t.replace("name = \"healthy\"", "name = \"healthy\"\ncolour = 1"),
                "unknown field `colour`",
            ),
            (
                t.replace("[transitions.high]", "[transitions.hihg]"),
                "unknown field `hihg`",
            ),
            (
                t.replace(
                    "stimulating  = { low = 0.10, medium = 0.45, high = 0.45 }\n\n# How",
                    "\n# How",
                ),
                "missing field `stimulating`",
            ),
            (
                t.replace("asr_confidence = 0.72", "asr_confidence = nan"),
                "response.asr_confidence",
            ),
        ];
        for (bad, want) in cases {
            assert_ne!(bad, t, "case for {want} did not change the file");
            let e = load_text(bad).expect_err(want).to_string();
            assert!(e.contains(want), "{e} should mention {want}");
            assert!(e.starts_with("test.toml"), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
}
