//! Sensitivity: how much a policy loses when the real users differ from
//! the user model it was made for.
//!
//! Every probability of the model is moved by up to `delta` (absolute),
//! the other entries of its distribution rescaled so that it still sums
//! to 1: the initial level, each level's right-answer rate, gaze and smile
//! distributions, and every transition row. For each perturbed model the
//! policy's exact return is compared with the best fixed table for that
//! model (re-solved by local search from the designed model's best table
//! and from the policy itself), so the loss is what a robot running the
//! policy gives up against what a table made for those users would get.
//! Two views: one probability at a time (`+-delta`, the worst case named),
//! and all at once (each moved uniformly in `[-delta, delta]`, many draws).

use crate::engagement::EngagementParams;
use crate::learn::exact::{self, ActionProbs, Decisions, Dynamics};
use crate::learn::reward::Reward;
use crate::learn::usermodel::{LevelDist, UserModel};
use crate::model::{Action, Engagement, Gaze, Smile, State};
use crate::rng::Rng;

const S: usize = State::COUNT;

/// Moves entry `i` of a distribution by `delta` (clamped to [0, 1]) and
/// rescales the others so the sum stays 1.
pub fn shift(d: &mut [f64], i: usize, delta: f64) {
    if i >= d.len() {
        return;
    }
    let old = d[i];
    let new = (old + delta).clamp(0.0, 1.0);
    let rest_old = 1.0 - old;
    let rest_new = 1.0 - new;
    for (k, x) in d.iter_mut().enumerate() {
        if k == i {
            *x = new;
        } else if rest_old > 1e-12 {
            *x *= rest_new / rest_old;
        }
    }
    if rest_old <= 1e-12 && d.len() > 1 {
        let share = rest_new / (d.len() - 1) as f64;
        for (k, x) in d.iter_mut().enumerate() {
            if k != i {
                *x = share;
            }
        }
    }
}

fn get3(d: &LevelDist) -> [f64; 3] {
    [d.low, d.medium, d.high]
}

fn set3(d: &mut LevelDist, v: [f64; 3]) {
    d.low = v[0];
    d.medium = v[1];
    d.high = v[2];
}

/// The model's probabilities, as (name, distribution getter/setter index):
/// every distribution as a vector, so perturbations can address them.
fn distributions(m: &UserModel) -> Vec<(String, Vec<f64>)> {
    let mut v = vec![("initial".to_string(), get3(&m.initial).to_vec())];
    for e in Engagement::ALL {
        let l = m.levels.at(*e);
        v.push((
            format!("levels.{e}.p_right"),
            vec![l.p_right, 1.0 - l.p_right],
        ));
        v.push((
            format!("levels.{e}.gaze"),
            Gaze::ALL.iter().map(|g| l.gaze.get(*g)).collect(),
        ));
        v.push((
            format!("levels.{e}.smile"),
            Smile::ALL.iter().map(|s| l.smile.get(*s)).collect(),
        ));
    }
    for e in Engagement::ALL {
        for a in Action::ALL {
            v.push((
                format!("transitions.{e}.{a}"),
                get3(m.transitions.at(*e).get(*a)).to_vec(),
            ));
        }
    }
    v
}

fn with_distributions(m: &UserModel, d: &[(String, Vec<f64>)]) -> UserModel {
    let mut out = m.clone();
    let mut it = d.iter().map(|(_, v)| v);
    if let Some(v) = it.next() {
        set3(&mut out.initial, [v[0], v[1], v[2]]);
    }
    for e in Engagement::ALL {
        let l = match e {
            Engagement::Low => &mut out.levels.low,
            Engagement::Medium => &mut out.levels.medium,
            Engagement::High => &mut out.levels.high,
        };
        if let Some(v) = it.next() {
            l.p_right = v[0];
        }
        if let Some(v) = it.next() {
            l.gaze.robot = v[0];
            l.gaze.tablet = v[1];
            l.gaze.up = v[2];
            l.gaze.left = v[3];
            l.gaze.right = v[4];
        }
        if let Some(v) = it.next() {
            l.smile.none = v[0];
            l.smile.smiling = v[1];
            l.smile.broad = v[2];
        }
    }
    for e in Engagement::ALL {
        let row = match e {
            Engagement::Low => &mut out.transitions.low,
            Engagement::Medium => &mut out.transitions.medium,
            Engagement::High => &mut out.transitions.high,
        };
        for a in Action::ALL {
            let d = match a {
                Action::Enthusiastic => &mut row.enthusiastic,
                Action::Neutral => &mut row.neutral,
                Action::Stimulating => &mut row.stimulating,
            };
            if let Some(v) = it.next() {
                set3(d, [v[0], v[1], v[2]]);
            }
        }
    }
    out
}

