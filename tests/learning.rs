//! The learning core end to end, through the `sar-adapt` binary and the
//! library: determinism, the shipped Q-tables, the loader against every
//! corruption of a real file, bad data files, convergence and the
//! acceptance comparison against the baselines.

use sar_adapt::engagement::EngagementParams;
use sar_adapt::env::Env;
use sar_adapt::eval::{evaluate, EvalReport};
use sar_adapt::model::Action;
use sar_adapt::policy::Policy;
use sar_adapt::qtable::QTable;
use sar_adapt::reward::Reward;
use sar_adapt::train::{self, TrainConfig};
use sar_adapt::usermodel::UserModel;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_sar-adapt");

/// The settings the shipped tables were trained with (README, "Shipped policies").
fn shipped_config() -> TrainConfig {
    TrainConfig {
        epochs: 20_000,
        alpha: 0.005,
        epsilon: 0.3,
        epsilon_decay: 0.9998,
        seed: 1,
        ..TrainConfig::default()
    }
}

mod common;

fn tmp(name: &str) -> common::Tmp {
    common::Tmp::new(&format!("learning-{name}"))
}

fn env_for(model: &str) -> Env {
    let m = UserModel::resolve(model).unwrap();
    Env::new(
        &m,
        &EngagementParams::builtin().unwrap(),
        &Reward::resolve(None).unwrap(),
    )
}

fn shipped(model: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("assets/qtables/{model}.qtable"))
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(BIN).args(args).output().unwrap()
}

