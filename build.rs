//! Records the git commit the binary is built from, for `--version`, the
//! Q-table provenance and the session start records. Outside a git
//! checkout (a source tarball, a vendored copy) or without git, nothing is
//! recorded unless `SAR_ADAPT_COMMIT` names the commit.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let o = Command::new("git")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()?;
    let s = String::from_utf8(o.stdout).ok()?.trim().to_string();
    (o.status.success() && !s.is_empty()).then_some(s)
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=SAR_ADAPT_COMMIT");
    let given = std::env::var("SAR_ADAPT_COMMIT")
        .ok()
        .filter(|c| !c.is_empty());
    // Only a checkout of this crate counts: not a git repository that
    // happens to contain an unpacked tarball.
    let top = git(&["rev-parse", "--show-toplevel"]);
    let ours = top.as_deref().is_some_and(|t| {
        Path::new(t).canonicalize().ok()
            == Path::new(env!("CARGO_MANIFEST_DIR")).canonicalize().ok()
    });
    let commit = given.or_else(|| {
        if !ours {
            return None;
        }
        // Rebuild when HEAD moves (a commit, a checkout).
        for (flag, rel) in [("--git-dir", "HEAD"), ("--git-common-dir", "packed-refs")] {
            if let Some(d) = git(&["rev-parse", flag]) {
                println!(
                    "cargo:rerun-if-changed={}",
                    Path::new(&d).join(rel).display()
                );
            }
        }
        if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
            if let Some(d) = git(&["rev-parse", "--git-common-dir"]) {
                println!(
                    "cargo:rerun-if-changed={}",
                    Path::new(&d).join(&r).display()
                );
            }
        }
        git(&["rev-parse", "--short=12", "HEAD"])
    });
    let clean = commit
        .filter(|c| c.len() <= 64 && c.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-'));
    let version = env!("CARGO_PKG_VERSION");
    match clean {
        Some(c) => {
            println!("cargo:rustc-env=SAR_ADAPT_BUILD_COMMIT={c}");
            println!("cargo:rustc-env=SAR_ADAPT_BUILD_VERSION={version} (commit {c})");
        }
        None => println!("cargo:rustc-env=SAR_ADAPT_BUILD_VERSION={version}"),
    }
}
