//! `sar-adapt fit`: a user model fitted to session records.

use super::args;
use super::out::{outln, Out};
use super::{Failure, Outcome};
use crate::engagement::EngagementParams;
use crate::learn::fit::{self, FitConfig};
use crate::learn::logs;
use crate::model::{Action, Engagement};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "SESSIONS are session files (JSON Lines, as the daemon writes them) or \
directories of them. The model written loads wherever a user model does (`train`, `solve`, \
`eval`, `sim --user-model FILE`). Transitions a log rarely shows (small `support`) stay \
near the prior: record sessions with exploration to learn them."
)]
pub struct Args {
    /// Session files or directories of them.
    #[arg(required = true, value_name = "SESSIONS")]
    sessions: Vec<PathBuf>,
    /// Where to write the user model (TOML).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// The model's name.
    #[arg(long, default_value = "fitted")]
    name: String,
    /// Only sessions started with this user profile (e.g. `mci`).
    #[arg(long, value_name = "P")]
    profile: Option<String>,
    /// Random starting points for EM.
    #[arg(long, default_value_t = 8, value_parser = args::int_in(1u32, 1000))]
    restarts: u32,
    #[arg(long = "max-iterations", default_value_t = 1000, value_parser = args::int_in(1u32, 100_000))]
    max_iterations: u32,
    /// Dirichlet pseudo-count added to every expected count (0: maximum likelihood).
    #[arg(long = "pseudo-count", default_value_t = 0.5, value_parser = args::float_in(0.0, 100.0, false))]
    pseudo_count: f64,
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// Leave response times out of the evidence about the hidden level.
    #[arg(long = "no-response")]
    no_response: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    let name = a.name.trim();
    if name.is_empty() || name.len() > 64 || name.chars().any(char::is_control) {
        return Err(Failure::Input(
            "--name: 1 to 64 printable characters".into(),
        ));
    }
    let cfg = FitConfig {
        restarts: a.restarts,
        max_iterations: a.max_iterations,
        pseudo_count: a.pseudo_count,
        seed: a.seed,
        response: !a.no_response,
        ..FitConfig::default()
    };
    cfg.check().map_err(Failure::Input)?;
    let read = logs::read_paths(&a.sessions, a.profile.as_deref()).map_err(Failure::Input)?;
    if read.sessions.is_empty() {
        let why = read.skipped.first().cloned().unwrap_or_default();
        return Err(Failure::Input(format!(
            "no usable sessions in {} files ({} skipped{}{})",
            read.files,
            read.skipped.len(),
            if read.other_profile > 0 {
                format!(", {} of another profile", read.other_profile)
            } else {
                String::new()
            },
            if why.is_empty() {
                String::new()
            } else {
                format!("; first: {why}")
            }
        )));
    }
    let eng = EngagementParams::builtin().map_err(|e| Failure::Input(e.to_string()))?;
    let start = std::time::Instant::now();
    let f = fit::fit(&read.sessions, &eng, &cfg, name).map_err(Failure::Input)?;
    let secs = start.elapsed().as_secs_f64();
    let sources = format!(
        "{} sessions from {} files ({} skipped, {} torn lines)",
        f.sessions,
        read.files,
        read.skipped.len(),
        read.bad_lines
    );
    let text = fit::to_toml(&f.model, &sources);
    crate::fsutil::write_atomic(&a.out, text.as_bytes())
        .map_err(|e| Failure::Runtime(format!("cannot write {}: {e}", a.out.display())))?;
    if a.json {
        let v = json!({
            "out": a.out.display().to_string(), "files": read.files, "sessions": f.sessions,
            "questions": f.questions, "skipped": read.skipped, "other_profile": read.other_profile,
            "torn_lines": read.bad_lines, "log_likelihood": f.log_likelihood,
            "log_likelihood_per_question": f.log_likelihood / f.questions as f64,
            "iterations": f.iterations, "converged": f.converged,
            "restart_log_likelihoods": f.restart_log_likelihoods,
            "restarts_at_best": f.restarts_at_best, "support": f.support, "seconds": secs,
        });
        outln!(out, "{v}");
        return out.finish();
    }
    outln!(
        out,
        "read {} files: {} sessions, {} questions{}{}",
        read.files,
        f.sessions,
        f.questions,
        if read.skipped.is_empty() {
            String::new()
        } else {
            format!("; skipped {} sessions", read.skipped.len())
        },
        if read.bad_lines > 0 {
            format!("; {} torn lines", read.bad_lines)
        } else {
            String::new()
        }
    );
    for why in read.skipped.iter().take(3) {
        outln!(out, "  skipped {why}");
    }
    let lls: Vec<String> = f
        .restart_log_likelihoods
        .iter()
        .map(|x| format!("{x:.1}"))
        .collect();
    outln!(
        out,
        "EM: {} restarts, log-likelihoods [{}]; {} reached the best",
        cfg.restarts,
        lls.join(", "),
        f.restarts_at_best
    );
    outln!(
        out,
        "best: log-likelihood {:.2} ({:.4} per question), {} iterations, {}, in {:.2} s",
        f.log_likelihood,
        f.log_likelihood / f.questions as f64,
        f.iterations,
        if f.converged {
            "converged"
        } else {
            "NOT converged (raise --max-iterations)"
        },
        secs
    );
    outln!(
        out,
        "support (expected observed transitions per level and action):"
    );
    for e in Engagement::ALL {
        let row = f.support[e.index()];
        let thin: Vec<&str> = Action::ALL
            .iter()
            .filter(|a| row[a.index()] < 30.0)
            .map(|a| a.label())
            .collect();
        outln!(
            out,
            "  {:<6}  enthusiastic {:>8.1}  neutral {:>8.1}  stimulating {:>8.1}{}",
            e.label(),
            row[0],
            row[1],
            row[2],
            if thin.is_empty() {
                String::new()
            } else {
                format!("   (thin: {}; mostly the prior)", thin.join(", "))
            }
        );
    }
    outln!(
        out,
        "wrote {} (user model `{}`)",
        a.out.display(),
        f.model.name
    );
    out.finish()
}