#[test]
fn same_seed_gives_identical_bytes_and_another_seed_does_not() {
    let t = tmp("det");
    let d = &t.0;
    let (a, b, c) = (d.join("a.qtable"), d.join("b.qtable"), d.join("c.qtable"));
    for (out, seed) in [(&a, "7"), (&b, "7"), (&c, "8")] {
        let o = run(&[
            "train",
            "--user-model",
            "mci",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (ba, bb, bc) = (
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        std::fs::read(&c).unwrap(),
    );
    assert_eq!(ba, bb);
    assert_ne!(ba, bc);
    assert!(ba.len() < 2048, "{} bytes", ba.len());
}

#[test]
fn shipped_tables_are_reproduced_byte_for_byte() {
    for model in ["healthy", "mci"] {
        let cfg = shipped_config();
        let trained = train::train(&env_for(model), &cfg);
        let table = train::to_qtable(&trained, &cfg, model);
        let on_disk = std::fs::read(shipped(model)).unwrap();
        assert!(
            table.to_bytes() == on_disk,
            "assets/qtables/{model}.qtable differs from a fresh training: retrain it with the README command"
        );
    }
}

#[test]
fn loader_refuses_every_truncation_and_bit_flip_of_a_real_file() {
    let bytes = std::fs::read(shipped("healthy")).unwrap();
    assert!(QTable::from_bytes(&bytes).is_ok());
    for n in 0..bytes.len() {
        let e = QTable::from_bytes(&bytes[..n]).expect_err("truncation accepted");
        assert!(!e.to_string().contains('\n'));
    }
    for bit in 0..bytes.len() * 8 {
        let mut c = bytes.clone();
        c[bit / 8] ^= 1 << (bit % 8);
        assert!(
            QTable::from_bytes(&c).is_err(),
            "flip of bit {bit} accepted"
        );
    }
}

#[test]
fn inspect_exit_codes_and_one_line_errors() {
    let t = tmp("inspect");
    let d = &t.0;
    let ok = run(&["inspect", shipped("mci").to_str().unwrap()]);
    assert_eq!(ok.status.code(), Some(0));
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(
        out.contains("user model:  mci") && out.contains("greedy"),
        "{out}"
    );
    assert_eq!(
        out.lines()
            .filter(|l| l.contains(" (a0)") || l.contains(" (a1)") || l.contains(" (a2)"))
            .count(),
        90
    );

    let json = run(&["inspect", "--json", shipped("mci").to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(v["states"].as_array().map(|a| a.len()), Some(90));

    let mut bytes = std::fs::read(shipped("mci")).unwrap();
    let bad = d.join("bad.qtable");
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&bad, &bytes).unwrap();
    let empty = d.join("empty.qtable");
    std::fs::write(&empty, b"").unwrap();
    let big = d.join("big.qtable");
    std::fs::write(&big, vec![0u8; 1024 * 1024 + 1]).unwrap();
    for (p, want) in [
        (&bad, "checksum"),
        (&empty, "empty"),
        (&big, "limit"),
        (&d.join("missing"), "cannot read"),
    ] {
        let o = run(&["inspect", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", p.display());
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(want), "{err} should mention {want}");
    }
}

#[test]
fn bad_user_model_file_is_refused_naming_the_field() {
    let t = tmp("badmodel");
    let d = &t.0;
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/user-models/mci.toml"),
    )
    .unwrap();
    let p = d.join("mci-bad.toml");
    std::fs::write(&p, text.replace("p_right = 0.35", "p_right = -0.35")).unwrap();
    let o = run(&[
        "train",
        "--user-model",
        p.to_str().unwrap(),
        "--out",
        d.join("x").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("levels.low.p_right") && err.contains("mci-bad.toml"),
        "{err}"
    );
    assert!(!d.join("x").exists(), "no table written for a bad model");
    let o = run(&[
        "train",
        "--user-model",
        "mci",
        "--alpha",
        "1.5",
        "--out",
        d.join("x").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--alpha"));
}

#[test]
fn both_user_models_converge_under_the_shipped_settings() {
    for model in ["healthy", "mci"] {
        let t = train::train(&env_for(model), &shipped_config());
        let c = train::convergence(&t.metrics);
        assert!(c.converged, "{model}: {}", c.detail);
    }
}

#[test]
fn convergence_verdict_can_fail() {
    // A learner still moving: Q mean climbs steadily.
    let ms: Vec<_> = (0..100)
        .map(|i| train::EpochMetrics {
            epoch: i,
            epsilon: 0.2,
            sum_abs_update: 10.0 + i as f64,
            q_mean: i as f64 * 0.01,
            mean_return: 0.0,
            mean_engagement: 1.0,
        })
        .collect();
    assert!(!train::convergence(&ms).converged);
}

fn eval(model: &str, p: &Policy) -> EvalReport {
    evaluate(&env_for(model), p, model, 10_000, 8, 20261213)
}

#[test]
fn shipped_policies_beat_baselines_with_separated_intervals() {
    for model in ["healthy", "mci"] {
        let table = QTable::load(&shipped(model)).unwrap();
        let learned = eval(model, &Policy::Table(Box::new(table)));
        let mut baselines = vec![Policy::Random];
        baselines.extend(Action::ALL.iter().map(|a| Policy::Fixed(*a)));
        for b in &baselines {
            let r = eval(model, b);
            assert!(
                learned.mean_return_ci95[0] > r.mean_return_ci95[1],
                "{model}: learned {:?} does not clear {} {:?}",
                learned.mean_return_ci95,
                r.policy,
                r.mean_return_ci95
            );
        }
        let rule = eval(model, &Policy::Rule);
        assert!(
            learned.mean_return_ci95[1] >= rule.mean_return,
            "{model}: learned {:?} below rule {}",
            learned.mean_return_ci95,
            rule.mean_return
        );
    }
}

#[test]
fn eval_json_has_the_documented_keys() {
    let o = run(&[
        "eval",
        "--user-model",
        "healthy",
        "--policy",
        "rule",
        "--sessions",
        "500",
        "--json",
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "mean_return",
        "mean_return_ci95",
        "mean_engagement",
        "low_engagement_fraction",
        "right_answer_rate",
    ] {
        assert!(!v[k].is_null(), "missing {k}");
    }
    let ci = v["mean_return_ci95"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() <= v["mean_return"].as_f64().unwrap());
    let o = run(&[
        "eval",
        "--user-model",
        "healthy",
        "--policy",
        "/nonexistent.qtable",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn cli_help_version_and_usage_errors() {
    let v = run(&["--version"]);
    assert!(v.status.success());
    assert!(String::from_utf8_lossy(&v.stdout).contains(env!("CARGO_PKG_VERSION")));
    for sub in ["train", "inspect", "eval", "bench"] {
        let h = run(&[sub, "--help"]);
        assert!(h.status.success(), "{sub} --help");
        assert!(String::from_utf8_lossy(&h.stdout).contains("Usage"));
    }
    let bad = run(&["frobnicate"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(!bad.stderr.is_empty());
}

#[test]
fn train_writes_metrics_csv_and_a_readable_plot() {
    let t = tmp("plot");
    let d = &t.0;
    let (csv, svg) = (d.join("m.csv"), d.join("p.svg"));
    let o = run(&[
        "train",
        "--user-model",
        "healthy",
        "--user-model",
        "mci",
        "--out",
        d.join("h").to_str().unwrap(),
        "--out",
        d.join("m").to_str().unwrap(),
        "--metrics",
        csv.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("convergence:") && stdout.contains("criterion"));
    let c = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(c.lines().count(), 1 + 200);
    assert!(
        c.starts_with("user_model,epoch,epsilon,sum_abs_update,q_mean,mean_return,mean_engagement")
    );
    let s = std::fs::read_to_string(&svg).unwrap();
    for needle in [
        "<svg",
        "Sum of |Q-value updates|",
        "Mean of the Q-table",
        ">epoch<",
        ">healthy<",
        ">mci<",
    ] {
        assert!(s.contains(needle), "plot lacks {needle}");
    }
}
