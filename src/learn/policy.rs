//! Policies: the greedy policy of a Q-table (what the robot runs) and the
//! baselines it is evaluated against. Pure: a state in, an action out.

use crate::learn::qtable::QTable;
use crate::model::{Action, Answer, Engagement, State};
use crate::rng::Rng;

/// A way of choosing the robot's action.
#[derive(Debug, Clone)]
pub enum Policy {
    /// Greedy on a Q-table (ties to a0).
    Table(Box<QTable>),
    /// Uniformly random (its own random stream, so the user's stream stays common).
    Random,
    /// Always the same action.
    Fixed(Action),
    /// The hand-written baseline: stimulating when low, enthusiastic when
    /// engaged and right, neutral otherwise.
    Rule,
    /// The two-line rule: stimulating when the estimate is low, otherwise
    /// enthusiastic.
    StimulateLow,
}

impl Policy {
    /// Parses `random`, `enthusiastic`, `neutral`, `stimulating`, `rule` or
    /// `stimulate-low`; anything else is `None` (a file path).
    pub fn baseline(name: &str) -> Option<Policy> {
        match name {
            "random" => Some(Policy::Random),
            "rule" => Some(Policy::Rule),
            "stimulate-low" => Some(Policy::StimulateLow),
            _ => Action::from_label(name).map(Policy::Fixed),
        }
    }

    /// Short name for reports.
    pub fn name(&self) -> String {
        match self {
            Policy::Table(t) => format!("learned ({})", t.provenance.user_model),
            Policy::Random => "random".into(),
            Policy::Fixed(a) => a.label().into(),
            Policy::Rule => "rule".into(),
            Policy::StimulateLow => "stimulate-low".into(),
        }
    }

    /// The action for `state`; `rng` is used only by `Random`.
    #[inline]
    pub fn decide(&self, state: State, rng: &mut Rng) -> Action {
        match self {
            Policy::Table(t) => t.greedy(state),
            Policy::Random => Action::ALL[rng.below(3) as usize],
            Policy::Fixed(a) => *a,
            Policy::Rule => rule(state),
            Policy::StimulateLow => stimulate_low(state),
        }
    }
}

/// The rule baseline.
pub fn rule(s: State) -> Action {
    match (s.engagement, s.answer) {
        (Engagement::Low, _) => Action::Stimulating,
        (_, Answer::Right) => Action::Enthusiastic,
        _ => Action::Neutral,
    }
}

/// The two-line rule.
pub fn stimulate_low(s: State) -> Action {
    if s.engagement == Engagement::Low {
        Action::Stimulating
    } else {
        Action::Enthusiastic
    }
}
