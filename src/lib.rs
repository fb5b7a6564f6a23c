//! # sar-adapt: an adaptive-behaviour runtime for socially assistive robots
//!
//! sar-adapt runs the cooking-quiz cognitive training of Zedda, Manca,
//! Paternò and Santoro on a SoftBank Pepper and adapts the robot's
//! behaviour with Q-learning. This crate is the library; `src/main.rs` is a
//! thin command line over [`cli`].
//!
//! ## Architecture map
//!
//! Functional core (pure, deterministic, no I/O: inputs and time in,
//! robot commands and records out):
//! - [`model`]: the one definition of the state space (gaze, smile, answer,
//!   engagement: 90 states with a dense index) and the three actions, plus
//!   the [`model::Schema`] written into Q-table files. Trainer, simulator
//!   and daemon all use it, so the policy learned is the policy run.
//! - [`engagement`]: the engagement level as a function of gaze, smile,
//!   answer and the previous level (weights in `assets/engagement.toml`).
//! - [`usermodel`]: simulated healthy and MCI users
//!   (`assets/user-models/*.toml`), checked on load, compiled to alias tables.
//! - [`reward`]: the reward function as data (`assets/reward.toml`).
//! - [`env`]: the simulated-user MDP the trainer and evaluator share.
//! - [`train`]: the paper's tabular Q-learning and its convergence measures.
//! - [`policy`]: greedy-on-a-table and the baselines (random, fixed, rule).
//! - [`eval`]: policy evaluation with common random numbers and 95% CIs.
//! - [`qtable`]: the Q-table and its checked binary file format.
//! - [`rng`]: the portable seeded generator and alias sampling.
//! - [`perception`]: raw NAOqi ALMemory values to one question's gaze and
//!   smile (bounded: 8 people, 64-byte ids).
//! - [`recipe`], [`answer`], [`personality`]: the quiz content
//!   (`assets/recipes/`), understanding spoken answers (number words, yes
//!   and no), and rendering an action as a personality's words, voice and
//!   animation (`assets/personalities/`), less the animations the robot
//!   lacks (a fallback gesture instead).
//! - [`game`]: one session as a state machine: the robot taken over and
//!   the language set (again after each resume), greeting, instructions,
//!   the 8 questions in five stages, feedback chosen by the greedy policy,
//!   pauses when the robot is lost, goodbye, the robot given back; its
//!   output is commands and [`session`] records.
//! - [`wire`]: the daemon-shim protocol 2 (MessagePack maps, reply codes)
//!   and its bounded decoder.
//!
//! Shell (sockets, timers, files, signals):
//! - [`daemon`]: `sar-adapt run`, the on-robot loop: [`daemon::gate`] (the
//!   ZMTP framing check in front of the zeromq sockets), [`daemon::link`]
//!   (the sockets and bounded queues), [`daemon::qwatch`] (Q-tables copied
//!   in), [`daemon::records`] (the session-file writer thread),
//!   [`daemon::notify`] (systemd), [`daemon::stats`] (measured rate and
//!   jitter); after every shim hello it asks which animations the robot
//!   has (`check_animations`).
//! - [`sim`]: a simulated Pepper (a stand-in for the NAOqi shim on the same
//!   protocol) with a simulated user; it drives the same core.
//! - [`config`]: the daemon's config over compiled-in defaults
//!   (`assets/config/sar-adapt.toml`).
//! - [`assets`]: size-limited, strictly checked TOML loading with one-line
//!   errors; the shipped files are compiled in.
//! - [`fsutil`]: atomic writes and private files.
//! - [`svg`]: the SVG charts (convergence plots, session reports).
//! - [`cli`]: the `sar-adapt` subcommands (`train`, `inspect`, `eval`,
//!   `bench`, `run`, `sim`, `demo`, `report`, `preflight`: on the robot,
//!   the shim's `--preflight` checks plus the daemon's sockets).
//!
//! The NAOqi shim is Python (`assets/shim/sar_shim.py`): it runs beside
//! NAOqi on the robot and speaks [`wire`] to the daemon; it owns the robot
//! for each session (Autonomous Life, basic awareness). The tablet page
//! (`assets/tablet/`) is a NAOqi app fed through ALMemory.
//!
//! Data flow, offline: user model + engagement + reward -> [`env::Env`] ->
//! [`train::train`] -> [`qtable::QTable`] file -> [`policy::Policy`] ->
//! [`eval::evaluate`]. On the robot: NAOqi events -> shim -> gate -> link ->
//! [`perception`] -> [`engagement`] -> [`game`] (greedy action from the
//! Q-table) -> [`personality`] -> commands -> shim -> ALTextToSpeech and
//! ALAnimationPlayer.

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
