//! The best achievable policy, as the reference every other is measured
//! against, and two upper bounds on what any robot could do.
//!
//! - [`best_table`]: the best fixed state -> action table (what the robot
//!   can run: the daemon looks one action up per state) under the exact
//!   evaluation of [`crate::learn::exact`]. Memoryless policies of a partially
//!   observed process have no dynamic-programming solution, so this is a
//!   search: local search (change one state's action while that raises
//!   the exact expected return) from every fixed action, both rules and
//!   `restarts` random tables, then a check that no change of two states'
//!   actions at once improves the best one found. The report says how many
//!   starts reached it, so a reader can judge how likely a better table is;
//!   the bounds below say how much room there could be at all.
//! - [`hidden_level_bound`]: a robot that knew the user's hidden level at
//!   every decision (finite-horizon dynamic programming over hidden level,
//!   state and step).
//! - [`memory_bound`]: a robot that remembers the whole session: the
//!   optimum over history-dependent policies, i.e. of the belief process
//!   (belief over the hidden level, estimated level). It is bracketed, not
//!   approximated: the upper end interpolates upper values on a
//!   triangulation of the belief simplex (the value function is convex in
//!   the belief, so interpolation can only overestimate it), the lower end
//!   is the value of real conditional plans found by point-based backups.
//!
//! The table is written as a Q-table whose values are the change in the
//! exact expected return if the robot took that action in that state
//! instead (0 for the chosen action, negative for the others, all 0 in
//! states no policy can reach), so the daemon's greedy lookup runs it
//! unchanged and `inspect` shows what each choice is worth.

use crate::learn::exact::{self, Decisions, Dynamics};
use crate::learn::policy::Policy;
use crate::learn::qtable::{Hyperparameters, Provenance, QTable, Solved};
use crate::model::{Action, Engagement, Observation, State};
use crate::rng::Rng;
use serde::Serialize;

const H: usize = Engagement::COUNT;
const O: usize = Observation::COUNT;
const S: usize = State::COUNT;
const A: usize = Action::COUNT;

/// Improvements smaller than this are not taken (they are rounding).
const EPS: f64 = 1e-12;

/// Search settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveConfig {
    pub questions: u32,
    /// Random starting tables beside the fixed actions and rules.
    pub restarts: u32,
    pub seed: u64,
}

impl Default for SolveConfig {
    fn default() -> Self {
        SolveConfig {
            questions: 8,
            restarts: 24,
            seed: 1,
        }
    }
}

/// The best table found and how it was found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solution {
    #[serde(skip)]
    pub decisions: Decisions,
    /// Its exact expected return.
    pub value: f64,
    /// Starting tables searched from.
    pub starts: u32,
    /// How many of them ended at the best value (within 1e-9).
    pub starts_at_best: u32,
    /// Distinct local optima found.
    pub local_optima: u32,
    /// Exact evaluations done.
    pub evaluations: u64,
    /// Improvements the two-state check found (after which the local
    /// search ran again); 0 means the best was already 2-optimal.
    pub pair_improvements: u32,
    /// States any policy can reach.
    pub reachable_states: u32,
}

struct Search<'a> {
    d: &'a Dynamics,
    q: u32,
    states: Vec<usize>,
    evaluations: u64,
}

impl Search<'_> {
    fn value(&mut self, t: &Decisions) -> f64 {
        self.evaluations += 1;
        exact::expected_return(self.d, t, self.q)
    }

    /// First-improvement local search over one state's action.
    fn climb(&mut self, t: &mut Decisions) -> f64 {
        let mut best = self.value(t);
        loop {
            let mut improved = false;
            for i in 0..self.states.len() {
                let s = self.states[i];
                let keep = t[s];
                for a in 0..A as u8 {
                    if a == keep {
                        continue;
                    }
                    t[s] = a;
                    let v = self.value(t);
                    if v > best + EPS {
                        best = v;
                        improved = true;
                        break;
                    }
                    t[s] = keep;
                }
            }
            if !improved {
                return best;
            }
        }
    }

    /// One improving change of two states' actions, if any.
    fn pair_step(&mut self, t: &mut Decisions, best: f64) -> Option<f64> {
        let n = self.states.len();
        for i in 0..n {
            for j in i + 1..n {
                let (s1, s2) = (self.states[i], self.states[j]);
                let (k1, k2) = (t[s1], t[s2]);
                for a1 in (0..A as u8).filter(|a| *a != k1) {
                    for a2 in (0..A as u8).filter(|a| *a != k2) {
                        t[s1] = a1;
                        t[s2] = a2;
                        let v = self.value(t);
                        if v > best + EPS {
                            return Some(v);
                        }
                    }
                }
                t[s1] = k1;
                t[s2] = k2;
            }
        }
        None
    }
}

