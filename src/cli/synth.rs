//! `sar-adapt synth`: session records simulated from the learning side.

use super::args;
use super::eval::parse_policy;
use super::out::{outln, Out};
use super::{load_parts, Failure, Outcome};
use crate::learn::exact;
use crate::learn::logs::{self, SimulateConfig};
use crate::learn::policy::Policy;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "Writes one JSON Lines file per session, in the daemon's format, as a \
robot running POLICY with epsilon-greedy exploration would record them (each action's \
probability included): the input `fit` and `ope` take, with a known truth (the user model). \
The users are the trainer's simulated users, not the simulated Pepper's."
)]
pub struct Args {
    /// Simulated user: `healthy`, `mci` or a path to a user-model TOML file.
    #[arg(long = "user-model", value_name = "healthy|mci|PATH", value_parser = args::user_model)]
    user_model: String,
    /// The logging policy: a Q-table file or a baseline.
    #[arg(
        long,
        value_name = "FILE|random|enthusiastic|neutral|stimulating|rule|stimulate-low",
        value_parser = args::policy
    )]
    policy: String,
    /// Exploration: a uniformly random action with this probability.
    #[arg(long, default_value_t = 0.2, value_parser = args::float_in(0.0, 1.0, false))]
    epsilon: f64,
    #[arg(long, default_value_t = 100, value_parser = args::int_in(1u32, 1_000_000))]
    sessions: u32,
    /// Questions per session.
    #[arg(long, default_value_t = 8, value_parser = args::int_in(1u32, 64))]
    questions: u32,
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// The directory to write the session files to.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    if !(a.epsilon.is_finite() && (0.0..=1.0).contains(&a.epsilon)) {
        return Err(Failure::Input(format!(
            "--epsilon {}: must be in [0, 1]",
            a.epsilon
        )));
    }
    if a.sessions == 0 || a.sessions > 1_000_000 || a.questions == 0 || a.questions > 64 {
        return Err(Failure::Input(
            "--sessions must be 1 to 1000000 and --questions 1 to 64".into(),
        ));
    }
    let policy = parse_policy(&a.policy)?;
    let parts = load_parts(&a.user_model, None)?;
    let logging = match &policy {
        Policy::Random => exact::action_probs(&policy),
        p => exact::epsilon_greedy(&exact::decisions(p), a.epsilon),
    };
    let crc = match &policy {
        Policy::Table(t) => format!("{:08x}", t.checksum()),
        _ => "00000000".into(),
    };
    let cfg = SimulateConfig {
        sessions: a.sessions,
        questions: a.questions,
        seed: a.seed,
        profile: parts.model.name.clone(),
        qtable_crc32: crc,
    };
    let sessions = logs::simulate(&parts.env(), &parts.model, &logging, &cfg);
    let n = logs::write_sessions(&a.out, &sessions)
        .map_err(|e| Failure::Runtime(format!("cannot write to {}: {e}", a.out.display())))?;
    outln!(
        out,
        "wrote {n} sessions of {} questions to {} (users `{}`, policy {} with epsilon {}, seed {})",
        a.questions,
        a.out.display(),
        parts.model.name,
        policy.name(),
        a.epsilon,
        a.seed
    );
    out.finish()
}
