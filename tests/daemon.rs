//! The daemon over real sockets: `sar-adapt run` and `sar-adapt sim` as
//! separate processes talking ZeroMQ over ipc, as on the robot.

mod common;

use common::*;
use sar_adapt::model::{Action, Answer, Engagement, Gaze, Smile, State};
use sar_adapt::qtable::{Provenance, QTable};
use sar_adapt::session::{self, Record};
use std::time::Duration;

fn questions(file: &session::SessionFile) -> Vec<(State, [f32; 3], String, String)> {
    file.records
        .iter()
        .filter_map(|r| match r {
            Record::Question {
                state,
                q_values,
                action,
                qtable_crc32,
                ..
            } => Some((
                State {
                    gaze: Gaze::from_label(&state.gaze)?,
                    smile: Smile::from_label(&state.smile)?,
                    answer: Answer::from_label(&state.answer)?,
                    engagement: Engagement::from_label(&state.engagement)?,
                },
                *q_values,
                action.clone(),
                qtable_crc32.clone(),
            )),
            _ => None,
        })
        .collect()
}

fn mean_voice(transcript: &str) -> (f64, f64, f64) {
    let mut v = Vec::new();
    for line in transcript.lines() {
        if let Some(rest) = line.trim_start().strip_prefix("Pepper [vol ") {
            let nums: Vec<f64> = rest
                .split(|c: char| !c.is_ascii_digit())
                .filter(|s| !s.is_empty())
                .take(3)
                .filter_map(|s| s.parse().ok())
                .collect();
            if nums.len() == 3 {
                v.push((nums[0], nums[1], nums[2]));
            }
        }
    }
    assert!(!v.is_empty(), "no robot utterances in the transcript");
    let n = v.len() as f64;
    (
        v.iter().map(|x| x.0).sum::<f64>() / n,
        v.iter().map(|x| x.1).sum::<f64>() / n,
        v.iter().map(|x| x.2).sum::<f64>() / n,
    )
}

