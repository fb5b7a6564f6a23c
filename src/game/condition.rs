//! Study conditions: which policy decides the robot's feedback in a
//! session, and the optional exploration around it. Pure: a state, the
//! profile's Q-table and a random draw in; an action and the probability
//! of every action out.
//!
//! A condition is the learned table (`learned`, the default and what the
//! robot always did), the hand-written `rule`, uniformly `random`, or one
//! fixed action (`enthusiastic`, `neutral`, `stimulating`): the arms a
//! study compares ([`crate::learn::policy`] holds the same baselines for
//! simulated evaluation). Exploration (epsilon-greedy, `session.exploration`,
//! default 0) takes a uniformly random action with probability epsilon.
//! Whenever the choice was not deterministic, the question record holds
//! `action_prob` and `action_probs`, so the sessions support off-policy
//! evaluation ([`crate::learn::ope`]).

use crate::learn::qtable::QTable;
use crate::model::{Action, State};

/// The policy of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Condition {
    /// Greedy on the profile's Q-table.
    #[default]
    Learned,
    /// [`crate::learn::policy::rule`].
    Rule,
    /// Uniformly random.
    Random,
    /// Always this action.
    Fixed(Action),
}

impl Condition {
    /// `learned`, `rule`, `random`, `enthusiastic`, `neutral` or `stimulating`.
    pub fn from_label(s: &str) -> Option<Condition> {
        match s.trim().to_ascii_lowercase().as_str() {
            "learned" => Some(Condition::Learned),
            "rule" => Some(Condition::Rule),
            "random" => Some(Condition::Random),
            other => Action::from_label(other).map(Condition::Fixed),
        }
    }

    pub fn label(&self) -> &'static str {
        match self {
            Condition::Learned => "learned",
            Condition::Rule => "rule",
            Condition::Random => "random",
            Condition::Fixed(a) => a.label(),
        }
    }

    /// What the names accepted are, for error messages.
    pub const EXPECTED: &'static str =
        "expected learned, rule, random, enthusiastic, neutral or stimulating";

    /// The condition's own probability of each action in `state`.
    pub fn probs(&self, table: &QTable, state: State) -> [f64; 3] {
        let one = |a: Action| {
            let mut p = [0.0; 3];
            p[a.index()] = 1.0;
            p
        };
        match self {
            Condition::Learned => one(table.greedy(state)),
            Condition::Rule => one(crate::learn::policy::rule(state)),
            Condition::Random => [1.0 / 3.0; 3],
            Condition::Fixed(a) => one(*a),
        }
    }
}

/// How one action was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    pub action: Action,
    /// The probability of each action (enthusiastic, neutral, stimulating),
    /// `None` when the choice was deterministic (probability 1).
    pub probs: Option<[f64; 3]>,
}

impl Choice {
    /// The probability of the action taken (1 when deterministic).
    pub fn prob(&self) -> f64 {
        self.probs.map_or(1.0, |p| p[self.action.index()])
    }
}

