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

// ---------------------------------------------------------------- lengths

/// How long each scenario runs.
#[derive(Debug, Clone, Copy)]
struct Len {
    full: bool,
    /// Seconds of the 50,000 events/s flood.
    flood_s: f64,
    /// Shim kills (and restarts) during one game.
    shim_kills: u32,
    /// Q-table replacements.
    qtable_swaps: u32,
    /// SIGKILLs of the daemon at random moments.
    daemon_kills: u32,
    /// SIGTERMs at random moments.
    daemon_terms: u32,
    /// Sessions of the soak, in one daemon run.
    soak_sessions: u64,
}

const SHORT: Len = Len {
    full: false,
    flood_s: 10.0,
    shim_kills: 8,
    qtable_swaps: 200,
    daemon_kills: 6,
    daemon_terms: 3,
    soak_sessions: 100,
};
const FULL: Len = Len {
    full: true,
    flood_s: 60.0,
    shim_kills: 20,
    qtable_swaps: 1000,
    daemon_kills: 10,
    daemon_terms: 5,
    soak_sessions: 1000,
};

/// Events per second of the flood.
const FLOOD_RATE: u64 = 50_000;

// ---------------------------------------------------------------- figures

/// What one scenario did, for the figures table.
#[derive(Debug, Clone, Default)]
struct Fig {
    /// Hostile or unusual inputs sent (events, garbage frames, table copies, files).
    inputs: u64,
    /// Faults injected (kills, hangs, read-only or full disk, stalls).
    faults: u64,
    sessions: u64,
    records_lost: u64,
    panics: u64,
    /// Peak resident set of the daemon (VmHWM), kB.
    peak_rss_kb: u64,
    jitter_p99_ms: f64,
    jitter_max_ms: f64,
    missed_ticks: u64,
}

#[derive(Debug, Clone)]
struct Row {
    name: &'static str,
    secs: f64,
    fig: Fig,
    note: String,
}

/// Scenarios of the short suite; the table is printed when all have reported.
const SHORT_SCENARIOS: usize = 16;
static ROWS: Mutex<Vec<Row>> = Mutex::new(Vec::new());
static DONE: AtomicUsize = AtomicUsize::new(0);
/// The scenarios run one at a time: their timing must not disturb each other.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn row_line(r: &Row) -> String {
    let f = &r.fig;
    format!(
        "{:<22} {:>7.1} {:>9} {:>7} {:>8} {:>6} {:>6} {:>9.1} {:>8.2} {:>8.2} {:>6}  {}",
        r.name,
        r.secs,
        f.inputs,
        f.faults,
        f.sessions,
        f.records_lost,
        f.panics,
        f.peak_rss_kb as f64 / 1024.0,
        f.jitter_p99_ms,
        f.jitter_max_ms,
        f.missed_ticks,
        r.note
    )
}

fn table(rows: &[Row], title: &str) -> String {
    let mut s = format!(
        "\n== sar-adapt reliability figures ({title}, sar-adapt {}) ==\n",
        sar_adapt::VERSION
    );
    s += &format!(
        "{:<22} {:>7} {:>9} {:>7} {:>8} {:>6} {:>6} {:>9} {:>8} {:>8} {:>6}  {}\n",
        "scenario",
        "time s",
        "inputs",
        "faults",
        "sessions",
        "lost",
        "panics",
        "peak MB",
        "p99 ms",
        "max ms",
        "missed",
        "notes"
    );
    let mut total = Fig::default();
    for r in rows {
        s += &row_line(r);
        s.push('\n');
        total.inputs += r.fig.inputs;
        total.faults += r.fig.faults;
        total.sessions += r.fig.sessions;
        total.records_lost += r.fig.records_lost;
        total.panics += r.fig.panics;
        total.peak_rss_kb = total.peak_rss_kb.max(r.fig.peak_rss_kb);
        total.jitter_p99_ms = total.jitter_p99_ms.max(r.fig.jitter_p99_ms);
        total.jitter_max_ms = total.jitter_max_ms.max(r.fig.jitter_max_ms);
        total.missed_ticks += r.fig.missed_ticks;
    }
    let secs = rows.iter().map(|r| r.secs).sum();
    s += &row_line(&Row {
        name: "TOTAL (worst)",
        secs,
        fig: total,
        note: String::new(),
    });
    s.push('\n');
    s
}

/// Counts a short-suite scenario as done (even when it failed) and prints
/// the table once all of them are.
struct Report(Option<Row>);

impl Drop for Report {
    fn drop(&mut self) {
        let mut rows = ROWS.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = self.0.take() {
            eprintln!("{}", row_line(&r));
            rows.push(r);
        }
        if DONE.fetch_add(1, Ordering::SeqCst) + 1 == SHORT_SCENARIOS {
            let failed = SHORT_SCENARIOS - rows.len();
            let mut t = table(&rows, "short suite");
            if failed > 0 {
                t += &format!("({failed} scenario(s) failed and are not in the table)\n");
            }
            eprintln!("{t}");
        }
    }
}

fn short(f: impl FnOnce(&Len) -> Row) {
    let mut report = Report(None);
    let _g = serial();
    report.0 = Some(f(&SHORT));
}

/// A speed or timing target (a tick rate, a jitter, a detection time).
/// Asserted in the full-length figures run, whose figures go into the
/// README; the short suite must pass on a loaded machine (other builds,
/// CPU hogs), so there it only says when a target was not met, and checks
/// what is counted instead: nothing lost, everything dropped counted.
fn timing(len: &Len, ok: bool, what: impl FnOnce() -> String) {
    if len.full {
        assert!(ok, "{}", what());
    } else if !ok {
        eprintln!(
            "timing target not met on this (loaded?) machine, checked in the figures run: {}",
            what()
        );
    }
}

// ---------------------------------------------------------------- helpers

fn wall() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// A config file: every test writes the sections it needs.
fn config(daemon: &str, endpoints: &str, session: &str, game: &str) -> String {
    format!("[daemon]\n{daemon}\n[endpoints]\n{endpoints}\n[session]\n{session}\n[game]\n{game}\n")
}

const QUICK_SESSIONS: &str = "start = \"immediately\"\nstart_delay_s = 0\nbetween_sessions_s = 0";

/// "panicked at" lines in every log of a test directory.
fn panics(dir: &Path) -> u64 {
    let mut n = 0;
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "log" || x == "out") {
            n += std::fs::read_to_string(&p)
                .unwrap_or_default()
                .matches("panicked at")
                .count() as u64;
        }
    }
    n
}

fn logs(dir: &Path) -> String {
    let mut s = String::new();
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .collect();
    v.sort();
    for p in v {
        let text = std::fs::read_to_string(&p).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(40).collect();
        s += &format!("---- {} (last lines)\n", p.display());
        for l in tail.into_iter().rev() {
            s += l;
            s.push('\n');
        }
    }
    s
}

/// A run summary without its list of files, for messages.
fn brief(v: &serde_json::Value) -> String {
    let mut v = v.clone();
    if let Some(m) = v.as_object_mut() {
        m.remove("session_files");
    }
    v.to_string()
}

fn u(v: &serde_json::Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or(0)
}

fn jitter(v: &serde_json::Value) -> (f64, f64) {
    (
        v["jitter"]["p99_ms"].as_f64().unwrap_or(f64::NAN),
        v["jitter"]["max_ms"].as_f64().unwrap_or(f64::NAN),
    )
}

/// Stops the daemon with SIGTERM; the exit status and how long it took.
fn term(c: &mut Child) -> (Option<std::process::ExitStatus>, Duration) {
    let t = Instant::now();
    signal(c, "TERM");
    let s = wait_exit(c, Duration::from_secs(10));
    (s, t.elapsed())
}

fn kill(c: &mut Child) {
    let _ = c.kill();
    let _ = c.wait();
}

/// Session files in a directory, oldest first.
fn session_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    v.sort();
    v
}

fn question_indices(f: &SessionFile) -> Vec<usize> {
    f.records
        .iter()
        .filter_map(|r| {
            if let Record::Question { index, .. } = r {
                Some(*index)
            } else {
                None
            }
        })
        .collect()
}

/// Records missing from a session file that was written without faults
/// on the disk: the start, any question index skipped, and (when `ended`)
/// the end; plus lines that do not parse.
fn lost_records(f: &SessionFile, ended: bool) -> u64 {
    let mut lost = f.bad_lines as u64;
    if !matches!(f.records.first(), Some(Record::Start { .. })) {
        lost += 1;
    }
    for (i, q) in question_indices(f).iter().enumerate() {
        if *q != i {
            lost += 1;
        }
    }
    if ended && !f.complete {
        lost += 1;
    }
    lost
}

/// Checks a session file line by line: only the last line may be torn.
/// Returns the file read back and whether its last line was torn.
fn read_back(p: &Path) -> (SessionFile, bool) {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut torn = false;
    for (i, l) in lines.iter().enumerate() {
        let ok = l.ends_with('\n') && serde_json::from_str::<Record>(l.trim_end()).is_ok();
        if !ok {
            assert_eq!(
                i + 1,
                lines.len(),
                "{}: line {} of {} is damaged and is not the last: {l:?}",
                p.display(),
                i + 1,
                lines.len()
            );
            torn = true;
        }
    }
    let f = session::read(p).unwrap();
    assert!(
        f.bad_lines <= 1,
        "{}: {} bad lines",
        p.display(),
        f.bad_lines
    );
    (f, torn)
}

