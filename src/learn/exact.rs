//! Exact evaluation: the expected return of a policy (and every other
//! measure `eval` reports) computed without Monte Carlo noise.
//!
//! A session has `Q` decisions over 90 observed states and 3 hidden levels,
//! so the distribution over (hidden level, observed state) can be carried
//! forward step by step, exactly as [`crate::learn::env::Env`] draws them:
//!
//! ```text
//! p0(h, s)   = initial[h] * O[h][o]             with s = (o, f(o, initial_level))
//! after a:   h' ~ T[h][a],  o' ~ O[h'],  l' = f(o', level(s)),  s' = (o', l')
//! reward     = R[level(s)][l'][answer(o') or "none" after the last decision]
//! ```
//!
//! `O` is the user model's observation distribution (gaze x smile x answer
//! per hidden level), `T` its hidden-level transitions per action, `f` the
//! engagement function and `R` the reward table: the same four tables the
//! simulator samples from. The mass a decision sends to a hidden level only
//! depends on the previous estimated level, so a step aggregates the 270
//! (level, state) masses into 9 (next hidden level, previous estimate)
//! masses before expanding them over the 30 observations: an 8-question
//! evaluation costs about 10,000 multiply-adds (microseconds).
//!
//! [`evaluate`] runs the forward pass (return, engagement, low share,
//! right-answer rate, action shares, how often each state is visited);
//! [`Values`] runs the backward pass (the expected return still to come
//! from every (step, hidden level, state), and its second moment, which
//! gives the exact spread of a session's return). Both take any
//! state -> action distribution ([`ActionProbs`]), so random and
//! epsilon-greedy policies are exact too.

use crate::engagement::EngagementParams;
use crate::learn::policy::Policy;
use crate::learn::reward::Reward;
use crate::learn::usermodel::UserModel;
use crate::model::{Action, Engagement, Observation, State};
use serde::Serialize;

const H: usize = Engagement::COUNT;
const O: usize = Observation::COUNT;
const S: usize = State::COUNT;
const A: usize = Action::COUNT;

/// A policy as a distribution over actions in each state (rows sum to 1).
pub type ActionProbs = [[f64; A]; S];

/// A deterministic state -> action table (action indices).
pub type Decisions = [u8; S];

/// The exact form of the environment: the probabilities the simulator
/// samples from, as plain tables.
#[derive(Debug, Clone, PartialEq)]
pub struct Dynamics {
    /// Hidden level at the first question.
    pub initial: [f64; H],
    /// `observe[h][o]`: probability of observation `o` from hidden level `h`.
    pub observe: [[f64; O]; H],
    /// `transition[h][a][h2]`: next hidden level after action `a`.
    pub transition: [[[f64; H]; A]; H],
    /// `level[o][l]`: the estimated level after observation `o` when the
    /// previous estimate was `l`.
    pub level: [[u8; H]; O],
    /// `reward[l][l2][k]`, `k` 0 right, 1 wrong, 2 no answer (after the last decision).
    pub reward: [[[f64; 3]; H]; H],
    /// The estimate assumed before the first question.
    pub initial_level: usize,
    /// `expected[k][h2][l]`: the expected reward of a decision that sends
    /// the user to hidden level `h2` from estimate `l` (k 0: an answer
    /// follows, 1: the last decision).
    expected: [[[f64; H]; H]; 2],
}

/// The answer kind of an observation index (0 right, 1 wrong).
#[inline(always)]
pub fn answer_kind(o: usize) -> usize {
    o % 2
}

impl Dynamics {
    /// The tables of a user model, engagement function and reward.
    pub fn new(model: &UserModel, engagement: &EngagementParams, reward: &Reward) -> Self {
        let mut initial = [0.0; H];
        let mut observe = [[0.0; O]; H];
        let mut transition = [[[0.0; H]; A]; H];
        for e in Engagement::ALL {
            let h = e.index();
            initial[h] = model.initial.get(*e);
            for (o, slot) in observe[h].iter_mut().enumerate() {
                if let Some(obs) = Observation::from_index(o) {
                    *slot = model.observation_probability(*e, obs);
                }
            }
            for a in Action::ALL {
                let d = model.transitions.at(*e).get(*a);
                transition[h][a.index()] = [d.low, d.medium, d.high];
            }
        }
        let table = engagement.table();
        let mut level = [[0u8; H]; O];
        for (o, row) in level.iter_mut().enumerate() {
            for (l, slot) in row.iter_mut().enumerate() {
                *slot = table[o * H + l].index() as u8;
            }
        }
        Self::from_tables(
            initial,
            observe,
            transition,
            level,
            reward.table(),
            engagement.initial_level.index(),
        )
    }