fn game(personality: &str, profile: &str, seed: u64) -> ((f64, f64, f64), usize) {
    let name = format!("g{}{}", &personality[..1], &profile[..1]);
    let mut rig = daemon(
        &name,
        &[
            "--personality",
            personality,
            "--profile",
            profile,
            "--time-scale",
            "20",
            "--sessions",
            "1",
            "--seed",
            &seed.to_string(),
        ],
    );
    let mut sim = rig.sim(profile, 20.0, seed, Some(1));
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(90));
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(
        status.is_some_and(|s| s.success()),
        "{personality}/{profile}: daemon did not finish: {}",
        rig.log()
    );
    let files = rig.session_files();
    assert_eq!(files.len(), 1, "{personality}/{profile}");
    let f = session::read(&files[0]).unwrap();
    assert!(
        f.complete && f.bad_lines == 0,
        "{personality}/{profile}: incomplete session"
    );
    let table = QTable::load(&rig.qtables().join(format!("{profile}.qtable"))).unwrap();
    let qs = questions(&f);
    assert_eq!(qs.len(), 8, "{personality}/{profile}: 8 questions");
    for (state, q, action, crc) in &qs {
        assert_eq!(*q, table.q(*state), "Q-values recorded for {state}");
        assert_eq!(action, table.greedy(*state).label(), "action for {state}");
        assert_eq!(crc, &format!("{:08x}", table.checksum()));
    }
    match f.records.first() {
        Some(Record::Start {
            personality: p,
            profile: pr,
            ..
        }) => assert!(p == personality && pr == profile),
        other => panic!("first record {other:?}"),
    }
    // The simulator knows the truth: how well did the estimator recover
    // what the user showed?
    let truth: Vec<serde_json::Value> = std::fs::read_to_string(rig.tmp.path("truth.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let (mut gaze_ok, mut smile_ok) = (0, 0);
    for (i, (state, ..)) in qs.iter().enumerate() {
        let t = truth
            .iter()
            .find(|t| t["question"].as_u64() == Some(i as u64))
            .expect("truth for every question");
        gaze_ok += (t["gaze"].as_str() == Some(state.gaze.label())) as u32;
        smile_ok += (t["smile"].as_str() == Some(state.smile.label())) as u32;
    }
    eprintln!("{personality}/{profile}: estimator recovered gaze {gaze_ok}/8, smile {smile_ok}/8");
    assert!(
        gaze_ok >= 6 && smile_ok >= 6,
        "{personality}/{profile}: gaze {gaze_ok}/8, smile {smile_ok}/8"
    );
    // The caregiver's picture of the session.
    let svg = rig.tmp.path("session.svg");
    let o = std::process::Command::new(bin())
        .args([
            "report",
            files[0].to_str().unwrap(),
            "--out",
            svg.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pic = std::fs::read_to_string(&svg).unwrap();
    for i in 1..=8 {
        assert!(pic.contains(&format!(">Q{i}<")), "report lacks Q{i}");
    }
    for (_, _, action, _) in &qs {
        assert!(pic.contains(&format!(">{action}<")));
    }
    assert!(pic.contains(personality) && pic.contains("Score"));
    (mean_voice(&rig.sim_transcript()), qs.len())
}

#[test]
fn a_whole_game_for_each_personality_and_profile() {
    let handles: Vec<_> = [
        ("extrovert", "healthy"),
        ("extrovert", "mci"),
        ("introvert", "healthy"),
        ("introvert", "mci"),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, (p, pr))| std::thread::spawn(move || (p, game(p, pr, 10 + i as u64))))
    .collect();
    let mut voices = Vec::new();
    for h in handles {
        let (p, (v, n)) = h.join().expect("game thread");
        assert_eq!(n, 8);
        voices.push((p, v));
    }
    for (pe, e) in voices.iter().filter(|v| v.0 == "extrovert") {
        for (_, i) in voices.iter().filter(|v| v.0 == "introvert") {
            assert!(
                e.0 > i.0 && e.1 > i.1 && e.2 > i.2,
                "{pe}: extrovert voice {e:?} does not exceed introvert {i:?}"
            );
        }
    }
}

fn always(action: Action) -> QTable {
    let prov = Provenance {
        user_model: "healthy".into(),
        hyperparameters: sar_adapt::train::TrainConfig::default().hyperparameters(),
        sar_adapt_version: sar_adapt::VERSION.into(),
    };
    let mut v = vec![0.0f32; 270];
    for s in 0..90 {
        v[s * 3 + action.index()] = 1.0;
    }
    QTable::from_values(prov, v).unwrap()
}

#[test]
fn a_table_copied_in_rules_the_next_decision_and_a_corrupt_one_is_refused() {
    let mut rig = daemon(
        "qswap",
        &[
            "--profile",
            "healthy",
            "--time-scale",
            "8",
            "--sessions",
            "1",
            "--seed",
            "3",
        ],
    );
    let mut sim = rig.sim("healthy", 8.0, 3, Some(1));
    let old = QTable::load(&rig.qtables().join("healthy.qtable")).unwrap();
    let target = rig.qtables().join("healthy.qtable");
    let first = wait_for(Duration::from_secs(60), || {
        rig.session_files()
            .first()
            .and_then(|f| session::read(f).ok())
            .is_some_and(|f| !questions(&f).is_empty())
    });
    assert!(first, "no question answered: {}", rig.log());
    // A partial copy: refused, the game goes on with the old table.
    let bytes = old.to_bytes();
    std::fs::write(&target, &bytes[..bytes.len() / 2]).unwrap();
    assert!(
        wait_for(Duration::from_secs(5), || rig
            .log()
            .contains("refused Q-table")),
        "{}",
        rig.log()
    );
    // A valid new table, written beside and renamed.
    let new = always(Action::Neutral);
    new.save(&target).unwrap();
    assert!(
        wait_for(Duration::from_secs(5), || rig
            .log()
            .contains("loaded new Q-table")),
        "{}",
        rig.log()
    );
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(90));
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(status.is_some_and(|s| s.success()), "{}", rig.log());
    let f = session::read(&rig.session_files()[0]).unwrap();
    assert!(f.complete);
    let qs = questions(&f);
    assert_eq!(qs.len(), 8);
    let new_crc = format!("{:08x}", new.checksum());
    let old_crc = format!("{:08x}", old.checksum());
    let switch = qs
        .iter()
        .position(|q| q.3 == new_crc)
        .expect("no decision used the new table");
    assert!(switch >= 1, "the first decision came before the copy");
    for (i, (state, _, action, crc)) in qs.iter().enumerate() {
        if i < switch {
            assert_eq!(crc, &old_crc);
            assert_eq!(action, old.greedy(*state).label());
        } else {
            assert_eq!(crc, &new_crc, "decision {i} went back to another table");
            assert_eq!(action, "neutral");
        }
    }
    let summary = read_json(&rig.summary());
    assert!(summary["qtables_refused"].as_u64() >= Some(1));
    assert!(summary["qtables_loaded"].as_u64() >= Some(1));
}

fn send_raw(endpoint: &str, frames: Vec<Vec<Vec<u8>>>) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        use zeromq::{Socket, SocketSend};
        let mut push = zeromq::PushSocket::new();
        push.connect(endpoint).await.unwrap();
        for f in frames {
            let mut msg = zeromq::ZmqMessage::from(f[0].clone());
            for extra in &f[1..] {
                msg.push_back(extra.clone().into());
            }
            let _ = push.send(msg).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    });
}

