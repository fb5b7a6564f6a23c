//! The Python virtual environment of the NAOqi tests (`tests/python/
//! requirements.txt`, pinned: the `qi` wheel, pyzmq, msgpack) under
//! `target/py-venv`, made once and shared: the same marker (the hash of
//! the requirements and the interpreter's version) and lock directory as
//! `tests/naoqi_e2e.rs`, so either test binary may make it first.
//! Included with `#[path]` by the tests that need it.

use crate::common::repo;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime};

pub fn target_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is <target>/tmp, whatever CARGO_TARGET_DIR says.
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| repo().join("target"))
}

pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

pub fn run_logged(cmd: &mut Command, what: &str) -> Result<String, String> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("{what}: cannot run: {e}"))?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    if !out.status.success() {
        let tail: Vec<&str> = text.lines().rev().take(25).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        return Err(format!(
            "{what} failed ({}):\n{}",
            out.status,
            tail.join("\n")
        ));
    }
    Ok(text)
}

/// A lock directory (mkdir is atomic), taken over when older than 20 minutes.
pub struct DirLock(PathBuf);

impl DirLock {
    pub fn take(path: PathBuf) -> Result<DirLock, String> {
        let t = Instant::now();
        loop {
            match std::fs::create_dir(&path) {
                Ok(()) => return Ok(DirLock(path)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let stale = std::fs::metadata(&path)
                        .and_then(|m| m.modified())
                        .ok()
                        .and_then(|m| SystemTime::now().duration_since(m).ok())
                        .is_some_and(|age| age > Duration::from_secs(1200));
                    if stale {
                        let _ = std::fs::remove_dir(&path);
                        continue;
                    }
                    if t.elapsed() > Duration::from_secs(900) {
                        return Err(format!(
                            "waited 15 min for {}: remove it if no test is installing",
                            path.display()
                        ));
                    }
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => return Err(format!("cannot create {}: {e}", path.display())),
            }
        }
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn make_venv() -> Result<PathBuf, String> {
    let python = std::env::var("SAR_PYTHON").unwrap_or_else(|_| "python3".into());
    let req_path = repo().join("tests/python/requirements.txt");
    let req = std::fs::read(&req_path).map_err(|e| format!("{}: {e}", req_path.display()))?;
    let version = run_logged(Command::new(&python).arg("--version"), &format!("`{python} --version`"))
        .map_err(|e| format!("{e}\nThe NAOqi end-to-end tests need Python 3 (with venv and pip) as `python3` or $SAR_PYTHON."))?;
    let mut key = req.clone();
    key.extend_from_slice(version.trim().as_bytes());
    let marker_text = format!("{:016x} {}\n", fnv1a(&key), version.trim());
    let target = target_dir();
    std::fs::create_dir_all(&target).map_err(|e| format!("{}: {e}", target.display()))?;
    let venv = target.join("py-venv");
    let marker = venv.join(".sar-adapt-requirements");
    let py = venv.join("bin/python");
    let _lock = DirLock::take(target.join("py-venv.lock"))?;
    if std::fs::read_to_string(&marker).ok().as_deref() == Some(marker_text.as_str()) && py.exists()
    {
        eprintln!(
            "python venv: reusing {} ({})",
            venv.display(),
            marker_text.trim()
        );
        return Ok(py);
    }
    let t = Instant::now();
    eprintln!(
        "python venv: installing {} into {}",
        req_path.display(),
        venv.display()
    );
    let _ = std::fs::remove_dir_all(&venv);
    run_logged(
        Command::new(&python).args(["-m", "venv"]).arg(&venv),
        &format!("`{python} -m venv {}`", venv.display()),
    )
    .map_err(|e| format!("{e}\nOn Debian: apt-get install python3-venv."))?;
    run_logged(
        Command::new(&py)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "--no-input",
                "-q",
                "-r",
            ])
            .arg(&req_path),
        "pip install -r tests/python/requirements.txt",
    )
    .map_err(|e| {
        format!("{e}\nThe tests need PyPI (or a mirror set with PIP_INDEX_URL) the first time.")
    })?;
    std::fs::write(&marker, &marker_text).map_err(|e| format!("{}: {e}", marker.display()))?;
    eprintln!(
        "python venv: venv ready in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    Ok(py)
}

/// The venv's python (made once per process, and once per requirements file).
pub fn python() -> PathBuf {
    static VENV: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match VENV.get_or_init(make_venv) {
        Ok(p) => p.clone(),
        Err(e) => panic!("cannot set up the Python environment for the NAOqi tests:\n{e}"),
    }
}

// ---- processes ---------------------------------------------------------------