    /// From the tables themselves.
    pub fn from_tables(
        initial: [f64; H],
        observe: [[f64; O]; H],
        transition: [[[f64; H]; A]; H],
        level: [[u8; H]; O],
        reward: [[[f64; 3]; H]; H],
        initial_level: usize,
    ) -> Self {
        let mut d = Dynamics {
            initial,
            observe,
            transition,
            level,
            reward,
            initial_level: initial_level.min(H - 1),
            expected: [[[0.0; H]; H]; 2],
        };
        for (k, table) in d.expected.iter_mut().enumerate() {
            for (h2, row) in table.iter_mut().enumerate() {
                for (l, slot) in row.iter_mut().enumerate() {
                    *slot = (0..O)
                        .map(|o| {
                            let l2 = d.level[o][l] as usize;
                            let kind = if k == 1 { 2 } else { answer_kind(o) };
                            d.observe[h2][o] * d.reward[l][l2][kind]
                        })
                        .sum();
                }
            }
        }
        d
    }

    /// The distribution over (hidden level, state) at the first question.
    pub fn start(&self) -> [[f64; S]; H] {
        let mut p = [[0.0; S]; H];
        for (h, row) in p.iter_mut().enumerate() {
            for o in 0..O {
                let l = self.level[o][self.initial_level] as usize;
                row[o * H + l] += self.initial[h] * self.observe[h][o];
            }
        }
        p
    }

    /// The next state's index after observation `o` from estimate `l`.
    #[inline(always)]
    pub fn next_state(&self, o: usize, l: usize) -> usize {
        o * H + self.level[o][l] as usize
    }

    /// Expected reward of a decision sending the user to hidden level `h2`
    /// from estimate `l` (`last`: no answer follows).
    #[inline(always)]
    pub fn expected_reward(&self, h2: usize, l: usize, last: bool) -> f64 {
        self.expected[last as usize][h2][l]
    }

    /// The reward of one observed transition.
    #[inline(always)]
    pub fn reward_of(&self, l: usize, o2: usize, last: bool) -> f64 {
        let l2 = self.level[o2][l] as usize;
        self.reward[l][l2][if last { 2 } else { answer_kind(o2) }]
    }
}

/// A policy's action distribution in every state.
pub fn action_probs(policy: &Policy) -> ActionProbs {
    let mut p = [[0.0; A]; S];
    for (i, row) in p.iter_mut().enumerate() {
        match policy {
            Policy::Random => *row = [1.0 / 3.0; A],
            _ => {
                // `decide` only draws from the generator for `Random`.
                let mut unused = crate::rng::Rng::seeded(0);
                row[policy.decide(State::nth(i), &mut unused).index()] = 1.0;
            }
        }
    }
    p
}

/// A deterministic table as action distributions.
pub fn decisions_probs(d: &Decisions) -> ActionProbs {
    let mut p = [[0.0; A]; S];
    for (row, a) in p.iter_mut().zip(d.iter()) {
        row[(*a as usize).min(A - 1)] = 1.0;
    }
    p
}

/// An epsilon-greedy version of a table: the greedy action with
/// probability `1 - epsilon + epsilon / 3`, each other with `epsilon / 3`.
pub fn epsilon_greedy(d: &Decisions, epsilon: f64) -> ActionProbs {
    let mut p = [[epsilon / 3.0; A]; S];
    for (row, a) in p.iter_mut().zip(d.iter()) {
        row[(*a as usize).min(A - 1)] += 1.0 - epsilon;
    }
    p
}

/// The greedy decisions of a policy (for `Random`, a0 everywhere).
pub fn decisions(policy: &Policy) -> Decisions {
    let mut d = [0u8; S];
    let p = action_probs(policy);
    for (slot, row) in d.iter_mut().zip(p.iter()) {
        *slot = crate::learn::qtable::argmax(&row.map(|x| x as f32)) as u8;
    }
    d
}

