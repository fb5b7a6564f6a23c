//! `sar-adapt eval`: a policy's measures on a user model, by simulated
//! sessions (with 95% intervals) or exactly (`--exact`), for one or several
//! policies at once, with paired differences and each one's gap to the
//! best fixed table.

use super::args;
use super::out::{outln, Out};
use super::{load_parts, Failure, Outcome};
use crate::learn::eval::{evaluate_with, EvalReport, Moments};
use crate::learn::exact::{self, Exact};
use crate::learn::policy::Policy;
use crate::learn::qtable::QTable;
use crate::learn::solve::{self, SolveConfig};
use serde_json::json;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "All policies evaluated with the same --seed face the same simulated users \
(common random numbers), so differences between them are the policies'; with several \
--policy, each is compared with the first (paired differences). --exact computes every \
figure without sampling error. Every report gives each policy's gap to the best fixed \
state -> action table (`sar-adapt solve`) and its share of the way from random to it."
)]
pub struct Args {
    /// Simulated user: `healthy`, `mci` or a path to a user-model TOML file.
    #[arg(long = "user-model", value_name = "healthy|mci|PATH", value_parser = args::user_model)]
    user_model: String,
    /// A Q-table file, or a baseline: random, enthusiastic, neutral, stimulating, rule,
    /// stimulate-low. Repeat to compare policies.
    #[arg(
        long,
        required = true,
        value_name = "FILE|random|enthusiastic|neutral|stimulating|rule|stimulate-low",
        value_parser = args::policy
    )]
    policy: Vec<String>,
    /// Exact expectations instead of simulated sessions.
    #[arg(long)]
    exact: bool,
    /// Reward weights used to score the sessions (default: the shipped ones).
    #[arg(long, value_name = "PATH")]
    reward: Option<String>,
    #[arg(long, default_value_t = 10_000, value_parser = args::int_in(1u32, 100_000_000))]
    sessions: u32,
    /// Questions per session.
    #[arg(long, default_value_t = 8, value_parser = args::int_in(1u32, 1000))]
    questions: u32,
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Turns a `--policy` argument into a policy.
pub fn parse_policy(p: &str) -> Result<Policy, Failure> {
    if let Some(b) = Policy::baseline(p) {
        return Ok(b);
    }
    QTable::load(std::path::Path::new(p))
        .map(|t| Policy::Table(Box::new(t)))
        .map_err(|e| Failure::Input(format!("{p}: {e}")))
}

/// How a policy argument is named in tables: a file by its file name.
pub fn label(arg: &str) -> String {
    if Policy::baseline(arg).is_some() {
        return arg.to_string();
    }
    std::path::Path::new(arg)
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_else(|| arg.to_string())
}

/// The reference points: the best table's and the random policy's exact return.
pub struct Reference {
    pub best: f64,
    pub random: f64,
}

