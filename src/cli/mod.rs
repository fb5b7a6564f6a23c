//! The `sar-adapt` command line: argument parsing (clap) and one module per
//! subcommand. Every subcommand returns a [`Failure`] instead of exiting,
//! so errors reach stderr as one line with a meaningful exit code:
//! 2 for bad input (a file that does not check, a bad flag), 1 for an
//! operation that failed (a file that cannot be written).

use clap::{Parser, Subcommand};

mod bench;
mod bench_daemon;
mod demo;
mod eval;
mod inspect;
mod preflight;
mod report;
mod run;
mod sim;
mod train;

/// Why a subcommand failed.
#[derive(Debug)]
pub enum Failure {
    /// Bad input from the user (exit 2).
    Input(String),
    /// Something the user asked for could not be done (exit 1).
    Runtime(String),
}

impl Failure {
    fn code(&self) -> i32 {
        match self {
            Failure::Input(_) => 2,
            Failure::Runtime(_) => 1,
        }
    }
    fn message(&self) -> &str {
        match self {
            Failure::Input(m) | Failure::Runtime(m) => m,
        }
    }
}

/// Result of a subcommand.
pub type Outcome = Result<(), Failure>;

#[derive(Parser, Debug)]
#[command(
    name = "sar-adapt",
    version,
    about = "Adaptive behaviour for a socially assistive robot (Pepper) in a cooking-quiz cognitive training",
    long_about = "Adaptive behaviour for a socially assistive robot (Pepper) in a cooking-quiz \
                  cognitive training: train a Q-learning policy against simulated users, inspect \
                  and evaluate it."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train a Q-table against a simulated user and write it to a file.
    Train(train::Args),
    /// Check a Q-table file and print its metadata and policy.
    Inspect(inspect::Args),
    /// Evaluate a policy (a Q-table or a baseline) on simulated sessions.
    Eval(eval::Args),
    /// Measure training and evaluation speed.
    Bench(bench::Args),
    /// Run a whole session on a simulated Pepper (daemon + simulator over ZeroMQ).
    Demo(demo::Args),
    /// Run the on-robot daemon (talks to the NAOqi shim over ZeroMQ).
    Run(run::Args),
    /// Draw a session record as an SVG picture for the caregiver.
    Report(report::Args),
    /// Run a simulated Pepper (stand-in for the NAOqi shim) with a simulated user.
    Sim(sim::Args),
    /// Check, on the robot, whether it can run a session (NAOqi, languages, animations, tablet, daemon).
    Preflight(preflight::Args),
}

/// Parses the arguments, runs the subcommand and returns the exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let result = match cli.command {
        Command::Train(a) => train::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Run(a) => run::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Report(a) => report::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Preflight(a) => preflight::run(a),
    };
    match result {
        Ok(()) => 0,
        Err(f) => {
            eprintln!("sar-adapt: error: {}", f.message());
            f.code()
        }
    }
}

/// Logs to stderr with simplelog; no timestamps of our own under journald
/// (`JOURNAL_STREAM` set), which stamps every line itself.
pub fn init_logging(level: &str) {
    use simplelog::{ColorChoice, ConfigBuilder, LevelFilter, TermLogger, TerminalMode};
    let level = match level {
        "error" => LevelFilter::Error,
        "warn" => LevelFilter::Warn,
        "debug" => LevelFilter::Debug,
        "trace" => LevelFilter::Trace,
        _ => LevelFilter::Info,
    };
    let mut b = ConfigBuilder::new();
    b.set_target_level(LevelFilter::Off)
        .set_thread_level(LevelFilter::Off);
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        b.set_time_level(LevelFilter::Off);
    } else {
        let _ = b.set_time_offset_to_local();
    }
    b.add_filter_allow_str("sar_adapt");
    let _ = TermLogger::init(level, b.build(), TerminalMode::Stderr, ColorChoice::Never);
}

/// Loads the three data files of an environment.
pub(crate) fn load_env(
    user_model: &str,
    reward: Option<&str>,
) -> Result<(crate::usermodel::UserModel, crate::env::Env), Failure> {
    let model = crate::usermodel::UserModel::resolve(user_model)
        .map_err(|e| Failure::Input(e.to_string()))?;
    let reward =
        crate::reward::Reward::resolve(reward).map_err(|e| Failure::Input(e.to_string()))?;
    let eng = crate::engagement::EngagementParams::builtin()
        .map_err(|e| Failure::Input(e.to_string()))?;
    let env = crate::env::Env::new(&model, &eng, &reward);
    Ok((model, env))
}
