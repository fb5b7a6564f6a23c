//! Files read while the loop runs are read here, on a thread of their own.
//!
//! The loop must tick whatever the disk does: a Q-table poll or a SIGHUP
//! reload on a slow or hung file system (an SD card, a stalled network
//! mount) would otherwise stop the loop, its heartbeats and the systemd
//! watchdog. So the loop only asks ([`Loader::ask`], never blocking) and
//! takes what comes back ([`Loader::done`], a queue it selects on) between
//! ticks. Every read goes through [`crate::fsutil::open_regular`], so a FIFO
//! or device is refused rather than waited on; this thread is for what
//! open cannot promise (a slow regular file).
//!
//! The thread owns the Q-table watch ([`Tables`], with the signatures of
//! the files it has seen) and sends back each table it swaps, which the
//! loop then puts in force. A request made while the thread is still busy
//! with earlier ones is dropped and counted (a stuck disk queues nothing).

use super::qwatch::{PollOutcome, Slot, Tables};
use crate::config::Config;
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};

/// What the loop asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Job {
    /// Poll the Q-table files; `force` re-reads unchanged ones (SIGHUP).
    Qtables { force: bool },
    /// Re-read the personalities and the recipe (SIGHUP).
    Assets,
    /// Read a participant the caregiver picked, and their next recipe.
    Participant(String),
    /// Count a session of this participant as started.
    CountSession(String),
    /// Add or change a participant from the tablet page.
    SaveParticipant(super::tablet::Change),
    /// List the participants for the tablet page.
    ListParticipants,
}

/// What comes back.
pub enum Loaded {
    /// A poll's outcome and the tables it swapped in.
    Qtables {
        outcome: PollOutcome,
        swapped: Vec<Slot>,
    },
    /// Reloaded personalities and recipe, or why not.
    Assets(Result<Box<super::Assets>, String>),
    /// A participant read (or why not).
    Participant(String, Result<Box<super::study::Chosen>, String>),
    /// A session counted: the participant's new count (or why not).
    Counted(String, Result<u64, String>),
    /// A participant written from the tablet page (or why not).
    Saved(
        String,
        Result<crate::study::participants::Participant, String>,
    ),
    /// The participants listed, and how many more there are (or why not).
    Listed(Result<(Vec<super::tablet::Listed>, usize), String>),
}

/// Requests that may wait for the thread.
const PENDING: usize = 4;

/// The loop's handle on the loader thread.
pub struct Loader {
    jobs: Option<SyncSender<Job>>,
    /// Results, in the order asked.
    pub done: tokio::sync::mpsc::Receiver<Loaded>,
    /// Requests dropped because the thread was still busy.
    pub busy_drops: u64,
}

impl Loader {
    /// Starts the thread with the tables loaded at start (their watch
    /// state) and the config (where the personalities and recipe are).
    pub fn start(tables: Tables, cfg: Config) -> Result<Loader, String> {
        let (tx, rx) = sync_channel::<Job>(PENDING);
        let (done_tx, done) = tokio::sync::mpsc::channel(PENDING + 1);
        std::thread::Builder::new()
            .name("loader".into())
            .spawn(move || {
                let mut tables = tables;
                for job in rx {
                    let out = match job {
                        Job::Qtables { force } => {
                            let before: Vec<u32> = tables.slots.iter().map(|s| s.crc).collect();
                            let outcome = tables.poll(force);
                            let swapped = tables
                                .slots
                                .iter()
                                .zip(before)
                                .filter(|(s, crc)| s.crc != *crc)
                                .map(|(s, _)| s.clone())
                                .collect();
                            Loaded::Qtables { outcome, swapped }
                        }
                        Job::Assets => Loaded::Assets(super::load_assets(&cfg).map(Box::new)),
                        Job::Participant(id) => {
                            let r = super::study::load(&cfg, &id).map(Box::new);
                            Loaded::Participant(id, r)
                        }
                        Job::CountSession(id) => {
                            let r = super::study::count(&cfg, &id);
                            Loaded::Counted(id, r)
                        }
                        Job::SaveParticipant(c) => {
                            let state = crate::config::state_dir(&cfg.daemon);
                            let r = super::tablet::save_change(&state, &cfg.session, &c);
                            Loaded::Saved(c.id, r)
                        }
                        Job::ListParticipants => Loaded::Listed(super::tablet::listing(
                            &crate::config::state_dir(&cfg.daemon),
                        )),
                    };
                    // The loop has gone: so does this thread.
                    if done_tx.blocking_send(out).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| format!("cannot start the file loader thread: {e}"))?;
        Ok(Loader {
            jobs: Some(tx),
            done,
            busy_drops: 0,
        })
    }

    /// Asks for a job without waiting; `false` (and counted, with a warning
    /// now and then) when the thread is too far behind.
    pub fn ask(&mut self, job: Job) -> bool {
        let Some(tx) = &self.jobs else { return false };
        match tx.try_send(job) {
            Ok(()) => true,
            Err(TrySendError::Full(job)) | Err(TrySendError::Disconnected(job)) => {
                self.busy_drops += 1;
                let n = self.busy_drops;
                if n < 5 || n.is_power_of_two() {
                    log::warn!(
                        "file loader still busy (a slow disk?): skipped {job:?} ({n} so far)"
                    );
                }
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::qwatch::{BUILTIN_HEALTHY, BUILTIN_MCI};
    use crate::game::Profile;

    #[test]
    fn a_poll_runs_on_the_thread_and_sends_back_the_swapped_table() {
        let d = std::env::temp_dir().join(format!("sar-loader-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("healthy.qtable"), BUILTIN_HEALTHY).unwrap();
        std::fs::write(d.join("mci.qtable"), BUILTIN_MCI).unwrap();
        let tables = Tables::load(&d);
        let mut l = Loader::start(tables, Config::defaults().unwrap()).unwrap();
        std::fs::write(d.join("healthy.qtable"), BUILTIN_MCI).unwrap();
        assert!(l.ask(Job::Qtables { force: false }));
        match l.done.blocking_recv() {
            Some(Loaded::Qtables { outcome, swapped }) => {
                assert_eq!(outcome.loaded, 1);
                assert_eq!(swapped.len(), 1);
                assert_eq!(swapped[0].profile, Profile::Healthy);
            }
            _ => panic!("no poll result"),
        }
        assert!(l.ask(Job::Assets));
        assert!(matches!(
            l.done.blocking_recv(),
            Some(Loaded::Assets(Ok(_)))
        ));
        let _ = std::fs::remove_dir_all(&d);
    }
}