fn mp(v: rmpv::Value) -> Vec<u8> {
    let mut b = Vec::new();
    rmpv::encode::write_value(&mut b, &v).unwrap();
    b
}

fn map(pairs: Vec<(&str, rmpv::Value)>) -> rmpv::Value {
    rmpv::Value::Map(pairs.into_iter().map(|(k, v)| (k.into(), v)).collect())
}

#[test]
fn malformed_messages_are_counted_and_dropped_while_the_game_goes_on() {
    let mut rig = daemon(
        "bad",
        &["--time-scale", "20", "--sessions", "1", "--seed", "5"],
    );
    let mut sim = rig.sim("healthy", 20.0, 5, Some(1));
    let ev = |key: &str, value: rmpv::Value| {
        map(vec![
            ("type", "event".into()),
            ("key", key.into()),
            ("value", value),
            ("ts", 1.0.into()),
        ])
    };
    let long_id = format!(
        "PeoplePerception/Person/{}/GazeDirection",
        "9".repeat(10_000)
    );
    let bad_frames: Vec<Vec<Vec<u8>>> = vec![
        vec![b"garbage".to_vec()],
        vec![vec![0xc1; 16]],
        vec![vec![]],
        vec![mp(map(vec![
            ("type", "heartbeat".into()),
            ("seq", "one".into()),
            ("ts", 1.0.into()),
        ]))],
        vec![mp(map(vec![
            ("type", "heartbeat".into()),
            ("seq", 1.into()),
            ("ts", 1.0.into()),
            ("extra", 1.into()),
        ]))],
        vec![mp(map(vec![
            ("type", "heartbeat".into()),
            ("seq", 1.into()),
            ("ts", f64::NAN.into()),
        ]))],
        vec![mp(map(vec![("type", "launch_missiles".into())]))],
        vec![b"a".to_vec(), b"b".to_vec()],
    ];
    let n_bad = bad_frames.len() as u64;
    let bad_events = vec![
        vec![mp(ev(
            "PeoplePerception/Person/1/GazeDirection",
            rmpv::Value::Array(vec![f64::NAN.into(), 0.0.into()]),
        ))],
        vec![mp(ev(
            "PeoplePerception/Person/1/SmileProperties",
            "wide".into(),
        ))],
        vec![mp(ev(
            "PeoplePerception/Person/1/LookingAtRobotScore",
            f64::INFINITY.into(),
        ))],
        vec![mp(ev(
            "PeoplePerception/PeopleList",
            rmpv::Value::Array((0..5000).map(rmpv::Value::from).collect()),
        ))],
        vec![mp(ev(
            &long_id,
            rmpv::Value::Array(vec![0.0.into(), 0.0.into()]),
        ))],
        vec![mp(ev(
            "WordRecognized",
            rmpv::Value::Array(vec![1.into(), "x".into()]),
        ))],
        vec![mp(ev("SarAdapt/Personality", "grumpy".into()))],
    ];
    let n_rejected = bad_events.len() as u64;
    let ignored = vec![vec![mp(ev(
        "Device/SubDeviceList/Battery/Charge/Sensor/Value",
        0.9.into(),
    ))]];
    let mut all = bad_frames;
    all.extend(bad_events);
    all.extend(ignored);
    // The long id frame exceeds 10 kB but stays under the message limit.
    send_raw(&rig.events(), all);
    // A frame over the 64 KiB limit: the gate closes that connection at
    // the frame's header (counted), so it goes on a connection of its own.
    send_raw(&rig.events(), vec![vec![vec![0x90; 70_000]]]);
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(90));
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(status.is_some_and(|s| s.success()), "{}", rig.log());
    let s = read_json(&rig.summary());
    // The 10,000-digit person id makes the key longer than the wire's
    // 4096-byte limit, so that one is refused by the decoder, not by perception.
    let (bad, rejected) = (
        s["bad_messages"].as_u64().unwrap_or(0),
        s["events_rejected"].as_u64().unwrap_or(0),
    );
    assert!(bad >= n_bad, "bad {bad} < {n_bad}: {s}");
    assert_eq!(s["connections_rejected"].as_u64(), Some(1), "{s}");
    assert!(
        bad + rejected >= n_bad + n_rejected,
        "bad {bad} + rejected {rejected}: {s}"
    );
    assert!(s["events_ignored"].as_u64() >= Some(1));
    assert_eq!(s["sessions"].as_u64(), Some(1));
    let f = session::read(&rig.session_files()[0]).unwrap();
    assert!(f.complete);
    assert_eq!(questions(&f).len(), 8);
}

