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
//! - [`condition`]: a study session's policy on the robot (learned, rule,
//!   random, a fixed action; schedules such as ABAB) and epsilon-greedy
//!   exploration with the probability of every action.
//! - [`eval`]: policy evaluation with common random numbers and 95% CIs.
//! - [`exact`]: exact evaluation, propagating the distribution over
//!   (hidden level, observed state): every measure of `eval` without noise.
//! - [`solve`]: the best fixed state -> action table under exact
//!   evaluation, and upper bounds (hidden level known; whole-session memory).
//! - [`logs`]: session records as learning data (read and checked), and
//!   sessions simulated with an exploring logging policy.
//! - [`fit`]: user models fitted to session records (EM for an
//!   input-output hidden Markov model).
//! - [`ope`]: off-policy evaluation of a new table from logged sessions
//!   (weighted importance sampling, doubly robust, bootstrap intervals).
//! - [`sensitivity`]: a policy's losses when the users differ from the model.
//! - [`figures`]: the README's learning figures, computed in one place.
//! - [`qtable`]: the Q-table and its checked binary file format.
//! - [`rng`]: the portable seeded generator and alias sampling.
//! - [`perception`]: raw NAOqi ALMemory values to one question's gaze (head
//!   pose plus eyes, signed and centred by the calibration) and smile
//!   (bounded: 8 people, 64-byte ids).
//! - [`recipe`], [`answer`], [`personality`]: the quiz content
//!   (`assets/recipes/`), understanding spoken answers (number words, yes
//!   and no), and rendering an action as a personality's words, voice and
//!   animation (`assets/personalities/`), less the animations the robot
//!   lacks (a fallback gesture instead).
//! - [`game`]: one session as a state machine: the robot taken over and
//!   the language set (again after each resume), greeting, instructions,
//!   the 8 questions in five stages, feedback chosen by the greedy policy,
//!   pauses when the robot is lost, goodbye, the robot given back; every
//!   utterance a step that only an `ok` reply finishes, with a policy per
//!   command and reply code ([`game::reaction`]: hold and repeat after an
//!   outage, retry, record a question the robot cannot listen for as
//!   unanswerable); its output is commands and [`session`] records.
//! - [`calibration`]: the once-per-robot gaze calibration as a state
//!   machine (prompts, readings of head pose and eyes per target) and the
//!   calibration file it writes (signs, centre, thresholds).
//! - [`wire`]: the daemon-shim protocol 2 (MessagePack maps, reply codes)
//!   and its bounded decoder (frame size, and values counted before
//!   decoding), and [`wire::printable`] for peer text in log lines.
//!
//! Shell (sockets, timers, files, signals):
//! - [`daemon`]: `sar-adapt run`, the on-robot loop: [`daemon::claim`]
//!   (what it must own before it starts: its runtime directory, locked; a
//!   state directory that can record; socket paths), [`daemon::gate`] (the
//!   ZMTP framing check in front of the events socket, and the commands
//!   pipe's PUSH end itself, seeing every close), [`daemon::router`]
//!   (which connection gets each command, and resending a command whose
//!   connection closed before its reply), [`daemon::link`] (the sockets
//!   and queues bounded in messages and decoded bytes),
//!   [`daemon::qwatch`] (Q-tables copied in), [`daemon::loader`] (the
//!   thread that reads files while the loop runs), [`daemon::records`]
//!   (the session-file writer thread), [`daemon::study`] (the participant
//!   the caregiver picked, read by the loader), [`daemon::tablet`] (the
//!   state published for the caregiver's tablet page and the page's
//!   changes, checked), [`daemon::notify`] (systemd),
//!   [`daemon::stats`] (measured rate and jitter over the whole run),
//!   [`daemon::lograte`] (rate limits of the log lines a peer can
//!   trigger), [`daemon::calibrate`] (`sar-adapt calibrate` on the same
//!   sockets); after every shim hello it asks which animations the robot
//!   has (`check_animations`).
//! - [`sim`]: a simulated Pepper (a stand-in for the NAOqi shim on the same
//!   protocol) with a simulated user, and faults to inject (NAOqi outages,
//!   refused vocabularies); it drives the same core.
//! - [`config`]: the daemon's config over compiled-in defaults
//!   (`assets/config/sar-adapt.toml`).
//! - [`assets`]: size-limited, strictly checked TOML loading with one-line
//!   errors; the shipped files are compiled in.
//! - [`fsutil`]: reading that never blocks (regular files only), atomic
//!   writes that replace only regular files, private files and directories,
//!   and removing only stale sockets.
//! - [`svg`]: the SVG charts (convergence plots).
//! - [`participants`]: a study's pseudonymous participants, one TOML file
//!   each in the state directory (settings, rotations; erase on request).
//! - [`dataset`]: session records read with every problem named, and the
//!   tidy CSV tables of `sessions export`.
//! - [`report`]: the pictures people read: each session in its language,
//!   and the printable study report (HTML with inline SVG).
//! - [`cli`]: the `sar-adapt` subcommands (`train`, `inspect`, `eval`,
//!   `solve`, `fit`, `ope`, `synth`, `figures`, `bench`, `run`, `sim`,
//!   `demo`, `report`, `participants`, `sessions`, `calibrate`, `preflight`: on the robot, the shim's
//!   `--preflight` checks plus the daemon's sockets); their stdout
//!   survives a closed pipe and reports a full disk.
//!
//! The NAOqi shim is Python (`assets/shim/sar_shim.py`): it runs beside
//! NAOqi on the robot and speaks [`wire`] to the daemon; it owns the robot
//! for each session (Autonomous Life, basic awareness). The tablet page
//! (`assets/tablet/`) is a NAOqi app that talks to the daemon only through
//! ALMemory: the daemon's state (`publish`) in, the caregiver's choices out.
//!
//! Data flow, offline: user model + engagement + reward -> [`env::Env`] ->
//! [`train::train`] -> [`qtable::QTable`] file -> [`policy::Policy`] ->
//! [`eval::evaluate`] / [`exact::evaluate`]; [`solve::best_table`] is the
//! reference. From a study: session records -> [`logs`] -> [`fit::fit`] ->
//! a user model -> train or solve -> [`ope::evaluate`] on the same records
//! -> a Q-table copied to the robot. The learning modules import nothing
//! from the game, the daemon, the simulator or the CLI. On the robot: NAOqi events -> shim -> gate -> link ->
//! [`perception`] -> [`engagement`] -> [`game`] (greedy action from the
//! Q-table) -> [`personality`] -> commands -> router -> gate -> shim ->
//! ALTextToSpeech and ALAnimationPlayer.

#![forbid(unsafe_code)]

pub mod answer;
pub mod assets;
pub mod calibration;
pub mod cli;
pub mod condition;
pub mod config;
pub mod daemon;
pub mod dataset;
pub mod engagement;
pub mod env;
pub mod eval;
pub mod exact;
pub mod figures;
pub mod fit;
pub mod fsutil;
pub mod game;
pub mod logs;
pub mod model;
pub mod ope;
pub mod participants;
pub mod perception;
pub mod personality;
pub mod policy;
pub mod qtable;
pub mod recipe;
pub mod report;
pub mod reward;
pub mod rng;
pub mod sensitivity;
pub mod session;
pub mod sim;
pub mod solve;
pub mod svg;
pub mod train;
pub mod usermodel;
pub mod wire;

/// This build's version, recorded in every Q-table it trains.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
