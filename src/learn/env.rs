//! The simulated-user environment of the paper's MDP: one session is a
//! sequence of questions; after each answer the robot acts, the user's
//! hidden engagement moves per the user model, and the next answer is
//! observed and turned into a [`State`] by the engagement function.
//!
//! Shared by the trainer and the evaluator (and so by every number in the
//! README). A step uses exactly two random draws whatever the action, so
//! that every policy evaluated with the same seed sees the same random
//! numbers (common random numbers).
//!
//! Episode timeline, for `Q` questions:
//!
//! ```text
//! s0 = observe(question 1)  -> action a0 -> s1 = observe(question 2) -> ... -> a(Q-1) -> sQ = ending
//! reward(a_t) = R(level(s_t), level(s_t+1), answer(s_t+1)); the ending has no answer
//! ```

use crate::engagement::EngagementParams;
use crate::learn::reward::Reward;
use crate::learn::usermodel::{CompiledUser, UserModel};
use crate::model::{Action, Engagement, Observation, State};
use crate::rng::Rng;

/// A compiled environment: user model, engagement function and reward as
/// lookup tables.
#[derive(Debug, Clone)]
pub struct Env {
    user: CompiledUser,
    level: [u8; Observation::COUNT * Engagement::COUNT],
    reward: [[[f64; 3]; 3]; 3],
    initial_level: u8,
}

/// Where one simulated session stands.
#[derive(Debug, Clone, Copy)]
pub struct Episode {
    /// The user's hidden engagement (the simulator's truth).
    pub hidden: usize,
    /// The estimated level in the current state.
    pub level: usize,
    /// The current state's dense index.
    pub state: usize,
}

impl Episode {
    /// The current state.
    pub fn state(&self) -> State {
        State::nth(self.state)
    }

    /// Whether the current state's answer is right.
    pub fn answer_right(&self) -> bool {
        (self.state / Engagement::COUNT).is_multiple_of(2)
    }
}

impl Env {
    /// Compiles the three data files into an environment.
    pub fn new(model: &UserModel, engagement: &EngagementParams, reward: &Reward) -> Self {
        let t = engagement.table();
        let mut level = [0u8; Observation::COUNT * Engagement::COUNT];
        for (dst, src) in level.iter_mut().zip(t.iter()) {
            *dst = src.index() as u8;
        }
        Env {
            user: model.compile(),
            level,
            reward: reward.table(),
            initial_level: engagement.initial_level.index() as u8,
        }
    }

    /// Starts a session: the first question's state.
    #[inline(always)]
    pub fn reset(&self, rng: &mut Rng) -> Episode {
        let hidden = self.user.initial(rng);
        let obs = self.user.observe(hidden, rng);
        let level = self.level[obs * 3 + self.initial_level as usize] as usize;
        Episode {
            hidden,
            level,
            state: obs * 3 + level,
        }
    }

    /// The robot takes `action`; the user moves to the next question (or to
    /// the ending if `last`). Returns the reward.
    #[inline(always)]
    pub fn step(&self, ep: &mut Episode, action: usize, last: bool, rng: &mut Rng) -> f64 {
        let hidden = self.user.transition(ep.hidden, action, rng);
        let obs = self.user.observe(hidden, rng);
        let level = self.level[obs * 3 + ep.level] as usize;
        let kind = if last { 2 } else { obs & 1 };
        let r = self.reward[ep.level][level][kind];
        ep.hidden = hidden;
        ep.level = level;
        ep.state = obs * 3 + level;
        r
    }

    /// Action index helper.
    pub fn action(a: Action) -> usize {
        a.index()
    }
}