/// Every single-probability perturbation by `+delta` and `-delta`, named
/// like `transitions.low.stimulating.medium +0.10`.
pub fn one_at_a_time(m: &UserModel, delta: f64) -> Vec<(String, UserModel)> {
    let base = distributions(m);
    let mut out = Vec::new();
    for (k, (name, v)) in base.iter().enumerate() {
        // A two-entry distribution (p_right) has one free parameter.
        let entries = if v.len() == 2 { 1 } else { v.len() };
        for i in 0..entries {
            for sign in [1.0, -1.0] {
                let mut d = base.clone();
                shift(&mut d[k].1, i, sign * delta);
                if d[k].1 == *v {
                    continue;
                }
                let label = if v.len() == 2 {
                    name.clone()
                } else {
                    format!("{name}.{}", entry_label(name, i))
                };
                out.push((
                    format!("{label} {:+.2}", sign * delta),
                    with_distributions(m, &d),
                ));
            }
        }
    }
    out
}

fn entry_label(name: &str, i: usize) -> &'static str {
    if name.ends_with(".gaze") {
        Gaze::LABELS.get(i).copied().unwrap_or("?")
    } else if name.ends_with(".smile") {
        Smile::LABELS.get(i).copied().unwrap_or("?")
    } else {
        Engagement::LABELS.get(i).copied().unwrap_or("?")
    }
}

/// `n` models with every probability moved uniformly within `+-delta`
/// (each distribution renormalised).
pub fn jointly(m: &UserModel, delta: f64, n: u32, seed: u64) -> Vec<UserModel> {
    let base = distributions(m);
    (0..n)
        .map(|i| {
            let mut rng = Rng::stream(seed, i as u64);
            let mut d = base.clone();
            for (_, v) in d.iter_mut() {
                let entries = if v.len() == 2 { 1 } else { v.len() };
                let mut moved: Vec<f64> = v
                    .iter()
                    .take(entries)
                    .map(|x| (x + delta * (2.0 * rng.f64() - 1.0)).clamp(0.0, 1.0))
                    .collect();
                if v.len() == 2 {
                    moved.push(1.0 - moved[0]);
                } else {
                    let s: f64 = moved.iter().sum();
                    if s > 0.0 {
                        for x in moved.iter_mut() {
                            *x /= s;
                        }
                    } else {
                        moved = v.clone();
                    }
                }
                *v = moved;
            }
            with_distributions(m, &d)
        })
        .collect()
}

/// The best fixed table for `d`, by local search from the given tables.
pub fn quick_best(d: &Dynamics, starts: &[Decisions], questions: u32) -> f64 {
    let reach = exact::reachable(d, questions);
    let states: Vec<usize> = (0..S).filter(|s| reach[*s]).collect();
    let mut best = f64::NEG_INFINITY;
    for start in starts {
        let mut t = *start;
        let mut v = exact::expected_return(d, &t, questions);
        loop {
            let mut improved = false;
            for &s in &states {
                let keep = t[s];
                for a in 0..3u8 {
                    if a == keep {
                        continue;
                    }
                    t[s] = a;
                    let x = exact::expected_return(d, &t, questions);
                    if x > v + 1e-12 {
                        v = x;
                        improved = true;
                        break;
                    }
                    t[s] = keep;
                }
            }
            if !improved {
                break;
            }
        }
        best = best.max(v);
    }
    best
}

/// One policy's losses over perturbed models.
#[derive(Debug, Clone, PartialEq)]
pub struct Losses {
    /// The loss under the designed model itself.
    pub nominal: f64,
    /// The largest loss over one-at-a-time perturbations and its parameter.
    pub worst_single: (f64, String),
    /// Over joint perturbations: mean and 95th percentile.
    pub joint_mean: f64,
    pub joint_p95: f64,
    /// The span from random to best under the designed model (for shares).
    pub span: f64,
}

