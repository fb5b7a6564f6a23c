//! The daemon's configuration (`sar-adapt run --config FILE`): every key,
//! with its default, is documented in `assets/config/sar-adapt.toml`, which
//! is also compiled in as the defaults. Unknown keys are refused; every
//! value is checked with a one-line error naming the key.
//!
//! Paths left empty resolve at start: the state directory from systemd's
//! `$STATE_DIRECTORY`, else `$XDG_STATE_HOME/sar-adapt`, else
//! `~/.local/state/sar-adapt`; the runtime directory (ipc sockets) from
//! `$RUNTIME_DIRECTORY`, else `$XDG_RUNTIME_DIR/sar-adapt`, else
//! `/tmp/sar-adapt-<uid>`; both are created 0700.

use crate::assets::{self, AssetError, Checker, Source};
use crate::game::perception::PerceptionConfig;
use serde::Deserialize;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

/// The shipped, documented defaults.
pub const DEFAULT_CONFIG: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/config/sar-adapt.toml"
));

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub daemon: DaemonConfig,
    pub endpoints: Endpoints,
    pub session: SessionConfig,
    pub game: GameConfig,
    pub perception: PerceptionConfig,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    pub rate_hz: f64,
    pub state_dir: String,
    pub runtime_dir: String,
    pub qtable_dir: String,
    pub qtable_poll_s: f64,
    pub stats_interval_s: f64,
    pub log_level: String,
    pub time_scale: f64,
    pub max_events_per_tick: usize,
    pub event_queue: usize,
    pub fault_injection: bool,
    pub assets_dir: String,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Endpoints {
    pub events: String,
    pub commands: String,
    pub allow_remote: bool,
    pub heartbeat_s: f64,
    pub shim_timeout_s: f64,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub personality: String,
    pub profile: String,
    pub recipe: String,
    pub language: String,
    pub start: String,
    pub start_delay_s: f64,
    pub between_sessions_s: f64,
    pub pause_timeout_s: f64,
    pub condition: String,
    pub exploration: f64,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GameConfig {
    pub answer_timeout_s: f64,
    pub repeat_on_timeout: bool,
    pub min_confidence: f64,
    pub ready_timeout_s: f64,
    pub command_timeout_s: f64,
    pub tablet: bool,
    pub word_spotting: bool,
    pub barge_in: String,
    pub cannot_listen_limit: u32,
}

/// A checked ZeroMQ endpoint.
#[derive(Debug, Clone, PartialEq)]
pub enum Endpoint {
    Ipc(PathBuf),
    Tcp { ip: IpAddr, port: u16 },
}

impl Endpoint {
    /// Parses `ipc://PATH` or `tcp://IP:PORT` (IP literals only: nothing
    /// needs name resolution at run time). A TCP address that is not
    /// loopback is refused unless `allow_remote`.
    pub fn parse(s: &str, allow_remote: bool) -> Result<Endpoint, String> {
        if let Some(p) = s.strip_prefix("ipc://") {
            if p.is_empty() || p.len() > 100 {
                return Err(format!("`{s}`: ipc path must be 1 to 100 bytes"));
            }
            return Ok(Endpoint::Ipc(PathBuf::from(p)));
        }
        if let Some(rest) = s.strip_prefix("tcp://") {
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| format!("`{s}`: expected tcp://IP:PORT"))?;
            let host = host.trim_start_matches('[').trim_end_matches(']');
            let ip: IpAddr = host.parse().map_err(|_| {
                format!("`{s}`: `{host}` is not an IP literal (names are not resolved)")
            })?;
            let port: u16 = port.parse().map_err(|_| format!("`{s}`: bad port"))?;
            if !ip.is_loopback() && !allow_remote {
                return Err(format!("`{s}` is not loopback: set endpoints.allow_remote = true to accept remote peers"));
            }
            return Ok(Endpoint::Tcp { ip, port });
        }
        Err(format!("`{s}`: expected ipc://PATH or tcp://IP:PORT"))
    }

    /// The zeromq crate's form.
    pub fn zmq(&self) -> String {
        match self {
            Endpoint::Ipc(p) => format!("ipc://{}", p.display()),
            Endpoint::Tcp {
                ip: IpAddr::V6(ip),
                port,
            } => format!("tcp://[{ip}]:{port}"),
            Endpoint::Tcp { ip, port } => format!("tcp://{ip}:{port}"),
        }
    }

    /// Whether the endpoint accepts peers from other machines.
    pub fn is_remote(&self) -> bool {
        matches!(self, Endpoint::Tcp { ip, .. } if !ip.is_loopback())
    }
}

impl Config {
    /// The shipped defaults.
    pub fn defaults() -> Result<Config, AssetError> {
        let c: Config = assets::parse_toml("assets/config/sar-adapt.toml", DEFAULT_CONFIG)?;
        c.check("assets/config/sar-adapt.toml")?;
        Ok(c)
    }