impl Reference {
    pub fn new(d: &exact::Dynamics, questions: u32) -> Self {
        let cfg = SolveConfig {
            questions,
            ..SolveConfig::default()
        };
        Reference {
            best: solve::best_table(d, &cfg).value,
            random: exact::evaluate(d, &exact::action_probs(&Policy::Random), questions)
                .mean_return,
        }
    }
    /// Share of the way from random to the best.
    pub fn share(&self, v: f64) -> f64 {
        let span = self.best - self.random;
        if span.abs() < 1e-12 {
            return f64::NAN;
        }
        (v - self.random) / span
    }
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    if a.sessions == 0 || a.sessions > 100_000_000 {
        return Err(Failure::Input(format!(
            "--sessions {}: must be between 1 and 100000000",
            a.sessions
        )));
    }
    if a.questions == 0 || a.questions > 1000 {
        return Err(Failure::Input(format!(
            "--questions {}: must be between 1 and 1000",
            a.questions
        )));
    }
    if a.policy.len() > 64 {
        return Err(Failure::Input("at most 64 --policy".into()));
    }
    let policies: Vec<(String, Policy)> = a
        .policy
        .iter()
        .map(|p| parse_policy(p).map(|x| (label(p), x)))
        .collect::<Result<_, _>>()?;
    let parts = load_parts(&a.user_model, a.reward.as_deref())?;
    let d = parts.dynamics();
    let reference = Reference::new(&d, a.questions);
    if a.exact {
        return exact_report(out, &a, &parts.model.name, &d, &policies, &reference);
    }
    let env = parts.env();
    let mut reports: Vec<(String, EvalReport, Vec<f64>)> = Vec::new();
    for (name, p) in &policies {
        let mut g = Vec::with_capacity(a.sessions as usize);
        let r = evaluate_with(
            &env,
            p,
            &parts.model.name,
            a.sessions,
            a.questions,
            a.seed,
            |x| g.push(x),
        );
        reports.push((name.clone(), r, g));
    }
    let diffs: Vec<[f64; 3]> = reports
        .iter()
        .map(|(_, _, g)| {
            let mut m = Moments::default();
            for (x, y) in g.iter().zip(&reports[0].2) {
                m.add(x - y);
            }
            let e = m.estimate();
            [e.mean, e.ci95[0], e.ci95[1]]
        })
        .collect();
    if a.json {
        let one = |(name, r, _): &(String, EvalReport, Vec<f64>), d: &[f64; 3]| {
            let mut v = serde_json::to_value(r).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.insert("name".into(), json!(name));
                o.insert("best_return".into(), json!(reference.best));
                o.insert("gap_to_best".into(), json!(reference.best - r.mean_return));
                o.insert(
                    "share_random_to_best".into(),
                    json!(reference.share(r.mean_return)),
                );
                o.insert(
                    "difference_to_first".into(),
                    json!({"mean": d[0], "ci95": [d[1], d[2]]}),
                );
            }
            v
        };
        let v = if reports.len() == 1 {
            one(&reports[0], &diffs[0])
        } else {
            json!({
                "user_model": parts.model.name, "sessions": a.sessions, "questions": a.questions,
                "seed": a.seed, "best_return": reference.best, "random_return": reference.random,
                "policies": reports.iter().zip(&diffs).map(|(r, d)| one(r, d)).collect::<Vec<_>>(),
            })
        };
        outln!(out, "{v}");
        return out.finish();
    }
    if reports.len() == 1 {
        print_report(&mut out, &reports[0].1, &reference);
        return out.finish();
    }
    outln!(
        out,
        "user model `{}`: {} simulated sessions of {} questions, seed {} (common random numbers)",
        parts.model.name,
        a.sessions,
        a.questions,
        a.seed
    );
    outln!(
        out,
        "best fixed table (exact) {:.4}, random (exact) {:.4}",
        reference.best,
        reference.random
    );
    outln!(
        out,
        "{:<22} {:>24} {:>28} {:>8} {:>6}  {:>10} {:>5} {:>5}  a0 / a1 / a2",
        "policy",
        "return [95% CI]",
        "minus the first [95% CI]",
        "gap",
        "share",
        "engagement",
        "low",
        "right"
    );
    for ((name, r, _), d) in reports.iter().zip(&diffs) {
        outln!(
            out,
            "{:<22} {:>24} {:>28} {:>8.4} {:>5.1}%  {:>10.3} {:>5.3} {:>5.3}  {}",
            name,
            ci_short(r.mean_return, r.mean_return_ci95, false),
            ci_short(d[0], [d[1], d[2]], true),
            reference.best - r.mean_return,
            100.0 * reference.share(r.mean_return),
            r.mean_engagement,
            r.low_engagement_fraction,
            r.right_answer_rate,
            shares(&r.action_share)
        );
    }
    out.finish()
}

fn shares(s: &[f64; 3]) -> String {
    format!(
        "{:.0}% / {:.0}% / {:.0}%",
        s[0] * 100.0,
        s[1] * 100.0,
        s[2] * 100.0
    )
}