/// What an exact evaluation reports: the expectations of `eval`'s
/// per-session measures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Exact {
    pub questions: u32,
    pub mean_return: f64,
    /// Standard deviation of one session's return.
    pub sd_return: f64,
    pub mean_engagement: f64,
    pub low_engagement_fraction: f64,
    pub right_answer_rate: f64,
    /// Share of decisions per action (enthusiastic, neutral, stimulating).
    pub action_share: [f64; 3],
    /// Expected visits per session of each state (index order).
    #[serde(skip)]
    pub visits: [f64; S],
}

/// Exact evaluation of a policy over sessions of `questions` decisions.
pub fn evaluate(d: &Dynamics, pi: &ActionProbs, questions: u32) -> Exact {
    let q = questions.max(1);
    let mut p = d.start();
    let (mut ret, mut eng, mut low, mut right) = (0.0, 0.0, 0.0, 0.0);
    let mut actions = [0.0; A];
    let mut visits = [0.0; S];
    for t in 0..q {
        let last = t + 1 == q;
        let mut m = [[0.0; H]; H]; // m[h2][l]
        for (h, row) in p.iter().enumerate() {
            for (s, &mass) in row.iter().enumerate() {
                if mass == 0.0 {
                    continue;
                }
                visits[s] += mass;
                if answer_kind(s / H) == 0 {
                    right += mass;
                }
                let l = s % H;
                for (a, &pa) in pi[s].iter().enumerate() {
                    if pa == 0.0 {
                        continue;
                    }
                    let w = mass * pa;
                    actions[a] += w;
                    for (h2, &tp) in d.transition[h][a].iter().enumerate() {
                        m[h2][l] += w * tp;
                    }
                }
            }
        }
        let mut next = [[0.0; S]; H];
        for (h2, row) in m.iter().enumerate() {
            for (l, &mass) in row.iter().enumerate() {
                if mass == 0.0 {
                    continue;
                }
                ret += mass * d.expected_reward(h2, l, last);
                for o in 0..O {
                    let w = mass * d.observe[h2][o];
                    if w == 0.0 {
                        continue;
                    }
                    let l2 = d.level[o][l] as usize;
                    next[h2][o * H + l2] += w;
                    eng += w * l2 as f64;
                    if l2 == 0 {
                        low += w;
                    }
                }
            }
        }
        p = next;
    }
    let qf = q as f64;
    let v = Values::new(d, pi, q);
    let second = v.second_moment(d);
    let total: f64 = actions.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    Exact {
        questions: q,
        mean_return: ret,
        sd_return: (second - ret * ret).max(0.0).sqrt(),
        mean_engagement: eng / qf,
        low_engagement_fraction: low / qf,
        right_answer_rate: right / qf,
        action_share: actions.map(|x| x / total),
        visits,
    }
}

/// The expected return of a deterministic table: [`evaluate`]'s return
/// only, the solver's inner loop.
pub fn expected_return(d: &Dynamics, table: &Decisions, questions: u32) -> f64 {
    let q = questions.max(1);
    let mut p = d.start();
    let mut ret = 0.0;
    for t in 0..q {
        let last = t + 1 == q;
        let mut m = [[0.0; H]; H];
        for (h, row) in p.iter().enumerate() {
            let th = &d.transition[h];
            for (s, &mass) in row.iter().enumerate() {
                if mass == 0.0 {
                    continue;
                }
                let tr = &th[table[s] as usize % A];
                let l = s % H;
                m[0][l] += mass * tr[0];
                m[1][l] += mass * tr[1];
                m[2][l] += mass * tr[2];
            }
        }
        for (h2, row) in m.iter().enumerate() {
            for (l, &mass) in row.iter().enumerate() {
                ret += mass * d.expected_reward(h2, l, last);
            }
        }
        if last {
            break;
        }
        let mut next = [[0.0; S]; H];
        for (h2, row) in m.iter().enumerate() {
            let obs = &d.observe[h2];
            for (l, &mass) in row.iter().enumerate() {
                if mass == 0.0 {
                    continue;
                }
                for (o, &po) in obs.iter().enumerate() {
                    next[h2][o * H + d.level[o][l] as usize] += mass * po;
                }
            }
        }
        p = next;
    }
    ret
}

/// The states any policy can reach (positive probability under the
/// uniformly random policy, whose support covers every other's).
pub fn reachable(d: &Dynamics, questions: u32) -> [bool; S] {
    let e = evaluate(d, &[[1.0 / 3.0; A]; S], questions);
    e.visits.map(|v| v > 0.0)
}