/// The best fixed state -> action table found under exact evaluation.
pub fn best_table(d: &Dynamics, cfg: &SolveConfig) -> Solution {
    let q = cfg.questions.max(1);
    let reach = exact::reachable(d, q);
    let states: Vec<usize> = (0..S).filter(|s| reach[*s]).collect();
    let mut search = Search {
        d,
        q,
        states,
        evaluations: 0,
    };
    let mut starts: Vec<Decisions> = Vec::new();
    for p in [
        Policy::Fixed(Action::Enthusiastic),
        Policy::Fixed(Action::Neutral),
        Policy::Fixed(Action::Stimulating),
        Policy::Rule,
        Policy::StimulateLow,
    ] {
        starts.push(exact::decisions(&p));
    }
    let mut rng = Rng::seeded(cfg.seed);
    for _ in 0..cfg.restarts {
        let mut t = [0u8; S];
        for slot in t.iter_mut() {
            *slot = rng.below(A as u32) as u8;
        }
        starts.push(t);
    }
    let mut results: Vec<(f64, Decisions)> = Vec::with_capacity(starts.len());
    for mut t in starts {
        let v = search.climb(&mut t);
        results.push((v, t));
    }
    let mut best = results[0];
    for r in &results {
        if r.0 > best.0 + EPS {
            best = *r;
        }
    }
    let starts_at_best = results
        .iter()
        .filter(|r| (r.0 - best.0).abs() <= 1e-9)
        .count() as u32;
    let mut optima: Vec<f64> = results.iter().map(|r| r.0).collect();
    optima.sort_by(|a, b| b.total_cmp(a));
    optima.dedup_by(|a, b| (*a - *b).abs() <= 1e-9);
    let (mut value, mut table) = best;
    let mut pair_improvements = 0;
    while let Some(v) = search.pair_step(&mut table, value) {
        pair_improvements += 1;
        value = v.max(search.climb(&mut table));
    }
    // States no policy reaches keep the tie-break action a0.
    for (s, slot) in table.iter_mut().enumerate() {
        if !reach[s] {
            *slot = 0;
        }
    }
    Solution {
        decisions: table,
        value,
        starts: results.len() as u32,
        starts_at_best,
        local_optima: optima.len() as u32,
        evaluations: search.evaluations,
        pair_improvements,
        reachable_states: search.states.len() as u32,
    }
}

/// The change in expected return of taking each action in each state
/// instead of the table's (0 for the table's own action and in states no
/// policy reaches).
pub fn deviations(d: &Dynamics, table: &Decisions, questions: u32) -> [[f64; A]; S] {
    let reach = exact::reachable(d, questions);
    let base = exact::expected_return(d, table, questions);
    let mut out = [[0.0; A]; S];
    let mut t = *table;
    for s in 0..S {
        if !reach[s] {
            continue;
        }
        let keep = t[s];
        for a in 0..A as u8 {
            if a != keep {
                t[s] = a;
                out[s][a as usize] = exact::expected_return(d, &t, questions) - base;
            }
        }
        t[s] = keep;
    }
    out
}

/// The solved table as a Q-table file (see the module docs for its values).
pub fn to_qtable(
    d: &Dynamics,
    solution: &Solution,
    cfg: &SolveConfig,
    user_model: &str,
    bounds: Option<(f64, f64)>,
) -> QTable {
    let dev = deviations(d, &solution.decisions, cfg.questions);
    let mut values = Vec::with_capacity(S * A);
    for (s, row) in dev.iter().enumerate() {
        for (a, v) in row.iter().enumerate() {
            // The chosen action stays the greedy one: never below another.
            let v = if a == solution.decisions[s] as usize {
                0.0
            } else {
                v.min(0.0)
            };
            values.push(v as f32);
        }
    }
    let prov = Provenance {
        user_model: user_model.to_string(),
        hyperparameters: Hyperparameters {
            epochs: 0,
            episodes: 0,
            questions: cfg.questions,
            alpha: 1.0,
            gamma: 1.0,
            epsilon: 0.0,
            epsilon_decay: 1.0,
            seed: cfg.seed,
        },
        sar_adapt_version: crate::VERSION.to_string(),
        commit: None,
    };
    let solved = Solved {
        method: format!(
            "exact local search from {} starting tables ({} reached the best), 2-state check",
            solution.starts, solution.starts_at_best
        ),
        expected_return: solution.value,
        hidden_level_bound: bounds.map(|b| b.0),
        memory_bound: bounds.map(|b| b.1),
    };
    let zeros = QTable::zeros(prov.clone());
    QTable::from_values(prov, values)
        .unwrap_or(zeros)
        .with_solved(solved)
}

