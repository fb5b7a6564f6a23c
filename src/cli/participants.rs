//! `sar-adapt participants`: the study's participants in the state
//! directory ([`crate::study::participants`]): list, add, set, show, export,
//! erase.

use super::out::{outln, Out};
use super::{Failure, Outcome};
use crate::study::participants::{self, Participant};
use std::path::{Path, PathBuf};

/// Where the state directory is: `--state-dir`, else the config's
/// `daemon.state_dir` (`--config`), else the daemon's default.
#[derive(clap::Args, Debug, Clone)]
pub struct StateArgs {
    /// The daemon's state directory (default: as `sar-adapt run` resolves it).
    #[arg(long, value_name = "DIR", global = true)]
    pub state_dir: Option<PathBuf>,
    /// The daemon's config file (its daemon.state_dir and [session] defaults).
    #[arg(long, value_name = "FILE", global = true)]
    pub config: Option<PathBuf>,
}

impl StateArgs {
    pub fn config(&self) -> Result<crate::config::Config, Failure> {
        match &self.config {
            Some(p) => crate::config::Config::load(p),
            None => crate::config::Config::defaults(),
        }
        .map_err(|e| Failure::Input(e.to_string()))
    }
    pub fn state_dir(&self) -> Result<PathBuf, Failure> {
        match &self.state_dir {
            Some(d) => Ok(d.clone()),
            None => Ok(crate::config::state_dir(&self.config()?.daemon)),
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    state: StateArgs,
}

/// Settings of `add` and `set`.
#[derive(clap::Args, Debug, Default)]
struct Settings {
    /// healthy or mci (which Q-table decides).
    #[arg(long)]
    profile: Option<String>,
    /// extrovert or introvert.
    #[arg(long)]
    personality: Option<String>,
    /// it or en.
    #[arg(long)]
    language: Option<String>,
    /// Recipe ids, cycled over the participant's sessions.
    #[arg(long, value_name = "ID,ID,...", value_delimiter = ',')]
    recipes: Option<Vec<String>>,
    /// The condition (learned, rule, random or an action), or a schedule cycled over their
    /// sessions: names (learned,rule,rule,learned) or a pattern (ABBA:learned,rule).
    #[arg(long, value_name = "CONDITION|SCHEDULE")]
    condition: Option<String>,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// List the participants and their settings.
    List,
    /// Register a participant (a pseudonym such as P07: letters, digits, - and _; never a name).
    Add {
        id: String,
        #[command(flatten)]
        settings: Settings,
    },
    /// Change a participant's settings.
    Set {
        id: String,
        #[command(flatten)]
        settings: Settings,
    },
    /// Show a participant's settings and sessions.
    Show { id: String },
    /// Copy a participant's data (settings, session files, CSV) into one new directory.
    Export {
        id: String,
        /// The directory to create.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Erase a participant: their file and every session file of theirs.
    Erase {
        id: String,
        /// Required: erasing cannot be undone.
        #[arg(long)]
        yes: bool,
    },
}

fn input(e: String) -> Failure {
    Failure::Input(e)
}

fn apply(p: &mut Participant, s: Settings) -> Result<(), Failure> {
    if let Some(v) = s.profile {
        p.profile = v.trim().to_lowercase();
    }
    if let Some(v) = s.personality {
        p.personality = v.trim().to_lowercase();
    }
    if let Some(v) = s.language {
        p.language = v.trim().to_lowercase();
    }
    if let Some(v) = s.recipes {
        p.recipes = v.into_iter().map(|r| r.trim().to_string()).collect();
    }
    if let Some(v) = s.condition {
        let sched = crate::game::condition::parse_schedule(&v).map_err(input)?;
        p.conditions = sched.iter().map(|c| c.label().to_string()).collect();
    }
    p.check().map_err(input)?;
    for r in &p.recipes {
        if crate::game::recipe::Recipe::builtin(r).is_none() {
            eprintln!(
                "sar-adapt: warning: recipe `{r}` is not built in (known: {}); the robot needs it in its assets_dir",
                crate::game::recipe::Recipe::builtin_ids().join(", ")
            );
        }
    }
    Ok(())
}

fn describe(p: &Participant) -> String {
    let (c, r) = p.next();
    format!(
        "{}: profile {}, personality {}, language {}, recipes {}, conditions {}; {} sessions started; next: {} with {}",
        p.id,
        p.profile,
        p.personality,
        p.language,
        p.recipes.join(","),
        p.conditions.join(","),
        p.sessions,
        c.label(),
        r
    )
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    let state = a.state.state_dir()?;
    match a.cmd {
        Cmd::List => {
            let (ps, bad) = participants::list(&state).map_err(Failure::Runtime)?;
            for b in &bad {
                eprintln!("sar-adapt: warning: {b}");
            }
            if ps.is_empty() {
                outln!(
                    out,
                    "no participants in {}",
                    participants::dir(&state).display()
                );
            }
            for p in &ps {
                outln!(out, "{}", describe(p));
            }
        }
        Cmd::Add { id, settings } => {
            participants::check_id(&id).map_err(input)?;
            if participants::exists(&state, &id) {
                return Err(Failure::Input(format!(
                    "participant `{id}` exists already (change them with `sar-adapt participants set {id}`)"
                )));
            }
            let mut p = Participant::new(&id, &a.state.config()?.session);
            apply(&mut p, settings)?;
            participants::save(&state, &p).map_err(Failure::Runtime)?;
            outln!(out, "added {}", describe(&p));
        }
        Cmd::Set { id, settings } => {
            let mut p = participants::load(&state, &id).map_err(input)?;
            apply(&mut p, settings)?;
            participants::save(&state, &p).map_err(Failure::Runtime)?;
            outln!(out, "set {}", describe(&p));
        }
        Cmd::Show { id } => {
            let p = participants::load(&state, &id).map_err(input)?;
            outln!(out, "{}", describe(&p));
            let files = participants::session_files(&state.join("sessions"), &id)
                .map_err(Failure::Runtime)?;
            outln!(out, "{} session files", files.len());
            for f in files {
                outln!(out, "  {}", f.display());
            }
        }
        Cmd::Export { id, out: dir } => {
            let n = export(&state, &id, &dir)?;
            outln!(
                out,
                "exported participant {id}: {n} sessions to {} (participant.toml, sessions/, sessions.csv, questions.csv)",
                dir.display()
            );
        }
        Cmd::Erase { id, yes } => {
            participants::check_id(&id).map_err(input)?;
            if !yes {
                return Err(Failure::Input(format!(
                    "erasing participant `{id}` removes their settings and every session file of theirs for good: add --yes"
                )));
            }
            let e = participants::erase(&state, &id).map_err(Failure::Runtime)?;
            outln!(
                out,
                "erased participant {id}: {} and {} session files",
                if e.participant_file {
                    "their settings"
                } else {
                    "no settings file"
                },
                e.session_files.len()
            );
        }
    }
    out.finish()
}

/// Exports a participant into a new directory; returns the session count.
fn export(state: &Path, id: &str, dir: &Path) -> Result<usize, Failure> {
    participants::check_id(id).map_err(input)?;
    let p = participants::load(state, id).ok();
    let files =
        participants::session_files(&state.join("sessions"), id).map_err(Failure::Runtime)?;
    if p.is_none() && files.is_empty() {
        return Err(Failure::Input(format!(
            "participant `{id}` has no file and no sessions in {}",
            state.display()
        )));
    }
    if dir.exists() {
        return Err(Failure::Input(format!(
            "{} exists: export writes a new directory",
            dir.display()
        )));
    }
    let w = |e: std::io::Error, p: &Path| {
        Failure::Runtime(format!("cannot write {}: {e}", p.display()))
    };
    let sessions_dir = dir.join("sessions");
    crate::fsutil::private_dir(&sessions_dir).map_err(|e| w(e, &sessions_dir))?;
    if let Some(p) = &p {
        let f = dir.join("participant.toml");
        crate::fsutil::write_atomic(&f, p.to_toml().as_bytes()).map_err(|e| w(e, &f))?;
    }
    for f in &files {
        let bytes = crate::assets::read_limited(f, crate::session::MAX_SESSION_BYTES)
            .map_err(|e| Failure::Runtime(e.to_string()))?;
        let to = sessions_dir.join(f.file_name().unwrap_or_default());
        crate::fsutil::write_atomic(&to, bytes.as_bytes()).map_err(|e| w(e, &to))?;
    }
    let read = crate::study::dataset::read_paths(&files, Some(id)).map_err(Failure::Runtime)?;
    for pr in &read.problems {
        eprintln!("sar-adapt: warning: {pr}");
    }
    super::sessions::write_csv(&read.sessions, dir)?;
    Ok(files.len())
}
