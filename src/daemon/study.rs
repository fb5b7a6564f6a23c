//! The participant the caregiver picked, read off the loop's thread (by
//! the [`super::loader`]): their settings and the recipe of their next
//! session (their rotation), ready for the session's start.

use crate::config::Config;
use crate::game::recipe::Recipe;
use crate::study::participants::{self, Participant};
use std::path::PathBuf;

/// A participant ready to play.
#[derive(Debug, Clone)]
pub struct Chosen {
    pub participant: Participant,
    /// The recipe of their next session.
    pub recipe: Recipe,
}

/// Reads participant `id` from the state directory and loads the recipe
/// their rotation names next (from `daemon.assets_dir` when it holds it,
/// else the built-in one). One line on any error.
pub fn load(cfg: &Config, id: &str) -> Result<Chosen, String> {
    let state = crate::config::state_dir(&cfg.daemon);
    let participant = participants::load(&state, id)?;
    let (_, recipe_id) = participant.next();
    let in_dir = PathBuf::from(&cfg.daemon.assets_dir)
        .join("recipes")
        .join(format!("{recipe_id}.toml"));
    let recipe = if !cfg.daemon.assets_dir.is_empty() && in_dir.exists() {
        Recipe::load(&crate::assets::Source::Path(in_dir))
    } else {
        Recipe::resolve(&recipe_id)
    }
    .map_err(|e| format!("participant `{id}`: recipe `{recipe_id}`: {e}"))?;
    Ok(Chosen {
        participant,
        recipe,
    })
}

/// Counts a session of `id` as started (the position in their rotations).
pub fn count(cfg: &Config, id: &str) -> Result<u64, String> {
    participants::count_session(&crate::config::state_dir(&cfg.daemon), id)
}