/// The states the engagement function alone excludes, whatever the user
/// (index order): no previous level that can occur leads to their level.
pub fn excluded_by_engagement(e: &EngagementParams) -> Vec<usize> {
    let table = e.table();
    let mut can = [false; H];
    can[e.initial_level.index()] = true;
    let mut states = [false; S];
    loop {
        let mut changed = false;
        for o in 0..O {
            for l in 0..H {
                if can[l] {
                    let l2 = table[o * H + l].index();
                    if !states[o * H + l2] {
                        states[o * H + l2] = true;
                        changed = true;
                    }
                    if !can[l2] {
                        can[l2] = true;
                        changed = true;
                    }
                }
            }
        }
        if !changed {
            break;
        }
    }
    (0..S).filter(|s| !states[*s]).collect()
}

/// The backward pass: `value[t][h][s]`, the expected return of the
/// decisions `t..Q` from hidden level `h` in state `s`, and its second
/// moment, for one policy.
#[derive(Debug, Clone)]
pub struct Values {
    questions: usize,
    /// `(Q + 1)` steps of `[h][s]`; step `Q` is zero.
    value: Vec<[[f64; S]; H]>,
    second: Vec<[[f64; S]; H]>,
    /// `cont[t][h2][l]`: the expected reward and value to come once the
    /// decision at step `t` has sent the user to `h2` from estimate `l`.
    cont: Vec<[[f64; H]; H]>,
}

impl Values {
    /// Computes the values of `pi` over `questions` decisions.
    pub fn new(d: &Dynamics, pi: &ActionProbs, questions: u32) -> Self {
        let q = questions.max(1) as usize;
        let zero = [[0.0; S]; H];
        let mut value = vec![zero; q + 1];
        let mut second = vec![zero; q + 1];
        let mut cont = vec![[[0.0; H]; H]; q];
        for t in (0..q).rev() {
            let last = t + 1 == q;
            let mut u1 = [[0.0; H]; H];
            let mut u2 = [[0.0; H]; H];
            for h2 in 0..H {
                for l in 0..H {
                    let (mut a1, mut a2) = (0.0, 0.0);
                    for o in 0..O {
                        let po = d.observe[h2][o];
                        if po == 0.0 {
                            continue;
                        }
                        let s2 = d.next_state(o, l);
                        let r = d.reward_of(l, o, last);
                        let (v, w) = (value[t + 1][h2][s2], second[t + 1][h2][s2]);
                        a1 += po * (r + v);
                        a2 += po * (r * r + 2.0 * r * v + w);
                    }
                    u1[h2][l] = a1;
                    u2[h2][l] = a2;
                }
            }
            cont[t] = u1;
            for h in 0..H {
                for s in 0..S {
                    let l = s % H;
                    let (mut v, mut w) = (0.0, 0.0);
                    for (a, &pa) in pi[s].iter().enumerate() {
                        if pa == 0.0 {
                            continue;
                        }
                        for (h2, &tp) in d.transition[h][a].iter().enumerate() {
                            v += pa * tp * u1[h2][l];
                            w += pa * tp * u2[h2][l];
                        }
                    }
                    value[t][h][s] = v;
                    second[t][h][s] = w;
                }
            }
        }
        Values {
            questions: q,
            value,
            second,
            cont,
        }
    }

    /// Decisions per session.
    pub fn questions(&self) -> usize {
        self.questions
    }

    /// Expected return of decisions `t..Q` from hidden level `h` in state `s`.
    pub fn value(&self, t: usize, h: usize, s: usize) -> f64 {
        self.value.get(t).map(|v| v[h % H][s % S]).unwrap_or(0.0)
    }

    /// The same when the decision at `t` is `a` (then the policy).
    pub fn q_value(&self, d: &Dynamics, t: usize, h: usize, s: usize, a: usize) -> f64 {
        let Some(c) = self.cont.get(t) else {
            return 0.0;
        };
        let l = s % H;
        d.transition[h % H][a % A]
            .iter()
            .enumerate()
            .map(|(h2, tp)| tp * c[h2][l])
            .sum()
    }

    /// The expected return of a whole session.
    pub fn mean(&self, d: &Dynamics) -> f64 {
        let p = d.start();
        let mut m = 0.0;
        for (h, row) in p.iter().enumerate() {
            for (s, mass) in row.iter().enumerate() {
                m += mass * self.value[0][h][s];
            }
        }
        m
    }

