//! Evaluation of a policy against a simulated user, beyond the paper
//! (which stops at convergence).
//!
//! Session `i` draws the user's randomness from stream `i` of the seed, and
//! every step draws the same number of values whatever the action, so all
//! policies evaluated with one seed face the same users (common random
//! numbers): differences are the policy's. Per session:
//! - return: the sum of the rewards of its decisions;
//! - engagement: the mean estimated level (low 0, medium 1, high 2) of the
//!   states reached after each of the robot's actions;
//! - low-engagement fraction: the share of those states that are low;
//! - right-answer rate: the share of the session's answers that are right.
//!
//! Each figure is a mean over sessions with a 95% normal-approximation
//! confidence interval (mean +- 1.96 s / sqrt(n)).

use crate::learn::env::Env;
use crate::learn::policy::Policy;
use crate::model::Action;
use crate::rng::Rng;
use serde::Serialize;

/// A mean with its 95% interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub mean: f64,
    pub ci95: [f64; 2],
}

/// What an evaluation reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub policy: String,
    pub user_model: String,
    pub sessions: u32,
    pub questions: u32,
    pub seed: u64,
    pub mean_return: f64,
    pub mean_return_ci95: [f64; 2],
    pub mean_engagement: f64,
    pub mean_engagement_ci95: [f64; 2],
    pub low_engagement_fraction: f64,
    pub low_engagement_fraction_ci95: [f64; 2],
    pub right_answer_rate: f64,
    pub right_answer_rate_ci95: [f64; 2],
    /// Share of decisions per action (enthusiastic, neutral, stimulating).
    pub action_share: [f64; 3],
}

/// Running mean and variance, for means with a 95% interval.
#[derive(Default)]
pub struct Moments {
    n: f64,
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    /// Adds one value.
    pub fn add(&mut self, x: f64) {
        self.n += 1.0;
        self.sum += x;
        self.sum_sq += x * x;
    }
    /// The mean and its 95% normal-approximation interval; with fewer
    /// than two values the spread is unknown and the interval is NaN
    /// (undefined; `null` in JSON), not a zero-width one.
    pub fn estimate(&self) -> Estimate {
        if self.n == 0.0 {
            return Estimate {
                mean: 0.0,
                ci95: [0.0, 0.0],
            };
        }
        let mean = self.sum / self.n;
        if self.n < 2.0 {
            return Estimate {
                mean,
                ci95: [f64::NAN, f64::NAN],
            };
        }
        let var = ((self.sum_sq - self.n * mean * mean) / (self.n - 1.0)).max(0.0);
        let h = 1.96 * (var / self.n).sqrt();
        Estimate {
            mean,
            ci95: [mean - h, mean + h],
        }
    }
}

/// Runs `sessions` simulated sessions of `questions` questions.
pub fn evaluate(
    env: &Env,
    policy: &Policy,
    user_model: &str,
    sessions: u32,
    questions: u32,
    seed: u64,
) -> EvalReport {
    evaluate_with(env, policy, user_model, sessions, questions, seed, |_| {})
}

/// [`evaluate`], also giving each session's return (in session order) to
/// `each`: with common random numbers, two policies' returns of session
/// `i` are a pair.
pub fn evaluate_with(
    env: &Env,
    policy: &Policy,
    user_model: &str,
    sessions: u32,
    questions: u32,
    seed: u64,
    mut each: impl FnMut(f64),
) -> EvalReport {
    let (mut ret, mut eng, mut low, mut right) = (
        Moments::default(),
        Moments::default(),
        Moments::default(),
        Moments::default(),
    );
    let mut actions = [0u64; 3];
    let q = questions.max(1);
    for i in 0..sessions {
        let mut rng = Rng::stream(seed, i as u64);
        let mut policy_rng = Rng::stream(seed ^ 0x706f_6c69_6379, i as u64);
        let mut ep = env.reset(&mut rng);
        let (mut g, mut levels, mut lows, mut rights) = (0.0, 0.0, 0.0, 0.0);
        for t in 0..q {
            if ep.answer_right() {
                rights += 1.0;
            }
            let a = policy.decide(ep.state(), &mut policy_rng);
            actions[a.index()] += 1;
            g += env.step(&mut ep, a.index(), t + 1 == q, &mut rng);
            levels += ep.level as f64;
            if ep.level == 0 {
                lows += 1.0;
            }
        }
        let qf = q as f64;
        each(g);
        ret.add(g);
        eng.add(levels / qf);
        low.add(lows / qf);
        right.add(rights / qf);
    }
    let total = actions.iter().sum::<u64>().max(1) as f64;
    let (r, e, l, a) = (
        ret.estimate(),
        eng.estimate(),
        low.estimate(),
        right.estimate(),
    );
    EvalReport {
        policy: policy.name(),
        user_model: user_model.to_string(),
        sessions,
        questions: q,
        seed,
        mean_return: r.mean,
        mean_return_ci95: r.ci95,
        mean_engagement: e.mean,
        mean_engagement_ci95: e.ci95,
        low_engagement_fraction: l.mean,
        low_engagement_fraction_ci95: l.ci95,
        right_answer_rate: a.mean,
        right_answer_rate_ci95: a.ci95,
        action_share: [
            actions[Action::Enthusiastic.index()] as f64 / total,
            actions[Action::Neutral.index()] as f64 / total,
            actions[Action::Stimulating.index()] as f64 / total,
        ],
    }
}