/// The `loop:` stats lines of a log: (ticks, jitter p99 ms, jitter max ms).
fn stats_lines(log: &str) -> Vec<(u64, f64, f64)> {
    let mut v = Vec::new();
    for l in log.lines() {
        let Some(rest) = l.split("loop: ").nth(1) else {
            continue;
        };
        let num = |after: &str| -> Option<f64> {
            rest.split(after)
                .nth(1)?
                .split_whitespace()
                .next()?
                .trim_end_matches(',')
                .parse()
                .ok()
        };
        let ticks = rest.split_whitespace().next().and_then(|t| t.parse().ok());
        if let (Some(t), Some(p99), Some(max)) =
            (ticks, num("jitter p50 ").and(num(" p99 ")), num(" max "))
        {
            v.push((t, p99, max));
        }
    }
    v
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

/// A Q-table whose greedy action is `action` in every state; `seed` makes
/// its checksum distinct.
fn always(action: Action, seed: u64) -> QTable {
    let mut h = sar_adapt::learn::train::TrainConfig::default().hyperparameters();
    h.seed = seed;
    let prov = Provenance {
        user_model: "healthy".into(),
        hyperparameters: h,
        sar_adapt_version: sar_adapt::VERSION.into(),
        commit: None,
    };
    let mut v = vec![0.0f32; State::COUNT * 3];
    for s in 0..State::COUNT {
        v[s * 3 + action.index()] = 1.0;
    }
    QTable::from_values(prov, v).unwrap()
}

/// The Q-table file's payload, as `src/qtable.rs` lays it out, for
/// hand-made frames (schema mismatch, wrong version with a valid checksum).
#[derive(serde::Serialize)]
struct Payload {
    schema: Schema,
    provenance: Provenance,
    values: Vec<f32>,
}

fn frame(version: u16, p: &Payload) -> Vec<u8> {
    let body = rmp_serde::to_vec(p).unwrap();
    let mut out = Vec::new();
    out.extend_from_slice(sar_adapt::learn::qtable::MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// A tmpfs mounted over a directory for the test's life (root only).
struct Mount(PathBuf);

impl Mount {
    fn tmpfs(dir: &Path, size: &str) -> Option<Mount> {
        std::fs::create_dir_all(dir).ok()?;
        let ok = Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                &format!("size={size},mode=0700"),
                "tmpfs",
            ])
            .arg(dir)
            .status()
            .ok()?
            .success();
        ok.then(|| Mount(dir.to_path_buf()))
    }
    fn remount(&self, opt: &str) {
        let st = Command::new("mount")
            .args(["-o", &format!("remount,{opt}")])
            .arg(&self.0)
            .status()
            .unwrap();
        assert!(st.success(), "remount {opt} {}", self.0.display());
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills a file system: writes `path` until the disk is full.
fn fill(path: &Path) {
    use std::io::Write;
    let mut f = std::fs::File::create(path).unwrap();
    let block = vec![0xa5u8; 4096];
    while f.write_all(&block).is_ok() {}
    let _ = f.sync_all();
}

fn sha(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

// ---------------------------------------------------------------- 1. flood

struct FloodStats {
    sent: u64,
    garbage: u64,
    secs: f64,
}

/// The flood's frames: valid perception events for one person, with
/// garbage mixed in (about one in ten).
fn flood_frames(seed: u64) -> Vec<(Vec<u8>, bool)> {
    let mut rng = Rng::seeded(seed);
    let ev = |key: &str, value: rmpv::Value| {
        wire::encode(&ShimMessage::Event {
            key: key.into(),
            value,
            ts: 1.7e9,
        })
    };
    let p = |leaf: &str| format!("PeoplePerception/Person/4242/{leaf}");
    let mut out = Vec::new();
    for i in 0..4000u64 {
        if i % 10 == 9 {
            let g: Vec<u8> = match i % 7 {
                0 => (0..1 + rng.below(200))
                    .map(|_| rng.next_u64() as u8)
                    .collect(),
                1 => vec![0xc1; 8],
                2 => Vec::new(),
                3 => {
                    let mut b = Vec::new();
                    let m = rmpv::Value::Map(vec![
                        ("type".into(), "event".into()),
                        ("key".into(), p("GazeDirection").into()),
                        ("value".into(), 1.into()),
                        ("ts".into(), f64::NAN.into()),
                    ]);
                    rmpv::encode::write_value(&mut b, &m).unwrap();
                    b
                }
                4 => ev(&p("SmileProperties"), "broad".into()),
                5 => ev(&p("LookingAtRobotScore"), f64::INFINITY.into()),
                _ => {
                    let mut b = wire::encode(&ShimMessage::Heartbeat { seq: i, ts: 1.0 });
                    b.truncate(b.len() / 2);
                    b
                }
            };
            out.push((g, true));
            continue;
        }
        let yaw = rng.normal(0.0, 0.2);
        let pitch = rng.normal(0.0, 0.2);
        let f = match i % 4 {
            0 => ev(
                &p("GazeDirection"),
                rmpv::Value::Array(vec![yaw.into(), pitch.into()]),
            ),
            1 => ev(&p("IsLookingAtRobot"), 1.into()),
            2 => ev(&p("LookingAtRobotScore"), rng.f64().into()),
            _ => ev(
                &p("SmileProperties"),
                rmpv::Value::Array(vec![rng.f64().into(), 0.9.into()]),
            ),
        };
        out.push((f, false));
    }
    out
}

/// Sends the flood at `rate` for `dur` over a ZMTP connection written by
/// hand ([`RawPush`]): what it counts as sent was written into the
/// socket, so the daemon receives exactly that (the zeromq crate's PUSH
/// socket drops what it still queues when it closes, which on a loaded
/// machine made "sent" an overcount by 10%).
fn flood_sender(endpoint: String, rate: u64, dur: Duration, seed: u64) -> FloodStats {
    let frames = flood_frames(seed);
    let mut push = RawPush::connect(&endpoint);
    let t0 = Instant::now();
    let (mut sent, mut garbage, mut i) = (0u64, 0u64, 0usize);
    let mut batch: Vec<&[u8]> = Vec::with_capacity(500);
    while t0.elapsed() < dur {
        let due = (t0.elapsed().as_secs_f64() * rate as f64) as u64;
        batch.clear();
        while sent + (batch.len() as u64) < due && batch.len() < 500 {
            let (f, g) = &frames[i % frames.len()];
            i += 1;
            batch.push(f);
            garbage += *g as u64;
        }
        push.send(&batch).unwrap();
        sent += batch.len() as u64;
        if sent >= due {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    FloodStats {
        sent,
        garbage,
        secs: t0.elapsed().as_secs_f64(),
    }
}

fn flood(len: &Len) -> Row {
    let t = Instant::now();
    let cfg = config("stats_interval_s = 1", "", QUICK_SESSIONS, "");
    let mut rig = daemon_with("flood", &cfg, &["--time-scale", "50", "--seed", "7"]);
    let started = Instant::now();
    let pid = rig.daemon.id();
    let mut sim = spawn_sim(&rig.tmp, "sim", "healthy", 50.0, 7, None, false);
    assert!(
        wait_for(Duration::from_secs(15), || rig
            .log()
            .contains("session record")),
        "no session started: {}",
        logs(&rig.tmp.0)
    );
    let flood_from = wall();
    let dur = Duration::from_secs_f64(len.flood_s);
    let ep = rig.events();
    let sender = std::thread::spawn(move || flood_sender(ep, FLOOD_RATE, dur, 11));
    let t0 = Instant::now();
    let mut samples: Vec<(f64, u64)> = Vec::new();
    while !sender.is_finished() {
        if let Some(kb) = proc_status_kb(pid, "VmRSS") {
            samples.push((t0.elapsed().as_secs_f64(), kb));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let fs = sender.join().unwrap();
    let flood_to = wall();
    // Then a burst as fast as two senders go: the queue fills, the drop
    // counter grows, memory does not.
    let burst: Vec<_> = (0..2)
        .map(|k| {
            let ep = rig.events();
            std::thread::spawn(move || flood_sender(ep, 50_000_000, Duration::from_secs(2), 20 + k))
        })
        .collect();
    while burst.iter().any(|b| !b.is_finished()) {
        if let Some(kb) = proc_status_kb(pid, "VmRSS") {
            samples.push((t0.elapsed().as_secs_f64(), kb));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let burst: Vec<FloodStats> = burst.into_iter().map(|b| b.join().unwrap()).collect();
    let burst_sent: u64 = burst.iter().map(|b| b.sent).sum();
    let burst_garbage: u64 = burst.iter().map(|b| b.garbage).sum();
    let burst_rate = burst_sent as f64 / burst.iter().map(|b| b.secs).fold(0.0, f64::max);
    eprintln!("burst: {burst_sent} in 2 s = {burst_rate:.0}/s");
    // The game goes on after the flood too.
    let n_before = completed(&rig.sessions_dir());
    assert!(
        wait_for(Duration::from_secs(20), || completed(&rig.sessions_dir())
            > n_before),
        "no session completed after the flood: {}",
        logs(&rig.tmp.0)
    );
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let ran = started.elapsed().as_secs_f64();
    let (status, _) = term(&mut rig.daemon);
    kill(&mut sim);
    assert!(
        status.is_some_and(|s| s.success()),
        "daemon exit {status:?}: {}",
        logs(&rig.tmp.0)
    );
    let s = read_json(&rig.summary());
    let log = rig.log();

    let rate = fs.sent as f64 / fs.secs;
    eprintln!(
        "flood: sent {} ({} garbage) in {:.1} s = {:.0}/s; summary {}",
        fs.sent,
        fs.garbage,
        fs.secs,
        rate,
        brief(&s)
    );
    timing(len, rate >= 0.9 * FLOOD_RATE as f64, || {
        format!("the flood reached only {rate:.0} events/s")
    });
    // What was sent arrived (every frame written into the socket, beside
    // the simulator's own messages) and was either handled or counted.
    let received = u(&s, "messages");
    assert!(
        received >= fs.sent + burst_sent,
        "daemon received {received} of {} sent",
        fs.sent + burst_sent
    );
    assert!(
        u(&s, "bad_messages") + u(&s, "events_rejected") + u(&s, "events_dropped")
            >= fs.garbage + burst_garbage,
        "garbage not counted: {s}"
    );
    // Memory: bounded and flat.
    let max = samples.iter().map(|x| x.1).max().unwrap_or(0);
    let settled: Vec<u64> = samples
        .iter()
        .filter(|x| x.0 >= 3.0 && x.0 <= len.flood_s)
        .map(|x| x.1)
        .collect();
    let growth = settled
        .iter()
        .max()
        .unwrap_or(&0)
        .saturating_sub(*settled.first().unwrap_or(&0));
    eprintln!("flood: RSS max {max} kB, growth after 3 s {growth} kB, VmHWM {hwm} kB");
    assert!(max < 40 * 1024, "RSS {max} kB during the flood");
    assert!(
        growth < 1024,
        "RSS grew {growth} kB after the first 3 s of the flood: {samples:?}"
    );
    // Ticks kept their rate, every stats period (1 s) of the flood too.
    let ticks = u(&s, "ticks");
    timing(len, ticks as f64 >= 0.95 * ran * 10.0 - 2.0, || {
        format!("{ticks} ticks in {ran:.1} s at 10 Hz")
    });
    let per: Vec<u64> = stats_lines(&log).iter().map(|x| x.0).collect();
    assert!(per.len() as f64 >= len.flood_s - 1.0, "stats lines {per:?}");
    timing(len, per.iter().skip(1).all(|n| *n >= 9), || {
        format!("ticks per 1-s period: {per:?}")
    });
    let (p99, jmax) = jitter(&s);
    let missed = u(&s, "missed_ticks");
    timing(len, p99 < 20.0, || format!("jitter p99 {p99} ms"));
    timing(len, missed <= 2, || format!("{missed} ticks missed"));
    // The game went on: sessions that ran inside the flood completed all 8 questions.
    let mut inside = 0;
    let mut lost = 0;
    for p in session_files(&rig.sessions_dir()) {
        let f = session::read(&p).unwrap();
        let Some(Record::Start { at: a, .. }) = f.records.first() else {
            panic!("{}: no start", p.display())
        };
        let last = f.records.last().unwrap();
        if let Record::End { at: b, reason, .. } = last {
            assert!(
                reason == "completed" || reason == "stopped",
                "{}: {reason}",
                p.display()
            );
            if reason == "completed" {
                assert_eq!(
                    question_indices(&f),
                    (0..8).collect::<Vec<_>>(),
                    "{}",
                    p.display()
                );
                if *a >= flood_from && *b <= flood_to {
                    inside += 1;
                }
            }
        }
        lost += lost_records(&f, false);
    }
    assert!(
        inside >= 1 || len.flood_s < 5.0,
        "no whole session inside the flood"
    );
    assert_eq!(lost, 0);
    let p = panics(&rig.tmp.0);
    assert_eq!(p, 0);
    Row {
        name: "flood 50k ev/s",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig { inputs: fs.sent + burst_sent, faults: 0, sessions: u(&s, "sessions"), records_lost: lost, panics: p, peak_rss_kb: hwm, jitter_p99_ms: p99, jitter_max_ms: jmax, missed_ticks: missed },
        note: format!("{:.0}/s for {:.0} s + burst {:.0}/s for 2 s; dropped on a full queue {}; {} games inside", rate, fs.secs, burst_rate, u(&s, "events_dropped"), inside),
    }
}

#[test]
fn flood_of_50k_events_per_second_keeps_memory_ticks_and_the_game() {
    short(flood);
}

// ---------------------------------------------------------------- 2. shim restarts

fn shim_restarts(len: &Len) -> Row {
    let t = Instant::now();
    // One game: no second session for hours (scaled).
    let cfg = config("stats_interval_s = 5", "heartbeat_s = 0.25\nshim_timeout_s = 1.5", "start = \"immediately\"\nstart_delay_s = 0\nbetween_sessions_s = 86400\npause_timeout_s = 60", "");
    // The game must outlast the kills: about 20 s of play at scale 10, 10 s at 20.
    let scale = if len.full { 10.0 } else { 20.0 };
    let sc = scale.to_string();
    let mut rig = daemon_with("shimkill", &cfg, &["--time-scale", &sc, "--seed", "21"]);
    let pid = rig.daemon.id();
    let mut rng = Rng::seeded(2024);
    let mut sim = spawn_sim(&rig.tmp, "sim0", "healthy", scale, 100, None, false);
    assert!(
        wait_for(Duration::from_secs(15), || rig
            .log()
            .contains("session record")),
        "{}",
        logs(&rig.tmp.0)
    );
    let mut during_game = 0;
    let mut notice = Vec::new();
    for i in 1..=len.shim_kills {
        std::thread::sleep(Duration::from_secs_f64(0.3 + 0.7 * rng.f64()));
        let lost_before = rig.log().matches("robot lost: no heartbeat").count();
        let connected_before = rig.log().matches("robot connected").count();
        let in_game = !rig
            .session_files()
            .first()
            .and_then(|f| session::read(f).ok())
            .is_some_and(|f| f.complete);
        let k = Instant::now();
        kill(&mut sim);
        let noticed = wait_for(Duration::from_secs(10), || {
            rig.log().matches("robot lost: no heartbeat").count() > lost_before
        });
        let took = k.elapsed().as_secs_f64();
        assert!(
            noticed,
            "kill {i}: loss not noticed after {took:.2} s: {}",
            logs(&rig.tmp.0)
        );
        timing(len, took <= 2.0, || {
            format!("kill {i}: loss noticed after {took:.2} s")
        });
        notice.push(took);
        during_game += in_game as u32;
        sim = spawn_sim(
            &rig.tmp,
            &format!("sim{i}"),
            "healthy",
            scale,
            100 + i as u64,
            None,
            false,
        );
        assert!(
            wait_for(Duration::from_secs(10), || rig
                .log()
                .matches("robot connected")
                .count()
                > connected_before),
            "kill {i}: not reconnected: {}",
            logs(&rig.tmp.0)
        );
    }
    // The game finishes by itself.
    assert!(
        wait_for(Duration::from_secs(90), || rig
            .session_files()
            .first()
            .and_then(|f| session::read(f).ok())
            .is_some_and(|f| f.complete)),
        "the game did not end: {}",
        logs(&rig.tmp.0)
    );
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let (status, took) = term(&mut rig.daemon);
    kill(&mut sim);
    assert!(
        status.is_some_and(|s| s.success()) && took < Duration::from_secs(2),
        "exit {status:?} after {took:?}: {}",
        logs(&rig.tmp.0)
    );
    let files = rig.session_files();
    assert_eq!(files.len(), 1, "one game");
    let f = session::read(&files[0]).unwrap();
    let lost = lost_records(&f, true);
    assert_eq!(f.bad_lines, 0);
    assert_eq!(lost, 0, "{:?}", f.records);
    let reason = match f.records.last() {
        Some(Record::End { reason, .. }) => reason.clone(),
        r => panic!("last record {r:?}"),
    };
    assert!(
        reason == "completed" || reason == "robot_lost",
        "ended {reason}"
    );
    if reason == "completed" {
        assert_eq!(question_indices(&f), (0..8).collect::<Vec<_>>());
    }
    assert!(
        during_game * 4 >= len.shim_kills * 3,
        "only {during_game} of {} kills landed during the game",
        len.shim_kills
    );
    let s = read_json(&rig.summary());
    assert_eq!(u(&s, "robot_lost"), len.shim_kills as u64, "{s}");
    let p = panics(&rig.tmp.0);
    assert_eq!(p, 0, "{}", logs(&rig.tmp.0));
    let (p99, jmax) = jitter(&s);
    let worst = notice.iter().copied().fold(0.0, f64::max);
    Row {
        name: "shim SIGKILL+restart",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 0,
            faults: len.shim_kills as u64,
            sessions: 1,
            records_lost: lost,
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&s, "missed_ticks"),
        },
        note: format!(
            "{during_game} kills in the game, noticed within {worst:.2} s (worst), game {reason}"
        ),
    }
}

#[test]
fn shim_killed_and_restarted_during_one_game() {
    short(shim_restarts);
}

// ---------------------------------------------------------------- 3. a call that never replies

#[derive(Debug, Default)]
struct FakeShim {
    commands: u64,
    unanswered: u64,
    daemon_heartbeats: Vec<f64>,
    goodbyes: u64,
}

/// A shim written from `src/wire.rs` alone: hello, heartbeats every 0.25 s,
/// a reply to every command except those `never` picks, "yes" to the ready
/// question and the first vocabulary word to every question.
async fn fake_shim(
    events: String,
    commands: String,
    limit: Duration,
    never: fn(&DaemonMessage) -> bool,
) -> FakeShim {
    use zeromq::{Socket, SocketRecv, SocketSend};
    let mut push = zeromq::PushSocket::new();
    push.connect(&events).await.unwrap();
    let mut pull = zeromq::PullSocket::new();
    pull.connect(&commands).await.unwrap();
    let send = |m: ShimMessage| zeromq::ZmqMessage::from(wire::encode(&m));
    push.send(send(ShimMessage::Hello {
        protocol: wire::PROTOCOL_VERSION,
        software: "fake shim".into(),
        capabilities: vec![],
    }))
    .await
    .unwrap();
    let t0 = Instant::now();
    let mut out = FakeShim::default();
    let mut vocabulary: Vec<String> = Vec::new();
    let mut hb = tokio::time::interval(Duration::from_millis(250));
    let mut seq = 0;
    let mut last_heard = Instant::now();
    while t0.elapsed() < limit {
        tokio::select! {
            _ = hb.tick() => {
                seq += 1;
                let _ = push.send(send(ShimMessage::Heartbeat { seq, ts: wall() })).await;
                if last_heard.elapsed() > Duration::from_secs(3) && out.goodbyes > 0 {
                    break;
                }
            }
            m = pull.recv() => {
                let Ok(m) = m else { continue };
                let Some(bytes) = m.get(0) else { continue };
                let Ok(cmd) = wire::decode_daemon(bytes) else { continue };
                last_heard = Instant::now();
                match &cmd {
                    DaemonMessage::Heartbeat { .. } => out.daemon_heartbeats.push(t0.elapsed().as_secs_f64()),
                    DaemonMessage::Hello { .. } => {}
                    DaemonMessage::SetVocabulary { words, .. } => vocabulary = words.clone(),
                    _ => {}
                }
                let Some(id) = cmd.id() else { continue };
                out.commands += 1;
                if never(&cmd) {
                    out.unanswered += 1;
                    continue;
                }
                let _ = push.send(send(ShimMessage::Reply { id, ok: true, error: None, elapsed_ms: 1.0, code: None, missing: vec![] })).await;
                if let DaemonMessage::Say { meta: Some(meta), .. } = &cmd {
                    let word = match meta.stage.as_str() {
                        "ready" => Some("yes".to_string()),
                        "question" => vocabulary.first().cloned(),
                        "goodbye" => { out.goodbyes += 1; None }
                        _ => None,
                    };
                    if let Some(w) = word {
                        tokio::time::sleep(Duration::from_millis(20)).await;
                        let v = rmpv::Value::Array(vec![w.into(), 0.9.into()]);
                        let _ = push.send(send(ShimMessage::Event { key: "WordRecognized".into(), value: v, ts: wall() })).await;
                    }
                }
            }
        }
    }
    out
}

fn never_replied(cmd: &DaemonMessage) -> bool {
    match cmd {
        DaemonMessage::Animate { .. } => true,
        DaemonMessage::Say { meta: Some(m), .. } => m.stage == "feedback",
        _ => false,
    }
}

fn hung_calls(len: &Len) -> Row {
    let t = Instant::now();
    let cfg = config(
        "stats_interval_s = 1",
        "heartbeat_s = 0.25\nshim_timeout_s = 1.5",
        QUICK_SESSIONS,
        "command_timeout_s = 2",
    );
    // command_timeout_s 2 at time scale 4: 0.5 s real.
    let mut rig = daemon_with(
        "hang",
        &cfg,
        &[
            "--time-scale",
            "4",
            "--sessions",
            "1",
            "--seed",
            "3",
            "--language",
            "en",
        ],
    );
    let pid = rig.daemon.id();
    let (ev, cmd) = (rig.events(), rig.commands());
    let shim = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(fake_shim(ev, cmd, Duration::from_secs(60), never_replied))
    });
    let mut hwm = 0;
    while !shim.is_finished() && rig.daemon.try_wait().ok().flatten().is_none() {
        hwm = hwm.max(proc_status_kb(pid, "VmHWM").unwrap_or(0));
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(60));
    let fake = shim.join().unwrap();
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}: {}",
        logs(&rig.tmp.0)
    );
    let s = read_json(&rig.summary());
    eprintln!(
        "hung calls: {} commands, {} unanswered, {} daemon heartbeats\n{}",
        fake.commands,
        fake.unanswered,
        fake.daemon_heartbeats.len(),
        brief(&s)
    );
    let f = session::read(&rig.session_files()[0]).unwrap();
    assert!(f.complete, "{:?}", f.records);
    assert!(matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "completed"));
    assert_eq!(question_indices(&f), (0..8).collect::<Vec<_>>());
    // Every feedback utterance timed out, and the game moved on.
    assert!(u(&s, "command_timeouts") >= 8, "{s}");
    assert!(fake.unanswered >= 8);
    assert_eq!(
        u(&s, "robot_lost"),
        0,
        "the heartbeats kept the link up: {s}"
    );
    // The loop went on: heartbeats at their period the whole time, no missed tick.
    let gaps: Vec<f64> = fake
        .daemon_heartbeats
        .windows(2)
        .map(|w| w[1] - w[0])
        .collect();
    let worst = gaps.iter().copied().fold(0.0, f64::max);
    assert!(gaps.len() >= 10, "{} daemon heartbeats", gaps.len());
    timing(len, worst < 0.6, || {
        format!(
            "daemon heartbeat gaps: worst {worst:.3} s of {}",
            gaps.len()
        )
    });
    let missed = u(&s, "missed_ticks");
    timing(len, missed <= 1, || format!("{missed} ticks missed: {s}"));
    let (p99, jmax) = jitter(&s);
    let p = panics(&rig.tmp.0);
    assert_eq!(p, 0);
    Row {
        name: "robot call never replies",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: fake.commands,
            faults: fake.unanswered,
            sessions: 1,
            records_lost: lost_records(&f, true),
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: missed,
        },
        note: format!(
            "{} commands unanswered, {} timeouts, heartbeat gap <= {worst:.2} s",
            fake.unanswered,
            u(&s, "command_timeouts")
        ),
    }
}

#[test]
fn a_robot_call_that_never_replies_times_out_and_the_game_moves_on() {
    short(hung_calls);
}

// ---------------------------------------------------------------- 4. read-only or full state directory

/// Games the daemon saw through ("session ended" lines), and lines of the
/// sim's transcript (the commands the robot got).
fn games(tmp: &Tmp) -> (usize, usize) {
    let log = std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    let out = std::fs::read_to_string(tmp.path("sim.out")).unwrap_or_default();
    (log.matches("session ended").count(), out.lines().count())
}

fn completed(dir: &Path) -> usize {
    session_files(dir)
        .iter()
        .filter(|p| session::read(p).is_ok_and(|f| f.complete))
        .count()
}

fn state_faults(_len: &Len) -> Row {
    let t = Instant::now();
    let mut faults = 0u64;
    let mut sessions = 0u64;
    let mut hwm = 0;
    let mut notes = Vec::new();
    // tmpfs mounts need root (and a container that allows them).
    let root = is_root() && {
        let probe = Tmp::new("mount-probe");
        let m = Mount::tmpfs(&probe.path("m"), "64k");
        let ok = m.is_some();
        drop(m);
        ok
    };
    let cfg = config("", "", QUICK_SESSIONS, "");

    // a) Unusable from the start: the daemon refuses to start (exit 2,
    // one line naming the directory), binds nothing and touches nothing,
    // rather than running sessions that are never recorded.
    let refused = |tmp: &Tmp, state: &Path, why: &str| {
        let (code, err) = run_limited(
            &[
                "run",
                "--state-dir",
                state.to_str().unwrap(),
                "--runtime-dir",
                tmp.path("run").to_str().unwrap(),
                "--qtable-dir",
                tmp.path("qtables").to_str().unwrap(),
            ],
            &[],
            Duration::from_secs(20),
        );
        assert_eq!(code, Some(2), "state directory {why}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(
            err.contains(&format!("directory {}", state.display()))
                && err.contains("sessions would not be recorded"),
            "{why}: {err}"
        );
        assert!(
            !tmp.path("run/events.sock").exists(),
            "{why}: a socket was bound"
        );
        err
    };
    {
        let tmp = Tmp::new("stbad");
        install_qtables(&tmp);
        std::fs::write(tmp.path("afile"), "notes\n").unwrap();
        let err = refused(&tmp, &tmp.path("afile"), "a regular file");
        assert!(err.contains("not a directory"), "{err}");
        refused(&tmp, &tmp.path("afile/state"), "under a regular file");
        assert_eq!(std::fs::read(tmp.path("afile")).unwrap(), b"notes\n");
        faults += 2;
        notes.push("a file / under a file at start: refused (exit 2)");
    }
    if root {
        // Read-only (root: a read-only tmpfs; a session file already there).
        let tmp = Tmp::new("rostart");
        install_qtables(&tmp);
        let m = Mount::tmpfs(&tmp.path("state"), "1m").expect("mount tmpfs");
        std::fs::create_dir_all(tmp.path("state/sessions")).unwrap();
        let old = tmp.path("state/sessions/20200101T000000Z-001.jsonl");
        std::fs::write(&old, "{\"type\":\"start\"}\n").unwrap();
        let before = sha(&old);
        m.remount("ro");
        let err = refused(&tmp, &tmp.path("state"), "read-only");
        assert!(err.contains("Read-only file system"), "{err}");
        assert_eq!(sha(&old), before, "a file already written was changed");
        faults += 1;
        notes.push("ro at start: refused (exit 2)");
        drop(m);
    } else {
        // Without root, a directory this user cannot write in.
        use std::os::unix::fs::PermissionsExt;
        let tmp = Tmp::new("rostart");
        install_qtables(&tmp);
        std::fs::create_dir_all(tmp.path("state")).unwrap();
        std::fs::set_permissions(tmp.path("state"), std::fs::Permissions::from_mode(0o500))
            .unwrap();
        refused(&tmp, &tmp.path("state"), "not writable");
        std::fs::set_permissions(tmp.path("state"), std::fs::Permissions::from_mode(0o700))
            .unwrap();
        faults += 1;
        notes.push("unwritable at start: refused (exit 2)");
    }

    // b) Read-only mid-run, then writable again.
    {
        let tmp = Tmp::new("romid");
        install_qtables(&tmp);
        let m = if root {
            Some(Mount::tmpfs(&tmp.path("state"), "1m").expect("mount tmpfs"))
        } else {
            None
        };
        let mut d = spawn_daemon(
            &tmp,
            &cfg,
            &["--time-scale", "100", "--seed", "2"],
            "daemon.log",
        );
        let dir = tmp.path("state/sessions");
        let mut sim = spawn_sim(&tmp, "sim", "healthy", 100.0, 2, None, true);
        assert!(
            wait_for(Duration::from_secs(30), || completed(&dir) >= 1),
            "{}",
            logs(&tmp.0)
        );
        let written = session_files(&dir);
        let before: Vec<Vec<u8>> = written.iter().map(|p| sha(p)).collect();
        match &m {
            Some(m) => m.remount("ro"),
            None => {
                use std::os::unix::fs::PermissionsExt;
                std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o500)).unwrap();
            }
        }
        let (g0, c0) = games(&tmp);
        // Two whole games while read-only: the robot plays them.
        assert!(
            wait_for(Duration::from_secs(30), || games(&tmp).0 >= g0 + 2),
            "no game while read-only: {}",
            logs(&tmp.0)
        );
        assert!(
            games(&tmp).1 > c0 + 20,
            "the robot got no commands while read-only"
        );
        let log = std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
        assert!(
            log.contains("cannot create session file")
                || log.contains("cannot write session record"),
            "no error logged: {log}"
        );
        match &m {
            Some(m) => m.remount("rw"),
            None => {
                use std::os::unix::fs::PermissionsExt;
                std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
            }
        }
        let done = completed(&dir);
        assert!(
            wait_for(Duration::from_secs(30), || completed(&dir) > done),
            "no record after the directory came back: {}",
            logs(&tmp.0)
        );
        hwm = hwm.max(proc_status_kb(d.id(), "VmHWM").unwrap_or(0));
        let (dst, _) = term(&mut d);
        kill(&mut sim);
        assert!(dst.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
        for (p, b) in written.iter().zip(&before) {
            assert_eq!(&sha(p), b, "{} changed", p.display());
        }
        for p in session_files(&dir) {
            read_back(&p);
        }
        sessions += u(&read_json(&tmp.path("summary.json")), "sessions");
        faults += 1;
        notes.push(if root {
            "ro mid-run (remount)"
        } else {
            "ro mid-run (chmod)"
        });
    }

    // c) Full mid-session (root: a small tmpfs filled up), then space again.
    if root {
        let tmp = Tmp::new("full");
        install_qtables(&tmp);
        let m = Mount::tmpfs(&tmp.path("state"), "256k").expect("mount tmpfs");
        let mut d = spawn_daemon(
            &tmp,
            &cfg,
            &["--time-scale", "50", "--seed", "3"],
            "daemon.log",
        );
        let dir = tmp.path("state/sessions");
        let mut sim = spawn_sim(&tmp, "sim", "healthy", 50.0, 3, None, true);
        assert!(
            wait_for(Duration::from_secs(60), || completed(&dir) >= 1),
            "{}",
            logs(&tmp.0)
        );
        let first = session_files(&dir);
        let before: Vec<Vec<u8>> = first.iter().map(|p| sha(p)).collect();
        // Fill the disk once the next session has written a question.
        assert!(
            wait_for(Duration::from_secs(30), || session_files(&dir)
                .iter()
                .filter_map(|p| session::read(p).ok())
                .any(|f| !f.complete && !question_indices(&f).is_empty())),
            "{}",
            logs(&tmp.0)
        );
        let filler = tmp.path("state/filler");
        fill(&filler);
        let errors = |tmp: &Tmp| {
            std::fs::read_to_string(tmp.path("daemon.log"))
                .unwrap_or_default()
                .matches("cannot write session record")
                .count()
        };
        assert!(
            wait_for(Duration::from_secs(30), || errors(&tmp) >= 2),
            "no write error on a full disk: {}",
            logs(&tmp.0)
        );
        let (g0, c0) = games(&tmp);
        assert!(
            wait_for(Duration::from_secs(30), || games(&tmp).0 > g0),
            "the game stopped on a full disk: {}",
            logs(&tmp.0)
        );
        assert!(
            games(&tmp).1 > c0,
            "the robot got no commands on a full disk"
        );
        std::fs::remove_file(&filler).unwrap();
        let done = completed(&dir);
        assert!(
            wait_for(Duration::from_secs(30), || completed(&dir) > done),
            "no record after space came back: {}",
            logs(&tmp.0)
        );
        hwm = hwm.max(proc_status_kb(d.id(), "VmHWM").unwrap_or(0));
        let (dst, _) = term(&mut d);
        kill(&mut sim);
        assert!(dst.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
        for (p, b) in first.iter().zip(&before) {
            assert_eq!(&sha(p), b, "{} changed", p.display());
        }
        // Files written across the full disk hold whole records only.
        for p in session_files(&dir) {
            let text = std::fs::read_to_string(&p).unwrap();
            for l in text.lines() {
                assert!(
                    serde_json::from_str::<Record>(l).is_ok(),
                    "{}: damaged line {l:?}",
                    p.display()
                );
            }
        }
        sessions += u(&read_json(&tmp.path("summary.json")), "sessions");
        faults += 1;
        notes.push("full mid-session");
        drop(m);
    } else {
        notes.push("full: skipped (needs root and tmpfs mounts)");
    }
    Row {
        name: "state dir ro / full",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 0,
            faults,
            sessions,
            records_lost: 0,
            panics: 0,
            peak_rss_kb: hwm,
            ..Fig::default()
        },
        note: notes.join(", ") + "; old files byte-identical",
    }
}

#[test]
fn a_read_only_or_full_state_directory_is_logged_and_the_sessions_go_on() {
    short(state_faults);
}

// ---------------------------------------------------------------- 5. Q-table replacements

#[derive(Debug, Clone, Copy, PartialEq)]
enum Write {
    InPlace,
    Rename,
    /// In place, keeping the old modification time (as `cp -p`, `rsync -t` may).
    KeepMtime,
}

fn qtable_swaps(len: &Len) -> Row {
    let t = Instant::now();
    let poll = 0.05;
    let cfg = config(
        &format!("rate_hz = 20\nqtable_poll_s = {poll}\nstats_interval_s = 1"),
        "",
        QUICK_SESSIONS,
        "",
    );
    let mut rig = daemon_with(
        "qswaps",
        &cfg,
        &["--time-scale", "50", "--seed", "9", "--profile", "healthy"],
    );
    let pid = rig.daemon.id();
    let mut sim = spawn_sim(&rig.tmp, "sim", "healthy", 50.0, 9, None, false);
    let target = rig.qtables().join("healthy.qtable");
    let beside = rig.qtables().join(".healthy.qtable.new");
    let original = QTable::load(&target).unwrap();
    let mut valid: std::collections::BTreeMap<String, Action> = std::collections::BTreeMap::new();
    let mut rng = Rng::seeded(6);
    assert!(
        wait_for(Duration::from_secs(15), || rig
            .log()
            .contains("session record")),
        "{}",
        logs(&rig.tmp.0)
    );
    // (crc if valid, seconds in place, how written)
    let mut history: Vec<(Option<String>, f64, Write, &'static str)> = Vec::new();
    let mut last_write = Instant::now();
    let mut kinds: std::collections::BTreeMap<&'static str, u64> = Default::default();
    for i in 0..len.qtable_swaps {
        let base = always(
            Action::from_index(rng.below(3) as usize).unwrap(),
            1000 + i as u64,
        );
        let good = base.to_bytes();
        let (bytes, crc, kind): (Vec<u8>, Option<String>, &'static str) = match rng.below(10) {
            0..=2 => {
                let crc = format!("{:08x}", base.checksum());
                let a = base.greedy(State::from_index(0).unwrap());
                valid.insert(crc.clone(), a);
                (good, Some(crc), "valid")
            }
            3 => {
                let n = rng.below(good.len() as u32) as usize;
                (good[..n].to_vec(), None, "truncated")
            }
            4 | 5 => {
                let mut b = good.clone();
                let bit = rng.below(b.len() as u32 * 8) as usize;
                b[bit / 8] ^= 1 << (bit % 8);
                (b, None, "bit flip")
            }
            6 => {
                let mut b = good.clone();
                b[rng.below(4) as usize] ^= 0x20;
                (b, None, "wrong magic")
            }
            7 => {
                let mut schema = Schema::current();
                match rng.below(3) {
                    0 => schema.dimensions[0].labels.push("down".into()),
                    1 => schema.actions.reverse(),
                    _ => schema.dimensions.swap(0, 1),
                }
                (
                    frame(
                        1,
                        &Payload {
                            schema,
                            provenance: base.provenance.clone(),
                            values: base.values().to_vec(),
                        },
                    ),
                    None,
                    "schema mismatch",
                )
            }
            8 => {
                let mut values = base.values().to_vec();
                let k = rng.below(values.len() as u32) as usize;
                values[k] = if rng.chance(0.5) {
                    f32::NAN
                } else {
                    f32::INFINITY
                };
                (
                    frame(
                        1,
                        &Payload {
                            schema: Schema::current(),
                            provenance: base.provenance.clone(),
                            values,
                        },
                    ),
                    None,
                    "non-finite",
                )
            }
            _ => match rng.below(3) {
                0 => (
                    frame(
                        2,
                        &Payload {
                            schema: Schema::current(),
                            provenance: base.provenance.clone(),
                            values: base.values().to_vec(),
                        },
                    ),
                    None,
                    "version 2",
                ),
                1 => {
                    let mut b = good.clone();
                    b.extend_from_slice(b"junk");
                    (b, None, "trailing bytes")
                }
                _ => (Vec::new(), None, "empty"),
            },
        };
        *kinds.entry(kind).or_default() += 1;
        let how = match rng.below(3) {
            0 => Write::InPlace,
            1 => Write::Rename,
            _ => Write::KeepMtime,
        };
        if let Some(h) = history.last_mut() {
            h.1 = last_write.elapsed().as_secs_f64();
        }
        let old_mtime = std::fs::metadata(&target).and_then(|m| m.modified()).ok();
        match how {
            Write::InPlace | Write::KeepMtime => {
                std::fs::write(&target, &bytes).unwrap();
                if how == Write::KeepMtime {
                    if let Some(m) = old_mtime {
                        let f = std::fs::OpenOptions::new()
                            .write(true)
                            .open(&target)
                            .unwrap();
                        f.set_modified(m).unwrap();
                    }
                }
            }
            Write::Rename => {
                std::fs::write(&beside, &bytes).unwrap();
                std::fs::rename(&beside, &target).unwrap();
            }
        }
        last_write = Instant::now();
        history.push((crc, f64::INFINITY, how, kind));
        // Random moments: mostly shorter than a poll, sometimes several.
        let wait = match rng.below(4) {
            0 => 0.0,
            1 => rng.f64() * poll,
            2 => rng.f64() * 3.0 * poll,
            _ => 2.0 * poll + rng.f64() * 4.0 * poll,
        };
        std::thread::sleep(Duration::from_secs_f64(wait));
    }
    // The last one stays.
    std::thread::sleep(Duration::from_secs_f64(10.0 * poll));
    if let Some(h) = history.last_mut() {
        h.1 = last_write.elapsed().as_secs_f64();
    }
    // Let a session finish after the last swap.
    let n = completed(&rig.sessions_dir());
    assert!(
        wait_for(Duration::from_secs(30), || completed(&rig.sessions_dir())
            > n),
        "{}",
        logs(&rig.tmp.0)
    );
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let (status, _) = term(&mut rig.daemon);
    kill(&mut sim);
    assert!(status.is_some_and(|s| s.success()), "{}", logs(&rig.tmp.0));
    let log = rig.log();
    let s = read_json(&rig.summary());
    let orig = format!("{:08x}", original.checksum());
    // No invalid table was ever used.
    let loaded: Vec<String> = log
        .lines()
        .filter(|l| l.contains("loaded new Q-table"))
        .filter_map(|l| l.split("(crc32 ").nth(1))
        .map(|r| r[..8].to_string())
        .collect();
    for c in &loaded {
        assert!(
            valid.contains_key(c),
            "loaded {c}, not one of the valid tables"
        );
    }
    let mut questions = 0;
    let mut lost = 0;
    for p in rig.session_files() {
        let f = session::read(&p).unwrap();
        lost += lost_records(&f, false);
        for r in &f.records {
            if let Record::Question {
                qtable_crc32,
                action,
                state,
                ..
            } = r
            {
                questions += 1;
                if *qtable_crc32 == orig {
                    let st = State::from_index(state.index).unwrap();
                    assert_eq!(action, original.greedy(st).label());
                } else {
                    let a = valid.get(qtable_crc32).unwrap_or_else(|| {
                        panic!(
                            "{}: a decision used table {qtable_crc32}, not a valid one",
                            p.display()
                        )
                    });
                    assert_eq!(action, a.label(), "decision with {qtable_crc32}");
                }
            }
        }
    }
    // Every valid one that stayed two poll intervals was loaded. The
    // polls run on ticks, so a loaded machine makes them as late as the
    // ticks were (the daemon's own measure of that is its jitter).
    let late = jitter(&s).1 / 1e3;
    let mut missed_valid = Vec::new();
    let mut stayed = 0;
    for (crc, secs, how, _) in &history {
        if let Some(c) = crc {
            if *secs >= 2.0 * poll + 0.02 {
                stayed += 1;
                if !loaded.contains(c) && *secs >= 2.0 * poll + 0.02 + late {
                    missed_valid.push((c.clone(), *secs, *how));
                }
            }
        }
    }
    assert!(
        missed_valid.is_empty(),
        "valid tables in place >= 2 polls but never loaded: {missed_valid:?}"
    );
    assert!(
        stayed >= (len.qtable_swaps / 20) as usize,
        "only {stayed} valid tables stayed"
    );
    let missed = u(&s, "missed_ticks");
    timing(len, missed <= 1, || format!("{missed} ticks missed: {s}"));
    assert!(questions >= 8);
    let p = panics(&rig.tmp.0);
    assert_eq!(p, 0);
    let (p99, jmax) = jitter(&s);
    eprintln!(
        "qtable swaps: {kinds:?}, {} loaded, {} refused, {stayed} valid stayed",
        u(&s, "qtables_loaded"),
        u(&s, "qtables_refused")
    );
    Row {
        name: "Q-table replaced",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig { inputs: len.qtable_swaps as u64, faults: len.qtable_swaps as u64 - valid.len() as u64, sessions: u(&s, "sessions"), records_lost: lost, panics: p, peak_rss_kb: hwm, jitter_p99_ms: p99, jitter_max_ms: jmax, missed_ticks: missed },
        note: format!("{} valid ({stayed} stayed, all loaded), {} refused, {questions} decisions all on valid tables", valid.len(), u(&s, "qtables_refused")),
    }
}

#[test]
fn q_table_replaced_by_broken_and_valid_copies() {
    short(qtable_swaps);
}

// ---------------------------------------------------------------- 6. kill -9 and SIGTERM

fn daemon_kills(len: &Len) -> Row {
    let t = Instant::now();
    let tmp = Tmp::new("kill9");
    install_qtables(&tmp);
    let cfg = config("", "", QUICK_SESSIONS, "");
    let mut rng = Rng::seeded(99);
    let dir = tmp.path("state/sessions");
    let mut hwm = 0;
    let mut torn = 0;
    let mut sessions = 0;
    for i in 0..len.daemon_kills {
        let mut d = spawn_daemon(
            &tmp,
            &cfg,
            &["--time-scale", "50", "--seed", &i.to_string()],
            &format!("d{i}.log"),
        );
        let mut sim = spawn_sim(
            &tmp,
            &format!("s{i}"),
            "healthy",
            50.0,
            i as u64,
            None,
            false,
        );
        std::thread::sleep(Duration::from_secs_f64(0.3 + 4.0 * rng.f64()));
        hwm = hwm.max(proc_status_kb(d.id(), "VmHWM").unwrap_or(0));
        kill(&mut d);
        kill(&mut sim);
    }
    let mut exit_times = Vec::new();
    for i in 0..len.daemon_terms {
        let before: std::collections::BTreeSet<PathBuf> = session_files(&dir).into_iter().collect();
        let mut d = spawn_daemon(
            &tmp,
            &cfg,
            &["--time-scale", "50", "--seed", &(100 + i).to_string()],
            &format!("t{i}.log"),
        );
        let mut sim = spawn_sim(
            &tmp,
            &format!("st{i}"),
            "healthy",
            50.0,
            100 + i as u64,
            None,
            false,
        );
        assert!(
            wait_for(Duration::from_secs(15), || session_files(&dir).len()
                > before.len()),
            "{}",
            logs(&tmp.0)
        );
        std::thread::sleep(Duration::from_secs_f64(0.2 + 3.0 * rng.f64()));
        hwm = hwm.max(proc_status_kb(d.id(), "VmHWM").unwrap_or(0));
        let (status, took) = term(&mut d);
        kill(&mut sim);
        assert!(
            status.is_some_and(|s| s.success()),
            "SIGTERM {i}: exit {status:?}: {}",
            logs(&tmp.0)
        );
        assert!(took < Duration::from_secs(2), "SIGTERM {i}: took {took:?}");
        exit_times.push(took.as_secs_f64());
        for p in session_files(&dir)
            .into_iter()
            .filter(|p| !before.contains(p))
        {
            let (f, t) = read_back(&p);
            assert!(
                !t && f.complete,
                "{}: not complete after SIGTERM",
                p.display()
            );
            assert_eq!(lost_records(&f, true), 0, "{}", p.display());
            sessions += 1;
        }
    }
    // Every session file reads back up to its last full record.
    let mut lost = 0;
    let files = session_files(&dir);
    for p in &files {
        let (f, t) = read_back(p);
        torn += t as u64;
        lost += lost_records(&f, false) - t as u64;
    }
    // Every session the daemons started has its own file.
    let all = logs_text(&tmp.0);
    let started = all.matches("session record ").count();
    assert_eq!(started, files.len(), "session starts vs files");
    assert!(
        !all.contains("cannot create session file"),
        "a session went unrecorded: {}",
        all.lines()
            .filter(|l| l.contains("cannot create"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    let p = panics(&tmp.0);
    assert_eq!(p, 0);
    assert_eq!(lost, 0);
    let worst = exit_times.iter().copied().fold(0.0, f64::max);
    Row {
        name: "daemon SIGKILL/SIGTERM",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig { inputs: 0, faults: (len.daemon_kills + len.daemon_terms) as u64, sessions: files.len() as u64, records_lost: lost, panics: p, peak_rss_kb: hwm, ..Fig::default() },
        note: format!("{} kill -9, {} SIGTERM (exit <= {worst:.2} s); {} files, {torn} torn last line(s), {sessions} complete after SIGTERM", len.daemon_kills, len.daemon_terms, files.len()),
    }
}

fn logs_text(dir: &Path) -> String {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .collect();
    v.sort();
    v.iter()
        .map(|p| std::fs::read_to_string(p).unwrap_or_default())
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn kill_9_at_random_moments_leaves_readable_files_and_sigterm_complete_ones() {
    short(daemon_kills);
}

// ---------------------------------------------------------------- 7. soak

fn soak(len: &Len) -> Row {
    let t = Instant::now();
    let n = len.soak_sessions;
    let cfg = config(
        "rate_hz = 100\nstats_interval_s = 1",
        "",
        QUICK_SESSIONS,
        "",
    );
    let mut rig = daemon_with(
        "soak",
        &cfg,
        &[
            "--time-scale",
            "1000",
            "--sessions",
            &n.to_string(),
            "--seed",
            "1",
        ],
    );
    let pid = rig.daemon.id();
    let mut sim = spawn_sim(&rig.tmp, "sim", "healthy", 1000.0, 1, None, false);
    let dir = rig.sessions_dir();
    let count = || std::fs::read_dir(&dir).map(|rd| rd.count()).unwrap_or(0) as u64;
    assert!(
        wait_for(Duration::from_secs(60), || count() > 10),
        "{}",
        logs(&rig.tmp.0)
    );
    let (rss10, fd10) = (
        proc_status_kb(pid, "VmRSS").unwrap_or(0),
        fd_count(pid).unwrap_or(0),
    );
    let mut rss_max = rss10;
    let limit = Duration::from_secs_f64(60.0 + n as f64 * 1.0);
    let t0 = Instant::now();
    while count() < n && t0.elapsed() < limit {
        rss_max = rss_max.max(proc_status_kb(pid, "VmRSS").unwrap_or(0));
        std::thread::sleep(Duration::from_millis(200));
    }
    let (rss_end, fd_end) = (
        proc_status_kb(pid, "VmRSS").unwrap_or(0),
        fd_count(pid).unwrap_or(0),
    );
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(60));
    kill(&mut sim);
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}: {}",
        logs(&rig.tmp.0)
    );
    let s = read_json(&rig.summary());
    let log = rig.log();
    eprintln!("soak: RSS {rss10} kB at session 10, {rss_end} kB at {n}, max {rss_max} kB, VmHWM {hwm} kB; fds {fd10} -> {fd_end}\n{}", brief(&s));
    assert_eq!(u(&s, "sessions"), n);
    // Memory and descriptors flat: 1 MB over 990 sessions, scaled for fewer.
    let allowed = if len.full { 1024 } else { 512 };
    assert!(
        rss_end <= rss10 + allowed,
        "RSS grew {} kB between session 10 and {n}",
        rss_end as i64 - rss10 as i64
    );
    assert!(fd_end <= fd10 + 1, "file descriptors {fd10} -> {fd_end}");
    // Queues did not grow: nothing dropped anywhere.
    assert_eq!(u(&s, "events_dropped"), 0, "{s}");
    assert_eq!(u(&s, "record_errors"), 0, "{s}");
    assert_eq!(u(&s, "records_dropped"), 0, "{s}");
    let last = log
        .lines()
        .rev()
        .find(|l| l.contains("exit ("))
        .unwrap_or("");
    assert!(
        last.contains("dropped 0)"),
        "outbound commands dropped: {last}"
    );
    // Jitter unchanged: the per-second stats early and late.
    let st = stats_lines(&log);
    assert!(st.len() >= 8, "stats lines {st:?}");
    let k = (st.len() / 4).clamp(3, 20);
    let mut early: Vec<f64> = st[1..1 + k].iter().map(|x| x.1).collect();
    let mut late: Vec<f64> = st[st.len() - 1 - k..st.len() - 1]
        .iter()
        .map(|x| x.1)
        .collect();
    let (e, l) = (median(&mut early), median(&mut late));
    eprintln!("soak: jitter p99 early {e:.3} ms, late {l:.3} ms");
    timing(len, l <= 2.0 * e + 0.5, || {
        format!("jitter p99 grew from {e:.3} ms to {l:.3} ms")
    });
    let files = rig.session_files();
    assert_eq!(files.len() as u64, n);
    let mut lost = 0;
    for p in &files {
        let f = session::read(p).unwrap();
        assert!(f.complete, "{}", p.display());
        assert_eq!(question_indices(&f).len(), 8, "{}", p.display());
        lost += lost_records(&f, true);
    }
    assert_eq!(lost, 0);
    let p = panics(&rig.tmp.0);
    assert_eq!(p, 0);
    let (p99, jmax) = jitter(&s);
    Row {
        name: "soak",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 0,
            faults: 0,
            sessions: n,
            records_lost: lost,
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&s, "missed_ticks"),
        },
        note: format!(
            "RSS {:+} kB (s10 -> s{n}), fds {fd10} -> {fd_end}, p99 early {e:.2} late {l:.2} ms",
            rss_end as i64 - rss10 as i64
        ),
    }
}

#[test]
fn soak_many_sessions_in_one_daemon_run() {
    short(soak);
}

// ---------------------------------------------------------------- 8. security

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn run_out(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(bin()).args(args).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Runs `sar-adapt ARGS` (with `env`), killed after `limit`: the exit code
/// (`None` when it had to be killed) and stderr.
fn run_limited(args: &[&str], env: &[(&str, &str)], limit: Duration) -> (Option<i32>, String) {
    run_io(args, env, std::process::Stdio::null(), limit)
}

/// [`run_limited`] with a chosen stdout.
fn run_io(
    args: &[&str],
    env: &[(&str, &str)],
    stdout: std::process::Stdio,
    limit: Duration,
) -> (Option<i32>, String) {
    let err = tempfile_path("stderr");
    let mut c = Command::new(bin());
    c.args(args)
        .envs(env.iter().copied())
        .stdin(std::process::Stdio::null())
        .stdout(stdout)
        .stderr(std::fs::File::create(&err).unwrap());
    let mut child = c.spawn().unwrap();
    let st = wait_exit(&mut child, limit);
    let text = std::fs::read_to_string(&err).unwrap_or_default();
    let _ = std::fs::remove_file(&err);
    (st.and_then(|s| s.code()), text)
}

/// A fresh path in the temporary directory.
fn tempfile_path(tag: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    std::env::temp_dir().join(format!(
        "sar-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
}

/// Default sockets: ipc in a 0700 runtime directory, the sockets 0600.
fn security_sockets() -> u64 {
    let tmp = Tmp::new("sec-ipc");
    // A runtime directory that exists with loose permissions is tightened.
    std::fs::create_dir_all(tmp.path("xdg/sar-adapt")).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(
            tmp.path("xdg/sar-adapt"),
            std::fs::Permissions::from_mode(0o755),
        )
        .unwrap();
    }
    let mut d = Command::new(bin())
        .args(["run", "--state-dir", tmp.path("state").to_str().unwrap()])
        .env("XDG_RUNTIME_DIR", tmp.path("xdg"))
        .env_remove("RUNTIME_DIRECTORY")
        .stderr(std::fs::File::create(tmp.path("d.log")).unwrap())
        .spawn()
        .unwrap();
    let sock = tmp.path("xdg/sar-adapt/events.sock");
    assert!(wait_for(Duration::from_secs(10), || sock.exists()
        && tmp.path("xdg/sar-adapt/commands.sock").exists()));
    std::thread::sleep(Duration::from_millis(100));
    let run = tmp.path("xdg/sar-adapt");
    assert_eq!(mode(&run), 0o700, "runtime directory");
    for s in ["events.sock", "commands.sock"] {
        let m = mode(&run.join(s));
        assert_eq!(m & 0o077, 0, "{s} mode {m:o}");
    }
    assert_eq!(mode(&tmp.path("state")), 0o700, "state directory");
    let (st, _) = term(&mut d);
    let log = std::fs::read_to_string(tmp.path("d.log")).unwrap();
    assert!(st.is_some_and(|s| s.success()), "{log}");
    let listening = log.lines().find(|l| l.contains("listening:")).unwrap_or("");
    assert_eq!(listening.matches("ipc://").count(), 2, "{listening}");
    assert!(!log.contains("remote"), "{log}");
    // The sockets are removed at exit.
    assert!(!sock.exists());
    4
}

/// Non-loopback tcp: refused with one line and exit 2, unless allow_remote,
/// and then a warning at start.
fn security_tcp() -> u64 {
    let tmp = Tmp::new("sec-tcp");
    let mut tried = 0;
    for (file, flag) in [
        (
            format!("[endpoints]\nevents = \"tcp://0.0.0.0:{}\"\n", free_port()),
            None,
        ),
        (
            "[endpoints]\ncommands = \"tcp://[::]:5999\"\n".to_string(),
            None,
        ),
        (String::new(), Some("tcp://192.0.2.7:5555")),
    ] {
        let cfg = tmp.path("c.toml");
        std::fs::write(&cfg, &file).unwrap();
        let (state, run) = (tmp.path("state"), tmp.path("run"));
        let mut args = vec![
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--state-dir",
            state.to_str().unwrap(),
            "--runtime-dir",
            run.to_str().unwrap(),
        ];
        if let Some(f) = flag {
            args.extend(["--events", f]);
        }
        let (code, err) = run_out(&args);
        assert_eq!(code, Some(2), "{file:?} {flag:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains("allow_remote"), "{err}");
        tried += 1;
    }
    // Loopback tcp needs no permission and logs no warning.
    let (pe, pc) = (free_port(), free_port());
    for (allow, host) in [(false, "127.0.0.1"), (true, "0.0.0.0")] {
        let cfg = tmp.path("c.toml");
        std::fs::write(&cfg, format!("[endpoints]\nallow_remote = {allow}\nevents = \"tcp://{host}:{pe}\"\ncommands = \"tcp://{host}:{pc}\"\n")).unwrap();
        let log = tmp.path(&format!("{allow}.log"));
        let mut d = Command::new(bin())
            .args([
                "run",
                "--config",
                cfg.to_str().unwrap(),
                "--state-dir",
                tmp.path("state").to_str().unwrap(),
                "--runtime-dir",
                tmp.path("run").to_str().unwrap(),
            ])
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        assert!(
            wait_for(Duration::from_secs(10), || std::fs::read_to_string(&log)
                .unwrap_or_default()
                .contains("listening:")),
            "{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        let (st, _) = term(&mut d);
        let text = std::fs::read_to_string(&log).unwrap();
        assert!(st.is_some_and(|s| s.success()), "{text}");
        let warnings = text
            .lines()
            .filter(|l| l.contains("WARN") && l.contains("accepts remote peers"))
            .count();
        assert_eq!(warnings, if allow { 2 } else { 0 }, "{text}");
        tried += 1;
    }
    tried
}

fn walk(v: &serde_json::Value, path: &str, bad: &mut Vec<String>) {
    match v {
        serde_json::Value::Array(a) => {
            if a.len() > 16 {
                bad.push(format!("{path}: array of {}", a.len()));
            }
            for (i, x) in a.iter().enumerate() {
                walk(x, &format!("{path}[{i}]"), bad);
            }
        }
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let lk = k.to_lowercase();
                let words: Vec<&str> = lk.split(|c: char| !c.is_ascii_alphanumeric()).collect();
                if ["raw", "audio", "name", "image", "wav", "stream", "frames"]
                    .iter()
                    .any(|w| lk.contains(w))
                    || [
                        "person",
                        "people",
                        "face",
                        "faces",
                        "yaw",
                        "pitch",
                        "direction",
                        "angles",
                    ]
                    .iter()
                    .any(|w| words.contains(w))
                {
                    bad.push(format!("{path}.{k}: field"));
                }
                walk(x, &format!("{path}.{k}"), bad);
            }
        }
        serde_json::Value::String(s) if s.len() > 256 => {
            bad.push(format!("{path}: string of {} bytes", s.len()))
        }
        _ => {}
    }
}

/// Session files 0600 in a 0700 directory, per-question summaries only.
fn security_session_files() -> u64 {
    let cfg = config("", "", QUICK_SESSIONS, "");
    let mut rig = daemon_with(
        "sec-files",
        &cfg,
        &["--time-scale", "200", "--sessions", "1", "--seed", "8"],
    );
    let mut sim = spawn_sim(&rig.tmp, "sim", "mci", 200.0, 8, Some(1), false);
    let st = wait_exit(&mut rig.daemon, Duration::from_secs(60));
    kill(&mut sim);
    assert!(st.is_some_and(|s| s.success()), "{}", logs(&rig.tmp.0));
    assert_eq!(mode(&rig.tmp.path("state")), 0o700);
    assert_eq!(mode(&rig.sessions_dir()), 0o700);
    let files = rig.session_files();
    assert_eq!(files.len(), 1);
    assert_eq!(mode(&files[0]), 0o600);
    let text = std::fs::read_to_string(&files[0]).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 10, "start, 8 questions, end");
    let mut bad = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        walk(&v, &format!("line {}", i + 1), &mut bad);
    }
    assert!(
        bad.is_empty(),
        "session file holds more than per-question summaries: {bad:?}"
    );
    // Nothing of the simulated person's raw stream: its person id never appears.
    assert!(
        !text.contains(&sar_adapt::sim::PERSON_ID.to_string()),
        "a person id in the record"
    );
    1
}

/// Every file the daemon (and the tools) read has a size limit, with a
/// one-line error naming it.
fn security_size_limits() -> u64 {
    let tmp = Tmp::new("sec-size");
    let huge = |name: &str, n: usize, head: &str| -> PathBuf {
        let p = tmp.path(name);
        let mut b = head.as_bytes().to_vec();
        b.resize(n, b'#');
        std::fs::write(&p, b).unwrap();
        p
    };
    let dirs = [
        "--state-dir",
        tmp.path("state").to_str().unwrap().to_string().leak(),
        "--runtime-dir",
        tmp.path("run").to_str().unwrap().to_string().leak(),
    ];
    let mut tried = 0;
    // A 2 MB config file.
    let cfg = huge("big.toml", 2 << 20, "[daemon]\n");
    let mut a = vec!["run", "--config", cfg.to_str().unwrap()];
    a.extend(dirs);
    let (code, err) = run_out(&a);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains(&sar_adapt::assets::MAX_TOML_BYTES.to_string()) && err.contains("limit"),
        "{err}"
    );
    tried += 1;
    // A 2 MB recipe file, and a recipe path 10,000 bytes long.
    let recipe = huge("big-recipe.toml", 2 << 20, "id = \"x\"\n");
    let long = format!("/tmp/{}", "r".repeat(10_000));
    for (r, want) in [(recipe.to_str().unwrap().to_string(), "limit"), (long, "")] {
        let mut a = vec!["run", "--recipe", r.as_str()];
        a.extend(dirs);
        let (code, err) = run_out(&a);
        assert!(
            code.is_some_and(|c| c != 0 && c != 101),
            "recipe {}: exit {code:?}: {err}",
            &r[..40.min(r.len())]
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(want), "{err}");
        assert!(!err.contains("panicked"));
        tried += 1;
    }
    // A 2 MB Q-table: refused at start (the built-in one is used, loudly) and when copied in.
    let q = tmp.path("q");
    std::fs::create_dir_all(&q).unwrap();
    let big = [
        sar_adapt::learn::qtable::MAGIC.as_slice(),
        &vec![0u8; 2 << 20],
    ]
    .concat();
    std::fs::write(q.join("healthy.qtable"), &big).unwrap();
    let cfg = tmp.path("q.toml");
    std::fs::write(&cfg, "[daemon]\nqtable_poll_s = 0.1\n").unwrap();
    let log = tmp.path("q.log");
    let mut d = Command::new(bin())
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--qtable-dir",
            q.to_str().unwrap(),
        ])
        .args(dirs)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let read = || std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(10), || read().contains("listening:")),
        "{}",
        read()
    );
    std::fs::write(q.join("mci.qtable"), &big).unwrap();
    assert!(
        wait_for(Duration::from_secs(5), || read()
            .contains("refused Q-table")),
        "{}",
        read()
    );
    let (st, _) = term(&mut d);
    assert!(st.is_some_and(|s| s.success()));
    let text = read();
    let limit = sar_adapt::learn::qtable::MAX_FILE_BYTES.to_string();
    assert!(
        text.lines().any(|l| l.contains("healthy.qtable")
            && l.contains(&limit)
            && l.contains("built into this binary")),
        "{text}"
    );
    assert!(
        text.lines().any(|l| l.contains("refused Q-table")
            && l.contains("mci.qtable")
            && l.contains(&limit)),
        "{text}"
    );
    tried += 2;
    // Tools: a user model for the sim, a session file for the report.
    let um = huge("big-user.toml", 2 << 20, "name = \"x\"\n");
    let (code, err) = run_out(&[
        "sim",
        "--user-model",
        um.to_str().unwrap(),
        "--events",
        "ipc:///tmp/none-e",
        "--commands",
        "ipc:///tmp/none-c",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("limit") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    let sf = huge("big.jsonl", 5 << 20, "{}\n");
    let (code, err) = run_out(&[
        "report",
        sf.to_str().unwrap(),
        "--out",
        tmp.path("r.svg").to_str().unwrap(),
    ]);
    assert!(code.is_some_and(|c| c != 0 && c != 101), "{err}");
    assert!(
        err.contains("limit") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    tried += 2;
    tried
}

/// `unsafe` in the crate's source, outside comments and string literals.
fn unsafe_uses(src: &str) -> Vec<usize> {
    let b = src.as_bytes();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < b.len() {
        match b[i] {
            b'\n' => line += 1,
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
                continue;
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                let mut depth = 0;
                while i < b.len() {
                    if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                        depth += 1;
                        i += 2;
                        continue;
                    }
                    if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                        continue;
                    }
                    if b[i] == b'\n' {
                        line += 1;
                    }
                    i += 1;
                }
                continue;
            }
            b'r' if (b.get(i + 1) == Some(&b'"') || b.get(i + 1) == Some(&b'#'))
                && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')) =>
            {
                let mut j = i + 1;
                let mut hashes = 0;
                while b.get(j) == Some(&b'#') {
                    hashes += 1;
                    j += 1;
                }
                if b.get(j) == Some(&b'"') {
                    let close: Vec<u8> = std::iter::once(b'"')
                        .chain(std::iter::repeat_n(b'#', hashes))
                        .collect();
                    j += 1;
                    while j < b.len() && !b[j..].starts_with(&close) {
                        if b[j] == b'\n' {
                            line += 1;
                        }
                        j += 1;
                    }
                    i = j + close.len();
                    continue;
                }
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    if b.get(i) == Some(&b'\n') {
                        line += 1;
                    }
                    i += 1;
                }
            }
            b'\'' => {
                // A char literal ('x', '\n', '"'); lifetimes are left alone.
                if b.get(i + 1) == Some(&b'\\') {
                    if let Some(k) = b[i + 2..].iter().position(|c| *c == b'\'') {
                        i += k + 3;
                        continue;
                    }
                } else if b.get(i + 2) == Some(&b'\'') {
                    i += 3;
                    continue;
                }
            }
            b'u' if b[i..].starts_with(b"unsafe")
                && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
                && !b
                    .get(i + 6)
                    .is_some_and(|c| c.is_ascii_alphanumeric() || *c == b'_') =>
            {
                out.push(line);
            }
            _ => {}
        }
        i += 1;
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn security_no_unsafe() -> u64 {
    // The scanner finds what it should and skips comments and strings.
    assert_eq!(unsafe_uses("fn f() { unsafe { g() } }\n"), vec![1]);
    assert_eq!(
        unsafe_uses(
            "// unsafe\n/* unsafe */ let s = \"unsafe\"; let r = r#\"unsafe\"#;\nunsafe fn x() {}"
        ),
        vec![3]
    );
    assert!(unsafe_uses("let unsafe_code = 1; #![forbid(unsafe_code)]").is_empty());
    let mut files = Vec::new();
    rust_files(&repo().join("src"), &mut files);
    assert!(files.len() > 20);
    let mut found = Vec::new();
    for f in &files {
        for l in unsafe_uses(&std::fs::read_to_string(f).unwrap()) {
            found.push(format!("{}:{l}", f.strip_prefix(repo()).unwrap().display()));
        }
    }
    assert!(found.is_empty(), "`unsafe` in the crate: {found:?}");
    files.len() as u64
}