/// How far and how often to perturb.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturb {
    /// Largest absolute change of a probability.
    pub delta: f64,
    /// Joint perturbations drawn.
    pub draws: u32,
    pub seed: u64,
    pub questions: u32,
}

/// Losses of each policy (as action distributions) over perturbed
/// versions of `m`; `best` is the designed model's best table.
pub fn losses(
    m: &UserModel,
    eng: &EngagementParams,
    reward: &Reward,
    policies: &[ActionProbs],
    best: &Decisions,
    cfg: &Perturb,
) -> Vec<Losses> {
    let (delta, draws, seed, questions) = (cfg.delta, cfg.draws, cfg.seed, cfg.questions);
    let greedy: Vec<Decisions> = policies
        .iter()
        .map(|p| {
            let mut d = [0u8; S];
            for (slot, row) in d.iter_mut().zip(p.iter()) {
                *slot = crate::learn::qtable::argmax(&row.map(|x| x as f32)) as u8;
            }
            d
        })
        .collect();
    let mut starts = vec![*best];
    starts.extend(greedy.iter().copied());
    let regret = |model: &UserModel| -> Vec<f64> {
        let d = Dynamics::new(model, eng, reward);
        let b = quick_best(&d, &starts, questions);
        policies
            .iter()
            .map(|p| (b - exact::evaluate(&d, p, questions).mean_return).max(0.0))
            .collect()
    };
    let nominal = regret(m);
    let d0 = Dynamics::new(m, eng, reward);
    let span = exact::expected_return(&d0, best, questions)
        - exact::evaluate(&d0, &[[1.0 / 3.0; 3]; S], questions).mean_return;
    let mut worst: Vec<(f64, String)> = vec![(0.0, String::new()); policies.len()];
    for (name, pm) in one_at_a_time(m, delta) {
        for (k, r) in regret(&pm).into_iter().enumerate() {
            if r > worst[k].0 {
                worst[k] = (r, name.clone());
            }
        }
    }
    let mut joint: Vec<Vec<f64>> = vec![Vec::new(); policies.len()];
    for pm in jointly(m, delta, draws, seed) {
        for (k, r) in regret(&pm).into_iter().enumerate() {
            joint[k].push(r);
        }
    }
    (0..policies.len())
        .map(|k| {
            let mut j = joint[k].clone();
            j.sort_by(|a, b| a.total_cmp(b));
            let mean = j.iter().sum::<f64>() / j.len().max(1) as f64;
            let p95 = j
                .get(((j.len() as f64 * 0.95).ceil() as usize).saturating_sub(1))
                .copied()
                .unwrap_or(0.0);
            Losses {
                nominal: nominal[k],
                worst_single: worst[k].clone(),
                joint_mean: mean,
                joint_p95: p95,
                span,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shift_keeps_a_distribution() {
        let mut d = vec![0.2, 0.3, 0.5];
        shift(&mut d, 0, 0.1);
        assert!((d.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((d[0] - 0.3).abs() < 1e-12);
        assert!((d[1] / d[2] - 0.6).abs() < 1e-12, "others keep their ratio");
        let mut e = vec![1.0, 0.0];
        shift(&mut e, 0, -0.25);
        assert_eq!(e, vec![0.75, 0.25]);
    }

    #[test]
    fn perturbed_models_load_and_differ_from_the_design() {
        let m = UserModel::resolve("mci").unwrap();
        let singles = one_at_a_time(&m, 0.1);
        // 3 + 3 x (1 + 5 + 3) + 27 entries, each up and down (none at a bound here).
        assert_eq!(singles.len(), 2 * (3 + 27 + 27));
        let text_check = |u: &UserModel| {
            for (_, v) in distributions(u) {
                assert!((v.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                assert!(v.iter().all(|x| (0.0..=1.0).contains(x)));
            }
        };
        for (name, u) in &singles {
            assert_ne!(u, &m, "{name}");
            text_check(u);
        }
        for u in jointly(&m, 0.1, 20, 3) {
            text_check(&u);
        }
        assert_eq!(jointly(&m, 0.1, 5, 3), jointly(&m, 0.1, 5, 3));
    }
}
