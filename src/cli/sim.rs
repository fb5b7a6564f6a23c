//! `sar-adapt sim`: a simulated Pepper (stand-in for the NAOqi shim) with a
//! simulated user in front of it; see [`crate::sim`].

use super::args;
use super::{Failure, Outcome};
use crate::sim::{self, SimOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "Start it beside `sar-adapt run` (either may start first). The endpoints default \
to the daemon's: ipc sockets events.sock and commands.sock in its runtime directory. \
Exits 0 on SIGINT/SIGTERM or after --sessions goodbyes."
)]
pub struct Args {
    /// The daemon's events endpoint to connect to.
    #[arg(long, value_name = "ENDPOINT")]
    events: Option<String>,
    /// The daemon's commands endpoint to connect to.
    #[arg(long, value_name = "ENDPOINT")]
    commands: Option<String>,
    /// The simulated user: `healthy`, `mci` or a path to a user-model TOML file.
    #[arg(
        long = "user-model",
        default_value = "healthy",
        value_name = "healthy|mci|PATH",
        value_parser = args::user_model
    )]
    user_model: String,
    /// Time scale: every simulated duration is divided by N (heartbeats stay real-time).
    #[arg(long, default_value_t = 1.0, value_name = "N", value_parser = args::float_in(0.01, 1000.0, false))]
    speed: f64,
    /// Random seed of the simulated user.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// Exit after N sessions (goodbye utterances); default: run until SIGINT/SIGTERM.
    #[arg(long, value_name = "N", value_parser = args::int_in(1u32, u32::MAX))]
    sessions: Option<u32>,
    /// Print a live transcript of the conversation to stdout.
    #[arg(long)]
    transcript: bool,
    /// Write what the simulated user really was, per question, as JSON Lines at the end.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Write every utterance (which simulated NAOqi said it, completed or cut) as JSON Lines at the end.
    #[arg(long, value_name = "FILE")]
    utterances: Option<PathBuf>,
    /// Signs of the published angles: head yaw, head pitch, eye yaw, eye pitch (each 1 or -1).
    #[arg(long, value_name = "HY,HP,EY,EP", default_value = "1,1,1,1")]
    gaze_signs: String,
    /// Fault: answer these set_vocabulary calls (counted from 1, comma-separated) with code `grammar`.
    #[arg(long, value_name = "N,N,...")]
    grammar_fail: Option<String>,
    /// Fault: NAOqi dies SHARE (0..1) into the Nth utterance of STAGE and is back SECONDS (scaled) later.
    #[arg(long, value_name = "STAGE[:N][@SHARE][/SECONDS]")]
    naoqi_down: Option<String>,
    /// An animation path this simulated robot does not have (repeatable):
    /// the shim's check reports it, and running it fails as on NAOqi.
    #[arg(long = "missing-animation", value_name = "PATH")]
    missing_animations: Vec<String>,
    /// A caregiver at the tablet: before each session, pick the next of these participant ids
    /// (cycled) and start it (for a daemon with session.start = "caregiver").
    #[arg(long, value_name = "ID,ID,...", value_delimiter = ',')]
    caregiver: Vec<String>,
}

fn signs(s: &str) -> Result<sim::GazeSigns, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--gaze-signs {s}: expected four of 1 or -1"))?;
    match v.as_slice() {
        [a, b, c, d] if v.iter().all(|x| *x == 1.0 || *x == -1.0) => Ok([*a, *b, *c, *d]),
        _ => Err(format!("--gaze-signs {s}: expected four of 1 or -1")),
    }
}

pub fn run(a: Args) -> Outcome {
    let opts = SimOptions {
        events: a.events,
        commands: a.commands,
        user_model: a.user_model,
        speed: a.speed,
        seed: a.seed,
        sessions: a.sessions,
        transcript: a.transcript,
        truth: a.truth,
        recipes: Vec::new(),
        handle_signals: true,
        stop: None,
        gaze_signs: signs(&a.gaze_signs).map_err(Failure::Input)?,
        faults: sim::Faults {
            grammar: match &a.grammar_fail {
                Some(list) => list
                    .split(',')
                    .map(|x| x.trim().parse::<u64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| {
                        Failure::Input(format!("--grammar-fail {list}: expected call numbers"))
                    })?,
                None => Default::default(),
            },
            outage: a
                .naoqi_down
                .as_deref()
                .map(sim::Outage::parse)
                .transpose()
                .map_err(|e| Failure::Input(format!("--naoqi-down: {e}")))?,
        },
        utterances: a.utterances,
        missing_animations: a.missing_animations,
        caregiver: a.caregiver,
    };
    opts.check().map_err(Failure::Input)?;
    super::init_logging(if opts.transcript { "warn" } else { "info" });
    let s = sim::run(opts).map_err(Failure::Runtime)?;
    eprintln!(
        "sar-adapt sim: stopped ({}): {} commands, {} replies, {} malformed, {} questions, {} sessions, {} missing animations run",
        s.reason,
        s.commands,
        s.replies,
        s.malformed,
        s.truths.len(),
        s.counters.goodbyes,
        s.counters.missing_animations_run
    );
    Ok(())
}