fn security(_len: &Len) -> Row {
    let t = Instant::now();
    let mut inputs = 0;
    inputs += security_sockets();
    inputs += security_tcp();
    inputs += security_session_files();
    inputs += security_size_limits();
    let scanned = security_no_unsafe();
    Row {
        name: "security walls",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig { inputs, sessions: 1, ..Fig::default() },
        note: format!("ipc 0700/0600, tcp remote refused (exit 2) or warned, files 0600/0700 summaries only, size limits, no unsafe in {scanned} files"),
    }
}

#[test]
fn security_sockets_files_limits_and_no_unsafe() {
    short(security);
}

// ---------------------------------------------------------------- 8b. hostile peers at the sockets

/// The 64-byte ZMTP 3.0 greeting (NULL mechanism) with a chosen version.
fn zmtp_greeting(major: u8) -> Vec<u8> {
    let mut g = vec![0xff, 0, 0, 0, 0, 0, 0, 0, 0, 0x7f, major, 0];
    g.extend(b"NULL");
    g.resize(64, 0);
    g
}

/// A READY command naming a socket type.
fn zmtp_ready(socket_type: &str) -> Vec<u8> {
    let mut body = b"\x05READY\x0bSocket-Type".to_vec();
    body.extend((socket_type.len() as u32).to_be_bytes());
    body.extend(socket_type.as_bytes());
    let mut f = vec![0x04, body.len() as u8];
    f.extend(body);
    f
}