/// The expected return of a robot that knows the hidden level at every
/// decision and acts optimally on it.
pub fn hidden_level_bound(d: &Dynamics, questions: u32) -> f64 {
    let q = questions.max(1) as usize;
    let mut next = [[0.0; S]; H]; // value of step t+1
    for t in (0..q).rev() {
        let last = t + 1 == q;
        let mut u = [[0.0; H]; H]; // u[h2][l]
        for (h2, row) in u.iter_mut().enumerate() {
            for (l, slot) in row.iter_mut().enumerate() {
                let mut acc = d.expected_reward(h2, l, last);
                if !last {
                    for o in 0..O {
                        acc += d.observe[h2][o] * next[h2][d.next_state(o, l)];
                    }
                }
                *slot = acc;
            }
        }
        let mut cur = [[0.0; S]; H];
        for (h, row) in cur.iter_mut().enumerate() {
            for (s, slot) in row.iter_mut().enumerate() {
                let l = s % H;
                *slot = (0..A)
                    .map(|a| (0..H).map(|h2| d.transition[h][a][h2] * u[h2][l]).sum())
                    .fold(f64::NEG_INFINITY, f64::max);
            }
        }
        next = cur;
    }
    let p = d.start();
    let mut v = 0.0;
    for h in 0..H {
        for s in 0..S {
            v += p[h][s] * next[h][s];
        }
    }
    v
}

/// Lower and upper ends of the bracket on the best history-dependent
/// policy's expected return.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bracket {
    pub lower: f64,
    pub upper: f64,
}

/// A regular triangulation of the belief simplex over the three levels:
/// vertex `(i, j)` is the belief `(1 - (i + j) / n, i / n, j / n)`.
struct Grid {
    n: usize,
    offset: Vec<usize>,
}

impl Grid {
    fn new(n: usize) -> Self {
        let n = n.max(1);
        let mut offset = Vec::with_capacity(n + 2);
        let mut acc = 0;
        for i in 0..=n {
            offset.push(acc);
            acc += n - i + 1;
        }
        offset.push(acc);
        Grid { n, offset }
    }
    fn len(&self) -> usize {
        self.offset[self.n + 1]
    }
    fn index(&self, i: usize, j: usize) -> usize {
        self.offset[i] + j
    }
    fn vertices(&self) -> Vec<[f64; H]> {
        let n = self.n as f64;
        let mut v = Vec::with_capacity(self.len());
        for i in 0..=self.n {
            for j in 0..=self.n - i {
                let (b1, b2) = (i as f64 / n, j as f64 / n);
                v.push([(1.0 - b1 - b2).max(0.0), b1, b2]);
            }
        }
        v
    }
    /// Linear interpolation of vertex values at belief `b` (normalised).
    fn interpolate(&self, values: &[f64], b: &[f64; H]) -> f64 {
        let n = self.n;
        let nf = n as f64;
        let (u, v) = (b[1] * nf, b[2] * nf);
        let i = (u.floor().max(0.0) as usize).min(n);
        let j = (v.floor().max(0.0) as usize).min(n - i);
        let fu = (u - i as f64).clamp(0.0, 1.0);
        let fv = (v - j as f64).clamp(0.0, 1.0);
        if i + j == n {
            return values[self.index(i, j)];
        }
        if fu + fv <= 1.0 || i + j + 2 > n {
            let (fu, fv) = if fu + fv > 1.0 {
                (fu / (fu + fv), fv / (fu + fv))
            } else {
                (fu, fv)
            };
            (1.0 - fu - fv) * values[self.index(i, j)]
                + fu * values[self.index(i + 1, j)]
                + fv * values[self.index(i, j + 1)]
        } else {
            (fu + fv - 1.0) * values[self.index(i + 1, j + 1)]
                + (1.0 - fv) * values[self.index(i + 1, j)]
                + (1.0 - fu) * values[self.index(i, j + 1)]
        }
    }
}