    /// Loads a config file over the defaults: keys missing from the file
    /// keep their default.
    pub fn load(path: &Path) -> Result<Config, AssetError> {
        let name = path.display().to_string();
        let text = assets::read_limited(path, assets::MAX_TOML_BYTES)?;
        Self::from_str_over_defaults(&name, &text)
    }

    /// Parses `text` over the defaults.
    pub fn from_str_over_defaults(name: &str, text: &str) -> Result<Config, AssetError> {
        let mut base: toml::Table = toml::from_str(DEFAULT_CONFIG).map_err(|e| {
            AssetError::new(
                "assets/config/sar-adapt.toml",
                None,
                e.message().to_string(),
            )
        })?;
        let over: toml::Table = assets::parse_toml(name, text)?;
        merge(&mut base, over);
        let merged =
            toml::to_string(&base).map_err(|e| AssetError::new(name, None, e.to_string()))?;
        let c: Config = assets::parse_toml(name, &merged).map_err(|mut e| {
            // Line numbers refer to the merged text; name the file only.
            e.file = name.to_string();
            e
        })?;
        c.check(name)?;
        Ok(c)
    }

    /// Checks every value.
    pub fn check(&self, file: &str) -> Result<(), AssetError> {
        let mut c = Checker::new(file);
        let d = &self.daemon;
        c.range("daemon.rate_hz", d.rate_hz, 1.0, 1000.0);
        c.range("daemon.qtable_poll_s", d.qtable_poll_s, 0.05, 3600.0);
        c.range("daemon.stats_interval_s", d.stats_interval_s, 1.0, 86400.0);
        c.range("daemon.time_scale", d.time_scale, 0.01, 1000.0);
        if !["error", "warn", "info", "debug", "trace"].contains(&d.log_level.as_str()) {
            c.fail(
                "daemon.log_level",
                format!(
                    "`{}`: expected error, warn, info, debug or trace",
                    d.log_level
                ),
            );
        }
        if d.max_events_per_tick == 0 || d.max_events_per_tick > 1_000_000 {
            c.fail("daemon.max_events_per_tick", "must be 1 to 1000000");
        }
        if d.event_queue < 16 || d.event_queue > 1_000_000 {
            c.fail("daemon.event_queue", "must be 16 to 1000000");
        }
        let e = &self.endpoints;
        for (k, v) in [
            ("endpoints.events", &e.events),
            ("endpoints.commands", &e.commands),
        ] {
            if !v.is_empty() {
                if let Err(m) = Endpoint::parse(v, e.allow_remote) {
                    c.fail(k, m);
                }
            }
        }
        c.range("endpoints.heartbeat_s", e.heartbeat_s, 0.05, 60.0);
        c.range("endpoints.shim_timeout_s", e.shim_timeout_s, 0.2, 600.0);
        if e.shim_timeout_s.is_finite()
            && e.heartbeat_s.is_finite()
            && e.shim_timeout_s < 2.0 * e.heartbeat_s
        {
            c.fail(
                "endpoints.shim_timeout_s",
                "must be at least twice endpoints.heartbeat_s",
            );
        }
        let s = &self.session;
        if crate::game::personality::Personality::from_label(&s.personality).is_none() {
            c.fail(
                "session.personality",
                format!("`{}`: expected extrovert or introvert", s.personality),
            );
        }
        if crate::game::Profile::from_label(&s.profile).is_none() {
            c.fail(
                "session.profile",
                format!("`{}`: expected healthy or mci", s.profile),
            );
        }
        if crate::game::language::Language::from_code(&s.language).is_none() {
            c.fail(
                "session.language",
                format!("`{}`: expected it or en", s.language),
            );
        }
        if s.recipe.is_empty() {
            c.fail("session.recipe", "must name a recipe");
        }
        if !["presence", "immediately", "caregiver"].contains(&s.start.as_str()) {
            c.fail(
                "session.start",
                format!("`{}`: expected presence, immediately or caregiver", s.start),
            );
        }
        c.range("session.start_delay_s", s.start_delay_s, 0.0, 3600.0);
        c.range(
            "session.between_sessions_s",
            s.between_sessions_s,
            0.0,
            86400.0,
        );
        c.range("session.pause_timeout_s", s.pause_timeout_s, 1.0, 86400.0);
        if crate::game::condition::Condition::from_label(&s.condition).is_none() {
            c.fail(
                "session.condition",
                format!(
                    "`{}`: {}",
                    s.condition,
                    crate::game::condition::Condition::EXPECTED
                ),
            );
        }
        c.range("session.exploration", s.exploration, 0.0, 1.0);
        let g = &self.game;
        c.range("game.answer_timeout_s", g.answer_timeout_s, 1.0, 600.0);
        c.range("game.min_confidence", g.min_confidence, 0.0, 1.0);
        c.range("game.ready_timeout_s", g.ready_timeout_s, 1.0, 600.0);
        c.range("game.command_timeout_s", g.command_timeout_s, 1.0, 600.0);
        if crate::game::BargeIn::from_label(&g.barge_in).is_none() {
            c.fail(
                "game.barge_in",
                format!("`{}`: expected ignore or wait", g.barge_in),
            );
        }
        if g.cannot_listen_limit > 8 {
            c.fail("game.cannot_listen_limit", "must be 0 to 8");
        }
        if let Err(m) = self.perception.check() {
            c.fail("perception", m);
        }
        c.finish()
    }
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Resolves the state directory.
pub fn state_dir(cfg: &DaemonConfig) -> PathBuf {
    if !cfg.state_dir.is_empty() {
        return PathBuf::from(&cfg.state_dir);
    }
    if let Some(d) = env_path("STATE_DIRECTORY") {
        // systemd may pass several, colon-separated: the first is ours.
        return PathBuf::from(d.to_string_lossy().split(':').next().unwrap_or_default());
    }
    if let Some(d) = env_path("XDG_STATE_HOME") {
        return d.join("sar-adapt");
    }
    match env_path("HOME") {
        Some(h) => h.join(".local/state/sar-adapt"),
        None => PathBuf::from("/var/lib/sar-adapt"),
    }
}

/// Resolves the runtime directory (ipc sockets).
pub fn runtime_dir(cfg: &DaemonConfig) -> PathBuf {
    if !cfg.runtime_dir.is_empty() {
        return PathBuf::from(&cfg.runtime_dir);
    }
    if let Some(d) = env_path("RUNTIME_DIRECTORY") {
        return PathBuf::from(d.to_string_lossy().split(':').next().unwrap_or_default());
    }
    if let Some(d) = env_path("XDG_RUNTIME_DIR") {
        return d.join("sar-adapt");
    }
    PathBuf::from(format!("/tmp/sar-adapt-{}", uid()))
}

fn env_path(k: &str) -> Option<PathBuf> {
    std::env::var_os(k)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

fn uid() -> u32 {
    crate::fsutil::uid()
}

/// The default endpoint for `name` (`events` or `commands`) in `runtime`.
pub fn default_endpoint(runtime: &Path, name: &str) -> String {
    format!("ipc://{}/{name}.sock", runtime.display())
}

/// The source for a named shipped asset, for error messages.
pub fn builtin_source(rel: &str) -> Option<Source> {
    assets::builtin(rel)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_load_and_partial_files_merge() {
        let d = Config::defaults().unwrap();
        assert_eq!(d.daemon.rate_hz, 10.0);
        let c = Config::from_str_over_defaults("x.toml", "[daemon]\nrate_hz = 20\n").unwrap();
        assert_eq!(c.daemon.rate_hz, 20.0);
        assert_eq!(c.game, d.game);
    }

    #[test]
    fn bad_values_name_the_key() {
        for (text, key) in [
            ("[daemon]\nrate_hz = 0\n", "daemon.rate_hz"),
            ("[daemon]\nspeed = 1\n", "unknown field `speed`"),
            ("[session]\npersonality = \"shy\"\n", "session.personality"),
            ("[game]\nbarge_in = \"shout\"\n", "game.barge_in"),
            (
                "[game]\ncannot_listen_limit = 99\n",
                "game.cannot_listen_limit",
            ),
            (
                "[endpoints]\nevents = \"tcp://10.0.0.5:5555\"\n",
                "allow_remote",
            ),
            (
                "[endpoints]\nevents = \"tcp://pepper.local:5555\"\n",
                "not an IP literal",
            ),
        ] {
            let e = Config::from_str_over_defaults("x.toml", text)
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{e} should name {key}");
            assert!(!e.contains('\n'));
        }
        let ok = Config::from_str_over_defaults(
            "x.toml",
            "[endpoints]\nallow_remote = true\nevents = \"tcp://10.0.0.5:5555\"\n",
        );
        assert!(ok.is_ok());
    }

    #[test]
    fn endpoints_parse() {
        assert_eq!(
            Endpoint::parse("tcp://127.0.0.1:5555", false)
                .unwrap()
                .zmq(),
            "tcp://127.0.0.1:5555"
        );
        assert!(Endpoint::parse("tcp://[::1]:5555", false).is_ok());
        assert!(Endpoint::parse("udp://x", false).is_err());
        assert!(Endpoint::parse("tcp://0.0.0.0:5555", false).is_err());
        assert!(Endpoint::parse("tcp://0.0.0.0:5555", true)
            .unwrap()
            .is_remote());
    }
}
