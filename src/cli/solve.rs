//! `sar-adapt solve`: the best fixed state -> action table under exact
//! evaluation, written as a Q-table, with the two upper bounds.

use super::args;
use super::out::{outln, Out};
use super::{load_parts, Failure, Outcome};
use crate::learn::exact;
use crate::learn::policy::Policy;
use crate::learn::solve::{self, SolveConfig};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
#[command(
    after_help = "The table's values are the change in exact expected return if the robot \
took that action in that state instead (0 for the chosen action), so the daemon runs it as any \
Q-table. Upper bounds: a robot that knew the user's hidden level; a robot that remembers the \
whole session (bracketed: the best history-dependent policy lies between the two figures)."
)]
pub struct Args {
    /// Simulated user: `healthy`, `mci` or a path to a user-model TOML file (e.g. from `fit`).
    #[arg(long = "user-model", value_name = "healthy|mci|PATH", value_parser = args::user_model)]
    user_model: String,
    /// Reward weights (default: the shipped ones).
    #[arg(long, value_name = "PATH")]
    reward: Option<String>,
    /// Questions per session.
    #[arg(long, default_value_t = 8, value_parser = args::int_in(1u32, 64))]
    questions: u32,
    /// Random starting tables for the search (besides fixed actions and rules).
    #[arg(long, default_value_t = 24, value_parser = args::int_in(0u32, 10_000))]
    restarts: u32,
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = args::int_in(0u64, u64::MAX))]
    seed: u64,
    /// Resolution of the belief-simplex triangulation for the whole-session bound.
    #[arg(long, default_value_t = 48, value_parser = args::int_in(2usize, 400))]
    grid: usize,
    /// Where to write the table.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Outcome {
    let mut out = Out::new();
    if a.questions == 0 || a.questions > 64 {
        return Err(Failure::Input(format!(
            "--questions {}: must be between 1 and 64",
            a.questions
        )));
    }
    if a.restarts > 10_000 || !(2..=400).contains(&a.grid) {
        return Err(Failure::Input(
            "--restarts must be at most 10000 and --grid 2 to 400".into(),
        ));
    }
    let parts = load_parts(&a.user_model, a.reward.as_deref())?;
    let d = parts.dynamics();
    let cfg = SolveConfig {
        questions: a.questions,
        restarts: a.restarts,
        seed: a.seed,
    };
    let start = std::time::Instant::now();
    let sol = solve::best_table(&d, &cfg);
    let hidden = solve::hidden_level_bound(&d, a.questions);
    let memory = solve::memory_bound(&d, a.questions, a.grid);
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let mut table = solve::to_qtable(
        &d,
        &sol,
        &cfg,
        &parts.model.name,
        Some((hidden, memory.upper)),
    );
    table.provenance.commit = crate::COMMIT.map(str::to_string);
    table
        .save(&a.out)
        .map_err(|e| Failure::Runtime(format!("cannot write {}: {e}", a.out.display())))?;
    let random =
        exact::evaluate(&d, &exact::action_probs(&Policy::Random), a.questions).mean_return;
    let counts = {
        let mut c = [0usize; 3];
        let reach = exact::reachable(&d, a.questions);
        for (s, act) in sol.decisions.iter().enumerate() {
            if reach[s] {
                c[*act as usize % 3] += 1;
            }
        }
        c
    };
    if a.json {
        let v = json!({
            "user_model": parts.model.name, "questions": a.questions, "out": a.out.display().to_string(),
            "crc32": format!("{:08x}", table.checksum()), "best_return": sol.value,
            "random_return": random, "hidden_level_bound": hidden,
            "memory_bound": {"lower": memory.lower, "upper": memory.upper},
            "search": sol, "milliseconds": ms,
        });
        outln!(out, "{v}");
        return out.finish();
    }
    outln!(
        out,
        "solved `{}`: best fixed state -> action table over {} questions, exact expected return {:.4}",
        parts.model.name, a.questions, sol.value
    );
    outln!(
        out,
        "search: {} starting tables ({} reached the best; local optima found: {}), {} exact evaluations, \
         two-state check: {}; {:.0} ms",
        sol.starts,
        sol.starts_at_best,
        sol.local_optima,
        sol.evaluations,
        if sol.pair_improvements == 0 {
            "no improvement".to_string()
        } else {
            format!("{} improvements", sol.pair_improvements)
        },
        ms
    );
    outln!(
        out,
        "table: {} reachable states: enthusiastic {}, neutral {}, stimulating {}",
        sol.reachable_states,
        counts[0],
        counts[1],
        counts[2]
    );
    outln!(
        out,
        "upper bounds: a robot that remembers the whole session {:.4} to {:.4}; one that knew the hidden level {:.4}",
        memory.lower, memory.upper, hidden
    );
    outln!(out, "reference: random {random:.4}");
    outln!(
        out,
        "wrote {} ({} bytes, crc32 {:08x})",
        a.out.display(),
        table.to_bytes().len(),
        table.checksum()
    );
    out.finish()
}
