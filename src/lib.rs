//! # sar-adapt: an adaptive-behaviour runtime for socially assistive robots
//!
//! sar-adapt runs the cooking-quiz cognitive training of Zedda, Manca,
//! Paternò and Santoro on a SoftBank Pepper and adapts the robot's
//! behaviour with Q-learning. This crate is the library; `src/main.rs` is a
//! thin command line over [`cli`].
//!
//! ## Architecture map
//!
//! Functional core (pure, deterministic, no I/O):
//! - [`model`]: the one definition of the state space (gaze, smile, answer,
//!   engagement: 90 states with a dense index) and the three actions, plus
//!   the [`model::Schema`] written into Q-table files.
//! - [`engagement`]: the engagement level as a function of gaze, smile,
//!   answer and the previous level (weights in `assets/engagement.toml`).
//! - [`usermodel`]: simulated healthy and MCI users
//!   (`assets/user-models/*.toml`), checked on load, compiled to alias tables.
//! - [`reward`]: the reward function as data (`assets/reward.toml`).
//! - [`env`]: the simulated-user MDP the trainer and evaluator share.
//! - [`perception`]: raw NAOqi ALMemory values to one question's gaze and smile.
//! - [`train`]: the paper's tabular Q-learning and its convergence measures.
//! - [`policy`]: greedy-on-a-table and the baselines (random, fixed, rule).
//! - [`eval`]: policy evaluation with common random numbers and 95% CIs.
//! - [`qtable`]: the Q-table and its checked binary file format.
//! - [`rng`]: the portable seeded generator and alias sampling.
//!
//! Shell (files, terminals):
//! - [`assets`]: size-limited, strictly checked TOML loading with one-line
//!   errors; the shipped files are compiled in.
//! - [`fsutil`]: atomic writes and private files.
//! - [`svg`]: the SVG charts (convergence plots).
//! - [`sim`]: a simulated Pepper (stand-in for the NAOqi shim) with a simulated user.
//! - [`cli`]: the `sar-adapt` subcommands (`train`, `inspect`, `eval`,
//!   `bench`).
//!
//! Data flow: user model + engagement + reward -> [`env::Env`] ->
//! [`train::train`] -> [`qtable::QTable`] file -> [`policy::Policy`] ->
//! [`eval::evaluate`].

#![forbid(unsafe_code)]

pub mod answer;
pub mod assets;
pub mod cli;
pub mod config;
pub mod daemon;
pub mod engagement;
pub mod env;
pub mod eval;
pub mod fsutil;
pub mod game;
pub mod model;
pub mod perception;
pub mod personality;
pub mod policy;
pub mod qtable;
pub mod recipe;
pub mod reward;
pub mod rng;
pub mod session;
pub mod sim;
pub mod svg;
pub mod train;
pub mod usermodel;
pub mod wire;

/// This build's version, recorded in every Q-table it trains.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