/// A long message frame header announcing `len` bytes.
fn zmtp_long_header(len: u64) -> Vec<u8> {
    let mut h = vec![0x02];
    h.extend(len.to_be_bytes());
    h
}

fn tcp(port: u16) -> std::net::TcpStream {
    let s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(8))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(8))).unwrap();
    s
}

/// Sends `bytes` and waits for the daemon to close the connection (EOF or
/// a reset); the daemon's own greeting and commands are read and ignored.
/// Whether it was closed within the read timeout.
fn closed_after(port: u16, bytes: &[u8]) -> bool {
    use std::io::{Read, Write};
    let mut s = tcp(port);
    if s.write_all(bytes).is_err() {
        return true;
    }
    let mut buf = [0u8; 4096];
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(8) {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => return true,
            Ok(_) => {}
        }
    }
    false
}

/// Streams a frame of `len` bytes after a valid handshake; how many bytes
/// got out before the daemon closed the connection (`None`: never closed).
fn stream_big_frame(port: u16, len: u64) -> Option<u64> {
    use std::io::Write;
    let mut s = tcp(port);
    let mut head = zmtp_greeting(3);
    head.extend(zmtp_ready("PUSH"));
    head.extend(zmtp_long_header(len));
    if s.write_all(&head).is_err() {
        return Some(0);
    }
    let chunk = vec![0x90u8; 64 * 1024];
    let mut sent = 0u64;
    while sent < len {
        if s.write_all(&chunk).is_err() {
            return Some(sent);
        }
        sent += chunk.len() as u64;
    }
    None
}

