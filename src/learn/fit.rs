//! Fitting a user model to session records: expectation-maximisation for
//! an input-output hidden Markov model.
//!
//! The user model is such a model: a hidden engagement level `h_t` per
//! question, which emits what the robot observes (gaze, smile and a right
//! or wrong answer, independent given the level) and moves after each
//! robot action `a_t` (the input) by `T[h][a]`. The robot's estimated
//! level adds nothing (it is a function of what was observed), so the
//! likelihood of a session is
//!
//! ```text
//! P(o_1..o_Q | a) = sum over h_1..h_Q of initial[h_1] e(h_1, o_1) prod_t T[h_t][a_t][h_t+1] e(h_t+1, o_t+1)
//! e(h, o) = gaze[h][g] * smile[h][s] * answer[h][right | wrong | silent] * delay[h][bin]
//! ```
//!
//! The answer has three outcomes because a session record tells a wrong
//! answer from no answer (silence counts as wrong in the game and in the
//! state); `p_right` and `silent` in the file are its first and last. The
//! response time of a spoken answer is evidence about the level too (in
//! the shipped models engaged users answer faster), so it enters the
//! emission as a categorical over five bins cut at the quintiles of the
//! data's response times: no shape is assumed, and the file keeps only
//! each level's mean delay (`--no-response` leaves the response out).
//!
//! EM alternates the forward-backward pass (the posterior over each
//! question's hidden level and each transition) with re-estimating every
//! distribution from those expected counts, plus a small Dirichlet
//! pseudo-count so that a level or action the log never shows gets the
//! uniform distribution rather than a division by zero (0 gives the
//! maximum-likelihood estimate). Each iteration cannot lower the
//! objective; several random starts guard against local maxima, and the
//! report says how many reached the best. Hidden levels are only defined
//! up to their names, so the fitted levels are named by the robot's own
//! engagement function: the level whose users score lowest on it (gaze,
//! smile and answer weights) is `low`.
//!
//! Response figures (delay, silence, recognition confidence) are fitted
//! from the posterior too: they drive the simulated Pepper, not training.
//! The file written is a user model in the shipped files' schema with a
//! `[provenance]` table: sessions, questions, log-likelihood, iterations,
//! restarts, and the expected number of observed transitions per (level,
//! action), which shows what the data could and could not say.

use crate::engagement::EngagementParams;
use crate::learn::logs::Logged;
use crate::learn::usermodel::{
    FitProvenance, GazeDist, LevelBehaviour, LevelDist, Response, SmileDist, UserModel,
};
use crate::model::{Action, Answer, Engagement, Gaze, Observation, Smile};
use crate::model::{PerAction, PerLevel};
use crate::rng::Rng;
use std::fmt::Write as _;

const H: usize = Engagement::COUNT;
const G: usize = Gaze::COUNT;
const SM: usize = Smile::COUNT;
const A: usize = Action::COUNT;

/// Fitting settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FitConfig {
    /// Random starting points.
    pub restarts: u32,
    pub max_iterations: u32,
    /// Stop when an iteration gains less than this many nats per question.
    pub tolerance: f64,
    /// Dirichlet pseudo-count added to every expected count (0: maximum likelihood).
    pub pseudo_count: f64,
    pub seed: u64,
    /// Use response times (binned) as evidence about the hidden level.
    pub response: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            restarts: 8,
            max_iterations: 1000,
            tolerance: 1e-7,
            pseudo_count: 0.5,
            seed: 1,
            response: true,
        }
    }
}

