//! `sar-adapt run`: the on-robot daemon.

use super::{Failure, Outcome};
use crate::config::Config;
use crate::daemon::{self, RunOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Every config key is documented, with its default, in assets/config/sar-adapt.toml. \
Signals: SIGTERM/SIGINT end the session in progress and exit 0; SIGHUP re-reads the Q-tables. \
Under systemd (Type=notify) it sends READY=1, STATUS= lines and, while its loop ticks, WATCHDOG=1."
)]
pub struct Args {
    /// TOML config file (keys it does not set keep their defaults).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override daemon.state_dir.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<String>,
    /// Override daemon.runtime_dir.
    #[arg(long, value_name = "DIR")]
    runtime_dir: Option<String>,
    /// Override daemon.qtable_dir.
    #[arg(long, value_name = "DIR")]
    qtable_dir: Option<String>,
    /// Override endpoints.events.
    #[arg(long, value_name = "ENDPOINT")]
    events: Option<String>,
    /// Override endpoints.commands.
    #[arg(long, value_name = "ENDPOINT")]
    commands: Option<String>,
    /// Override daemon.rate_hz.
    #[arg(long, value_name = "HZ")]
    rate: Option<f64>,
    /// Override session.personality (extrovert|introvert).
    #[arg(long)]
    personality: Option<String>,
    /// Override session.profile (healthy|mci).
    #[arg(long)]
    profile: Option<String>,
    /// Override session.language (it|en).
    #[arg(long)]
    language: Option<String>,
    /// Override session.recipe.
    #[arg(long)]
    recipe: Option<String>,
    /// Override daemon.time_scale (simulation only).
    #[arg(long, value_name = "N")]
    time_scale: Option<f64>,
    /// Override daemon.log_level.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
    /// Exit after this many sessions.
    #[arg(long, value_name = "N")]
    sessions: Option<u64>,
    /// Seed of the phrase choices (default: from the clock).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Print each decision to stdout.
    #[arg(long)]
    transcript: bool,
    /// At exit, write the run's figures (ticks, jitter, counters, session files) as JSON.
    #[arg(long, value_name = "FILE.json")]
    summary: Option<PathBuf>,
}

/// Applies command-line overrides, then re-checks the result.
fn configure(a: &Args) -> Result<Config, Failure> {
    let mut c = match &a.config {
        Some(p) => Config::load(p),
        None => Config::defaults(),
    }
    .map_err(|e| Failure::Input(e.to_string()))?;
    let set = |dst: &mut String, v: &Option<String>| {
        if let Some(v) = v {
            *dst = v.clone();
        }
    };
    set(&mut c.daemon.state_dir, &a.state_dir);
    set(&mut c.daemon.runtime_dir, &a.runtime_dir);
    set(&mut c.daemon.qtable_dir, &a.qtable_dir);
    set(&mut c.endpoints.events, &a.events);
    set(&mut c.endpoints.commands, &a.commands);
    set(&mut c.session.personality, &a.personality);
    set(&mut c.session.profile, &a.profile);
    set(&mut c.session.language, &a.language);
    set(&mut c.session.recipe, &a.recipe);
    set(&mut c.daemon.log_level, &a.log_level);
    if let Some(r) = a.rate {
        c.daemon.rate_hz = r;
    }
    if let Some(t) = a.time_scale {
        c.daemon.time_scale = t;
    }
    c.check("command line")
        .map_err(|e| Failure::Input(e.to_string()))?;
    // Data the daemon loads at start: a bad file is bad input (exit 2).
    crate::game::recipe::Recipe::resolve(&c.session.recipe)
        .map_err(|e| Failure::Input(e.to_string()))?;
    Ok(c)
}

pub fn run(a: Args) -> Outcome {
    let cfg = configure(&a)?;
    super::init_logging(&cfg.daemon.log_level);
    let opts = RunOptions {
        sessions: a.sessions,
        seed: a.seed,
        transcript: a.transcript,
    };
    let s = daemon::run(cfg, opts)?;
    log::info!(
        "{} sessions, {} records written, {} record errors",
        s.sessions,
        s.records_written,
        s.record_errors
    );
    if let Some(p) = &a.summary {
        let json = serde_json::to_string_pretty(&s).map_err(|e| Failure::Runtime(e.to_string()))?;
        crate::fsutil::write_atomic(p, json.as_bytes())
            .map_err(|e| Failure::Runtime(format!("cannot write {}: {e}", p.display())))?;
    }
    Ok(())
}