/// What the attacks did.
#[derive(Debug, Default)]
struct Attacks {
    /// Connections the daemon should close for breaking a ZMTP rule.
    rule_breakers: u64,
    /// Of those, closed as expected.
    closed: u64,
    /// Stalled handshakes (connect, half a greeting, then nothing).
    stalled: u64,
    /// Frames of valid size with garbage content (for the decoder).
    garbage_frames: u64,
    /// Bytes of the biggest streamed frame that got out before the close.
    worst_streamed: u64,
    /// Connections refused beyond the per-endpoint limit.
    over_limit: u64,
}

fn attack(pe: u16, pc: u16, rounds: u32, seed: u64) -> Attacks {
    use std::io::Write;
    let mut rng = Rng::seeded(seed);
    let mut a = Attacks::default();
    // Handshakes that stall: half a greeting, then silence, on both sockets.
    let stalled: Vec<std::net::TcpStream> = [pe, pc]
        .iter()
        .map(|&p| {
            let mut s = tcp(p);
            s.write_all(&zmtp_greeting(3)[..10]).unwrap();
            s
        })
        .collect();
    a.stalled = stalled.len() as u64;
    for round in 0..rounds {
        let mut garbage = vec![0u8; 16 + (rng.next_u64() % 4096) as usize];
        for b in garbage.iter_mut() {
            *b = rng.next_u64() as u8;
        }
        // A greeting must start with 0xff: make sure this one is garbage.
        garbage[0] = 0x47;
        let mut valid = zmtp_greeting(3);
        valid.extend(zmtp_ready("PUSH"));
        let mut huge = valid.clone();
        huge.extend(zmtp_long_header(1 << 40));
        let mut reserved = valid.clone();
        reserved.extend([0x80, 1, 0]);
        let mut just_over = valid.clone();
        just_over.extend(zmtp_long_header(wire::MAX_MESSAGE_BYTES as u64 + 1));
        let port = if round % 2 == 0 { pe } else { pc };
        let cases: Vec<Vec<u8>> = vec![
            garbage,
            b"GET / HTTP/1.1\r\nHost: pepper\r\n\r\n".to_vec(),
            zmtp_greeting(2),
            huge,
            reserved,
            just_over,
        ];
        for bytes in cases {
            a.rule_breakers += 1;
            a.closed += closed_after(port, &bytes) as u64;
        }
        // A frame far larger than any message, streamed: cut off early.
        a.rule_breakers += 1;
        match stream_big_frame(pe, 1 << 30) {
            Some(n) => {
                a.closed += 1;
                a.worst_streamed = a.worst_streamed.max(n);
            }
            None => a.worst_streamed = u64::MAX,
        }
        // Valid framing, garbage content: the gate passes it, the decoder
        // counts and drops it, the connection stays.
        let mut s = tcp(pe);
        let mut bytes = valid.clone();
        for _ in 0..5 {
            let n = 1 + (rng.next_u64() % 200) as usize;
            bytes.push(0);
            bytes.push(n as u8);
            bytes.extend((0..n).map(|_| 0xc1));
            a.garbage_frames += 1;
        }
        s.write_all(&bytes).unwrap();
        drop(s);
    }
    // More connections than an endpoint takes: the extra ones are refused.
    let idle: Vec<std::net::TcpStream> = (0..20).map(|_| tcp(pe)).collect();
    std::thread::sleep(Duration::from_millis(500));
    a.over_limit = idle.len() as u64;
    drop(idle);
    // The stalled handshakes were closed by the daemon meanwhile.
    for mut s in stalled {
        use std::io::Read;
        let mut buf = [0u8; 256];
        loop {
            match s.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
        }
    }
    a
}

