//! The offline side: learning a policy against simulated users, and
//! judging it, before anything reaches a robot.
//!
//! The flow: a user model ([`usermodel`]) + the engagement function
//! ([`crate::engagement`]) + the reward ([`reward`]) make the simulated-user
//! MDP ([`env::Env`]); [`train::train`] runs the paper's Q-learning on it
//! and writes a [`qtable::QTable`] file; [`policy::Policy`] reads a table
//! (or a baseline) and [`eval::evaluate`] (sampled) or [`exact::evaluate`]
//! (exact) measure it; [`solve::best_table`] is the reference and its
//! bounds. From a study: session records -> [`logs`] -> [`fit::fit`] -> a
//! user model -> train or solve -> [`ope::evaluate`] on the same records;
//! [`sensitivity`] measures what a policy loses when users differ from the
//! model, and [`figures`] computes the README's learning figures in one
//! place.
//!
//! Import rule: nothing here imports from [`crate::game`],
//! [`crate::daemon`], [`crate::sim`] or [`crate::cli`]; the learner sees
//! the state space ([`crate::model`]), the engagement function, the
//! generator ([`crate::rng`]), the asset loader and the session-record
//! format ([`crate::session`]) only.

pub mod env;
pub mod eval;
pub mod exact;
pub mod figures;
pub mod fit;
pub mod logs;
pub mod ope;
pub mod policy;
pub mod qtable;
pub mod reward;
pub mod sensitivity;
pub mod solve;
pub mod train;
pub mod usermodel;

#[cfg(test)]
mod tests {
    use std::path::Path;

    /// The `crate::` paths named in the code (not the docs) of the `.rs`
    /// files under `src/<dir>`.
    fn paths_used(dir: &str) -> Vec<(String, String)> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(dir);
        let mut out = Vec::new();
        let mut stack = vec![root];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).expect("source folder") {
                let p = e.expect("entry").path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x == "rs") {
                    let text = std::fs::read_to_string(&p).expect("source file");
                    for line in text.lines() {
                        let code = line.split("//").next().unwrap_or("");
                        for (i, _) in code.match_indices("crate::") {
                            let rest = &code[i + "crate::".len()..];
                            let end = rest
                                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                                .unwrap_or(rest.len());
                            out.push((p.display().to_string(), rest[..end].to_string()));
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn the_learner_imports_nothing_from_the_quiz_the_shell_or_the_cli() {
        for (file, path) in paths_used("learn") {
            for banned in ["game", "daemon", "sim", "cli"] {
                assert!(
                    path != banned && !path.starts_with(&format!("{banned}::")),
                    "{file} uses crate::{path}"
                );
            }
        }
    }

    #[test]
    fn the_game_uses_the_learner_only_for_the_q_table() {
        // And for the baseline policies a study condition plays (one
        // definition of `rule`, the one evaluation compares against).
        for (file, path) in paths_used("game") {
            if path.starts_with("learn") {
                assert!(
                    path.starts_with("learn::qtable") || path.starts_with("learn::policy"),
                    "{file} uses crate::{path}"
                );
            }
        }
    }
}
