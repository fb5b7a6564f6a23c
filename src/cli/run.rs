//! `sar-adapt run`: the on-robot daemon.

use super::args::{self, Language, LogLevel, Personality, Profile};
use super::{Failure, Outcome};
use crate::config::Config;
use crate::daemon::{self, RunOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Without --config the first of $XDG_CONFIG_HOME/sar-adapt/sar-adapt.toml (else \
~/.config/sar-adapt/sar-adapt.toml) and /etc/sar-adapt/sar-adapt.toml that exists is read; with \
neither, the defaults. Every config key is documented, with its default, in \
assets/config/sar-adapt.toml (--print-default-config prints it). \
Signals: SIGTERM/SIGINT end the session in progress and exit 0; SIGHUP re-reads the Q-tables. \
Under systemd (Type=notify) it sends READY=1, STATUS= lines and, while its loop ticks, WATCHDOG=1."
)]
pub struct Args {
    /// TOML config file (keys it does not set keep their defaults; default: searched, below).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the default config, every key documented, and exit.
    #[arg(long, exclusive = true)]
    print_default_config: bool,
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
    /// Override session.personality.
    #[arg(long, value_enum)]
    personality: Option<Personality>,
    /// Override session.profile.
    #[arg(long, value_enum)]
    profile: Option<Profile>,
    /// Override session.condition (learned|rule|random|enthusiastic|neutral|stimulating).
    #[arg(long)]
    condition: Option<String>,
    /// Override session.exploration (epsilon, 0..1).
    #[arg(long, value_name = "EPSILON")]
    exploration: Option<f64>,
    /// Override session.language.
    #[arg(long, value_enum)]
    language: Option<Language>,
    /// Override session.recipe: a shipped recipe (pasta-al-pomodoro, tiramisu) or a recipe file.
    #[arg(long, value_parser = args::recipe)]
    recipe: Option<String>,
    /// Override daemon.time_scale (simulation only).
    #[arg(long, value_name = "N")]
    time_scale: Option<f64>,
    /// Override daemon.log_level.
    #[arg(long, value_enum)]
    log_level: Option<LogLevel>,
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
    let found = match &a.config {
        Some(p) => Some(p.clone()),
        None => find_config(&config_search_paths()),
    };
    let mut c = match &found {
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
    set(
        &mut c.session.personality,
        &a.personality.as_ref().map(args::label),
    );
    set(&mut c.session.profile, &a.profile.as_ref().map(args::label));
    set(
        &mut c.session.language,
        &a.language.as_ref().map(args::label),
    );
    set(&mut c.session.condition, &a.condition);
    if let Some(e) = a.exploration {
        c.session.exploration = e;
    }
    set(&mut c.session.recipe, &a.recipe);
    set(
        &mut c.daemon.log_level,
        &a.log_level.as_ref().map(args::label),
    );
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

/// Where `run` looks for its config without `--config`, in order: the
/// user's (`$XDG_CONFIG_HOME`, else `~/.config`), then the system's.
pub fn config_search_paths() -> Vec<PathBuf> {
    let mut v = Vec::new();
    let xdg = std::env::var_os("XDG_CONFIG_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| {
            std::env::var_os("HOME")
                .map(PathBuf::from)
                .filter(|p| p.is_absolute())
                .map(|h| h.join(".config"))
        });
    if let Some(x) = xdg {
        v.push(x.join("sar-adapt/sar-adapt.toml"));
    }
    v.push(PathBuf::from("/etc/sar-adapt/sar-adapt.toml"));
    v
}

/// The first of `paths` that exists (whatever it is: a directory or a
/// FIFO there is then refused by the loader with one line, not skipped).
pub fn find_config(paths: &[PathBuf]) -> Option<PathBuf> {
    paths
        .iter()
        .find(|p| std::fs::symlink_metadata(p).is_ok())
        .cloned()
}

pub fn run(a: Args) -> Outcome {
    if a.print_default_config {
        let mut out = super::out::Out::new();
        super::out::outln!(out, "{}", crate::config::DEFAULT_CONFIG.trim_end());
        return out.finish();
    }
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