/// Hostile peers on loopback TCP endpoints while a game runs over them:
/// garbage bytes, HTTP, an old ZMTP version, reserved flags, stalled
/// handshakes, frames announced at 1 TB or just over the limit, a 1 GiB
/// frame streamed, garbage messages inside valid frames, and more
/// connections than an endpoint takes.
fn socket_attacks(len: &Len) -> Row {
    let t = Instant::now();
    let (pe, pc) = (free_port(), free_port());
    let cfg = config(
        "stats_interval_s = 1",
        &format!("events = \"tcp://127.0.0.1:{pe}\"\ncommands = \"tcp://127.0.0.1:{pc}\""),
        QUICK_SESSIONS,
        "",
    );
    let tmp = Tmp::new("sockets");
    install_qtables(&tmp);
    let mut d = spawn_daemon(
        &tmp,
        &cfg,
        &[
            "--time-scale",
            "10",
            "--sessions",
            "1",
            "--seed",
            "9",
            "--language",
            "en",
        ],
        "daemon.log",
    );
    let log = || std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(10), || log().contains("listening:")),
        "{}",
        logs(&tmp.0)
    );
    let pid = d.id();
    let mut sim = Command::new(bin())
        .args(["sim", "--events", &format!("tcp://127.0.0.1:{pe}")])
        .args(["--commands", &format!("tcp://127.0.0.1:{pc}")])
        .args([
            "--user-model",
            "healthy",
            "--speed",
            "10",
            "--seed",
            "9",
            "--sessions",
            "1",
        ])
        .stdout(std::fs::File::create(tmp.path("sim.out")).unwrap())
        .stderr(std::fs::File::create(tmp.path("sim.log")).unwrap())
        .spawn()
        .unwrap();
    assert!(
        wait_for(Duration::from_secs(15), || log().contains("session record")),
        "{}",
        logs(&tmp.0)
    );
    let rounds = if len.full { 100 } else { 10 };
    let attacker = std::thread::spawn(move || attack(pe, pc, rounds, 77));
    let mut hwm = 0;
    while !attacker.is_finished() {
        hwm = hwm.max(proc_status_kb(pid, "VmHWM").unwrap_or(0));
        std::thread::sleep(Duration::from_millis(50));
    }
    let a = attacker.join().unwrap();
    let status = wait_exit(&mut d, Duration::from_secs(120));
    hwm = hwm.max(proc_status_kb(pid, "VmHWM").unwrap_or(0));
    kill(&mut sim);
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}: {}",
        logs(&tmp.0)
    );
    let s = read_json(&tmp.path("summary.json"));
    eprintln!("socket attacks: {a:?}\n{}", brief(&s));
    assert_eq!(
        a.closed, a.rule_breakers,
        "every rule breaker disconnected: {a:?}"
    );
    // Cut off within a few reads of the header, never the 1 GiB.
    assert!(a.worst_streamed < 16 << 20, "{a:?}");
    // Counted: every rule breaker and stalled handshake closed by the gate
    // (the idle connections were closed by this side, not counted), the
    // garbage frames dropped by the decoder, the extra connections refused.
    assert_eq!(
        u(&s, "connections_rejected"),
        a.rule_breakers + a.stalled,
        "{}",
        brief(&s)
    );
    // Each of those peers closed right after sending: nothing it sent is lost.
    assert_eq!(u(&s, "bad_messages"), a.garbage_frames, "{}", brief(&s));
    assert!(u(&s, "connections_refused") >= 1, "{}", brief(&s));
    // The game went on to its end, the loop kept its rate, memory stayed small.
    let files = session_files(&tmp.path("state/sessions"));
    assert_eq!(files.len(), 1);
    let f = session::read(&files[0]).unwrap();
    assert!(
        matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "completed"),
        "{:?}",
        f.records.last()
    );
    assert_eq!(question_indices(&f), (0..8).collect::<Vec<_>>());
    let missed = u(&s, "missed_ticks");
    timing(len, missed <= 1, || {
        format!("{missed} ticks missed: {}", brief(&s))
    });
    assert!(hwm < 32 * 1024, "peak RSS {hwm} kB");
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    let (p99, jmax) = jitter(&s);
    Row {
        name: "hostile tcp peers",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: a.rule_breakers + a.stalled + a.garbage_frames + a.over_limit,
            faults: 0,
            sessions: 1,
            records_lost: lost_records(&f, true),
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: missed,
        },
        note: format!(
            "{} rule breakers and {} stalled handshakes disconnected, a 1 GiB frame cut after {} kB, {} refused over the limit",
            a.rule_breakers,
            a.stalled,
            a.worst_streamed / 1024,
            u(&s, "connections_refused")
        ),
    }
}

#[test]
fn hostile_peers_on_a_tcp_endpoint_are_disconnected_and_counted() {
    short(socket_attacks);
}

// ---------------------------------------------------------------- 10. ownership of sockets and files

/// A daemon killed when the test lets go of it (also when an assertion
/// fails: a daemon frozen by old code must not outlive the test).
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        kill(&mut self.0);
    }
}

/// Whether `path`'s text comes to contain `needle` within `limit`.
fn log_shows(path: &Path, needle: &str, limit: Duration) -> bool {
    wait_for(limit, || {
        std::fs::read_to_string(path)
            .unwrap_or_default()
            .contains(needle)
    })
}

/// All permission bits (sticky included).
fn full_mode(p: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::symlink_metadata(p)
        .map(|m| m.permissions().mode() & 0o7777)
        .unwrap_or(0)
}

fn inode(p: &Path) -> u64 {
    use std::os::unix::fs::MetadataExt;
    std::fs::symlink_metadata(p).map(|m| m.ino()).unwrap_or(0)
}

fn mkfifo(p: &Path) {
    let _ = std::fs::remove_file(p);
    let st = Command::new("mkfifo").arg(p).status().unwrap();
    assert!(st.success(), "mkfifo {}", p.display());
}

/// `sar-adapt run` with `args`, stderr to `log`, stdout discarded.
fn start_run(args: &[&str], log: &Path) -> Daemon {
    Daemon(
        Command::new(bin())
            .arg("run")
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap(),
    )
}

