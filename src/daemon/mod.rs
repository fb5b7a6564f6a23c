//! The on-robot daemon (`sar-adapt run`): the imperative shell around the
//! pure core. It owns the sockets ([`link`]), the clock, the files
//! ([`records`], [`qwatch`]), the signals and systemd ([`notify`]); each
//! tick of its fixed-rate loop:
//!
//! 1. drains the queues filled by the socket tasks (control first, then at
//!    most `max_events_per_tick` events): hello, heartbeats, replies,
//!    ALMemory events (perception, speech, caregiver choices);
//! 2. notices a lost robot (no message for `shim_timeout_s`) and pauses;
//! 3. samples perception, starts a session when its condition holds, and
//!    advances the [`crate::game::Game`];
//! 4. queues the game's commands and records without blocking;
//! 5. heartbeats, polls the Q-table directory, pings the watchdog, and
//!    measures its own jitter and work time ([`stats`]).
//!
//! Shutdown is a first-class path: SIGTERM/SIGINT stop the robot speaking,
//! write the session's `end` record, flush, and exit 0 well within 2 s.
//! SIGHUP re-reads the Q-tables at once.

pub mod link;
pub mod notify;
pub mod qwatch;
pub mod records;
pub mod stats;

use crate::config::{self, Config, Endpoint};
use crate::engagement::EngagementParams;
use crate::game::{Ctx, Effect, Game, Profile, Setup, Timing};
use crate::perception::{Ingest, Perception};
use crate::personality::{Personality, PersonalityProfile};
use crate::recipe::{Language, Recipe};
use crate::session::Record;
use crate::wire::{DaemonMessage, ShimMessage, PROTOCOL_VERSION};
use link::{Link, LinkCounters};
use log::{debug, error, info, warn};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::signal::unix::{signal, SignalKind};

/// How `run` was asked to behave beyond the config.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Exit after this many sessions (default: run until stopped).
    pub sessions: Option<u64>,
    /// Seed of the first session's phrase choices (then +1 per session).
    pub seed: Option<u64>,
    /// Print each decision to stdout (the demo's transcript).
    pub transcript: bool,
}

/// What a run did, for the demo, tests and benchmarks.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub sessions: u64,
    pub session_files: Vec<PathBuf>,
    pub ticks: u64,
    pub missed_ticks: u64,
    pub jitter: stats::Percentiles,
    pub work: stats::Percentiles,
    pub messages: u64,
    pub bad_messages: u64,
    pub events_dropped: u64,
    pub events_ignored: u64,
    pub events_rejected: u64,
    pub records_written: u64,
    pub record_errors: u64,
    pub qtables_loaded: u64,
    pub qtables_refused: u64,
    pub robot_lost: u64,
    pub command_timeouts: u64,
}

/// Seconds since the Unix epoch.
pub fn wall() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// `YYYYMMDDTHHMMSSZ` for a Unix time (UTC), for session ids.
pub fn utc_stamp(t: f64) -> String {
    let secs = t.max(0.0) as i64;
    let (days, rem) = (secs.div_euclid(86400), secs.rem_euclid(86400));
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        (rem % 3600) / 60,
        rem % 60
    )
}

/// Parses NAOqi's WordRecognized value `[phrase, conf, phrase, conf, ...]`.
pub fn word_hypotheses(v: &rmpv::Value) -> Option<Vec<(String, f32)>> {
    let a = v.as_array()?;
    if a.len() < 2 || a.len() > 64 {
        return None;
    }
    let mut out = Vec::new();
    for pair in a.chunks(2) {
        let [p, c] = pair else { return None };
        let phrase = p.as_str()?;
        let conf = c.as_f64().or_else(|| c.as_i64().map(|i| i as f64))?;
        if !conf.is_finite() || phrase.len() > 512 {
            return None;
        }
        out.push((phrase.to_string(), conf.clamp(0.0, 1.0) as f32));
    }
    Some(out)
}

