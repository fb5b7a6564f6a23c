//! The `sar-adapt` command line: argument parsing (clap) and one module per
//! subcommand. Every subcommand returns a [`Failure`] instead of exiting,
//! so errors reach stderr as one line with a meaningful exit code:
//! 2 for bad input (a file that does not check, a bad flag), 1 for an
//! operation that failed (a file that cannot be written).

use clap::{Parser, Subcommand};

mod args;
mod bench;
pub mod bench_daemon;
mod calibrate;
mod completions;
mod demo;
mod eval;
mod figures;
mod fit;
mod inspect;
mod ope;
mod out;
mod participants;
mod preflight;
mod report;
mod run;
mod sessions;
mod sim;
mod solve;
mod synth;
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

impl From<crate::daemon::RunError> for Failure {
    fn from(e: crate::daemon::RunError) -> Self {
        match e {
            crate::daemon::RunError::Refused(m) => Failure::Input(m),
            crate::daemon::RunError::Failed(m) => Failure::Runtime(m),
        }
    }
}

/// Result of a subcommand.
pub type Outcome = Result<(), Failure>;

#[derive(Parser, Debug)]
#[command(
    name = "sar-adapt",
    version = crate::LONG_VERSION,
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
    /// Evaluate policies (Q-tables or baselines) on simulated sessions or exactly.
    Eval(eval::Args),
    /// Compute the best fixed state -> action table under exact evaluation.
    Solve(solve::Args),
    /// Fit a user model to session records (EM for an input-output HMM).
    Fit(fit::Args),
    /// Estimate a policy's return from logged sessions (off-policy evaluation).
    Ope(ope::Args),
    /// Write simulated session records from the learning side (with exploration).
    Synth(synth::Args),
    /// Regenerate the README's learning figures (--check, --write).
    Figures(figures::Args),
    /// Measure training and evaluation speed.
    Bench(bench::Args),
    /// Run a whole session on a simulated Pepper (daemon + simulator over ZeroMQ).
    Demo(demo::Args),
    /// Run the on-robot daemon (talks to the NAOqi shim over ZeroMQ).
    Run(run::Args),
    /// Draw a session's picture, or a study report over a participant's or a directory's sessions.
    Report(report::Args),
    /// Run a simulated Pepper (stand-in for the NAOqi shim) with a simulated user.
    Sim(sim::Args),
    /// Calibrate where the person looks, once per robot (takes the daemon's place while it runs).
    Calibrate(calibrate::Args),
    /// Check, on the robot, whether it can run a session (NAOqi, languages, animations, tablet, daemon).
    Preflight(preflight::Args),
    /// A study's participants: list, add, set, show, export, erase.
    Participants(participants::Args),
    /// Session records as data: `sessions export` to tidy CSV.
    Sessions(sessions::Args),
    /// Print shell completions (bash, zsh, fish, elvish, powershell), generated from this CLI.
    Completions(completions::Args),
    /// Print the man page (roff), generated from this CLI.
    Man(completions::ManArgs),
}

/// Parses the arguments, runs the subcommand and returns the exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if !e.use_stderr() => {
            // --help, --version: clap's text, exit 0.
            let _ = e.print();
            return 0;
        }
        Err(e) => {
            eprintln!("sar-adapt: {}", usage_error_line(&e.render().to_string()));
            return 2;
        }
    };
    let result = match cli.command {
        Command::Train(a) => train::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Solve(a) => solve::run(a),
        Command::Fit(a) => fit::run(a),
        Command::Ope(a) => ope::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Figures(a) => figures::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Run(a) => run::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Report(a) => report::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Preflight(a) => preflight::run(a),
        Command::Participants(a) => participants::run(a),
        Command::Sessions(a) => sessions::run(a),
        Command::Completions(a) => completions::completions(a),
        Command::Man(a) => completions::man(a),
    };
    match result {
        Ok(()) => 0,
        Err(f) => {
            eprintln!("sar-adapt: error: {}", f.message());
            f.code()
        }
    }
}

/// A usage error as the one line every other error is: clap's lines
/// (the problem, the valid values, a tip, the usage) joined with "; ",
/// without its pointer to `--help`.
fn usage_error_line(text: &str) -> String {
    let mut line = String::new();
    for l in text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
    {
        if !line.is_empty() {
            line.push_str(if line.ends_with(':') { " " } else { "; " });
        }
        line.push_str(l);
    }
    line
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
) -> Result<(crate::learn::usermodel::UserModel, crate::learn::env::Env), Failure> {
    let p = load_parts(user_model, reward)?;
    let env = crate::learn::env::Env::new(&p.model, &p.engagement, &p.reward);
    Ok((p.model, env))
}

/// The three data files, for commands that need them apart.
pub(crate) struct Parts {
    pub model: crate::learn::usermodel::UserModel,
    pub engagement: crate::engagement::EngagementParams,
    pub reward: crate::learn::reward::Reward,
}

impl Parts {
    pub fn env(&self) -> crate::learn::env::Env {
        crate::learn::env::Env::new(&self.model, &self.engagement, &self.reward)
    }
    pub fn dynamics(&self) -> crate::learn::exact::Dynamics {
        crate::learn::exact::Dynamics::new(&self.model, &self.engagement, &self.reward)
    }
}

/// Loads a user model, the reward (default: shipped) and the engagement function.
pub(crate) fn load_parts(user_model: &str, reward: Option<&str>) -> Result<Parts, Failure> {
    let model = crate::learn::usermodel::UserModel::resolve(user_model)
        .map_err(|e| Failure::Input(e.to_string()))?;
    let reward =
        crate::learn::reward::Reward::resolve(reward).map_err(|e| Failure::Input(e.to_string()))?;
    let engagement = crate::engagement::EngagementParams::builtin()
        .map_err(|e| Failure::Input(e.to_string()))?;
    Ok(Parts {
        model,
        engagement,
        reward,
    })
}