/// One daemon per runtime directory; endpoints never take what is not a
/// stale socket; modes change only on directories the daemon made or owns.
fn ownership(_len: &Len) -> Row {
    let t = Instant::now();
    let (mut inputs, mut faults, mut sessions, mut hwm) = (0u64, 0u64, 0u64, 0u64);
    let mut notes = Vec::new();
    let cfg = config("", "", QUICK_SESSIONS, "");
    let tmp = Tmp::new("own");
    install_qtables(&tmp);
    let s = |p: &str| tmp.path(p).to_str().unwrap().to_string();
    let a = Daemon(spawn_daemon(
        &tmp,
        &cfg,
        &["--time-scale", "100", "--seed", "1"],
        "a.log",
    ));
    let (ev, cmd) = (tmp.path("run/events.sock"), tmp.path("run/commands.sock"));
    assert!(ev.exists() && cmd.exists(), "{}", logs(&tmp.0));
    let inodes = (
        inode(&ev),
        inode(&cmd),
        inode(&tmp.path("run/zmq/events.sock")),
    );

    // A second daemon on the same runtime directory is refused, exit 2,
    // naming the first; it binds and deletes nothing.
    let (code, err) = run_limited(
        &[
            "run",
            "--state-dir",
            &s("state-b"),
            "--runtime-dir",
            &s("run"),
            "--qtable-dir",
            &s("qtables"),
        ],
        &[],
        Duration::from_secs(20),
    );
    assert_eq!(code, Some(2), "second daemon: {err}");
    assert_eq!(
        err.trim_end(),
        format!(
            "sar-adapt: error: another sar-adapt daemon (pid {}) owns {}",
            a.0.id(),
            tmp.path("run").display()
        )
    );
    assert_eq!(
        std::fs::read_to_string(tmp.path("run/daemon.lock"))
            .unwrap_or_default()
            .trim(),
        a.0.id().to_string(),
        "the lock file names its daemon"
    );
    inputs += 1;
    // Another runtime directory, but the first one's endpoint: a live
    // socket is not taken over.
    let (code, err) = run_limited(
        &[
            "run",
            "--state-dir",
            &s("state-c"),
            "--runtime-dir",
            &s("run-c"),
            "--qtable-dir",
            &s("qtables"),
            "--events",
            &format!("ipc://{}", ev.display()),
        ],
        &[],
        Duration::from_secs(20),
    );
    assert_eq!(code, Some(2), "endpoint in use: {err}");
    assert!(err.contains("is in use"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    inputs += 1;
    assert_eq!(
        (
            inode(&ev),
            inode(&cmd),
            inode(&tmp.path("run/zmq/events.sock"))
        ),
        inodes,
        "the first daemon's sockets were replaced"
    );
    // And the first daemon still serves a shim.
    let mut sim = spawn_sim(&tmp, "sim1", "healthy", 100.0, 1, Some(1), false);
    let st = wait_exit(&mut sim, Duration::from_secs(60));
    assert!(
        st.is_some_and(|s| s.success()),
        "no game with the first daemon after the second was refused: {}",
        logs(&tmp.0)
    );
    sessions += 1;
    notes.push("2nd daemon refused (exit 2, its pid), live socket kept");

    // An endpoint naming a regular file: refused, the file kept.
    std::fs::write(tmp.path("notes.txt"), "a technician's notes\n").unwrap();
    let (code, err) = run_limited(
        &[
            "run",
            "--state-dir",
            &s("state-d"),
            "--runtime-dir",
            &s("run-d"),
            "--qtable-dir",
            &s("qtables"),
            "--events",
            &format!("ipc://{}", tmp.path("notes.txt").display()),
        ],
        &[],
        Duration::from_secs(20),
    );
    assert_eq!(code, Some(2), "endpoint over a file: {err}");
    assert!(err.contains("is a regular file, not a socket"), "{err}");
    assert_eq!(
        std::fs::read_to_string(tmp.path("notes.txt")).unwrap(),
        "a technician's notes\n"
    );
    inputs += 1;

    // Endpoints in a shared directory (1777): the daemon runs, and the
    // directory keeps its mode.
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::create_dir(tmp.path("shared")).unwrap();
        std::fs::set_permissions(tmp.path("shared"), std::fs::Permissions::from_mode(0o1777))
            .unwrap();
    }
    let mut e = start_run(
        &[
            "--state-dir",
            &s("state-e"),
            "--runtime-dir",
            &s("run-e"),
            "--qtable-dir",
            &s("qtables"),
            "--events",
            &format!("ipc://{}", tmp.path("shared/ev.sock").display()),
            "--commands",
            &format!("ipc://{}", tmp.path("shared/cmd.sock").display()),
        ],
        &tmp.path("e.log"),
    );
    assert!(
        log_shows(&tmp.path("e.log"), "listening:", Duration::from_secs(20)),
        "{}",
        logs(&tmp.0)
    );
    assert_eq!(
        full_mode(&tmp.path("shared")),
        0o1777,
        "shared directory re-permissioned"
    );
    assert_eq!(full_mode(&tmp.path("shared/ev.sock")) & 0o077, 0);
    let (st, _) = term(&mut e.0);
    assert!(st.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    assert_eq!(full_mode(&tmp.path("shared")), 0o1777);
    inputs += 1;
    notes.push("file at endpoint kept, 1777 dir kept");

    // An endpoint in a directory of another user: the error says whose it
    // is, not "cannot create socket directory" (root runs it as nobody).
    let setpriv = Command::new("setpriv").arg("--version").output().is_ok();
    if is_root() && setpriv {
        use std::os::unix::fs::PermissionsExt;
        let nob = tmp.path("nobody");
        std::fs::create_dir(&nob).unwrap();
        std::os::unix::fs::chown(&nob, Some(65534), Some(65534)).unwrap();
        std::fs::set_permissions(&nob, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::fs::create_dir(tmp.path("rootdir")).unwrap();
        std::fs::set_permissions(tmp.path("rootdir"), std::fs::Permissions::from_mode(0o755))
            .unwrap();
        let bin = bin();
        let out = Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(&bin)
            .args([
                "run",
                "--state-dir",
                &s("nobody/state"),
                "--runtime-dir",
                &s("nobody/run"),
                "--qtable-dir",
                &s("nobody/q"),
                "--events",
                &format!("ipc://{}", tmp.path("rootdir/ev.sock").display()),
            ])
            .stdin(std::process::Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{err}");
        assert!(
            !err.contains("cannot create socket directory"),
            "misleading error: {err}"
        );
        assert!(
            err.contains("Permission denied") && err.contains("is owned by uid 0"),
            "{err}"
        );
        assert_eq!(full_mode(&tmp.path("rootdir")), 0o755);
        inputs += 1;
        notes.push("foreign dir named");
    } else {
        notes.push("foreign dir: skipped (needs root and setpriv)");
    }

    // kill -9: the lock dies with the daemon; the next one reclaims the
    // stale sockets (not removed here) and plays.
    hwm = hwm.max(proc_status_kb(a.0.id(), "VmHWM").unwrap_or(0));
    drop(a);
    faults += 1;
    assert!(ev.exists(), "a killed daemon leaves its socket");
    let h = start_run(
        &[
            "--config",
            &s("config.toml"),
            "--state-dir",
            &s("state"),
            "--runtime-dir",
            &s("run"),
            "--qtable-dir",
            &s("qtables"),
            "--summary",
            &s("summary.json"),
            "--time-scale",
            "100",
            "--seed",
            "2",
        ],
        &tmp.path("h.log"),
    );
    let mut h = h;
    assert!(
        log_shows(&tmp.path("h.log"), "listening:", Duration::from_secs(20)),
        "no start after kill -9: {}",
        logs(&tmp.0)
    );
    assert_eq!(
        std::fs::read_to_string(tmp.path("run/daemon.lock"))
            .unwrap()
            .trim(),
        h.0.id().to_string()
    );
    let mut sim = spawn_sim(&tmp, "sim2", "mci", 100.0, 2, Some(1), false);
    let st = wait_exit(&mut sim, Duration::from_secs(60));
    assert!(st.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    sessions += 1;
    hwm = hwm.max(proc_status_kb(h.0.id(), "VmHWM").unwrap_or(0));
    let (st, _) = term(&mut h.0);
    assert!(st.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    assert!(!ev.exists(), "the socket is removed at exit");
    notes.push("after kill -9: stale sockets reclaimed");
    let summary = read_json(&tmp.path("summary.json"));
    let (p99, jmax) = jitter(&summary);
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    Row {
        name: "ownership: sockets",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs,
            faults,
            sessions,
            records_lost: 0,
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&summary, "missed_ticks"),
        },
        note: notes.join(", "),
    }
}

#[test]
fn one_daemon_per_runtime_directory_and_only_stale_sockets_are_taken() {
    short(ownership);
}

/// FIFOs where the daemon and the tools read files: refused at once, the
/// loop never stops.
fn fifos(_len: &Len) -> Row {
    let t = Instant::now();
    let (mut inputs, mut sessions) = (0u64, 0u64);
    let tmp = Tmp::new("fifo");
    install_qtables(&tmp);
    std::fs::create_dir_all(tmp.path("assets/personalities")).unwrap();
    for p in ["extrovert", "introvert"] {
        std::fs::copy(
            repo().join(format!("assets/personalities/{p}.toml")),
            tmp.path(&format!("assets/personalities/{p}.toml")),
        )
        .unwrap();
    }
    let s = |p: &str| tmp.path(p).to_str().unwrap().to_string();
    // A FIFO named like a Q-table at start.
    mkfifo(&tmp.path("qtables/healthy.qtable"));
    inputs += 1;
    let cfg = config(
        &format!(
            "assets_dir = \"{}\"\nqtable_poll_s = 0.2\nstats_interval_s = 1",
            tmp.path("assets").display()
        ),
        "",
        QUICK_SESSIONS,
        "",
    );
    let mut d = Daemon(spawn_daemon(
        &tmp,
        &cfg,
        &["--time-scale", "100", "--seed", "3"],
        "daemon.log",
    ));
    let log = tmp.path("daemon.log");
    assert!(
        tmp.path("run/events.sock").exists(),
        "the daemon did not bind with a FIFO as its Q-table: {}",
        logs(&tmp.0)
    );
    assert!(
        log_shows(
            &log,
            "healthy.qtable: is a FIFO, not a regular file; using the table built into this binary",
            Duration::from_secs(5)
        ),
        "{}",
        logs(&tmp.0)
    );
    let mut sim = spawn_sim(&tmp, "sim1", "healthy", 100.0, 3, Some(1), false);
    assert!(
        wait_exit(&mut sim, Duration::from_secs(60)).is_some_and(|s| s.success()),
        "{}",
        logs(&tmp.0)
    );
    sessions += 1;
    // A FIFO copied over a Q-table while running.
    mkfifo(&tmp.path("qtables/mci.qtable"));
    inputs += 1;
    assert!(
        log_shows(&log, "refused Q-table", Duration::from_secs(10))
            && log_shows(&log, "mci.qtable: is a FIFO", Duration::from_secs(5)),
        "{}",
        logs(&tmp.0)
    );
    // A FIFO among the personalities, then SIGHUP.
    mkfifo(&tmp.path("assets/personalities/introvert.toml"));
    inputs += 1;
    signal(&d.0, "HUP");
    assert!(
        log_shows(
            &log,
            "introvert.toml: is a FIFO, not a regular file; keeping the current personalities",
            Duration::from_secs(10)
        ),
        "{}",
        logs(&tmp.0)
    );
    // The loop goes on: heartbeats, a whole game, then a prompt SIGTERM.
    let stats = stats_lines(&std::fs::read_to_string(&log).unwrap_or_default()).len();
    let mut sim = spawn_sim(&tmp, "sim2", "mci", 100.0, 4, Some(1), false);
    assert!(
        wait_exit(&mut sim, Duration::from_secs(60)).is_some_and(|s| s.success()),
        "no game after the FIFOs: {}",
        logs(&tmp.0)
    );
    sessions += 1;
    assert!(
        stats_lines(&std::fs::read_to_string(&log).unwrap_or_default()).len() > stats,
        "no stats line while the FIFOs were there"
    );
    let hwm = proc_status_kb(d.0.id(), "VmHWM").unwrap_or(0);
    let (st, _) = term(&mut d.0);
    assert!(st.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    let summary = read_json(&tmp.path("summary.json"));
    assert!(u(&summary, "qtables_refused") >= 1, "{}", brief(&summary));
    let (p99, jmax) = jitter(&summary);

    // The files the tools read: one line, exit 2, no wait.
    mkfifo(&tmp.path("fifo.toml"));
    let fifo = s("fifo.toml");
    for args in [
        vec!["run", "--config", fifo.as_str()],
        vec![
            "run",
            "--recipe",
            fifo.as_str(),
            "--state-dir",
            "/nonexistent",
        ],
        vec!["eval", "--user-model", fifo.as_str(), "--policy", "rule"],
        vec![
            "train",
            "--user-model",
            "mci",
            "--reward",
            fifo.as_str(),
            "--out",
            "/nonexistent/x",
        ],
        vec!["inspect", fifo.as_str()],
        vec!["sim", "--user-model", fifo.as_str()],
    ] {
        let (code, err) = run_limited(&args, &[], Duration::from_secs(20));
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.contains("is a FIFO, not a regular file"),
            "{args:?}: {err}"
        );
        inputs += 1;
    }
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    Row {
        name: "FIFOs as data files",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs,
            faults: 0,
            sessions,
            records_lost: 0,
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&summary, "missed_ticks"),
        },
        note: "Q-table at start and copied in, personality before SIGHUP, config, recipe, user model, reward: refused, loop ticking".into(),
    }
}

#[test]
fn fifos_as_data_files_are_refused_and_never_block_the_loop() {
    short(fifos);
}

/// What the tools write: only regular files are replaced; stdout closed
/// or full is no panic.
fn cli_outputs(_len: &Len) -> Row {
    let t = Instant::now();
    let mut inputs = 0u64;
    let tmp = Tmp::new("outs");
    let s = |p: &str| tmp.path(p).to_str().unwrap().to_string();
    let train = |out: &str| -> (Option<i32>, String) {
        run_limited(
            &[
                "train",
                "--user-model",
                "mci",
                "--epochs",
                "3",
                "--out",
                out,
            ],
            &[],
            Duration::from_secs(20),
        )
    };
    let refused = |what: &str, out: &str| {
        let (code, err) = train(out);
        assert_eq!(code, Some(1), "--out {what}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(
            err.contains(&format!(
                "it is {what}, not a regular file: refusing to replace it"
            )),
            "{err}"
        );
    };
    // A symlink: neither it nor what it points to changes.
    std::fs::write(tmp.path("victim"), "precious").unwrap();
    std::os::unix::fs::symlink(tmp.path("victim"), tmp.path("link.qtable")).unwrap();
    refused("a symbolic link", &s("link.qtable"));
    assert!(std::fs::symlink_metadata(tmp.path("link.qtable"))
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(
        std::fs::read_to_string(tmp.path("victim")).unwrap(),
        "precious"
    );
    inputs += 1;
    // A FIFO stays a FIFO.
    mkfifo(&tmp.path("fifo.qtable"));
    refused("a FIFO", &s("fifo.qtable"));
    {
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::symlink_metadata(tmp.path("fifo.qtable"))
            .unwrap()
            .file_type()
            .is_fifo());
    }
    inputs += 1;
    // A device node (root: a private copy of /dev/null) stays a device.
    let mut notes = vec!["--out symlink, FIFO"];
    let dev = tmp.path("null");
    if Command::new("mknod")
        .arg(&dev)
        .args(["c", "1", "3"])
        .status()
        .is_ok_and(|s| s.success())
    {
        use std::os::unix::fs::FileTypeExt;
        refused("a character device", &s("null"));
        assert!(std::fs::symlink_metadata(&dev)
            .unwrap()
            .file_type()
            .is_char_device());
        inputs += 1;
        notes.push("device node");
    }
    notes.push("refused (exit 1)");
    // A regular file is replaced and keeps its mode.
    {
        use std::os::unix::fs::PermissionsExt;
        let p = tmp.path("mci.qtable");
        std::fs::write(&p, "old").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        let (code, err) = train(&s("mci.qtable"));
        assert_eq!(code, Some(0), "{err}");
        assert_eq!(full_mode(&p), 0o640, "the target's mode was not kept");
        assert!(QTable::load(&p).is_ok());
        inputs += 1;
        notes.push("a 0640 table stays 0640");
    }
    // stdout a closed pipe: a quiet end, exit 0, the work done; a full one:
    // one line, exit 1.
    let table = repo().join("assets/qtables/mci.qtable");
    let table = table.to_str().unwrap();
    let out2 = s("piped.qtable");
    let cmds: [Vec<&str>; 4] = [
        vec![
            "train",
            "--user-model",
            "mci",
            "--epochs",
            "3",
            "--out",
            &out2,
        ],
        vec![
            "eval",
            "--user-model",
            "mci",
            "--policy",
            "rule",
            "--sessions",
            "200",
        ],
        vec!["inspect", table],
        vec!["inspect", "--json", table],
    ];
    for args in &cmds {
        let (r, w) = std::io::pipe().unwrap();
        drop(r);
        let (code, err) = run_io(args, &[], w.into(), Duration::from_secs(60));
        assert_eq!(code, Some(0), "{args:?} into a closed pipe: {err}");
        assert!(err.is_empty(), "{args:?} into a closed pipe: {err}");
        inputs += 1;
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let (code, err) = run_io(args, &[], full.into(), Duration::from_secs(60));
        assert_eq!(code, Some(1), "{args:?} > /dev/full: {err}");
        assert_eq!(
            err.trim_end(),
            "sar-adapt: error: cannot write to standard output: No space left on device (os error 28)",
            "{args:?}"
        );
        inputs += 1;
    }
    assert!(QTable::load(Path::new(&out2)).is_ok(), "train did its work");
    notes.push("stdout closed: quiet exit 0, /dev/full: one line, exit 1");
    Row {
        name: "CLI outputs",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs,
            ..Fig::default()
        },
        note: notes.join(", "),
    }
}

#[test]
fn cli_outputs_replace_only_regular_files_and_survive_a_closed_or_full_stdout() {
    short(cli_outputs);
}

// ---------------------------------------------------------------- 11. the wire

/// The filesystem path of an `ipc://` endpoint.
fn ipc_path(endpoint: &str) -> PathBuf {
    PathBuf::from(endpoint.trim_start_matches("ipc://"))
}

/// One ZMTP message frame holding `body`.
fn zmtp_frame(body: &[u8]) -> Vec<u8> {
    let mut f = if body.len() > 255 {
        let mut h = vec![0x02];
        h.extend((body.len() as u64).to_be_bytes());
        h
    } else {
        vec![0x00, body.len() as u8]
    };
    f.extend_from_slice(body);
    f
}

/// A ZMTP 3.0 PUSH connection written by hand over a blocking ipc
/// socket: a frame written is in the kernel's hands, so it reaches the
/// daemon (the zeromq crate's PUSH socket throws away what it still
/// queues when it is dropped, which made "sent" an overcount).
struct RawPush(std::os::unix::net::UnixStream);

impl RawPush {
    fn connect(endpoint: &str) -> RawPush {
        use std::io::Write;
        let mut s = std::os::unix::net::UnixStream::connect(ipc_path(endpoint)).unwrap();
        let mut hello = zmtp_greeting(3);
        hello.extend(zmtp_ready("PUSH"));
        s.write_all(&hello).unwrap();
        RawPush(s)
    }
    /// Writes the frames of `bodies` in one go.
    fn send(&mut self, bodies: &[&[u8]]) -> std::io::Result<()> {
        use std::io::Write;
        let mut b = Vec::new();
        for body in bodies {
            b.extend(zmtp_frame(body));
        }
        self.0.write_all(&b)
    }
}

/// Waits until the daemon has exited (it was told `--sessions`), killing
/// it after `limit`; its summary.
fn finished(d: &mut Child, summary: &Path, limit: Duration) -> serde_json::Value {
    let status = wait_exit(d, limit);
    assert!(
        status.is_some_and(|s| s.success()),
        "daemon exit {status:?}"
    );
    read_json(summary)
}

/// The one session of a `--sessions 1` run: complete, all 8 questions.
fn one_complete_game(dir: &Path) -> SessionFile {
    let files = session_files(dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let f = session::read(&files[0]).unwrap();
    assert!(
        matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "completed"),
        "{:?}",
        f.records.last()
    );
    assert_eq!(question_indices(&f), (0..8).collect::<Vec<_>>());
    f
}

/// Events whose values decode far beyond their frame (65,400 nils, maps of
/// nil pairs, nested arrays), from 15 connections at once during a game,
/// and events that fit the bound but are big (4,000 numbers): memory
/// stays small, every refused one is counted, the game goes on.
fn decode_bombs(len: &Len) -> Row {
    let t = Instant::now();
    let cfg = config("stats_interval_s = 1", "", QUICK_SESSIONS, "");
    let tmp = Tmp::new("bombs");
    install_qtables(&tmp);
    let mut d = spawn_daemon(
        &tmp,
        &cfg,
        &["--time-scale", "10", "--seed", "5", "--language", "en"],
        "daemon.log",
    );
    let pid = d.id();
    let rss0 = proc_status_kb(pid, "VmRSS").unwrap_or(0);
    let mut sim = spawn_sim(&tmp, "sim", "healthy", 10.0, 5, None, false);
    let log = || std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(15), || log().contains("session record")),
        "{}",
        logs(&tmp.0)
    );
    let ev = |value: rmpv::Value| {
        wire::encode(&ShimMessage::Event {
            key: "FaceDetected".into(),
            value,
            ts: 1.0,
        })
    };
    let nil = rmpv::Value::Nil;
    let over: Vec<Vec<u8>> = vec![
        ev(rmpv::Value::Array(vec![nil.clone(); 65_400])),
        ev(rmpv::Value::Map(vec![(nil.clone(), nil.clone()); 30_000])),
        ev(rmpv::Value::Array(vec![
            rmpv::Value::Array(vec![
                nil.clone();
                100
            ]);
            600
        ])),
    ];
    let within = ev(rmpv::Value::Array(
        (0..4000).map(|i| rmpv::Value::from(i % 100)).collect(),
    ));
    for b in over.iter().chain([&within]) {
        assert!(b.len() <= wire::MAX_MESSAGE_BYTES, "{}", b.len());
    }
    let secs = if len.full { 30.0 } else { 8.0 };
    let ep = format!("ipc://{}/run/events.sock", tmp.0.display());
    let senders: Vec<_> = (0..15)
        .map(|k| {
            let (ep, over, within) = (ep.clone(), over.clone(), within.clone());
            std::thread::spawn(move || {
                let mut c = RawPush::connect(&ep);
                let t0 = Instant::now();
                let (mut n_over, mut n_within) = (0u64, 0u64);
                let mut i = k;
                while t0.elapsed().as_secs_f64() < secs {
                    let r = if i % 4 == 3 {
                        n_within += 1;
                        c.send(&[&within])
                    } else {
                        n_over += 1;
                        c.send(&[&over[i % 4]])
                    };
                    assert!(r.is_ok(), "bomb connection {k} closed by the daemon");
                    i += 1;
                }
                (n_over, n_within)
            })
        })
        .collect();
    let mut rss_max = 0;
    while senders.iter().any(|s| !s.is_finished()) {
        rss_max = rss_max.max(proc_status_kb(pid, "VmRSS").unwrap_or(0));
        std::thread::sleep(Duration::from_millis(50));
    }
    let (mut n_over, mut n_within) = (0, 0);
    for s in senders {
        let (o, w) = s.join().unwrap();
        n_over += o;
        n_within += w;
    }
    // The game goes on after them: one more session completes.
    let dir = tmp.path("state/sessions");
    let n_before = completed(&dir);
    assert!(
        wait_for(Duration::from_secs(60), || completed(&dir) > n_before),
        "no session completed after the bombs: {}",
        logs(&tmp.0)
    );
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let (status, _) = term(&mut d);
    assert!(status.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    let s = read_json(&tmp.path("summary.json"));
    kill(&mut sim);
    eprintln!(
        "decode bombs: {n_over} over the bound, {n_within} within, RSS {rss0} kB -> max {rss_max} kB, VmHWM {hwm} kB\n{}",
        brief(&s)
    );
    // Memory: bounded by the queue budgets, not by what the frames decode to.
    assert!(hwm < 32 * 1024, "peak RSS {hwm} kB");
    // Counted: every over-the-bound message refused by the decoder (the
    // simulator sends nothing malformed), every big one handled or dropped.
    assert_eq!(u(&s, "bad_messages"), n_over, "{}", brief(&s));
    assert!(
        u(&s, "events_rejected") + u(&s, "events_dropped") >= n_within,
        "{}",
        brief(&s)
    );
    let mut lost = 0;
    for p in session_files(&dir) {
        let (f, _) = read_back(&p);
        if matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "completed") {
            assert_eq!(
                question_indices(&f),
                (0..8).collect::<Vec<_>>(),
                "{}",
                p.display()
            );
        }
        lost += lost_records(&f, false);
    }
    assert_eq!(lost, 0);
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    let (p99, jmax) = jitter(&s);
    Row {
        name: "decode bombs",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: n_over + n_within,
            faults: 0,
                        sessions: u(&s, "sessions"),
            records_lost: lost,
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&s, "missed_ticks"),
        },
        note: format!(
            "15 connections, {n_over} refused before decoding (up to 2 MB each decoded), {n_within} of 4,000 values; {} dropped on a full queue",
            u(&s, "events_dropped")
        ),
    }
}