fn caregiver_text(v: &rmpv::Value) -> Option<String> {
    v.as_str()
        .filter(|s| s.len() <= 64)
        .map(|s| s.trim().to_lowercase())
}

struct Assets {
    engagement: EngagementParams,
    personalities: Vec<(Personality, PersonalityProfile)>,
    recipe: Recipe,
}

fn load_assets(cfg: &Config) -> Result<Assets, String> {
    let engagement = EngagementParams::builtin().map_err(|e| e.to_string())?;
    let mut personalities = Vec::new();
    for p in [Personality::Extrovert, Personality::Introvert] {
        personalities.push((
            p,
            PersonalityProfile::resolve(p.label()).map_err(|e| e.to_string())?,
        ));
    }
    let recipe = Recipe::resolve(&cfg.session.recipe).map_err(|e| e.to_string())?;
    Ok(Assets {
        engagement,
        personalities,
        recipe,
    })
}

fn secs(s: f64, scale: f64) -> Duration {
    Duration::from_secs_f64((s / scale).max(0.0))
}

/// The daemon: blocks until stopped (or until `opts.sessions` sessions ran).
pub fn run(cfg: Config, opts: RunOptions) -> Result<RunSummary, String> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    rt.block_on(main_loop(cfg, opts))
}

struct Caregiver {
    personality: Option<Personality>,
    profile: Option<Profile>,
    start: bool,
}

