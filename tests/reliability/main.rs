//! Reliability and security (issue 6: faults, soak, security, figures):
//! the real `sar-adapt run` and `sar-adapt sim` as processes over real
//! ipc sockets, with faults injected from here: a flood of events, the
//! shim killed and restarted, a robot call that never replies, a state
//! directory gone read-only or full, Q-tables replaced by broken copies,
//! the daemon killed with SIGKILL, a long soak; then the security walls
//! (socket and file permissions, loopback-only tcp, size limits, no
//! `unsafe`), hostile peers at the sockets, and the ownership of sockets
//! and files (a second daemon on a runtime directory in use, endpoints over
//! what is not a stale socket, FIFOs where files are read, the tools'
//! outputs over symlinks, FIFOs and devices or into a closed or full
//! stdout).
//!
//! The normal suite runs shortened versions (about 3 minutes in all on
//! two shared cores; the scenarios run one at a time so that their timing
//! figures do not disturb each other) and prints a figures table at the
//! end (`--nocapture`). The full-length runs, with the same table:
//!
//! ```text
//! cargo test --release --test reliability -- --ignored --nocapture figures
//! ```
//!
//! The read-only and full state directory use tmpfs mounts (root); without
//! them only the read-only case runs, with permissions (chmod 0500).

#[path = "../common/mod.rs"]
mod common;

use common::*;
use sar_adapt::learn::qtable::{Provenance, QTable};
use sar_adapt::model::{Action, Schema, State};
use sar_adapt::rng::Rng;
use sar_adapt::session::{self, Record, SessionFile};
use sar_adapt::wire::{self, DaemonMessage, ShimMessage};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

// One file per section; the scenarios take the serial lock in `harness`.

mod figures;
mod flood;
mod harness;
mod helpers;
mod hostile_peers;
mod hung_calls;
mod kills;
mod ownership;
mod qtable_swaps;
mod security;
mod shim_restarts;
mod soak;
mod state_faults;
mod wire_faults;

// Each section reads the others (`use super::*`): the shared helpers and the
// imports above.
#[allow(unused_imports)]
use figures::*;
#[allow(unused_imports)]
use flood::*;
#[allow(unused_imports)]
use harness::*;
#[allow(unused_imports)]
use helpers::*;
#[allow(unused_imports)]
use hostile_peers::*;
#[allow(unused_imports)]
use hung_calls::*;
#[allow(unused_imports)]
use kills::*;
#[allow(unused_imports)]
use ownership::*;
#[allow(unused_imports)]
use qtable_swaps::*;
#[allow(unused_imports)]
use security::*;
#[allow(unused_imports)]
use shim_restarts::*;
#[allow(unused_imports)]
use soak::*;
#[allow(unused_imports)]
use state_faults::*;
#[allow(unused_imports)]
use wire_faults::*;
