//! The tablet page (`assets/tablet/`) in a real browser: headless Chromium
//! loads `index.html` from a local web server laid out as the robot's
//! (`/apps/sar-adapt/...`, `/libs/qi/2/qi.js`), with a stand-in for NAOqi's
//! QiMessaging (`tests/tablet/qi-stub.js`) whose ALMemory holds and raises
//! `SarAdapt/Tablet` values as the shim does. Needs `chromium` (Debian's
//! package) and `python3`; without Chromium the test is skipped loudly, and
//! with `SAR_REQUIRE_CHROMIUM=1` (CI installs it) that is a failure.

mod common;

use common::{repo, Tmp, WebServer};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn chromium() -> Option<PathBuf> {
    let found = ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .find_map(|name| {
            std::env::var_os("PATH").and_then(|paths| {
                std::env::split_paths(&paths)
                    .map(|d| d.join(name))
                    .find(|p| p.is_file())
            })
        });
    if found.is_none() {
        assert!(
            std::env::var("SAR_REQUIRE_CHROMIUM").as_deref() != Ok("1"),
            "SAR_REQUIRE_CHROMIUM=1 but there is no chromium on the PATH (Debian: apt-get install chromium)"
        );
        eprintln!("tablet: SKIPPED: no chromium on the PATH (Debian: apt-get install chromium)");
    }
    found
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

fn enc(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// The page's DOM after the scripted values, as Chromium renders it.
fn render(browser: &Path, tmp: &Tmp, port: u16, query: &str) -> String {
    let url = format!("http://127.0.0.1:{port}/apps/sar-adapt/index.html?{query}");
    let profile = tmp.path(&format!("profile-{}", query.len()));
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=3000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(&url)
        .stdin(Stdio::null())
        .output()
        .expect("chromium");
    let dom = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success() && dom.contains("<main"),
        "chromium on {url}: {}\n{dom}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    dom
}

fn between<'a>(dom: &'a str, open: &str, close: &str) -> &'a str {
    dom.split_once(open)
        .and_then(|(_, r)| r.split_once(close))
        .map(|(x, _)| x)
        .unwrap_or("")
}

#[test]
fn the_tablet_page_shows_the_question_and_its_options() {
    let Some(browser) = chromium() else { return };
    let tmp = Tmp::new("tablet");
    let root = tmp.path("www");
    copy_dir(
        &repo().join("assets/tablet/html"),
        &root.join("apps/sar-adapt"),
    );
    std::fs::create_dir_all(root.join("libs/qi/2")).unwrap();
    std::fs::copy(
        repo().join("tests/tablet/qi-stub.js"),
        root.join("libs/qi/2/qi.js"),
    )
    .unwrap();
    let py = PathBuf::from(std::env::var("SAR_PYTHON").unwrap_or_else(|_| "python3".into()));
    let server = WebServer::start(&py, &root);
    let question = r#"{"image": null, "options": ["100 grammi", "250 grammi", "più di mezzo chilo"], "text": "Quanti grammi di zucchero servono?"}"#;
    let title =
        r#"{"image": null, "options": ["uova: 4", "zucchero: 100 grammi"], "text": "Tiramisù"}"#;

    // A question raised while the page is up: its text and every option, in order.
    let dom = render(
        &browser,
        &tmp,
        server.port,
        &format!("now={}&then={}", enc(title), enc(question)),
    );
    assert_eq!(
        between(&dom, "<h1 id=\"text\">", "</h1>"),
        "Quanti grammi di zucchero servono?",
        "{dom}"
    );
    let options = between(&dom, "<ol id=\"options\">", "</ol>");
    assert_eq!(
        options, "<li>100 grammi</li><li>250 grammi</li><li>più di mezzo chilo</li>",
        "{dom}"
    );
    let calls = between(&dom, "<pre id=\"qi-calls\">", "</pre>");
    assert!(
        calls.contains("service ALMemory") && calls.contains("subscriber SarAdapt/Tablet"),
        "{calls}"
    );
    assert!(dom.contains("id=\"status\" class=\"online\""), "{dom}");

    // A page loaded after the value was raised shows it (ALMemory keeps it).
    let dom = render(&browser, &tmp, server.port, &format!("now={}", enc(title)));
    assert_eq!(between(&dom, "<h1 id=\"text\">", "</h1>"), "Tiramisù");
    assert_eq!(
        between(&dom, "<ol id=\"options\">", "</ol>"),
        "<li>uova: 4</li><li>zucchero: 100 grammi</li>"
    );

    // Something that is not ours keeps the page as it was...
    let dom = render(
        &browser,
        &tmp,
        server.port,
        &format!("now={}&then=not%20json", enc(question)),
    );
    assert_eq!(
        between(&dom, "<h1 id=\"text\">", "</h1>"),
        "Quanti grammi di zucchero servono?",
        "{dom}"
    );
    // ... and an empty value clears it.
    let dom = render(
        &browser,
        &tmp,
        server.port,
        &format!("now={}&then={}", enc(question), enc("{}")),
    );
    assert_eq!(between(&dom, "<h1 id=\"text\">", "</h1>"), "", "{dom}");
    assert_eq!(between(&dom, "<ol id=\"options\">", "</ol>"), "", "{dom}");
    assert!(dom.contains("<main id=\"page\" class=\"empty\">"), "{dom}");

    // Large type for the question and the options.
    let css = std::fs::read_to_string(repo().join("assets/tablet/html/sar-adapt.css")).unwrap();
    for sel in ["#text { font-size: 64px", "#options { font-size: 56px"] {
        assert!(css.contains(sel), "{sel}");
    }
}