fn dot(a: &[f64; H], b: &[f64; H]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `b T_a`: the distribution of the next hidden level.
fn predict(d: &Dynamics, b: &[f64; H], a: usize) -> [f64; H] {
    let mut p = [0.0; H];
    for (h, bh) in b.iter().enumerate() {
        for (h2, slot) in p.iter_mut().enumerate() {
            *slot += bh * d.transition[h][a][h2];
        }
    }
    p
}

/// The last decision's value vectors: `c[l][a][h]`, the expected reward
/// of action `a` from hidden level `h` with estimate `l`.
fn last_vectors(d: &Dynamics) -> [[[f64; H]; A]; H] {
    let mut c = [[[0.0; H]; A]; H];
    for (l, per_a) in c.iter_mut().enumerate() {
        for (a, vec) in per_a.iter_mut().enumerate() {
            for (h, slot) in vec.iter_mut().enumerate() {
                *slot = (0..H)
                    .map(|h2| d.transition[h][a][h2] * d.expected_reward(h2, l, true))
                    .sum();
            }
        }
    }
    c
}

/// Brackets the best history-dependent policy's expected return; `grid`
/// is the triangulation's resolution for the upper end (the lower end
/// uses a quarter of it).
pub fn memory_bound(d: &Dynamics, questions: u32, grid: usize) -> Bracket {
    let q = questions.max(1) as usize;
    let start = first_beliefs(d);
    let last = last_vectors(d);
    let exact_last = |l: usize, b: &[f64; H]| {
        last[l]
            .iter()
            .map(|c| dot(c, b))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    if q == 1 {
        let v = start
            .iter()
            .map(|(p, b, l)| p * exact_last(*l, b))
            .sum::<f64>();
        return Bracket { lower: v, upper: v };
    }
    // Upper end.
    let g = Grid::new(grid.max(2));
    let verts = g.vertices();
    // ub[l][vertex] for the step being computed; `next` for the step after.
    let mut next: Vec<Vec<f64>> = Vec::new();
    for t in (0..q - 1).rev() {
        let mut cur = vec![vec![0.0; g.len()]; H];
        for (l, row) in cur.iter_mut().enumerate() {
            for (k, b) in verts.iter().enumerate() {
                let mut best = f64::NEG_INFINITY;
                for a in 0..A {
                    let pred = predict(d, b, a);
                    let mut v: f64 = (0..H)
                        .map(|h2| pred[h2] * d.expected_reward(h2, l, false))
                        .sum();
                    for o in 0..O {
                        let joint = [
                            pred[0] * d.observe[0][o],
                            pred[1] * d.observe[1][o],
                            pred[2] * d.observe[2][o],
                        ];
                        let po = joint[0] + joint[1] + joint[2];
                        if po <= 0.0 {
                            continue;
                        }
                        let b2 = [joint[0] / po, joint[1] / po, joint[2] / po];
                        let l2 = d.level[o][l] as usize;
                        let future = if t + 2 == q {
                            exact_last(l2, &b2)
                        } else {
                            g.interpolate(&next[l2], &b2)
                        };
                        v += po * future;
                    }
                    best = best.max(v);
                }
                row[k] = best;
            }
        }
        next = cur;
    }
    let upper = start
        .iter()
        .map(|(p, b, l)| p * g.interpolate(&next[*l], b))
        .sum::<f64>();

    // Lower end: point-based backups of conditional plans.
    let lg = Grid::new((grid / 4).max(2));
    let mut points = lg.vertices();
    points.extend(start.iter().map(|(_, b, _)| *b));
    let mut gamma: Vec<Vec<[f64; H]>> = (0..H).map(|l| last[l].to_vec()).collect();
    for _t in (0..q - 1).rev() {
        let mut cur: Vec<Vec<[f64; H]>> = vec![Vec::new(); H];
        for (l, set) in cur.iter_mut().enumerate() {
            for b in &points {
                let mut best: Option<(f64, [f64; H])> = None;
                for a in 0..A {
                    let pred = predict(d, b, a);
                    let mut alpha = [0.0; H];
                    for (h, slot) in alpha.iter_mut().enumerate() {
                        *slot = (0..H)
                            .map(|h2| d.transition[h][a][h2] * d.expected_reward(h2, l, false))
                            .sum();
                    }
                    for o in 0..O {
                        let w = [
                            pred[0] * d.observe[0][o],
                            pred[1] * d.observe[1][o],
                            pred[2] * d.observe[2][o],
                        ];
                        if w[0] + w[1] + w[2] <= 0.0 {
                            continue;
                        }
                        let l2 = d.level[o][l] as usize;
                        let pick = gamma[l2]
                            .iter()
                            .max_by(|x, y| dot(x, &w).total_cmp(&dot(y, &w)))
                            .copied()
                            .unwrap_or([0.0; H]);
                        for (h, slot) in alpha.iter_mut().enumerate() {
                            *slot += (0..H)
                                .map(|h2| d.transition[h][a][h2] * d.observe[h2][o] * pick[h2])
                                .sum::<f64>();
                        }
                    }
                    let v = dot(&alpha, b);
                    if best.is_none_or(|(bv, _)| v > bv) {
                        best = Some((v, alpha));
                    }
                }
                if let Some((_, alpha)) = best {
                    if !set
                        .iter()
                        .any(|x| (0..H).all(|h| (x[h] - alpha[h]).abs() <= 1e-12))
                    {
                        set.push(alpha);
                    }
                }
            }
        }
        gamma = cur;
    }
    let lower = start
        .iter()
        .map(|(p, b, l)| {
            p * gamma[*l]
                .iter()
                .map(|x| dot(x, b))
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .sum::<f64>();
    Bracket { lower, upper }
}

/// The first question's observations: probability, belief over the
/// hidden level, estimated level.
fn first_beliefs(d: &Dynamics) -> Vec<(f64, [f64; H], usize)> {
    (0..O)
        .filter_map(|o| {
            let joint = [
                d.initial[0] * d.observe[0][o],
                d.initial[1] * d.observe[1][o],
                d.initial[2] * d.observe[2][o],
            ];
            let p = joint[0] + joint[1] + joint[2];
            (p > 0.0).then(|| {
                (
                    p,
                    [joint[0] / p, joint[1] / p, joint[2] / p],
                    d.level[o][d.initial_level] as usize,
                )
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engagement::EngagementParams;
    use crate::learn::reward::Reward;
    use crate::learn::usermodel::UserModel;

    fn dynamics(name: &str) -> Dynamics {
        Dynamics::new(
            &UserModel::resolve(name).unwrap(),
            &EngagementParams::builtin().unwrap(),
            &Reward::resolve(None).unwrap(),
        )
    }

    #[test]
    fn best_table_beats_every_baseline_and_bounds_are_ordered() {
        for name in ["healthy", "mci"] {
            let d = dynamics(name);
            let cfg = SolveConfig {
                restarts: 4,
                ..SolveConfig::default()
            };
            let sol = best_table(&d, &cfg);
            assert_eq!(exact::expected_return(&d, &sol.decisions, 8), sol.value);
            for p in [
                Policy::Rule,
                Policy::StimulateLow,
                Policy::Fixed(Action::Enthusiastic),
                Policy::Fixed(Action::Stimulating),
            ] {
                let v = exact::expected_return(&d, &exact::decisions(&p), 8);
                assert!(sol.value >= v, "{name}: {} beats the best", p.name());
            }
            let hidden = hidden_level_bound(&d, 8);
            let mem = memory_bound(&d, 8, 24);
            assert!(mem.lower <= mem.upper + 1e-9, "{mem:?}");
            assert!(sol.value <= mem.upper + 1e-9, "{} > {mem:?}", sol.value);
            assert!(mem.upper <= hidden + 1e-9, "{mem:?} > {hidden}");
        }
    }

    #[test]
    fn the_written_table_runs_the_solution_and_shows_deviations() {
        let d = dynamics("mci");
        let cfg = SolveConfig {
            restarts: 2,
            ..SolveConfig::default()
        };
        let sol = best_table(&d, &cfg);
        let t = to_qtable(&d, &sol, &cfg, "mci", None);
        let back = QTable::from_bytes(&t.to_bytes()).unwrap();
        assert!(back.solved().is_some());
        let greedy = exact::decisions(&Policy::Table(Box::new(back.clone())));
        assert_eq!(
            exact::expected_return(&d, &greedy, 8),
            sol.value,
            "the file's greedy policy is the solution"
        );
        for s in State::all() {
            let q = back.q(s);
            assert!(q.iter().all(|v| *v <= 0.0), "{s}: {q:?}");
        }
    }

    #[test]
    fn one_decision_bounds_are_exact() {
        let d = dynamics("healthy");
        let m = memory_bound(&d, 1, 8);
        assert_eq!(m.lower, m.upper);
        // With one decision, knowing the hidden level is worth at least as much.
        assert!(hidden_level_bound(&d, 1) >= m.upper - 1e-12);
    }
}
