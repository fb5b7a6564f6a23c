//! systemd's notify protocol (`sd_notify`), without libsystemd: one
//! datagram per message to `$NOTIFY_SOCKET`. `READY=1` once the sockets are
//! up, `STATUS=` lines for `systemctl status`, and `WATCHDOG=1` at half of
//! `$WATCHDOG_USEC`, sent only from the loop, so a stalled loop stops the
//! pings and systemd restarts the daemon.

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// A connection to systemd's notify socket (or nothing, outside systemd).
pub struct Notifier {
    sock: Option<(UnixDatagram, String)>,
    /// Half the watchdog interval, when systemd asked for pings.
    pub watchdog: Option<Duration>,
    pub failures: u64,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET` and `WATCHDOG_USEC` (honouring `WATCHDOG_PID`).
    pub fn from_env() -> Notifier {
        let path = std::env::var("NOTIFY_SOCKET")
            .ok()
            .filter(|p| !p.is_empty());
        let sock = path.and_then(|p| UnixDatagram::unbound().ok().map(|s| (s, p)));
        let pid_ok = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .map(|p| p == std::process::id())
            .unwrap_or(true);
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|us| *us > 0 && pid_ok)
            .map(|us| Duration::from_micros(us / 2));
        Notifier {
            sock,
            watchdog,
            failures: 0,
        }
    }

    /// Whether a notify socket is configured.
    pub fn enabled(&self) -> bool {
        self.sock.is_some()
    }

    /// Sends one notification (e.g. `READY=1`); failures are counted, not fatal.
    pub fn send(&mut self, msg: &str) {
        let Some((sock, path)) = &self.sock else {
            return;
        };
        let r = if let Some(name) = path.strip_prefix('@') {
            abstract_send(sock, name, msg)
        } else {
            sock.send_to(msg.as_bytes(), path).map(|_| ())
        };
        if r.is_err() {
            self.failures += 1;
        }
    }
}

#[cfg(target_os = "linux")]
fn abstract_send(sock: &UnixDatagram, name: &str, msg: &str) -> std::io::Result<()> {
    use std::os::linux::net::SocketAddrExt;
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
    sock.send_to_addr(msg.as_bytes(), &addr).map(|_| ())
}

#[cfg(not(target_os = "linux"))]
fn abstract_send(_: &UnixDatagram, _: &str, _: &str) -> std::io::Result<()> {
    Err(std::io::Error::other("abstract sockets need Linux"))
}