impl FitConfig {
    /// Checks the settings, naming the flag.
    pub fn check(&self) -> Result<(), String> {
        if self.restarts == 0 || self.restarts > 1000 {
            return Err(format!("--restarts {}: must be 1 to 1000", self.restarts));
        }
        if self.max_iterations == 0 || self.max_iterations > 100_000 {
            return Err(format!(
                "--max-iterations {}: must be 1 to 100000",
                self.max_iterations
            ));
        }
        if !(self.pseudo_count.is_finite() && (0.0..=100.0).contains(&self.pseudo_count)) {
            return Err(format!(
                "--pseudo-count {}: must be in [0, 100]",
                self.pseudo_count
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(format!("--tolerance {}: must be positive", self.tolerance));
        }
        Ok(())
    }
}

/// The model's parameters in the form EM works on.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub initial: [f64; H],
    pub gaze: [[f64; G]; H],
    pub smile: [[f64; SM]; H],
    /// `answer[h]`: right, wrong (spoken), silent.
    pub answer: [[f64; 3]; H],
    /// `delay[h][bin]`: the response time's bin, for spoken answers.
    pub delay: [[f64; BINS]; H],
    /// `transition[h][a][h2]`.
    pub transition: [[[f64; H]; A]; H],
}

/// Response-time bins.
pub const BINS: usize = 5;
/// No response time (silence, or responses left out).
const NO_BIN: u8 = u8::MAX;

impl Params {
    /// A user model's parameters.
    pub fn of(m: &UserModel) -> Self {
        let mut p = Params {
            initial: [m.initial.low, m.initial.medium, m.initial.high],
            gaze: [[0.0; G]; H],
            smile: [[0.0; SM]; H],
            answer: [[0.0; 3]; H],
            delay: [[1.0 / BINS as f64; BINS]; H],
            transition: [[[0.0; H]; A]; H],
        };
        for e in Engagement::ALL {
            let h = e.index();
            let l = m.levels.at(*e);
            let silent = m.response.silent.get(*e).min(1.0 - l.p_right);
            p.answer[h] = [l.p_right, 1.0 - l.p_right - silent, silent];
            for g in Gaze::ALL {
                p.gaze[h][g.index()] = l.gaze.get(*g);
            }
            for s in Smile::ALL {
                p.smile[h][s.index()] = l.smile.get(*s);
            }
            for a in Action::ALL {
                let d = m.transitions.at(*e).get(*a);
                p.transition[h][a.index()] = [d.low, d.medium, d.high];
            }
        }
        p
    }

    fn random(rng: &mut Rng) -> Self {
        fn dist<const N: usize>(rng: &mut Rng) -> [f64; N] {
            let mut d = [0.0; N];
            for x in d.iter_mut() {
                *x = -(1.0 - rng.f64()).ln() + 1e-3;
            }
            let s: f64 = d.iter().sum();
            d.map(|x| x / s)
        }
        let mut p = Params {
            initial: dist(rng),
            gaze: [[0.0; G]; H],
            smile: [[0.0; SM]; H],
            answer: [[0.0; 3]; H],
            delay: [[0.0; BINS]; H],
            transition: [[[0.0; H]; A]; H],
        };
        for h in 0..H {
            p.gaze[h] = dist(rng);
            p.smile[h] = dist(rng);
            let right = 0.15 + 0.7 * rng.f64();
            let silent = 0.1 * rng.f64() * (1.0 - right);
            p.answer[h] = [right, 1.0 - right - silent, silent];
            p.delay[h] = dist(rng);
            for a in 0..A {
                p.transition[h][a] = dist(rng);
            }
        }
        p
    }

    /// The probability of a right answer at each level.
    pub fn p_right(&self, h: usize) -> f64 {
        self.answer[h % H][0]
    }

    /// `e(h, o)` for every level.
    #[inline(always)]
    fn emission(&self, o: &Obs) -> [f64; H] {
        let mut e = [0.0; H];
        for (h, slot) in e.iter_mut().enumerate() {
            let mut v = self.gaze[h][o.gaze as usize]
                * self.smile[h][o.smile as usize]
                * self.answer[h][o.kind as usize];
            if o.bin != NO_BIN {
                v *= self.delay[h][o.bin as usize % BINS];
            }
            *slot = v;
        }
        e
    }

    /// The same parameters with the levels renamed: new level `k` is old `order[k]`.
    fn permuted(&self, order: [usize; H]) -> Self {
        let mut p = self.clone();
        for k in 0..H {
            let o = order[k];
            p.initial[k] = self.initial[o];
            p.gaze[k] = self.gaze[o];
            p.smile[k] = self.smile[o];
            p.answer[k] = self.answer[o];
            p.delay[k] = self.delay[o];
            for a in 0..A {
                for (k2, o2) in order.iter().enumerate() {
                    p.transition[k][a][k2] = self.transition[o][a][*o2];
                }
            }
        }
        p
    }