async fn main_loop(cfg: Config, opts: RunOptions) -> Result<RunSummary, String> {
    let scale = cfg.daemon.time_scale;
    let state = config::state_dir(&cfg.daemon);
    let runtime = config::runtime_dir(&cfg.daemon);
    crate::fsutil::private_dir(&state)
        .map_err(|e| format!("cannot create state directory {}: {e}", state.display()))?;
    let ev = if cfg.endpoints.events.is_empty() {
        config::default_endpoint(&runtime, "events")
    } else {
        cfg.endpoints.events.clone()
    };
    let cmd = if cfg.endpoints.commands.is_empty() {
        config::default_endpoint(&runtime, "commands")
    } else {
        cfg.endpoints.commands.clone()
    };
    let ev = Endpoint::parse(&ev, cfg.endpoints.allow_remote)
        .map_err(|e| format!("endpoints.events: {e}"))?;
    let cmd = Endpoint::parse(&cmd, cfg.endpoints.allow_remote)
        .map_err(|e| format!("endpoints.commands: {e}"))?;
    for e in [&ev, &cmd] {
        if e.is_remote() {
            warn!("endpoint {} accepts remote peers (endpoints.allow_remote = true): anyone who can reach it can drive the robot", e.zmq());
        }
    }
    let assets = load_assets(&cfg)?;
    let qdir = if cfg.daemon.qtable_dir.is_empty() {
        state.join("qtables")
    } else {
        PathBuf::from(&cfg.daemon.qtable_dir)
    };
    let mut tables = qwatch::Tables::load(&qdir);
    let mut writer = records::RecordWriter::start(state.join("sessions"));

    let mut link = Link::bind(&ev, &cmd, cfg.daemon.event_queue).await?;
    info!("listening: events {} commands {}", ev.zmq(), cmd.zmq());
    let mut notifier = notify::Notifier::from_env();
    notifier.send("READY=1\nSTATUS=waiting for the NAOqi shim");

    let mut sigterm = signal(SignalKind::terminate()).map_err(|e| e.to_string())?;
    let mut sigint = signal(SignalKind::interrupt()).map_err(|e| e.to_string())?;
    let mut sighup = signal(SignalKind::hangup()).map_err(|e| e.to_string())?;

    let period = Duration::from_secs_f64(1.0 / cfg.daemon.rate_hz);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

    let timing = Timing {
        answer_timeout: secs(cfg.game.answer_timeout_s, scale),
        ready_timeout: secs(cfg.game.ready_timeout_s, scale),
        command_timeout: secs(cfg.game.command_timeout_s, scale),
        pause_timeout: secs(cfg.session.pause_timeout_s, scale),
        repeat_on_timeout: cfg.game.repeat_on_timeout,
        min_confidence: cfg.game.min_confidence as f32,
        tablet: cfg.game.tablet,
        word_spotting: cfg.game.word_spotting,
    };
    let heartbeat = Duration::from_secs_f64(cfg.endpoints.heartbeat_s);
    let shim_timeout = Duration::from_secs_f64(cfg.endpoints.shim_timeout_s);
    let start_delay = secs(cfg.session.start_delay_s, scale);
    let between = secs(cfg.session.between_sessions_s, scale);
    let qpoll = Duration::from_secs_f64(cfg.daemon.qtable_poll_s);
    let stats_every = Duration::from_secs_f64(cfg.daemon.stats_interval_s);

    let t0 = Instant::now();
    let mut perception = Perception::new(cfg.perception.clone());
    let mut game: Option<Game> = None;
    let mut caregiver = Caregiver {
        personality: None,
        profile: None,
        start: false,
    };
    let mut link_up = false;
    let mut tablet = false;
    let mut last_seen = Duration::ZERO;
    let mut ready_since: Option<Duration> = None;
    let mut next_start = Duration::ZERO;
    let mut last_heartbeat = Duration::ZERO;
    let mut hb_seq = 0u64;
    let mut last_qpoll = Duration::ZERO;
    let mut last_stats = Duration::ZERO;
    let mut last_watchdog = Duration::ZERO;
    let mut loop_stats = stats::LoopStats::default();
    let mut summary = RunSummary::default();
    let mut seed = opts.seed.unwrap_or_else(|| wall().to_bits());
    let mut status = String::new();
    let mut session_profile = Profile::Healthy;
    let mut session_personality = Personality::Extrovert;
    let mut stop_reason: Option<&str> = None;

    loop {
        tokio::select! {
            biased;
            _ = sigterm.recv() => stop_reason = Some("SIGTERM"),
            _ = sigint.recv() => stop_reason = Some("SIGINT"),
            _ = sighup.recv() => {
                info!("SIGHUP: re-reading Q-tables");
                let o = tables.poll(true);
                summary.qtables_loaded += o.loaded as u64;
                summary.qtables_refused += o.refused as u64;
                continue;
            }
            scheduled = interval.tick() => {
                let woke = tokio::time::Instant::now();
                let lateness = woke.saturating_duration_since(scheduled);
                let now = t0.elapsed();
                let wall_now = wall();

                // 1. Messages: control first, then a budget of events.
                let mut handled = 0usize;
                let mut inbound: Vec<ShimMessage> = Vec::new();
                while let Ok(m) = link.control.try_recv() {
                    inbound.push(m);
                }
                while handled < cfg.daemon.max_events_per_tick {
                    match link.events.try_recv() {
                        Ok(m) => { inbound.push(m); handled += 1; }
                        Err(_) => break,
                    }
                }
                let mut effects: Vec<Effect> = Vec::new();
                for m in inbound {
                    last_seen = now;
                    match m {
                        ShimMessage::Hello { protocol, software, capabilities } => {
                            if protocol != PROTOCOL_VERSION {
                                summary.events_rejected += 1;
                                error!("shim `{software}` speaks protocol {protocol}, this daemon {PROTOCOL_VERSION}: ignoring it");
                                continue;
                            }
                            tablet = capabilities.iter().any(|c| c == "tablet");
                            if !link_up {
                                info!("robot connected: {software} (capabilities: {})", capabilities.join(", "));
                            }
                            link_up = true;
                            if let Some(g) = game.as_mut() {
                                let slot = tables.get(session_profile);
                                let personality = pick(&assets.personalities, session_personality);
                                let mut ctx = Ctx { now, wall: wall_now, perception: &mut perception, table: &slot.table, personality, engagement: &assets.engagement };
                                effects.extend(g.on_link(true, &mut ctx));
                            }
                        }
                        ShimMessage::Heartbeat { .. } => {}
                        ShimMessage::Reply { id, ok, error, elapsed_ms } => {
                            if !ok {
                                debug!("command {id} failed after {elapsed_ms:.0} ms: {}", error.unwrap_or_default());
                            }
                            if let Some(g) = game.as_mut() { g.on_reply(id, ok); }
                        }
                        ShimMessage::Event { key, value, .. } => {
                            match key.as_str() {
                                "WordRecognized" => match word_hypotheses(&value) {
                                    Some(h) => if let Some(g) = game.as_mut() {
                                        let slot = tables.get(session_profile);
                                        let personality = pick(&assets.personalities, session_personality);
                                        let mut ctx = Ctx { now, wall: wall_now, perception: &mut perception, table: &slot.table, personality, engagement: &assets.engagement };
                                        effects.extend(g.on_words(&h, &mut ctx));
                                    },
                                    None => summary.events_rejected += 1,
                                },
                                "SarAdapt/Personality" => match caregiver_text(&value).as_deref().and_then(Personality::from_label) {
                                    Some(p) => { info!("caregiver chose personality {}", p.label()); caregiver.personality = Some(p); }
                                    None => summary.events_rejected += 1,
                                },
                                "SarAdapt/Profile" => match caregiver_text(&value).as_deref().and_then(Profile::from_label) {
                                    Some(p) => { info!("caregiver chose profile {}", p.label()); caregiver.profile = Some(p); }
                                    None => summary.events_rejected += 1,
                                },
                                "SarAdapt/Start" => caregiver.start = true,
                                "SarAdapt/Debug/Stall" if cfg.daemon.fault_injection => {
                                    let s = value.as_f64().or_else(|| value.as_u64().map(|v| v as f64)).unwrap_or(0.0).clamp(0.0, 60.0);
                                    warn!("fault injection: stalling the loop for {s} s");
                                    std::thread::sleep(Duration::from_secs_f64(s));
                                }
                                _ => match perception.ingest(&key, &value, now) {
                                    Ingest::Used => {}
                                    Ingest::Ignored => summary.events_ignored += 1,
                                    Ingest::Dropped(r) => {
                                        summary.events_rejected += 1;
                                        if summary.events_rejected < 5 || summary.events_rejected.is_power_of_two() {
                                            warn!("dropped event {}: {r:?} ({} so far)", truncate(&key, 80), summary.events_rejected);
                                        }
                                    }
                                },
                            }
                        }
                    }
                }

                // 2. A lost robot.
                if link_up && now.saturating_sub(last_seen) > shim_timeout {
                    link_up = false;
                    summary.robot_lost += 1;
                    warn!("robot lost: no message from the shim for {:.1} s", now.saturating_sub(last_seen).as_secs_f64());
                    if let Some(g) = game.as_mut() {
                        let slot = tables.get(session_profile);
                        let personality = pick(&assets.personalities, session_personality);
                        let mut ctx = Ctx { now, wall: wall_now, perception: &mut perception, table: &slot.table, personality, engagement: &assets.engagement };
                        effects.extend(g.on_link(false, &mut ctx));
                    }
                }

                // 3. Perception, session start, the game.
                perception.sample(now);
                if game.is_none() && link_up && now >= next_start {
                    let cond = match cfg.session.start.as_str() {
                        "immediately" => true,
                        "caregiver" => caregiver.start,
                        _ => perception.present(now),
                    };
                    if cond {
                        let since = *ready_since.get_or_insert(now);
                        if now.saturating_sub(since) >= start_delay || caregiver.start {
                            session_personality = caregiver.personality.or_else(|| Personality::from_label(&cfg.session.personality)).unwrap_or(Personality::Extrovert);
                            session_profile = caregiver.profile.or_else(|| Profile::from_label(&cfg.session.profile)).unwrap_or(Profile::Healthy);
                            let language = Language::from_code(&cfg.session.language).unwrap_or(Language::It);
                            let setup = Setup {
                                session_id: format!("{}-{:03}", utc_stamp(wall_now), summary.sessions + 1),
                                personality: session_personality,
                                profile: session_profile,
                                recipe: assets.recipe.clone(),
                                language,
                                seed,
                                tablet,
                            };
                            seed = seed.wrapping_add(1);
                            info!("session {} starts: personality {}, profile {}, recipe {}, language {}", setup.session_id, session_personality.label(), session_profile.label(), setup.recipe.id, language.code());
                            let slot = tables.get(session_profile);
                            let personality = pick(&assets.personalities, session_personality);
                            let mut ctx = Ctx { now, wall: wall_now, perception: &mut perception, table: &slot.table, personality, engagement: &assets.engagement };
                            game = Some(Game::new(setup, timing.clone(), &mut ctx));
                            caregiver.start = false;
                            ready_since = None;
                        }
                    } else {
                        ready_since = None;
                    }
                }
                if let Some(g) = game.as_mut() {
                    let slot = tables.get(session_profile);
                    let personality = pick(&assets.personalities, session_personality);
                    let mut ctx = Ctx { now, wall: wall_now, perception: &mut perception, table: &slot.table, personality, engagement: &assets.engagement };
                    effects.extend(g.tick(&mut ctx));
                }

                // 4. Commands and records.
                apply(&effects, &link, &writer, link_up, opts.transcript);
                let mut finished = false;
                if let Some(g) = &game {
                    let st = g.status();
                    if st != status {
                        notifier.send(&format!("STATUS=session: {st}"));
                        status = st;
                    }
                    if g.finished() {
                        summary.command_timeouts += g.timeouts() as u64;
                        finished = true;
                    }
                } else {
                    let st = if link_up { "idle, robot connected" } else { "waiting for the NAOqi shim" };
                    if st != status {
                        notifier.send(&format!("STATUS={st}"));
                        status = st.to_string();
                    }
                }
                if finished {
                    if let Some(g) = game.take() {
                        info!("session ended: score {}/{}", g.score(), g.decisions().len());
                    }
                    summary.sessions += 1;
                    next_start = now + between;
                    caregiver.personality = None;
                    caregiver.profile = None;
                    if opts.sessions.is_some_and(|n| summary.sessions >= n) {
                        stop_reason = Some("session count reached");
                    }
                }

                // 5. Housekeeping.
                if now.saturating_sub(last_heartbeat) >= heartbeat {
                    last_heartbeat = now;
                    hb_seq += 1;
                    if !link_up {
                        link.send(&DaemonMessage::Hello { protocol: PROTOCOL_VERSION, software: format!("sar-adapt {}", crate::VERSION) });
                    }
                    link.send(&DaemonMessage::Heartbeat { seq: hb_seq, ts: wall_now });
                }
                if now.saturating_sub(last_qpoll) >= qpoll {
                    last_qpoll = now;
                    let o = tables.poll(false);
                    summary.qtables_loaded += o.loaded as u64;
                    summary.qtables_refused += o.refused as u64;
                }
                if let Some(w) = notifier.watchdog {
                    if now.saturating_sub(last_watchdog) >= w {
                        last_watchdog = now;
                        notifier.send("WATCHDOG=1");
                    }
                }
                loop_stats.record(lateness, woke.elapsed(), period);
                if now.saturating_sub(last_stats) >= stats_every {
                    last_stats = now;
                    info!("{}; {}", loop_stats.period_line(), counters_line(&link.counters, &summary));
                }
                if stop_reason.is_some() {
                    break;
                }
            }
        }
        if stop_reason.is_some() {
            break;
        }
    }

    // Shutdown: stop the robot, close the session, flush, leave.
    let reason = stop_reason.unwrap_or("stopped");
    notifier.send("STOPPING=1\nSTATUS=stopping");
    if let Some(mut g) = game.take() {
        info!("{reason}: ending the session in progress");
        let slot = tables.get(session_profile);
        let personality = pick(&assets.personalities, session_personality);
        let now = t0.elapsed();
        let mut ctx = Ctx {
            now,
            wall: wall(),
            perception: &mut perception,
            table: &slot.table,
            personality,
            engagement: &assets.engagement,
        };
        let effects = g.stop(&mut ctx);
        apply(&effects, &link, &writer, link_up, opts.transcript);
        summary.command_timeouts += g.timeouts() as u64;
    }
    writer.close();
    let all = loop_stats.jitter_all.percentiles();
    let work = loop_stats.work_all.percentiles();
    info!(
        "exit ({reason}): {} ticks, jitter p50 {:.3} ms p99 {:.3} ms max {:.3} ms, work p99 {:.3} ms; {}",
        loop_stats.ticks, all.p50_ms, all.p99_ms, all.max_ms, work.p99_ms, counters_line(&link.counters, &summary)
    );
    summary.ticks = loop_stats.ticks;
    summary.missed_ticks = loop_stats.missed;
    summary.jitter = all;
    summary.work = work;
    summary.messages = LinkCounters::get(&link.counters.received);
    summary.bad_messages = link.counters.bad();
    summary.events_dropped = LinkCounters::get(&link.counters.events_dropped);
    summary.records_written = writer
        .counters
        .written
        .load(std::sync::atomic::Ordering::Relaxed);
    summary.record_errors = writer
        .counters
        .errors
        .load(std::sync::atomic::Ordering::Relaxed);
    if let Ok(rd) = std::fs::read_dir(&writer.dir) {
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
            .collect();
        files.sort();
        summary.session_files = files;
    }
    link.shutdown(Duration::from_millis(300)).await;
    Ok(summary)
}

