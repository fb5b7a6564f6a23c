//! `sar-adapt ope`: a new policy's return estimated from logged sessions.

use super::args;
use super::eval::{label, parse_policy};
use super::out::{outln, Out};
use super::{load_parts, Failure, Outcome};
use crate::engagement::EngagementParams;
use crate::learn::exact;
use crate::learn::fit::{self, FitConfig};
use crate::learn::logs;
use crate::learn::ope::{self, Interval, OpeConfig};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "The sessions must record the probability of each action taken \
(`action_prob`, written by a robot that explores); a record without it counts as a greedy \
choice (probability 1), and importance sampling can then only use sessions that acted as \
the new policy would. The doubly robust estimate needs a user model: by default one is \
fitted to the same sessions (as `sar-adapt fit` would)."
)]
pub struct Args {
    /// Session files or directories of them.
    #[arg(required = true, value_name = "SESSIONS")]
    sessions: Vec<PathBuf>,
    /// The policy to evaluate: a Q-table file or a baseline.
    #[arg(
        long,
        value_name = "FILE|random|enthusiastic|neutral|stimulating|rule|stimulate-low",
        value_parser = args::policy
    )]
    policy: String,
    /// The user model for the doubly robust estimate (default: fitted to the sessions).
    #[arg(long = "user-model", value_name = "healthy|mci|PATH", value_parser = args::user_model)]
    user_model: Option<String>,
    /// Only sessions started with this user profile.
    #[arg(long, value_name = "P")]
    profile: Option<String>,
    /// Questions per session (sessions of another length are left out).
    #[arg(long, default_value_t = 8, value_parser = args::int_in(1u32, 64))]
    questions: u32,
    /// Bootstrap resamples for the 95% intervals.
    #[arg(long, default_value_t = 1000, value_parser = args::int_in(0u32, 100_000))]
    bootstrap: u32,
    /// EM restarts when the model is fitted here.
    #[arg(long, default_value_t = 4, value_parser = args::int_in(1u32, 1000))]
    restarts: u32,
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    if a.questions == 0 || a.questions > 64 || a.bootstrap > 100_000 {
        return Err(Failure::Input(
            "--questions must be 1 to 64 and --bootstrap at most 100000".into(),
        ));
    }
    let policy = parse_policy(&a.policy)?;
    let read = logs::read_paths(&a.sessions, a.profile.as_deref()).map_err(Failure::Input)?;
    if read.sessions.is_empty() {
        return Err(Failure::Input(format!(
            "no usable sessions in {} files ({} skipped)",
            read.files,
            read.skipped.len()
        )));
    }
    let (model_name, d) = match &a.user_model {
        Some(m) => {
            let p = load_parts(m, None)?;
            (p.model.name.clone(), p.dynamics())
        }
        None => {
            let eng = EngagementParams::builtin().map_err(|e| Failure::Input(e.to_string()))?;
            let cfg = FitConfig {
                restarts: a.restarts,
                seed: a.seed,
                ..FitConfig::default()
            };
            let f = fit::fit(&read.sessions, &eng, &cfg, "fitted").map_err(Failure::Input)?;
            let reward = crate::learn::reward::Reward::resolve(None)
                .map_err(|e| Failure::Input(e.to_string()))?;
            (
                format!("fitted to these {} sessions", f.sessions),
                exact::Dynamics::new(&f.model, &eng, &reward),
            )
        }
    };
    let target = exact::action_probs(&policy);
    let cfg = OpeConfig {
        questions: a.questions,
        bootstrap: a.bootstrap,
        seed: a.seed,
    };
    let r = ope::evaluate(&read.sessions, &target, &d, &cfg).map_err(Failure::Input)?;
    let deterministic = read
        .sessions
        .iter()
        .flat_map(|l| l.steps.iter())
        .all(|s| s.prob == 1.0);
    if a.json {
        let mut v = serde_json::to_value(&r).unwrap_or_default();
        if let Some(o) = v.as_object_mut() {
            o.insert("policy".into(), json!(label(&a.policy)));
            o.insert("model_source".into(), json!(model_name));
            o.insert("skipped".into(), json!(read.skipped));
            o.insert("deterministic_logs".into(), json!(deterministic));
        }
        outln!(out, "{v}");
        return out.finish();
    }
    outln!(
        out,
        "{} sessions of {} questions ({} of another length left out, {} skipped); user model: {}",
        r.sessions,
        a.questions,
        r.other_length,
        read.skipped.len(),
        model_name
    );
    if deterministic {
        outln!(
            out,
            "note: no record says how its action was chosen (no action_prob): every choice counts \
             as greedy, so importance sampling uses only sessions that acted as the policy would"
        );
    }
    let show = |i: &Interval| format!("{:.4}  [{:.4}, {:.4}]", i.value, i.ci95[0], i.ci95[1]);
    outln!(
        out,
        "policy {}: estimated expected return (95% bootstrap interval, {} resamples)",
        label(&a.policy),
        a.bootstrap
    );
    match &r.wis {
        Some(w) => outln!(out, "  weighted importance sampling   {}", show(w)),
        None => outln!(
        out,
            "  weighted importance sampling   undefined: no logged session acts as this policy through every decision"
        ),
    }
    outln!(out, "  doubly robust                  {}", show(&r.dr));
    outln!(out, "  model alone                    {:.4}", r.model);
    outln!(
        out,
        "  the logs' own mean return      {:.4}",
        r.logged_return
    );
    let ess: Vec<String> = r
        .effective_sessions
        .iter()
        .map(|x| format!("{x:.0}"))
        .collect();
    outln!(
        out,
        "effective sessions per decision: {} (of {})",
        ess.join(", "),
        r.sessions
    );
    if r.impossible_observations > 0 {
        outln!(
            out,
            "warning: {} logged observations have probability 0 under the model",
            r.impossible_observations
        );
    }
    out.finish()
}