#[test]
fn sigterm_ends_the_session_cleanly_within_two_seconds() {
    let mut rig = daemon("term", &["--time-scale", "5", "--seed", "2"]);
    let mut sim = rig.sim("mci", 5.0, 2, None);
    let going = wait_for(Duration::from_secs(60), || {
        rig.session_files()
            .first()
            .and_then(|f| session::read(f).ok())
            .is_some_and(|f| questions(&f).len() >= 2)
    });
    assert!(going, "{}", rig.log());
    let t = std::time::Instant::now();
    signal(&rig.daemon, "TERM");
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(5));
    let took = t.elapsed();
    signal(&sim, "TERM");
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(
        status.is_some_and(|s| s.success()),
        "exit {status:?}: {}",
        rig.log()
    );
    assert!(took < Duration::from_secs(2), "took {took:?}");
    let f = session::read(&rig.session_files()[0]).unwrap();
    assert!(f.complete && f.bad_lines == 0);
    assert!(matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "stopped"));
    // The robot was told to stop speaking.
    assert!(
        rig.sim_transcript().contains("stop")
            || std::fs::read_to_string(rig.tmp.path("sim.log"))
                .unwrap_or_default()
                .to_lowercase()
                .contains("stop")
    );
    // Session files are private.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&rig.session_files()[0])
            .unwrap()
            .permissions()
            .mode()
            & 0o777;
        assert_eq!(mode, 0o600);
        let dmode = std::fs::metadata(rig.sessions_dir())
            .unwrap()
            .permissions()
            .mode()
            & 0o777;
        assert_eq!(dmode, 0o700);
    }
}

#[test]
fn a_restarted_shim_is_noticed_and_the_game_resumes() {
    let mut rig = daemon(
        "restart",
        &["--time-scale", "10", "--sessions", "1", "--seed", "4"],
    );
    let mut sim = rig.sim("healthy", 10.0, 4, None);
    assert!(wait_for(Duration::from_secs(60), || {
        rig.session_files()
            .first()
            .and_then(|f| session::read(f).ok())
            .is_some_and(|f| questions(&f).len() >= 2)
    }));
    let _ = sim.kill();
    let _ = sim.wait();
    assert!(
        wait_for(Duration::from_secs(5), || rig
            .log()
            .contains("robot lost: no heartbeat")),
        "{}",
        rig.log()
    );
    let mut sim2 = rig.sim("healthy", 10.0, 40, Some(1));
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(120));
    let _ = wait_exit(&mut sim2, Duration::from_secs(5));
    assert!(status.is_some_and(|s| s.success()), "{}", rig.log());
    let f = session::read(&rig.session_files()[0]).unwrap();
    assert!(f.complete);
    assert_eq!(questions(&f).len(), 8, "game resumed and finished");
    assert!(matches!(f.records.last(), Some(Record::End { reason, .. }) if reason == "completed"));
    assert!(rig.log().matches("robot connected").count() >= 2);
}

