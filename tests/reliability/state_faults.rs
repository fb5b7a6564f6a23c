//! 4. A read-only or full state directory.

use super::*;

/// Games the daemon saw through ("session ended" lines), and lines of the
/// sim's transcript (the commands the robot got).
pub(crate) fn games(tmp: &Tmp) -> (usize, usize) {
    let log = std::fs::read_to_string(tmp.path("daemon.log")).unwrap_or_default();
    let out = std::fs::read_to_string(tmp.path("sim.out")).unwrap_or_default();
    (log.matches("session ended").count(), out.lines().count())
}

pub(crate) fn completed(dir: &Path) -> usize {
    session_files(dir)
        .iter()
        .filter(|p| session::read(p).is_ok_and(|f| f.complete))
        .count()
}

pub(crate) fn state_faults(_len: &Len) -> Row {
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
pub(crate) fn a_read_only_or_full_state_directory_is_logged_and_the_sessions_go_on() {
    short(state_faults);
}
