//! `sar-adapt inspect`: check a Q-table file and show its policy the way
//! the paper presents its Q-table (each state, its Q-values, the greedy action).

use super::out::{outln, Out};
use super::{Failure, Outcome};
use crate::learn::qtable::{QTable, FORMAT_VERSION};
use crate::model::{Action, State};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Exit status: 0 when the file is a valid Q-table for this build, \
2 (with a one-line reason on stderr) when it is not."
)]
pub struct Args {
    /// The Q-table file.
    file: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Outcome {
    let t =
        QTable::load(&a.file).map_err(|e| Failure::Input(format!("{}: {e}", a.file.display())))?;
    let h = &t.provenance.hyperparameters;
    let size = t.to_bytes().len();
    let mut out = Out::new();
    let excluded = crate::engagement::EngagementParams::builtin()
        .map(|e| crate::learn::exact::excluded_by_engagement(&e))
        .unwrap_or_default();
    if a.json {
        let states: Vec<_> = State::all()
            .map(|s| {
                json!({
                    "index": s.index(), "gaze": s.gaze.label(), "smile": s.smile.label(),
                    "answer": s.answer.label(), "engagement": s.engagement.label(),
                    "q": t.q(s), "greedy": t.greedy(s).label(),
                    "can_occur": !excluded.contains(&s.index()),
                })
            })
            .collect();
        let v = json!({
            "file": a.file.display().to_string(), "valid": true, "bytes": size,
            "crc32": format!("{:08x}", t.checksum()), "format_version": FORMAT_VERSION,
            "user_model": t.provenance.user_model, "sar_adapt_version": t.provenance.sar_adapt_version, "commit": t.provenance.commit,
            "hyperparameters": {
                "epochs": h.epochs, "episodes": h.episodes, "questions": h.questions, "alpha": h.alpha,
                "gamma": h.gamma, "epsilon": h.epsilon, "epsilon_decay": h.epsilon_decay, "seed": h.seed,
            },
            "actions": Action::LABELS, "states": states, "solved": t.solved(),
        });
        outln!(out, "{v:#}");
        return out.finish();
    }
    outln!(
        out,
        "file:        {} ({size} bytes, crc32 {:08x}) - valid",
        a.file.display(),
        t.checksum()
    );
    outln!(
        out,
        "format:      SARQ version {FORMAT_VERSION}, 90 states x 3 actions, f32"
    );
    outln!(out, "user model:  {}", t.provenance.user_model);
    if let Some(sv) = t.solved() {
        outln!(
            out,
            "solved by:   sar-adapt {} solve, {} questions, seed {}: {}",
            t.provenance.sar_adapt_version,
            h.questions,
            h.seed,
            sv.method
        );
        let bound = |b: Option<f64>| b.map(|x| format!("{x:.4}")).unwrap_or("-".into());
        outln!(
            out,
            "value:       exact expected return {:.4}; upper bounds: whole-session memory {}, hidden level known {}",
            sv.expected_return,
            bound(sv.memory_bound),
            bound(sv.hidden_level_bound)
        );
        outln!(
            out,
            "values are the change in expected return if the robot took that action in that state instead (0: the table's action)"
        );
    } else {
        outln!(
            out,
            "trained by:  sar-adapt {}{}, seed {}, {} epochs x {} episodes x {} questions",
            t.provenance.sar_adapt_version,
            t.provenance
                .commit
                .as_ref()
                .map(|c| format!(" (commit {c})"))
                .unwrap_or_default(),
            h.seed,
            h.epochs,
            h.episodes,
            h.questions
        );
        outln!(
            out,
            "settings:    alpha {}, gamma {}, epsilon {} (decay {} per epoch)",
            h.alpha,
            h.gamma,
            h.epsilon,
            h.epsilon_decay
        );
    }
    // The summary counts only states that can occur: the engagement
    // function excludes some whatever the user does.
    let mut counts = [0usize; 3];
    outln!(out);
    outln!(
        out,
        "{:>5}  {:<7} {:<8} {:<6} {:<10} {:>12} {:>9} {:>12}  greedy",
        "state",
        "gaze",
        "smile",
        "answer",
        "engagement",
        "enthusiastic",
        "neutral",
        "stimulating"
    );
    for s in State::all() {
        let q = t.q(s);
        let g = t.greedy(s);
        if !excluded.contains(&s.index()) {
            counts[g.index()] += 1;
        }
        outln!(
            out,
            "{:>5}  {:<7} {:<8} {:<6} {:<10} {:>12.4} {:>9.4} {:>12.4}  {} ({})",
            s.index(),
            s.gaze.label(),
            s.smile.label(),
            s.answer.label(),
            s.engagement.label(),
            q[0],
            q[1],
            q[2],
            g.label(),
            g.paper_name()
        );
    }
    outln!(out);
    outln!(
        out,
        "greedy actions over the {} states that can occur: enthusiastic {}, neutral {}, stimulating {}",
        State::COUNT - excluded.len(),
        counts[0],
        counts[1],
        counts[2]
    );
    let unvisited = State::all()
        .filter(|s| t.q(*s).iter().all(|v| *v == 0.0))
        .count();
    if unvisited > 0 {
        let rows = |i: &[usize]| {
            i.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(" ")
        };
        let (ex, other): (Vec<usize>, Vec<usize>) = State::all()
            .filter(|s| t.q(*s).iter().all(|v| *v == 0.0))
            .map(|s| s.index())
            .partition(|i| excluded.contains(i));
        outln!(
            out,
            "{unvisited} states have all Q-values 0: their greedy action is the tie-break a0; \
             {} cannot occur (the engagement function excludes them){}",
            ex.len(),
            if other.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} were never reached in training: {}",
                    other.len(),
                    rows(&other)
                )
            }
        );
    }
    out.finish()
}
