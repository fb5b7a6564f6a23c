//! `sar-adapt preflight`: can this robot run a session? A technician runs it
//! before anyone sits down. It runs the NAOqi shim in its `--preflight` mode
//! (NAOqi, its version, languages, extractors, animations, tablet,
//! Autonomous Life, the Python and its modules: one JSON line per check)
//! with the animation paths and language of the personalities and config
//! the daemon loads, checks the daemon's own sockets itself, and prints one
//! line per check with the fix for each failure. Exit 1 when something
//! blocks a session (`FAIL`), 0 otherwise (`WARN` lines do not block).

use super::{Failure, Outcome};
use crate::config::{Config, Endpoint};
use crate::game::language::Language;
use crate::wire::{self, DaemonMessage};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use zeromq::{Socket, SocketRecv};

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Run it on the robot as the user the daemon and the shim run as (nao), with the \
daemon running. The shim's interpreter: --python, else $SAR_SHIM_PYTHON, else the one install.sh wrote \
into the launcher beside this binary (the Python that imports NAOqi's qi), else python3. Exit 0: a \
session can run; 1: a FAIL line says what blocks it and how to fix it; 2: bad arguments."
)]
pub struct Args {
    /// The daemon's config (its endpoints, language and personalities).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override daemon.runtime_dir (where the daemon's ipc sockets are).
    #[arg(long, value_name = "DIR")]
    runtime_dir: Option<String>,
    /// Python to run the shim with.
    #[arg(long, value_name = "PYTHON")]
    python: Option<PathBuf>,
    /// The shim (default: share/sar-adapt/shim/sar_shim.py of this installation).
    #[arg(long, value_name = "PATH")]
    shim: Option<PathBuf>,
    /// NAOqi's URL (default the shim's: $SAR_NAOQI_URL, else tcp://127.0.0.1:9559).
    #[arg(long, value_name = "URL")]
    qi_url: Option<String>,
    /// NAOqi 2.9 user (the password from $SAR_NAOQI_PASSWORD or --password-file).
    #[arg(long, value_name = "USER")]
    user: Option<String>,
    /// File whose first line is the NAOqi 2.9 password.
    #[arg(long, value_name = "FILE")]
    password_file: Option<PathBuf>,
    /// The tablet page to fetch (default the shim's).
    #[arg(long, value_name = "URL")]
    tablet_url: Option<String>,
    /// The shim's --autonomous-life setting to judge Autonomous Life by.
    #[arg(long, value_name = "disabled|leave")]
    autonomous_life: Option<String>,
    /// How long to wait for the daemon's first message, in seconds.
    #[arg(long, default_value_t = 3.0, value_name = "S")]
    daemon_wait: f64,
}

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
struct Check {
    check: String,
    status: String,
    detail: String,
    #[serde(default)]
    fix: String,
}

impl Check {
    fn new(check: &str, status: &str, detail: String, fix: &str) -> Check {
        Check {
            check: check.into(),
            status: status.into(),
            detail,
            fix: fix.into(),
        }
    }
}

pub fn run(a: Args) -> Outcome {
    if !(a.daemon_wait.is_finite() && (0.1..=60.0).contains(&a.daemon_wait)) {
        return Err(Failure::Input(format!(
            "--daemon-wait {}: must be between 0.1 and 60 seconds",
            a.daemon_wait
        )));
    }
    let mut cfg = match &a.config {
        Some(p) => Config::load(p),
        None => Config::defaults(),
    }
    .map_err(|e| Failure::Input(e.to_string()))?;
    if let Some(d) = &a.runtime_dir {
        cfg.daemon.runtime_dir = d.clone();
    }
    let paths = crate::daemon::animation_paths(&cfg).map_err(Failure::Input)?;
    let language = Language::from_code(&cfg.session.language)
        .unwrap_or(Language::It)
        .naoqi_name();
    let runtime = crate::config::runtime_dir(&cfg.daemon);
    let (ev, cmd) = crate::daemon::endpoints(&cfg, &runtime).map_err(Failure::Input)?;

    println!("sar-adapt preflight: can this robot run a session?");
    let mut checks = robot_checks(&a, &paths, language);
    checks.extend(daemon_checks(
        &ev,
        &cmd,
        Duration::from_secs_f64(a.daemon_wait),
    ));
    let (mut fails, mut warns) = (0, 0);
    for c in &checks {
        let tag = match c.status.as_str() {
            "ok" => "ok  ",
            "warn" => {
                warns += 1;
                "WARN"
            }
            _ => {
                fails += 1;
                "FAIL"
            }
        };
        let fix = if c.status != "ok" && !c.fix.is_empty() {
            format!(" -> fix: {}", c.fix)
        } else {
            String::new()
        };
        println!("  {tag}  {:<16} {}{fix}", c.check, c.detail);
    }
    if fails > 0 {
        println!("preflight: {fails} problem(s) block a session (FAIL); {warns} warning(s)");
        return Err(Failure::Runtime(format!(
            "this robot cannot run a session yet: {fails} check(s) failed"
        )));
    }
    println!("preflight: a session can run ({warns} warning(s))");
    Ok(())
}

/// The installation's shim, the launcher's interpreter (and PYTHONPATH).
fn installed() -> (Option<PathBuf>, Option<(String, String)>) {
    let exe = std::env::current_exe().ok();
    let bin = exe.as_deref().and_then(Path::parent);
    let shim = bin
        .and_then(Path::parent)
        .map(|p| p.join("share/sar-adapt/shim/sar_shim.py"))
        .filter(|p| p.is_file())
        .or_else(|| {
            let dev = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/shim/sar_shim.py");
            dev.is_file().then_some(dev)
        });
    let launcher = bin
        .map(|b| b.join("sar-adapt-launch.sh"))
        .and_then(|p| std::fs::read_to_string(p).ok());
    let python = launcher.and_then(|text| {
        let value = |name: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(&format!("{name}=\"")))
                .and_then(|v| v.strip_suffix('"'))
                .map(str::to_string)
        };
        let py = value("INSTALLED_PYTHON").filter(|p| !p.is_empty())?;
        Some((py, value("INSTALLED_PYTHONPATH").unwrap_or_default()))
    });
    (shim, python)
}