    /// The expected square of a session's return.
    pub fn second_moment(&self, d: &Dynamics) -> f64 {
        let p = d.start();
        let mut m = 0.0;
        for (h, row) in p.iter().enumerate() {
            for (s, mass) in row.iter().enumerate() {
                m += mass * self.second[0][h][s];
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::env::Env;
    use crate::learn::eval;

    fn parts(name: &str) -> (UserModel, EngagementParams, Reward) {
        (
            UserModel::resolve(name).unwrap(),
            EngagementParams::builtin().unwrap(),
            Reward::resolve(None).unwrap(),
        )
    }

    #[test]
    fn engagement_exclusions_are_the_unreachable_states_of_a_model_that_shows_everything() {
        let (m, e, r) = parts("healthy");
        let d = Dynamics::new(&m, &e, &r);
        let reach = reachable(&d, 8);
        let excluded = excluded_by_engagement(&e);
        assert_eq!(excluded.len(), 39);
        for (s, r) in reach.iter().enumerate() {
            assert_eq!(*r, !excluded.contains(&s), "state {s}");
        }
    }

    #[test]
    fn start_and_steps_conserve_probability() {
        let (m, e, r) = parts("mci");
        let d = Dynamics::new(&m, &e, &r);
        let total: f64 = d.start().iter().flatten().sum();
        assert!((total - 1.0).abs() < 1e-12);
        let ex = evaluate(&d, &action_probs(&Policy::Random), 8);
        let visits: f64 = ex.visits.iter().sum();
        assert!((visits - 8.0).abs() < 1e-9, "{visits}");
        let shares: f64 = ex.action_share.iter().sum();
        assert!((shares - 1.0).abs() < 1e-12);
    }

    #[test]
    fn forward_and_backward_passes_agree_and_fast_path_matches() {
        for name in ["healthy", "mci"] {
            let (m, e, r) = parts(name);
            let d = Dynamics::new(&m, &e, &r);
            for p in [
                Policy::Rule,
                Policy::Random,
                Policy::Fixed(Action::Stimulating),
            ] {
                let pi = action_probs(&p);
                let f = evaluate(&d, &pi, 8);
                let b = Values::new(&d, &pi, 8).mean(&d);
                assert!((f.mean_return - b).abs() < 1e-12, "{name} {}", p.name());
                if !matches!(p, Policy::Random) {
                    let fast = expected_return(&d, &decisions(&p), 8);
                    assert!((fast - b).abs() < 1e-12);
                }
            }
        }
    }

    /// A one-question session by hand: E[r] = sum over h, o of the start
    /// mass, the action's transition, the next observation and its reward.
    #[test]
    fn one_decision_by_hand() {
        let (m, e, r) = parts("healthy");
        let d = Dynamics::new(&m, &e, &r);
        let a = Action::Enthusiastic.index();
        let mut want = 0.0;
        let p0 = d.start();
        for (h, row) in p0.iter().enumerate() {
            for (s, mass) in row.iter().enumerate() {
                for h2 in 0..H {
                    for o in 0..O {
                        let l = s % H;
                        let l2 = d.level[o][l] as usize;
                        want +=
                            mass * d.transition[h][a][h2] * d.observe[h2][o] * d.reward[l][l2][2];
                    }
                }
            }
        }
        let got = evaluate(&d, &action_probs(&Policy::Fixed(Action::Enthusiastic)), 1);
        assert!((got.mean_return - want).abs() < 1e-12);
    }

    #[test]
    fn small_monte_carlo_run_is_within_its_interval() {
        // The full agreement test (every policy, every measure, 200,000
        // sessions) is in tests/learning.rs; this is the quick one.
        let (m, e, r) = parts("mci");
        let d = Dynamics::new(&m, &e, &r);
        let env = Env::new(&m, &e, &r);
        let ex = evaluate(&d, &action_probs(&Policy::Rule), 8);
        let mc = eval::evaluate(&env, &Policy::Rule, "mci", 20_000, 8, 3);
        let se = ex.sd_return / (20_000f64).sqrt();
        assert!(
            (mc.mean_return - ex.mean_return).abs() < 4.5 * se,
            "{} vs {}",
            mc.mean_return,
            ex.mean_return
        );
    }
}
