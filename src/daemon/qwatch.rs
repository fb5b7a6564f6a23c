//! The Q-tables in force, and picking up new ones copied in by hand.
//!
//! `<qtable_dir>/healthy.qtable` and `mci.qtable` are checked every
//! `qtable_poll_s` (and on SIGHUP). A file whose size, modification time,
//! status-change time or inode changed is read (size-limited) and fully
//! checked; a valid table is swapped in between ticks, an invalid one
//! (partial copy, corrupt, mismatched) is refused with an error naming the
//! file and the reason, and the table in force stays. A file is only
//! re-examined when it changes again, so a refusal is logged once. At start
//! a missing or invalid file means the table built into the binary, with a
//! loud warning.

use crate::game::Profile;
use crate::qtable::QTable;
use log::{error, info, warn};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The shipped tables, compiled in.
pub const BUILTIN_HEALTHY: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/qtables/healthy.qtable"
));
pub const BUILTIN_MCI: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/qtables/mci.qtable"
));

/// The built-in table of a profile.
pub fn builtin(p: Profile) -> Option<QTable> {
    QTable::from_bytes(match p {
        Profile::Healthy => BUILTIN_HEALTHY,
        Profile::Mci => BUILTIN_MCI,
    })
    .ok()
}

/// What tells a changed file: size, modification time, inode, and the
/// status-change time, which no copy can set back (`cp -p` and `rsync -t`
/// keep the source's mtime, so a same-sized table copied in place would
/// otherwise go unnoticed).
#[derive(Debug, Clone, PartialEq)]
struct Signature {
    len: u64,
    mtime: Option<SystemTime>,
    ino: u64,
    ctime: (i64, i64),
}

fn signature(path: &Path) -> Option<Signature> {
    let m = std::fs::metadata(path).ok()?;
    #[cfg(unix)]
    let (ino, ctime) = {
        use std::os::unix::fs::MetadataExt;
        (m.ino(), (m.ctime(), m.ctime_nsec()))
    };
    #[cfg(not(unix))]
    let (ino, ctime) = (0, (0, 0));
    Some(Signature {
        len: m.len(),
        mtime: m.modified().ok(),
        ino,
        ctime,
    })
}

/// One profile's table in force.
pub struct Slot {
    pub profile: Profile,
    pub path: PathBuf,
    pub table: QTable,
    pub crc: u32,
    pub source: String,
    seen: Option<Signature>,
}

/// What a poll did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct PollOutcome {
    pub loaded: u32,
    pub refused: u32,
}

/// Both profiles' tables.
pub struct Tables {
    pub slots: Vec<Slot>,
}

impl Tables {
    /// Loads the tables from `dir`, falling back to the built-in ones.
    pub fn load(dir: &Path) -> Tables {
        let mut slots = Vec::new();
        for p in Profile::ALL {
            let path = dir.join(format!("{}.qtable", p.label()));
            let seen = signature(&path);
            let (table, source) = match QTable::load(&path) {
                Ok(t) => (t, path.display().to_string()),
                Err(e) => {
                    warn!(
                        "!!! Q-table {}: {e}; using the table built into this binary for profile `{}` !!!",
                        path.display(),
                        p.label()
                    );
                    match builtin(p) {
                        Some(t) => (t, "built-in".to_string()),
                        None => {
                            error!(
                                "built-in Q-table for `{}` is invalid; using zeros",
                                p.label()
                            );
                            (
                                QTable::zeros(crate::qtable::Provenance {
                                    user_model: p.label().into(),
                                    hyperparameters: crate::train::TrainConfig::default()
                                        .hyperparameters(),
                                    sar_adapt_version: crate::VERSION.into(),
                                }),
                                "zeros".to_string(),
                            )
                        }
                    }
                }
            };
            let crc = table.checksum();
            info!("Q-table for `{}`: {source} (crc32 {crc:08x})", p.label());
            slots.push(Slot {
                profile: p,
                path,
                table,
                crc,
                source,
                seen,
            });
        }
        Tables { slots }
    }

    /// The table for a profile.
    pub fn get(&self, p: Profile) -> &Slot {
        // Both profiles are always present (built in `load`).
        self.slots
            .iter()
            .find(|s| s.profile == p)
            .unwrap_or(&self.slots[0])
    }

    /// Checks the files; `force` re-reads them even if unchanged (SIGHUP).
    pub fn poll(&mut self, force: bool) -> PollOutcome {
        let mut out = PollOutcome::default();
        for s in &mut self.slots {
            let sig = signature(&s.path);
            if !force && sig == s.seen {
                continue;
            }
            s.seen = sig.clone();
            if sig.is_none() {
                if force {
                    warn!(
                        "Q-table {} is missing; keeping {} (crc32 {:08x})",
                        s.path.display(),
                        s.source,
                        s.crc
                    );
                }
                continue;
            }
            match QTable::load(&s.path) {
                Ok(t) => {
                    let crc = t.checksum();
                    if crc != s.crc {
                        info!(
                            "loaded new Q-table {} for `{}` (crc32 {:08x}, was {:08x}, user model `{}`, seed {})",
                            s.path.display(),
                            s.profile.label(),
                            crc,
                            s.crc,
                            t.provenance.user_model,
                            t.provenance.hyperparameters.seed
                        );
                        s.table = t;
                        s.crc = crc;
                        s.source = s.path.display().to_string();
                        out.loaded += 1;
                    }
                }
                Err(e) => {
                    error!(
                        "refused Q-table {}: {e}; keeping {} (crc32 {:08x})",
                        s.path.display(),
                        s.source,
                        s.crc
                    );
                    out.refused += 1;
                }
            }
        }
        out
    }
}