    /// Every probability, in a fixed order with names, for error tables.
    pub fn named(&self) -> Vec<(String, f64)> {
        let mut v = Vec::new();
        for e in Engagement::ALL {
            let h = e.index();
            v.push((format!("initial.{e}"), self.initial[h]));
        }
        for e in Engagement::ALL {
            let h = e.index();
            v.push((format!("levels.{e}.p_right"), self.p_right(h)));
            for g in Gaze::ALL {
                v.push((format!("levels.{e}.gaze.{g}"), self.gaze[h][g.index()]));
            }
            for s in Smile::ALL {
                v.push((format!("levels.{e}.smile.{s}"), self.smile[h][s.index()]));
            }
        }
        for e in Engagement::ALL {
            for a in Action::ALL {
                for e2 in Engagement::ALL {
                    v.push((
                        format!("transitions.{e}.{a}.{e2}"),
                        self.transition[e.index()][a.index()][e2.index()],
                    ));
                }
            }
        }
        v
    }
}

#[derive(Debug, Clone, Copy)]
struct Obs {
    gaze: u8,
    smile: u8,
    /// 0 right, 1 wrong, 2 silent.
    kind: u8,
    /// Response-time bin, or `NO_BIN`.
    bin: u8,
}

struct Seq {
    obs: Vec<Obs>,
    actions: Vec<u8>,
    response: Vec<(f64, bool, Option<f32>)>,
}

/// Expected counts of one E-step.
#[derive(Clone)]
struct Counts {
    initial: [f64; H],
    gaze: [[f64; G]; H],
    smile: [[f64; SM]; H],
    answer: [[f64; 3]; H],
    delay: [[f64; BINS]; H],
    transition: [[[f64; H]; A]; H],
    log_likelihood: f64,
}

impl Counts {
    fn zero() -> Self {
        Counts {
            initial: [0.0; H],
            gaze: [[0.0; G]; H],
            smile: [[0.0; SM]; H],
            answer: [[0.0; 3]; H],
            delay: [[0.0; BINS]; H],
            transition: [[[0.0; H]; A]; H],
            log_likelihood: 0.0,
        }
    }
}

/// Scratch space of the forward-backward pass, reused across sessions.
#[derive(Default)]
struct Buf {
    alpha: Vec<[f64; H]>,
    scale: Vec<f64>,
    emis: Vec<[f64; H]>,
}

/// Forward-backward over one session; adds its expected counts, calls
/// `posterior(t, gamma)` for every question.
fn e_step(
    p: &Params,
    seq: &Seq,
    c: &mut Counts,
    bufs: &mut Buf,
    mut posterior: impl FnMut(usize, &[f64; H]),
) {
    let n = seq.obs.len();
    if n == 0 {
        return;
    }
    let Buf {
        alpha: buf,
        scale,
        emis,
    } = bufs;
    buf.clear();
    scale.clear();
    emis.clear();
    // Forward.
    let e0 = p.emission(&seq.obs[0]);
    let mut alpha = [
        p.initial[0] * e0[0],
        p.initial[1] * e0[1],
        p.initial[2] * e0[2],
    ];
    let mut c0 = alpha[0] + alpha[1] + alpha[2];
    if c0 <= 0.0 || !c0.is_finite() {
        c0 = f64::MIN_POSITIVE;
    }
    alpha = alpha.map(|x| x / c0);
    scale.push(c0);
    emis.push(e0);
    buf.push(alpha);
    for t in 1..n {
        let tr = &p.transition;
        let a = seq.actions[t - 1] as usize;
        let e = p.emission(&seq.obs[t]);
        let prev = buf[t - 1];
        let mut next = [0.0; H];
        for (h2, slot) in next.iter_mut().enumerate() {
            *slot =
                (prev[0] * tr[0][a][h2] + prev[1] * tr[1][a][h2] + prev[2] * tr[2][a][h2]) * e[h2];
        }
        let mut ct = next[0] + next[1] + next[2];
        if ct <= 0.0 || !ct.is_finite() {
            ct = f64::MIN_POSITIVE;
        }
        buf.push(next.map(|x| x / ct));
        scale.push(ct);
        emis.push(e);
    }
    // One logarithm per session (a product of 8 scales stays far from underflow).
    let mut prod = 1.0f64;
    for x in scale.iter() {
        prod *= x;
        if prod < 1e-250 {
            c.log_likelihood += prod.ln();
            prod = 1.0;
        }
    }
    c.log_likelihood += prod.ln();
    // Backward, accumulating as we go.
    let mut beta = [1.0; H];
    for t in (0..n).rev() {
        let alpha = buf[t];
        let gamma = [alpha[0] * beta[0], alpha[1] * beta[1], alpha[2] * beta[2]];
        let gs = gamma[0] + gamma[1] + gamma[2];
        let gamma = if gs > 0.0 {
            gamma.map(|x| x / gs)
        } else {
            [1.0 / 3.0; H]
        };
        let o = seq.obs[t];
        for (h, g) in gamma.iter().enumerate() {
            c.gaze[h][o.gaze as usize] += g;
            c.smile[h][o.smile as usize] += g;
            c.answer[h][o.kind as usize] += g;
            if o.bin != NO_BIN {
                c.delay[h][o.bin as usize % BINS] += g;
            }
            if t == 0 {
                c.initial[h] += g;
            }
        }
        posterior(t, &gamma);
        if t > 0 {
            let a = seq.actions[t - 1] as usize;
            let prev = buf[t - 1];
            let e = emis[t];
            let ct = scale[t];
            let tr = &p.transition;
            let mut nb = [0.0; H];
            for h in 0..H {
                let mut acc = 0.0;
                for h2 in 0..H {
                    let w = tr[h][a][h2] * e[h2] * beta[h2] / ct;
                    acc += w;
                    c.transition[h][a][h2] += prev[h] * w;
                }
                nb[h] = acc;
            }
            beta = nb;
        }
    }
}

fn normalise<const N: usize>(counts: &[f64; N], k: f64, old: &[f64; N]) -> [f64; N] {
    let total: f64 = counts.iter().sum::<f64>() + k * N as f64;
    if total <= 0.0 {
        return *old;
    }
    let mut out = [0.0; N];
    for (o, c) in out.iter_mut().zip(counts) {
        *o = (c + k) / total;
    }
    out
}

fn m_step(c: &Counts, k: f64, old: &Params) -> Params {
    let mut p = old.clone();
    p.initial = normalise(&c.initial, k, &old.initial);
    for h in 0..H {
        p.gaze[h] = normalise(&c.gaze[h], k, &old.gaze[h]);
        p.smile[h] = normalise(&c.smile[h], k, &old.smile[h]);
        p.answer[h] = normalise(&c.answer[h], k, &old.answer[h]);
        if c.delay[h].iter().any(|x| *x > 0.0) {
            p.delay[h] = normalise(&c.delay[h], k, &old.delay[h]);
        }
        for a in 0..A {
            p.transition[h][a] = normalise(&c.transition[h][a], k, &old.transition[h][a]);
        }
    }
    p
}

/// The Dirichlet prior's log density (up to a constant).
fn log_prior(p: &Params, k: f64) -> f64 {
    if k == 0.0 {
        return 0.0;
    }
    let ln = |x: &f64| if *x > 0.0 { x.ln() } else { -745.0 };
    let mut s: f64 = p.initial.iter().map(ln).sum();
    for h in 0..H {
        s += p.gaze[h].iter().map(ln).sum::<f64>();
        s += p.smile[h].iter().map(ln).sum::<f64>();
        s += p.answer[h].iter().map(ln).sum::<f64>();
        s += p.delay[h].iter().map(ln).sum::<f64>();
        for a in 0..A {
            s += p.transition[h][a].iter().map(ln).sum::<f64>();
        }
    }
    k * s
}

/// One EM run from `start`: (params, log-likelihood, iterations, converged).
fn run_em(
    seqs: &[Seq],
    start: Params,
    cfg: &FitConfig,
    questions: usize,
) -> (Params, f64, u32, bool) {
    let mut p = start;
    let mut buf = Buf::default();
    let mut last = f64::NEG_INFINITY;
    let tol = cfg.tolerance * questions.max(1) as f64;
    for it in 1..=cfg.max_iterations {
        let mut c = Counts::zero();
        for s in seqs {
            e_step(&p, s, &mut c, &mut buf, |_, _| {});
        }
        // `c` holds the likelihood of `p`, before the update.
        let objective = c.log_likelihood + log_prior(&p, cfg.pseudo_count);
        if objective - last < tol && it > 1 {
            return (p, c.log_likelihood, it - 1, true);
        }
        last = objective;
        p = m_step(&c, cfg.pseudo_count, &p);
    }
    let mut c = Counts::zero();
    for s in seqs {
        e_step(&p, s, &mut c, &mut buf, |_, _| {});
    }
    (p, c.log_likelihood, cfg.max_iterations, false)
}

/// The log-likelihood of sessions under parameters (with `response`, of
/// their response-time bins too).
pub fn log_likelihood(p: &Params, sessions: &[Logged], response: bool) -> f64 {
    let seqs = sequences(sessions, response);
    let mut c = Counts::zero();
    let mut buf = Buf::default();
    for s in &seqs {
        e_step(p, s, &mut c, &mut buf, |_, _| {});
    }
    c.log_likelihood
}

/// Bin edges at the quintiles of the spoken answers' response times
/// (empty when there is nothing to cut).
fn delay_edges(sessions: &[Logged]) -> Vec<f64> {
    let mut t: Vec<f64> = sessions
        .iter()
        .flat_map(|l| l.steps.iter())
        .filter(|s| !s.timed_out)
        .map(|s| s.response_time_s)
        .collect();
    if t.len() < 2 * BINS {
        return Vec::new();
    }
    t.sort_by(|a, b| a.total_cmp(b));
    let mut edges: Vec<f64> = (1..BINS).map(|k| t[k * t.len() / BINS]).collect();
    edges.dedup();
    if edges.first() == t.first() && edges.len() == 1 {
        return Vec::new();
    }
    edges
}

fn sequences(sessions: &[Logged], response: bool) -> Vec<Seq> {
    let edges = if response {
        delay_edges(sessions)
    } else {
        Vec::new()
    };
    sessions
        .iter()
        .map(|l| Seq {
            obs: l
                .steps
                .iter()
                .map(|s| {
                    let o = crate::learn::logs::observation(s);
                    let kind = match (o.answer, s.timed_out) {
                        (Answer::Right, _) => 0,
                        (Answer::Wrong, false) => 1,
                        (Answer::Wrong, true) => 2,
                    };
                    let bin = if edges.is_empty() || s.timed_out {
                        NO_BIN
                    } else {
                        edges.iter().filter(|e| s.response_time_s >= **e).count() as u8
                    };
                    Obs {
                        gaze: o.gaze.index() as u8,
                        smile: o.smile.index() as u8,
                        kind,
                        bin,
                    }
                })
                .collect(),
            actions: l.steps.iter().map(|s| s.action).collect(),
            response: l
                .steps
                .iter()
                .map(|s| (s.response_time_s, s.timed_out, s.confidence))
                .collect(),
        })
        .collect()
}

/// What a fit found.
#[derive(Debug, Clone)]
pub struct Fitted {
    pub model: UserModel,
    pub params: Params,
    pub log_likelihood: f64,
    pub iterations: u32,
    pub converged: bool,
    /// Final log-likelihood of every start, in start order.
    pub restart_log_likelihoods: Vec<f64>,
    pub restarts_at_best: u32,
    pub sessions: usize,
    pub questions: usize,
    /// Expected observed transitions per (level, action).
    pub support: [[f64; A]; H],
}

/// The engagement function's expected score of each level's users.
fn level_scores(p: &Params, eng: &EngagementParams) -> [f64; H] {
    let mut s = [0.0; H];
    for (h, slot) in s.iter_mut().enumerate() {
        for g in Gaze::ALL {
            for sm in Smile::ALL {
                for (ans, pa) in [
                    (Answer::Right, p.p_right(h)),
                    (Answer::Wrong, 1.0 - p.p_right(h)),
                ] {
                    let obs = Observation {
                        gaze: *g,
                        smile: *sm,
                        answer: ans,
                    };
                    *slot += p.gaze[h][g.index()]
                        * p.smile[h][sm.index()]
                        * pa
                        * eng.score(obs, Engagement::Low);
                }
            }
        }
    }
    s
}

/// Rounds a distribution to 6 decimals, keeping its sum exactly 1.
fn round_dist<const N: usize>(d: &[f64; N]) -> [f64; N] {
    let mut r = d.map(|x| (x * 1e6).round() / 1e6);
    let big = (0..N).max_by(|a, b| r[*a].total_cmp(&r[*b])).unwrap_or(0);
    let rest: f64 = (0..N).filter(|i| *i != big).map(|i| r[i]).sum();
    r[big] = ((1.0 - rest) * 1e6).round() / 1e6;
    r
}

fn rounded(p: &Params) -> Params {
    let mut q = p.clone();
    q.initial = round_dist(&p.initial);
    for h in 0..H {
        q.gaze[h] = round_dist(&p.gaze[h]);
        q.smile[h] = round_dist(&p.smile[h]);
        q.answer[h] = round_dist(&p.answer[h]);
        q.delay[h] = round_dist(&p.delay[h]);
        for a in 0..A {
            q.transition[h][a] = round_dist(&p.transition[h][a]);
        }
    }
    q
}

fn level_dist(d: &[f64; H]) -> LevelDist {
    PerLevel {
        low: d[0],
        medium: d[1],
        high: d[2],
    }
}

/// Fits a user model named `name` to sessions.
pub fn fit(
    sessions: &[Logged],
    eng: &EngagementParams,
    cfg: &FitConfig,
    name: &str,
) -> Result<Fitted, String> {
    fit_from(sessions, eng, cfg, name, None)
}

/// [`fit`], with `start` (when given) as the first starting point instead
/// of a random one: a warm start from an earlier fit of similar data.
pub fn fit_from(
    sessions: &[Logged],
    eng: &EngagementParams,
    cfg: &FitConfig,
    name: &str,
    start: Option<&Params>,
) -> Result<Fitted, String> {
    cfg.check()?;
    let seqs = sequences(sessions, cfg.response);
    let questions: usize = seqs.iter().map(|s| s.obs.len()).sum();
    if questions == 0 {
        return Err("no questions to fit: the session records hold none".into());
    }
    let mut best: Option<(f64, Params, u32, bool)> = None;
    let mut lls = Vec::new();
    for r in 0..cfg.restarts {
        let mut rng = Rng::stream(cfg.seed, r as u64);
        let first = match start {
            Some(p) if r == 0 => p.clone(),
            _ => Params::random(&mut rng),
        };
        let (p, ll, it, conv) = run_em(&seqs, first, cfg, questions);
        let obj = ll + log_prior(&p, cfg.pseudo_count);
        lls.push(ll);
        if best.as_ref().is_none_or(|b| obj > b.0) {
            best = Some((obj, p, it, conv));
        }
    }
    let Some((best_obj, p, iterations, converged)) = best else {
        return Err("no restarts".into());
    };
    let best_ll = lls.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let near = 1e-3f64.max(1e-6 * best_ll.abs());
    let restarts_at_best = lls.iter().filter(|x| (best_ll - **x) <= near).count() as u32;
    let _ = best_obj;
    // Name the levels by the engagement function, then round as written.
    let scores = level_scores(&p, eng);
    let mut order = [0usize, 1, 2];
    order.sort_by(|a, b| scores[*a].total_cmp(&scores[*b]));
    let p = rounded(&p.permuted(order));
    // Final posterior: support per (level, action) and the response figures.
    let mut c = Counts::zero();
    let mut buf = Buf::default();
    let mut delay = [(0.0, 0.0); H];
    let (mut conf_sum, mut conf_n) = (0.0, 0.0);
    for s in &seqs {
        e_step(&p, s, &mut c, &mut buf, |t, g| {
            let (rt, timed_out, conf) = s.response[t];
            for h in 0..H {
                if !timed_out {
                    delay[h].0 += g[h] * rt;
                    delay[h].1 += g[h];
                }
            }
            if let Some(c) = conf {
                conf_sum += c as f64;
                conf_n += 1.0;
            }
        });
    }
    let ll = c.log_likelihood;
    let mut support = [[0.0; A]; H];
    for (h, row) in support.iter_mut().enumerate() {
        for (a, slot) in row.iter_mut().enumerate() {
            *slot = c.transition[h][a].iter().sum();
        }
    }
    let round = |x: f64, d: f64| (x * d).round() / d;
    let ratio = |(s, w): (f64, f64), default: f64| if w > 0.0 { s / w } else { default };
    let per_level = |v: [f64; H]| PerLevel {
        low: v[0],
        medium: v[1],
        high: v[2],
    };
    let response = Response {
        delay_s: per_level(delay.map(|d| round(ratio(d, 5.0).clamp(0.0, 60.0), 1e3))),
        silent: per_level([p.answer[0][2], p.answer[1][2], p.answer[2][2]]),
        asr_confidence: round(ratio((conf_sum, conf_n), 0.7).clamp(0.0, 1.0), 1e4),
    };
    let behaviour = |h: usize| LevelBehaviour {
        p_right: p.answer[h][0],
        gaze: GazeDist {
            robot: p.gaze[h][0],
            tablet: p.gaze[h][1],
            up: p.gaze[h][2],
            left: p.gaze[h][3],
            right: p.gaze[h][4],
        },
        smile: SmileDist {
            none: p.smile[h][0],
            smiling: p.smile[h][1],
            broad: p.smile[h][2],
        },
    };
    let row = |h: usize| PerAction {
        enthusiastic: level_dist(&p.transition[h][0]),
        neutral: level_dist(&p.transition[h][1]),
        stimulating: level_dist(&p.transition[h][2]),
    };
    let support_table = PerLevel {
        low: support_row(&support[0]),
        medium: support_row(&support[1]),
        high: support_row(&support[2]),
    };
    let model = UserModel {
        name: name.to_string(),
        description: format!(
            "fitted from {} sessions ({} questions) by sar-adapt fit",
            sessions.len(),
            questions
        ),
        initial: level_dist(&p.initial),
        levels: PerLevel {
            low: behaviour(0),
            medium: behaviour(1),
            high: behaviour(2),
        },
        transitions: PerLevel {
            low: row(0),
            medium: row(1),
            high: row(2),
        },
        response,
        provenance: Some(FitProvenance {
            method: "em-iohmm".into(),
            sar_adapt_version: crate::VERSION.into(),
            sessions: sessions.len() as u64,
            questions: questions as u64,
            log_likelihood: round(ll, 1e4),
            iterations: iterations as u64,
            converged,
            restarts: cfg.restarts as u64,
            restarts_at_best: restarts_at_best as u64,
            pseudo_count: cfg.pseudo_count,
            seed: cfg.seed,
            support: support_table,
        }),
    };
    Ok(Fitted {
        model,
        params: p,
        log_likelihood: ll,
        iterations,
        converged,
        restart_log_likelihoods: lls,
        restarts_at_best,
        sessions: sessions.len(),
        questions,
        support,
    })
}

fn support_row(r: &[f64; A]) -> PerAction<f64> {
    let round = |x: f64| (x * 100.0).round() / 100.0;
    PerAction {
        enthusiastic: round(r[0]),
        neutral: round(r[1]),
        stimulating: round(r[2]),
    }
}

/// A number as TOML writes a float (always with a decimal point).
fn num(x: f64) -> String {
    let s = format!("{x}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("nan") {
        s
    } else {
        format!("{s}.0")
    }
}

fn quote(s: &str) -> String {
    let mut out = String::from("\"");
    for c in crate::assets::printable(s).chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn levels_inline(d: &LevelDist) -> String {
    format!(
        "{{ low = {}, medium = {}, high = {} }}",
        num(d.low),
        num(d.medium),
        num(d.high)
    )
}

/// The fitted model as a user-model TOML file (the shipped files' schema
/// plus `[provenance]`).
pub fn to_toml(m: &UserModel, sources: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# User model fitted to session records by `sar-adapt fit` (expectation-maximisation\n\
         # for an input-output hidden Markov model: the hidden engagement level is latent,\n\
         # the robot's action is the input). Levels are named by the engagement function:\n\
         # `low` is the level whose users score lowest on it. See [provenance] for the data\n\
         # behind it; `support` is the expected number of observed transitions per level and\n\
         # action: rows with little support are mostly the prior (uniform).\n\
         # Fitted from: {}\n",
        crate::assets::printable(sources)
    );
    let _ = writeln!(s, "name = {}", quote(&m.name));
    let _ = writeln!(s, "description = {}\n", quote(&m.description));
    let _ = writeln!(s, "[initial]");
    for e in Engagement::ALL {
        let _ = writeln!(s, "{e} = {}", num(m.initial.get(*e)));
    }
    for e in Engagement::ALL {
        let l = m.levels.at(*e);
        let _ = writeln!(s, "\n[levels.{e}]");
        let _ = writeln!(s, "p_right = {}", num(l.p_right));
        let g: Vec<String> = Gaze::ALL
            .iter()
            .map(|g| format!("{g} = {}", num(l.gaze.get(*g))))
            .collect();
        let _ = writeln!(s, "gaze = {{ {} }}", g.join(", "));
        let sm: Vec<String> = Smile::ALL
            .iter()
            .map(|x| format!("{x} = {}", num(l.smile.get(*x))))
            .collect();
        let _ = writeln!(s, "smile = {{ {} }}", sm.join(", "));
    }
    for e in Engagement::ALL {
        let _ = writeln!(s, "\n[transitions.{e}]");
        for a in Action::ALL {
            let _ = writeln!(
                s,
                "{:<12} = {}",
                a.label(),
                levels_inline(m.transitions.at(*e).get(*a))
            );
        }
    }
    let r = &m.response;
    let _ = writeln!(s, "\n[response]");
    let _ = writeln!(s, "delay_s = {}", levels_inline(&r.delay_s));
    let _ = writeln!(s, "silent = {}", levels_inline(&r.silent));
    let _ = writeln!(s, "asr_confidence = {}", num(r.asr_confidence));
    if let Some(p) = &m.provenance {
        let _ = writeln!(s, "\n[provenance]");
        let _ = writeln!(s, "method = {}", quote(&p.method));
        let _ = writeln!(s, "sar_adapt_version = {}", quote(&p.sar_adapt_version));
        let _ = writeln!(s, "sessions = {}", p.sessions);
        let _ = writeln!(s, "questions = {}", p.questions);
        let _ = writeln!(s, "log_likelihood = {}", num(p.log_likelihood));
        let _ = writeln!(s, "iterations = {}", p.iterations);
        let _ = writeln!(s, "converged = {}", p.converged);
        let _ = writeln!(s, "restarts = {}", p.restarts);
        let _ = writeln!(s, "restarts_at_best = {}", p.restarts_at_best);
        let _ = writeln!(s, "pseudo_count = {}", num(p.pseudo_count));
        let _ = writeln!(s, "seed = {}", p.seed);
        for e in Engagement::ALL {
            let row = p.support.at(*e);
            let _ = writeln!(s, "\n[provenance.support.{e}]");
            for a in Action::ALL {
                let _ = writeln!(s, "{} = {}", a.label(), num(*row.get(*a)));
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::env::Env;
    use crate::learn::exact;
    use crate::learn::logs::{simulate_logged, SimulateConfig};
    use crate::learn::policy::Policy;
    use crate::learn::reward::Reward;

    fn logs(model: &str, n: u32, epsilon: f64, seed: u64) -> (UserModel, Vec<Logged>) {
        let m = UserModel::resolve(model).unwrap();
        let env = Env::new(
            &m,
            &EngagementParams::builtin().unwrap(),
            &Reward::resolve(None).unwrap(),
        );
        let pi = exact::epsilon_greedy(&exact::decisions(&Policy::Rule), epsilon);
        let cfg = SimulateConfig {
            sessions: n,
            questions: 8,
            seed,
            profile: model.into(),
            qtable_crc32: "0".into(),
        };
        (m.clone(), simulate_logged(&env, &m, &pi, &cfg))
    }

    #[test]
    fn em_never_lowers_the_likelihood_with_no_prior() {
        let (_, l) = logs("mci", 60, 0.5, 2);
        let seqs = sequences(&l, true);
        let mut rng = Rng::seeded(9);
        let mut p = Params::random(&mut rng);
        let mut buf = Buf::default();
        let mut last = f64::NEG_INFINITY;
        for _ in 0..40 {
            let mut c = Counts::zero();
            for s in &seqs {
                e_step(&p, s, &mut c, &mut buf, |_, _| {});
            }
            assert!(
                c.log_likelihood >= last - 1e-9,
                "{} < {last}",
                c.log_likelihood
            );
            last = c.log_likelihood;
            p = m_step(&c, 0.0, &p);
        }
    }

    #[test]
    fn forward_likelihood_matches_brute_force_enumeration() {
        let (m, l) = logs("healthy", 3, 0.3, 4);
        let p = Params::of(&m);
        let short: Vec<Logged> = l
            .iter()
            .map(|s| Logged {
                steps: s.steps[..4].to_vec(),
                ..s.clone()
            })
            .collect();
        let mut want = 0.0;
        for s in &short {
            let seq = &sequences(std::slice::from_ref(s), false)[0];
            let mut total = 0.0;
            for code in 0..81usize {
                let hs = [code % 3, code / 3 % 3, code / 9 % 3, code / 27 % 3];
                let mut pr = p.initial[hs[0]] * p.emission(&seq.obs[0])[hs[0]];
                for t in 1..4 {
                    pr *= p.transition[hs[t - 1]][seq.actions[t - 1] as usize][hs[t]]
                        * p.emission(&seq.obs[t])[hs[t]];
                }
                total += pr;
            }
            want += total.ln();
        }
        let got = log_likelihood(&p, &short, false);
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }

    #[test]
    fn fitted_file_loads_with_the_user_model_loader_and_round_trips() {
        let (_, l) = logs("mci", 150, 0.3, 5);
        let cfg = FitConfig {
            restarts: 3,
            ..FitConfig::default()
        };
        let f = fit(
            &l,
            &EngagementParams::builtin().unwrap(),
            &cfg,
            "fitted-mci",
        )
        .unwrap();
        let text = to_toml(&f.model, "150 simulated sessions");
        let back = UserModel::load(&crate::assets::Source::Builtin {
            name: "fitted.toml",
            text: Box::leak(text.into_boxed_str()),
        })
        .unwrap();
        assert_eq!(back, f.model);
        let prov = back.provenance.as_ref().unwrap();
        assert_eq!(prov.sessions, 150);
        assert_eq!(prov.questions, 1200);
        assert!(prov.log_likelihood < 0.0);
        assert!(f.restart_log_likelihoods.len() == 3);
        // Levels are named in the engagement function's order.
        let s = level_scores(&f.params, &EngagementParams::builtin().unwrap());
        assert!(s[0] <= s[1] && s[1] <= s[2], "{s:?}");
    }

    #[test]
    fn no_questions_is_an_error_not_a_panic() {
        let e = fit(
            &[],
            &EngagementParams::builtin().unwrap(),
            &FitConfig::default(),
            "x",
        );
        assert!(e.unwrap_err().contains("no questions"));
    }
}