fn exact_report(
    mut out: Out,
    a: &Args,
    model: &str,
    d: &exact::Dynamics,
    policies: &[(String, Policy)],
    reference: &Reference,
) -> Outcome {
    let results: Vec<(String, Exact)> = policies
        .iter()
        .map(|(n, p)| {
            (
                n.clone(),
                exact::evaluate(d, &exact::action_probs(p), a.questions),
            )
        })
        .collect();
    let first = results[0].1.mean_return;
    if a.json {
        let v = json!({
            "user_model": model, "questions": a.questions, "exact": true,
            "best_return": reference.best, "random_return": reference.random,
            "policies": results.iter().map(|(n, e)| {
                let mut v = serde_json::to_value(e).unwrap_or_default();
                if let Some(o) = v.as_object_mut() {
                    o.insert("name".into(), json!(n));
                    o.insert("difference_to_first".into(), json!(e.mean_return - first));
                    o.insert("gap_to_best".into(), json!(reference.best - e.mean_return));
                    o.insert("share_random_to_best".into(), json!(reference.share(e.mean_return)));
                }
                v
            }).collect::<Vec<_>>(),
        });
        outln!(out, "{v}");
        return out.finish();
    }
    outln!(
        out,
        "user model `{model}`: exact expectations over sessions of {} questions (no sampling error)",
        a.questions
    );
    outln!(
        out,
        "best fixed table {:.4}, random {:.4} (`share` is the share of the way from random to the best)",
        reference.best, reference.random
    );
    outln!(
        out,
        "{:<22} {:>8} {:>7} {:>13} {:>8} {:>6}  {:>10} {:>5} {:>5}  a0 / a1 / a2",
        "policy",
        "return",
        "sd",
        "minus first",
        "gap",
        "share",
        "engagement",
        "low",
        "right"
    );
    for (n, e) in &results {
        outln!(
            out,
            "{:<22} {:>8.4} {:>7.3} {:>+13.4} {:>8.4} {:>5.1}%  {:>10.3} {:>5.3} {:>5.3}  {}",
            n,
            e.mean_return,
            e.sd_return,
            e.mean_return - first,
            reference.best - e.mean_return,
            100.0 * reference.share(e.mean_return),
            e.mean_engagement,
            e.low_engagement_fraction,
            e.right_answer_rate,
            shares(&e.action_share)
        );
    }
    out.finish()
}

fn ci(m: f64, c: [f64; 2]) -> String {
    if c.iter().any(|v| v.is_nan()) {
        return format!("{m:.4}  [undefined: one session gives no interval]");
    }
    format!("{m:.4}  [{:.4}, {:.4}]", c[0], c[1])
}

/// `mean [lo, hi]` for the comparison table (`sign` for a difference).
fn ci_short(m: f64, c: [f64; 2], sign: bool) -> String {
    let f = |v: f64| {
        if sign {
            format!("{v:+.4}")
        } else {
            format!("{v:.4}")
        }
    };
    if c.iter().any(|v| v.is_nan()) {
        return format!("{} [undefined]", f(m));
    }
    format!("{} [{}, {}]", f(m), f(c[0]), f(c[1]))
}

fn print_report(out: &mut Out, r: &EvalReport, reference: &Reference) {
    outln!(
        out,
        "policy {} on user model `{}`: {} sessions of {} questions, seed {}",
        r.policy,
        r.user_model,
        r.sessions,
        r.questions,
        r.seed
    );
    outln!(out, "                           mean    95% CI");
    outln!(
        out,
        "  return                   {}",
        ci(r.mean_return, r.mean_return_ci95)
    );
    outln!(
        out,
        "  engagement (0..2)        {}",
        ci(r.mean_engagement, r.mean_engagement_ci95)
    );
    outln!(
        out,
        "  low-engagement fraction  {}",
        ci(r.low_engagement_fraction, r.low_engagement_fraction_ci95)
    );
    outln!(
        out,
        "  right-answer rate        {}",
        ci(r.right_answer_rate, r.right_answer_rate_ci95)
    );
    outln!(
        out,
        "  actions: enthusiastic {:.1}%, neutral {:.1}%, stimulating {:.1}%",
        r.action_share[0] * 100.0,
        r.action_share[1] * 100.0,
        r.action_share[2] * 100.0
    );
    outln!(
        out,
        "  gap to the best fixed table ({:.4}, exact): {:.4}; {:.1}% of the way from random ({:.4}) to it",
        reference.best,
        reference.best - r.mean_return,
        100.0 * reference.share(r.mean_return),
        reference.random
    );
}