/// Chooses the action for `state`: the condition's distribution mixed
/// with the uniform one by `epsilon` (clamped to 0..1), sampled with
/// `draw` (uniform in [0, 1), used only when the choice is random).
pub fn choose(
    condition: Condition,
    epsilon: f64,
    table: &QTable,
    state: State,
    draw: impl FnOnce() -> f64,
) -> Choice {
    let eps = if epsilon.is_finite() {
        epsilon.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let base = condition.probs(table, state);
    let probs: [f64; 3] = std::array::from_fn(|i| (1.0 - eps) * base[i] + eps / 3.0);
    if let Some(i) = probs.iter().position(|&p| p == 1.0) {
        return Choice {
            action: Action::ALL[i],
            probs: None,
        };
    }
    let u = draw();
    let mut acc = 0.0;
    let mut pick = 2;
    for (i, p) in probs.iter().enumerate() {
        acc += p;
        if u < acc {
            pick = i;
            break;
        }
    }
    // A zero-probability action is never taken, whatever rounding did.
    while probs[pick] == 0.0 && pick > 0 {
        pick -= 1;
    }
    Choice {
        action: Action::ALL[pick],
        probs: Some(probs),
    }
}

/// The condition of a participant's `n`-th session (counted from 0) under
/// `schedule`, cycled: one entry is a fixed assignment, `[A, B, A, B]` an
/// ABAB design.
pub fn scheduled(schedule: &[Condition], n: u64) -> Condition {
    if schedule.is_empty() {
        return Condition::Learned;
    }
    schedule[(n % schedule.len() as u64) as usize]
}

/// Parses a schedule: condition names separated by commas
/// (`learned,rule,learned,rule`), or a letter pattern over named arms
/// (`ABAB:learned,rule`: A is the first, B the second).
pub fn parse_schedule(s: &str) -> Result<Vec<Condition>, String> {
    let s = s.trim();
    let (pattern, arms) = match s.split_once(':') {
        Some((p, a)) => (Some(p.trim()), a),
        None => (None, s),
    };
    let arms: Vec<Condition> = arms
        .split(',')
        .map(|x| {
            Condition::from_label(x).ok_or_else(|| {
                format!(
                    "`{}` is not a condition ({})",
                    crate::assets::printable(&x.chars().take(32).collect::<String>()),
                    Condition::EXPECTED
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let out: Vec<Condition> = match pattern {
        None => arms,
        Some(p) => p
            .chars()
            .map(|c| {
                let i = (c.to_ascii_uppercase() as u32).wrapping_sub('A' as u32) as usize;
                arms.get(i).copied().ok_or_else(|| {
                    format!(
                        "schedule letter `{c}` names no condition (A is the first after the colon)"
                    )
                })
            })
            .collect::<Result<_, _>>()?,
    };
    if out.is_empty() || out.len() > 64 {
        return Err("a schedule has 1 to 64 sessions".into());
    }
    Ok(out)
}

/// A schedule written back (comma-separated names).
pub fn schedule_label(schedule: &[Condition]) -> String {
    schedule
        .iter()
        .map(|c| c.label())
        .collect::<Vec<_>>()
        .join(",")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Answer, Engagement, Gaze, Smile};

    fn zeros() -> QTable {
        QTable::zeros(crate::learn::qtable::Provenance {
            user_model: "test".into(),
            hyperparameters: crate::learn::qtable::Hyperparameters {
                epochs: 1,
                episodes: 1,
                questions: 8,
                alpha: 0.1,
                gamma: 0.9,
                epsilon: 0.1,
                epsilon_decay: 0.99,
                seed: 1,
            },
            sar_adapt_version: crate::VERSION.into(),
            commit: None,
        })
    }

    fn state(e: Engagement) -> State {
        State {
            gaze: Gaze::Robot,
            smile: Smile::None,
            answer: Answer::Right,
            engagement: e,
        }
    }

    #[test]
    fn deterministic_choices_record_no_probabilities() {
        let t = zeros();
        for c in [
            Condition::Learned,
            Condition::Rule,
            Condition::Fixed(Action::Neutral),
        ] {
            let ch = choose(c, 0.0, &t, state(Engagement::Low), || panic!("no draw"));
            assert_eq!(ch.probs, None);
            assert_eq!(ch.prob(), 1.0);
        }
        let ch = choose(Condition::Rule, 0.0, &t, state(Engagement::Low), || 0.5);
        assert_eq!(ch.action, Action::Stimulating);
    }

    #[test]
    fn exploration_mixes_in_the_uniform_choice() {
        let t = zeros();
        let s = state(Engagement::High);
        // rule: enthusiastic when engaged and right.
        let ch = choose(Condition::Rule, 0.3, &t, s, || 0.0);
        let p = ch.probs.unwrap();
        assert!((p[0] - (0.7 + 0.1)).abs() < 1e-12 && (p[1] - 0.1).abs() < 1e-12);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(ch.action, Action::Enthusiastic);
        // A draw past the greedy mass explores.
        let ch = choose(Condition::Rule, 0.3, &t, s, || 0.95);
        assert_eq!(ch.action, Action::Stimulating);
        assert!((ch.prob() - 0.1).abs() < 1e-12);
        let r = choose(Condition::Random, 0.0, &t, s, || 0.5);
        assert_eq!(r.action, Action::Neutral);
        assert!((r.prob() - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn schedules_parse_and_cycle() {
        let s = parse_schedule("ABBA:learned,rule").unwrap();
        assert_eq!(schedule_label(&s), "learned,rule,rule,learned");
        assert_eq!(scheduled(&s, 5), Condition::Rule);
        assert_eq!(scheduled(&s, 4), Condition::Learned);
        assert_eq!(parse_schedule("random").unwrap(), vec![Condition::Random]);
        for bad in ["ABC:learned,rule", "learned,shout", "", "A:"] {
            let e = parse_schedule(bad).unwrap_err();
            assert!(!e.contains('\n'), "{e}");
        }
    }
}