fn pick(ps: &[(Personality, PersonalityProfile)], p: Personality) -> &PersonalityProfile {
    // Both personalities are loaded at start.
    ps.iter()
        .find(|(k, _)| *k == p)
        .map(|(_, v)| v)
        .unwrap_or(&ps[0].1)
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

fn counters_line(c: &LinkCounters, s: &RunSummary) -> String {
    format!(
        "messages {} (bad {}, events dropped on a full queue {}, ignored {}, rejected {}), commands sent {} (unsent {}, dropped {}), sessions {}, robot lost {} times",
        LinkCounters::get(&c.received),
        c.bad(),
        LinkCounters::get(&c.events_dropped),
        s.events_ignored,
        s.events_rejected,
        LinkCounters::get(&c.sent),
        LinkCounters::get(&c.unsent),
        LinkCounters::get(&c.outbound_dropped),
        s.sessions,
        s.robot_lost
    )
}

fn apply(
    effects: &[Effect],
    link: &Link,
    writer: &records::RecordWriter,
    link_up: bool,
    transcript: bool,
) {
    for e in effects {
        match e {
            Effect::Send(m) => {
                if link_up || matches!(m, DaemonMessage::StopAll { .. }) {
                    link.send(m);
                }
            }
            Effect::Record(r) => {
                if transcript {
                    print_decision(r);
                }
                writer.write((**r).clone());
            }
        }
    }
}

fn print_decision(r: &Record) {
    if let Record::Question {
        index,
        state,
        q_values,
        action,
        answer,
        perception,
        ..
    } = r
    {
        println!(
            "  sar-adapt: question {} {} | saw gaze {} smile {} -> engagement {} | Q = [{:.3}, {:.3}, {:.3}] -> {}",
            index + 1,
            if answer.right { "RIGHT" } else if answer.timed_out { "NO ANSWER" } else { "WRONG" },
            perception.gaze.label(),
            perception.smile.label(),
            state.engagement,
            q_values[0],
            q_values[1],
            q_values[2],
            action
        );
    }
}
