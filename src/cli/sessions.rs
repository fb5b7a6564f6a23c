//! `sar-adapt sessions export`: session records as two tidy CSV tables
//! ([`crate::study::dataset`]) for pandas or R. Reads only: the records are never
//! changed.

use super::out::{outln, Out};
use super::participants::StateArgs;
use super::{Failure, Outcome};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// Write sessions.csv (one row per session) and questions.csv (one row per question).
    Export {
        /// Session files or directories of them (default: the state directory's sessions/).
        paths: Vec<PathBuf>,
        /// Only this participant's sessions.
        #[arg(long, value_name = "ID")]
        participant: Option<String>,
        /// The directory to write the two files into (created if needed).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        #[command(flatten)]
        state: StateArgs,
    },
}

/// Writes `sessions.csv` and `questions.csv` into `dir`.
pub(crate) fn write_csv(
    sessions: &[crate::study::dataset::Session],
    dir: &Path,
) -> Result<(), Failure> {
    crate::fsutil::create_dirs(dir)
        .map_err(|e| Failure::Runtime(format!("cannot create {}: {e}", dir.display())))?;
    let (s, q) = crate::study::dataset::to_csv(sessions);
    for (name, text) in [("sessions.csv", s), ("questions.csv", q)] {
        let f = dir.join(name);
        crate::fsutil::write_atomic(&f, text.as_bytes())
            .map_err(|e| Failure::Runtime(format!("cannot write {}: {e}", f.display())))?;
    }
    Ok(())
}

/// The paths given, or the state directory's sessions/.
pub(crate) fn paths_or_state(
    paths: Vec<PathBuf>,
    state: &StateArgs,
) -> Result<Vec<PathBuf>, Failure> {
    if !paths.is_empty() {
        return Ok(paths);
    }
    Ok(vec![state.state_dir()?.join("sessions")])
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    match a.cmd {
        Cmd::Export {
            paths,
            participant,
            out: dir,
            state,
        } => {
            if let Some(p) = &participant {
                crate::study::participants::check_id(p).map_err(Failure::Input)?;
            }
            let paths = paths_or_state(paths, &state)?;
            let read = crate::study::dataset::read_paths(&paths, participant.as_deref())
                .map_err(Failure::Input)?;
            for p in &read.problems {
                eprintln!("sar-adapt: warning: {p}");
            }
            if read.sessions.is_empty() {
                return Err(Failure::Input(format!(
                    "no sessions to export ({} files read{})",
                    read.files,
                    participant
                        .map(|p| format!(", none of participant {p}"))
                        .unwrap_or_default()
                )));
            }
            write_csv(&read.sessions, &dir)?;
            let q: usize = read.sessions.iter().map(|s| s.questions.len()).sum();
            outln!(
                out,
                "wrote {} and {}: {} sessions, {} questions ({} problems reported)",
                dir.join("sessions.csv").display(),
                dir.join("questions.csv").display(),
                read.sessions.len(),
                q,
                read.problems.len()
            );
        }
    }
    out.finish()
}