/// The shim's `--preflight` checks.
fn robot_checks(a: &Args, paths: &[String], language: &str) -> Vec<Check> {
    let (found_shim, found_python) = installed();
    let Some(shim) = a.shim.clone().or(found_shim) else {
        return vec![Check::new(
            "shim",
            "fail",
            "no sar_shim.py beside this installation".into(),
            "give --shim PATH, or reinstall the bundle (install.sh)",
        )];
    };
    let (python, pythonpath) = match (&a.python, std::env::var_os("SAR_SHIM_PYTHON")) {
        (Some(p), _) => (p.clone(), String::new()),
        (None, Some(p)) if !p.is_empty() => (PathBuf::from(p), String::new()),
        _ => match found_python {
            Some((py, pp)) => (PathBuf::from(py), pp),
            None => (PathBuf::from("python3"), String::new()),
        },
    };
    let mut c = Command::new(&python);
    c.arg(&shim)
        .arg("--preflight")
        .args(["--preflight-language", language])
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stdin(Stdio::null());
    for p in paths {
        c.args(["--preflight-animation", p]);
    }
    if let Some(u) = &a.qi_url {
        c.args(["--qi-url", u]);
    }
    if let Some(u) = &a.user {
        c.args(["--user", u]);
    }
    if let Some(f) = &a.password_file {
        c.arg("--password-file").arg(f);
    }
    if let Some(u) = &a.tablet_url {
        c.args(["--tablet-url", u]);
    }
    if let Some(l) = &a.autonomous_life {
        c.args(["--autonomous-life", l]);
    }
    if !pythonpath.is_empty() {
        let joined = match std::env::var("PYTHONPATH") {
            Ok(old) if !old.is_empty() => format!("{pythonpath}:{old}"),
            _ => pythonpath.clone(),
        };
        c.env("PYTHONPATH", joined);
    }
    let out = match c.output() {
        Ok(o) => o,
        Err(e) => {
            return vec![Check::new(
                "python",
                "fail",
                format!("cannot run {}: {e}", python.display()),
                "give --python (NAOqi 2.5: the Python 2.7 that imports qi), or rerun install.sh",
            )]
        }
    };
    let mut checks: Vec<Check> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    if !checks.iter().any(|c| c.check == "naoqi") {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").trim().to_string();
        checks.push(Check::new(
            "shim",
            "fail",
            format!(
                "{} {} --preflight gave no NAOqi check ({}): {last}",
                python.display(),
                shim.display(),
                out.status
            ),
            "run it by hand with --log-level debug to see why",
        ));
    }
    checks
}

/// The daemon's sockets: events accepts a connection, commands sends the
/// daemon's heartbeat (or hello). Nothing is sent to the daemon.
fn daemon_checks(ev: &Endpoint, cmd: &Endpoint, wait: Duration) -> Vec<Check> {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            return vec![Check::new(
                "daemon",
                "fail",
                format!("cannot start a runtime: {e}"),
                "",
            )]
        }
    };
    let fix =
        "start the daemon (systemctl --user start sar-adapt, or sar-adapt-launch.sh start) and \
               check that --config/--runtime-dir name its sockets";
    rt.block_on(async {
        let mut out = Vec::new();
        let mut push = zeromq::PushSocket::new();
        match tokio::time::timeout(wait, push.connect(&ev.zmq())).await {
            Ok(Ok(())) => out.push(Check::new(
                "daemon_events",
                "ok",
                format!("{} accepts the shim", ev.zmq()),
                "",
            )),
            Ok(Err(e)) => out.push(Check::new(
                "daemon_events",
                "fail",
                format!("{}: {e}", ev.zmq()),
                fix,
            )),
            Err(_) => out.push(Check::new(
                "daemon_events",
                "fail",
                format!("{}: no answer within {:.1} s", ev.zmq(), wait.as_secs_f64()),
                fix,
            )),
        }
        let _ = push.close().await;
        let mut pull = zeromq::PullSocket::new();
        let got = tokio::time::timeout(wait, async {
            pull.connect(&cmd.zmq()).await.map_err(|e| e.to_string())?;
            loop {
                let m = pull.recv().await.map_err(|e| e.to_string())?;
                let Some(frame) = m.get(0) else { continue };
                match wire::decode_daemon(frame) {
                    Ok(DaemonMessage::Hello { software, .. }) => {
                        return Ok::<String, String>(software)
                    }
                    Ok(DaemonMessage::Heartbeat { .. }) => return Ok(String::new()),
                    _ => continue,
                }
            }
        })
        .await;
        out.push(match got {
            Ok(Ok(software)) => Check::new(
                "daemon_commands",
                "ok",
                if software.is_empty() {
                    format!("{} sends the daemon's heartbeats", cmd.zmq())
                } else {
                    format!("{} sends the daemon's hello ({software})", cmd.zmq())
                },
                "",
            ),
            Ok(Err(e)) => Check::new(
                "daemon_commands",
                "fail",
                format!("{}: {e}", cmd.zmq()),
                fix,
            ),
            Err(_) => Check::new(
                "daemon_commands",
                "fail",
                format!(
                    "{}: no heartbeat from the daemon within {:.1} s",
                    cmd.zmq(),
                    wait.as_secs_f64()
                ),
                fix,
            ),
        });
        let _ = pull.close().await;
        out
    })
}