#[test]
fn sighup_reloads_personalities_from_the_assets_dir_and_refuses_a_bad_one() {
    let tmp_assets = Tmp::new("hupassets");
    let pdir = tmp_assets.path("personalities");
    std::fs::create_dir_all(&pdir).unwrap();
    for p in ["extrovert", "introvert"] {
        std::fs::copy(
            repo().join(format!("assets/personalities/{p}.toml")),
            pdir.join(format!("{p}.toml")),
        )
        .unwrap();
    }
    let mut rig = daemon(
        "hup",
        &["--time-scale", "20", "--sessions", "1", "--seed", "6"],
    );
    // The daemon above reads the built-in files; start a second one with the assets dir.
    signal(&rig.daemon, "TERM");
    let _ = wait_exit(&mut rig.daemon, Duration::from_secs(5));
    let cfg = rig.tmp.path("config.toml");
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text = text.replace(
        "[daemon]\n",
        &format!("[daemon]\nassets_dir = \"{}\"\n", tmp_assets.0.display()),
    );
    std::fs::write(&cfg, text).unwrap();
    let mut daemon = std::process::Command::new(bin())
        .args(["run", "--config", cfg.to_str().unwrap()])
        .args([
            "--state-dir",
            rig.tmp.path("state").to_str().unwrap(),
            "--runtime-dir",
            rig.tmp.path("run").to_str().unwrap(),
        ])
        .args(["--time-scale", "20", "--sessions", "1", "--seed", "6"])
        .stderr(std::fs::File::create(rig.tmp.path("daemon2.log")).unwrap())
        .spawn()
        .unwrap();
    let log = || std::fs::read_to_string(rig.tmp.path("daemon2.log")).unwrap_or_default();
    assert!(wait_for(Duration::from_secs(10), || rig
        .tmp
        .path("run/events.sock")
        .exists()));
    // A broken file is refused; the current personalities stay.
    let extro = pdir.join("extrovert.toml");
    let good = std::fs::read_to_string(&extro).unwrap();
    let broken = good.replacen("base_voice = {", "base_voice = { shout = true,", 1);
    assert_ne!(broken, good);
    std::fs::write(&extro, broken).unwrap();
    signal(&daemon, "HUP");
    assert!(
        wait_for(Duration::from_secs(5), || log()
            .contains("keeping the current personalities")),
        "{}",
        log()
    );
    // A tuned voice is taken.
    let tuned = good.replacen("volume = 80", "volume = 77", 1);
    assert_ne!(tuned, good, "expected `volume = 80` in extrovert.toml");
    std::fs::write(&extro, tuned).unwrap();
    signal(&daemon, "HUP");
    assert!(
        wait_for(Duration::from_secs(5), || log()
            .contains("reloaded personalities")),
        "{}",
        log()
    );
    let mut sim = rig.sim("healthy", 20.0, 6, Some(1));
    let status = wait_exit(&mut daemon, Duration::from_secs(90));
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(status.is_some_and(|s| s.success()), "{}", log());
    assert!(
        rig.sim_transcript().contains("[vol 77 "),
        "tuned voice not used:\n{}",
        rig.sim_transcript()
    );
}

#[test]
fn animations_the_robot_lacks_are_logged_once_and_never_sent() {
    let mut rig = daemon(
        "anim",
        &[
            "--personality",
            "extrovert",
            "--profile",
            "healthy",
            "--time-scale",
            "20",
            "--sessions",
            "1",
            "--seed",
            "5",
        ],
    );
    let hey = "animations/Stand/Gestures/Hey_1";
    let enth = "animations/Stand/Gestures/Enthusiastic_4";
    let mut sim = rig.sim_with(
        "healthy",
        20.0,
        5,
        Some(1),
        &["--missing-animation", hey, "--missing-animation", enth],
    );
    let status = wait_exit(&mut rig.daemon, Duration::from_secs(90));
    let _ = wait_exit(&mut sim, Duration::from_secs(5));
    assert!(status.is_some_and(|s| s.success()), "{}", rig.log());
    let log = rig.log();
    for m in [hey, enth] {
        assert_eq!(
            log.matches(&format!("animation {m} is not installed"))
                .count(),
            1,
            "{m} logged once:\n{log}"
        );
    }
    let sim_log = std::fs::read_to_string(rig.tmp.path("sim.log")).unwrap_or_default();
    assert!(
        sim_log.contains(", 0 missing animations run"),
        "the daemon sent an animation the robot lacks:\n{sim_log}"
    );
    // The greeting's only gesture (Hey_1) is missing: the fallback tag runs.
    let transcript = rig.sim_transcript();
    let greeting = transcript
        .lines()
        .find(|l| l.contains("Pepper ["))
        .unwrap_or_default();
    assert!(greeting.contains("(explain)"), "{transcript}");
    assert!(!transcript.contains(hey) && !transcript.contains(enth));
}
