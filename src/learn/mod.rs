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