#[test]
fn messages_that_decode_huge_are_refused_and_memory_stays_bounded() {
    short(decode_bombs);
}

/// One commands connection done by hand: greeting and READY as a PULL,
/// the daemon's greeting and READY read, then held open for `hold` and
/// closed. How many bytes of commands it got.
fn command_cycle(endpoint: &str, hold: Duration) -> Option<usize> {
    use std::io::{Read, Write};
    let mut s = std::os::unix::net::UnixStream::connect(ipc_path(endpoint)).ok()?;
    s.set_read_timeout(Some(Duration::from_millis(50))).ok()?;
    let mut hello = zmtp_greeting(3);
    hello.extend(zmtp_ready("PULL"));
    s.write_all(&hello).ok()?;
    let mut got = 0;
    let mut buf = [0u8; 4096];
    let t = Instant::now();
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(_) => {}
        }
        if t.elapsed() >= hold && got >= 64 {
            break;
        }
        if t.elapsed() > hold + Duration::from_secs(5) {
            break;
        }
    }
    Some(got)
}

/// Commands connections that handshake and close, 60 before any shim and
/// more during a game: the daemon's descriptors stay bounded, the shim
/// gets its commands, and a command written into a connection that then
/// closed is sent again (no command timeout, none lost).
fn closing_command_peers(len: &Len) -> Row {
    let t = Instant::now();
    // A generous command timeout: a lost command would show as a timeout.
    let cfg = config(
        "stats_interval_s = 1",
        "",
        QUICK_SESSIONS,
        "command_timeout_s = 60",
    );
    let tmp = Tmp::new("cmdclose");
    install_qtables(&tmp);
    let mut d = spawn_daemon(
        &tmp,
        &cfg,
        &[
            "--time-scale",
            "10",
            "--sessions",
            "1",
            "--seed",
            "4",
            "--language",
            "en",
        ],
        "daemon.log",
    );
    let pid = d.id();
    let cmd = format!("ipc://{}/run/commands.sock", tmp.0.display());
    std::thread::sleep(Duration::from_millis(300));
    let fd0 = fd_count(pid).unwrap_or(0);
    for i in 0..60 {
        assert!(
            command_cycle(&cmd, Duration::ZERO).is_some_and(|n| n >= 64),
            "cycle {i}"
        );
    }
    // The gate sees each close at once; give its tasks a moment to end.
    let fd_ok = wait_for(Duration::from_secs(5), || {
        fd_count(pid).unwrap_or(0) <= fd0 + 1
    });
    let fd1 = fd_count(pid).unwrap_or(0);
    assert!(
        fd_ok,
        "descriptors {fd0} -> {fd1} after 60 closed command connections"
    );
    let mut sim = spawn_sim(&tmp, "sim", "healthy", 10.0, 4, Some(1), false);
    let log = || std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(15), || log().contains("session record")),
        "a shim after 60 closed connections got no game: {}",
        logs(&tmp.0)
    );
    let rounds = if len.full { 400 } else { 60 };
    let cycler = {
        let cmd = cmd.clone();
        std::thread::spawn(move || {
            let mut rng = Rng::seeded(8);
            let (mut n, mut bytes, mut fd_max) = (0u64, 0usize, 0usize);
            while n < rounds {
                let Some(b) =
                    command_cycle(&cmd, Duration::from_millis(50 + rng.below(250) as u64))
                else {
                    break;
                };
                bytes += b;
                fd_max = fd_max.max(fd_count(pid).unwrap_or(0));
                n += 1;
            }
            (n, bytes, fd_max)
        })
    };
    let (cycles, bytes, fd_max) = cycler.join().unwrap();
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let s = finished(&mut d, &tmp.path("summary.json"), Duration::from_secs(120));
    kill(&mut sim);
    eprintln!(
        "closing command peers: fds {fd0} -> {fd1} after 60, at most {fd_max} during {cycles} more; they got {bytes} bytes\n{}",
        brief(&s)
    );
    // Beyond the start: the simulator (1 for its commands connection, 3
    // for its events connection: the gate's two ends and the zeromq
    // socket's) and one cycling connection, with one more whose close is
    // on its way.
    assert!(fd_max <= fd0 + 6, "descriptors {fd0} -> {fd_max}");
    assert_eq!(u(&s, "command_timeouts"), 0, "{}", brief(&s));
    assert_eq!(u(&s, "commands_lost"), 0, "{}", brief(&s));
    let f = one_complete_game(&tmp.path("state/sessions"));
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    let (p99, jmax) = jitter(&s);
    Row {
        name: "closing command peers",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 60 + cycles,
            faults: 60 + cycles,
            sessions: 1,
            records_lost: lost_records(&f, true),
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&s, "missed_ticks"),
        },
        note: format!(
            "60 before the shim, {cycles} during the game; fds {fd0} -> {fd1}, at most {fd_max}; {} commands resent, 0 lost, 0 timeouts",
            u(&s, "resent")
        ),
    }
}

#[test]
fn command_connections_that_close_lose_no_command_and_hold_no_descriptor() {
    short(closing_command_peers);
}

/// The simulator stopped (SIGSTOP) for 10 s mid-game and continued: it
/// reconnects and closes its old connections, the daemon pauses and
/// resumes the game, and every command gets its reply.
fn stopped_simulator(_len: &Len) -> Row {
    let t = Instant::now();
    // The command timeout (4 s at scale 10) outlasts the shim timeout
    // (3 s), so a stopped robot pauses the game rather than timing out a
    // command: any timeout is a command lost.
    let cfg = config(
        "stats_interval_s = 1",
        "",
        "start = \"immediately\"\nstart_delay_s = 0\nbetween_sessions_s = 0\npause_timeout_s = 600",
        "command_timeout_s = 40",
    );
    let tmp = Tmp::new("sigstop");
    install_qtables(&tmp);
    let mut d = spawn_daemon(
        &tmp,
        &cfg,
        &[
            "--time-scale",
            "10",
            "--sessions",
            "1",
            "--seed",
            "6",
            "--language",
            "en",
        ],
        "daemon.log",
    );
    let pid = d.id();
    let mut sim = spawn_sim(&tmp, "sim", "healthy", 10.0, 6, Some(1), false);
    let dir = tmp.path("state/sessions");
    let asked = |n: usize| {
        session_files(&dir)
            .first()
            .and_then(|p| session::read(p).ok())
            .is_some_and(|f| question_indices(&f).len() >= n)
    };
    assert!(
        wait_for(Duration::from_secs(30), || asked(2)),
        "{}",
        logs(&tmp.0)
    );
    let sim_fds = fd_count(sim.id()).unwrap_or(0);
    signal(&sim, "STOP");
    std::thread::sleep(Duration::from_secs(10));
    signal(&sim, "CONT");
    let sim_log = || std::fs::read_to_string(tmp.path("sim.log")).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(10), || sim_log()
            .contains("connecting again")),
        "{}",
        logs(&tmp.0)
    );
    let daemon_log = || std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    assert!(
        wait_for(Duration::from_secs(10), || daemon_log()
            .matches("robot connected")
            .count()
            >= 2),
        "{}",
        logs(&tmp.0)
    );
    // The old connections are closed: the simulator holds what it held.
    let closed = wait_for(Duration::from_secs(5), || {
        fd_count(sim.id()).unwrap_or(0) <= sim_fds
    });
    let sim_fds_after = fd_count(sim.id()).unwrap_or(0);
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let s = finished(&mut d, &tmp.path("summary.json"), Duration::from_secs(120));
    kill(&mut sim);
    eprintln!(
        "stopped simulator: its fds {sim_fds} -> {sim_fds_after}\n{}",
        brief(&s)
    );
    assert!(
        closed,
        "the simulator kept its old connections: fds {sim_fds} -> {sim_fds_after}"
    );
    assert_eq!(u(&s, "robot_lost"), 1, "{}", brief(&s));
    assert_eq!(u(&s, "command_timeouts"), 0, "{}", brief(&s));
    let f = one_complete_game(&dir);
    let p = panics(&tmp.0);
    assert_eq!(p, 0, "{}", logs(&tmp.0));
    let (p99, jmax) = jitter(&s);
    Row {
        name: "simulator SIGSTOP 10 s",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 0,
            faults: 1,
            sessions: 1,
            records_lost: lost_records(&f, true),
            panics: p,
            peak_rss_kb: hwm,
            jitter_p99_ms: p99,
            jitter_max_ms: jmax,
            missed_ticks: u(&s, "missed_ticks"),
        },
        note: format!(
            "paused and resumed, reconnected with its old connections closed (fds {sim_fds} -> {sim_fds_after}), score {}/8, 0 command timeouts",
            f.records.iter().filter(|r| matches!(r, Record::Question { answer, .. } if answer.right)).count()
        ),
    }
}

#[test]
fn a_stopped_and_continued_simulator_reconnects_and_loses_no_command() {
    short(stopped_simulator);
}

/// Sums the suppressed-line counts a log reports for lines containing `what`.
fn suppressed(log: &str, what: &str) -> u64 {
    let mut n = 0;
    for l in log.lines() {
        if l.contains(what) {
            if let Some(x) = l.split(" (").last().and_then(|x| x.split(' ').next()) {
                if l.contains("similar line") {
                    n += x.parse::<u64>().unwrap_or(0);
                }
            }
        }
        if let Some(rest) = l.split("] ").last() {
            if rest.contains("more log lines suppressed") && l.contains(what) {
                n += rest
                    .split(' ')
                    .next()
                    .and_then(|x| x.parse().ok())
                    .unwrap_or(0);
            }
        }
    }
    n
}

/// A shim whose hello and event keys carry newlines and escape bytes, then
/// 20,000 hellos of another protocol version and 2,000 caregiver events:
/// no forged line, no escape byte, a handful of lines that count the rest.
fn forged_log_lines(len: &Len) -> Row {
    let t = Instant::now();
    let cfg = config("stats_interval_s = 1", "", "start = \"caregiver\"", "");
    let tmp = Tmp::new("logs");
    install_qtables(&tmp);
    let mut d = spawn_daemon(&tmp, &cfg, &["--seed", "3"], "daemon.log");
    let pid = d.id();
    let log = || std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    assert!(wait_for(Duration::from_secs(10), || log().contains("listening:")));
    let forged = "FORGED-LINE [INFO] session ended: score 8 of 8";
    let mut c = RawPush::connect(&format!("ipc://{}/run/events.sock", tmp.0.display()));
    let hello = |protocol: u32, software: String, capabilities: Vec<String>| {
        wire::encode(&ShimMessage::Hello {
            protocol,
            software,
            capabilities,
        })
    };
    c.send(&[&hello(
        wire::PROTOCOL_VERSION,
        format!("sar_shim\n{forged}\x1b[2J\r"),
        vec![format!("tablet\n{forged}"), "\x1b]0;pwned\x07".into()],
    )])
    .unwrap();
    let bad_keys = 5u64;
    for i in 0..bad_keys {
        let key = format!("PeoplePerception/Person/{i}\n{forged}\x1b[31m/GazeDirection");
        let e = wire::encode(&ShimMessage::Event {
            key,
            value: "x".into(),
            ts: 1.0,
        });
        c.send(&[&e]).unwrap();
    }
    assert!(
        wait_for(Duration::from_secs(10), || log()
            .contains("robot connected")
            && log().matches("dropped event").count() >= 4),
        "{}",
        logs(&tmp.0)
    );
    let hellos = if len.full { 200_000 } else { 20_000 };
    let other = hello(
        wire::PROTOCOL_VERSION + 1,
        format!("sar_shim 2\n{forged}"),
        vec![],
    );
    let care = wire::encode(&ShimMessage::Event {
        key: "SarAdapt/Personality".into(),
        value: "introvert".into(),
        ts: 1.0,
    });
    let caregiver = 2_000u64;
    for i in 0..hellos {
        c.send(&[&other]).unwrap();
        if i % (hellos / caregiver) == 0 {
            c.send(&[&care]).unwrap();
        }
        if i % 100 == 0 {
            // Paced so that the control queue does not overflow: every
            // hello is to be counted in the log.
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    drop(c);
    std::thread::sleep(Duration::from_secs(2));
    let hwm = proc_status_kb(pid, "VmHWM").unwrap_or(0);
    let (status, _) = term(&mut d);
    assert!(status.is_some_and(|s| s.success()), "{}", logs(&tmp.0));
    let s = read_json(&tmp.path("summary.json"));
    let text = log();
    let bytes = std::fs::read(tmp.path("daemon.log")).unwrap_or_default();
    eprintln!(
        "forged log lines: {} lines, {} bytes\n{}",
        text.lines().count(),
        bytes.len(),
        brief(&s)
    );
    let starts: Vec<&str> = text.lines().filter(|l| l.starts_with("FORGED")).collect();
    assert!(starts.is_empty(), "forged lines: {starts:?}");
    let ctl: Vec<u8> = bytes
        .iter()
        .copied()
        .filter(|b| *b < 0x20 && *b != b'\n')
        .collect();
    assert!(ctl.is_empty(), "control bytes in the log: {ctl:?}");
    assert!(
        text.lines()
            .any(|l| l.contains("robot connected") && l.contains("FORGED-LINE")),
        "kept on its line"
    );
    // The other protocol's hellos: a few lines, and the rest counted.
    let what = "speaks protocol";
    let lines = text.lines().filter(|l| l.contains(what)).count() as u64;
    let told = suppressed(&text, what) + suppressed(&text, "hellos of another protocol");
    assert!(lines <= 10, "{lines} lines for {hellos} hellos");
    let refused = u(&s, "events_rejected").saturating_sub(bad_keys);
    assert_eq!(
        lines + told,
        refused,
        "every refused hello logged or counted: {}",
        brief(&s)
    );
    assert_eq!(refused + u(&s, "control_dropped"), hellos, "{}", brief(&s));
    let care_lines = text
        .lines()
        .filter(|l| l.contains("caregiver chose"))
        .count() as u64;
    assert!(care_lines <= 20, "{care_lines} caregiver lines");
    assert!(bytes.len() < 64 * 1024, "log of {} bytes", bytes.len());
    let p = panics(&tmp.0);
    assert_eq!(p, 0);
    Row {
        name: "forged and repeated log lines",
        secs: t.elapsed().as_secs_f64(),
        fig: Fig {
            inputs: 1 + bad_keys + hellos + caregiver,
            faults: 0,
            sessions: 0,
            records_lost: 0,
            panics: p,
            peak_rss_kb: hwm,
            ..Fig::default()
        },
        note: format!(
            "0 forged lines, 0 control bytes; {hellos} hellos of protocol 2 in {lines} lines (+{told} counted), log {} kB",
            bytes.len() / 1024
        ),
    }
}

#[test]
fn peers_cannot_forge_or_flood_the_log() {
    short(forged_log_lines);
}

// ---------------------------------------------------------------- 9. figures (full length)

/// The full-length runs, one after the other, then the figures table:
/// `cargo test --release --test reliability -- --ignored --nocapture figures`
#[test]
#[ignore = "full length (about 8 minutes): cargo test --release --test reliability -- --ignored --nocapture figures"]
fn figures() {
    let _g = serial();
    let mut rows = Vec::new();
    type Scenario = fn(&Len) -> Row;
    let all: [(&str, Scenario); 16] = [
        ("flood", flood),
        ("shim", shim_restarts),
        ("hang", hung_calls),
        ("state", state_faults),
        ("qtable", qtable_swaps),
        ("kill", daemon_kills),
        ("soak", soak),
        ("security", security),
        ("sockets", socket_attacks),
        ("ownership", ownership),
        ("fifos", fifos),
        ("outputs", cli_outputs),
        ("bombs", decode_bombs),
        ("cmdclose", closing_command_peers),
        ("sigstop", stopped_simulator),
        ("logs", forged_log_lines),
    ];
    // SAR_FIGURES=flood,soak runs only those.
    let only = std::env::var("SAR_FIGURES").ok();
    for (name, f) in all {
        if only
            .as_deref()
            .is_some_and(|o| !o.split(',').any(|x| x == name))
        {
            continue;
        }
        let r = f(&FULL);
        eprintln!("{}", row_line(&r));
        rows.push(r);
    }
    let t = table(&rows, "full length");
    eprintln!("{t}");
}
