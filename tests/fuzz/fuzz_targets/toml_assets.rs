//! The research data loaders on any UTF-8 text, picked by the first byte:
//! `UserModel`, `Reward`, `EngagementParams`, `PersonalityProfile`,
//! `Recipe`. The text goes through the real file path (`Source::Path`, the
//! size-limited reader) via one file per process under /dev/shm, so nothing
//! is leaked per input (`Source::Builtin` wants a `&'static str`).
//!
//! Checked: no panic, every error is one printable line (no control
//! characters).
#![no_main]

use libfuzzer_sys::fuzz_target;

use sar_adapt::assets::Source;
use sar_adapt::engagement::EngagementParams;
use sar_adapt::game::personality::PersonalityProfile;
use sar_adapt::game::recipe::Recipe;
use sar_adapt::learn::reward::Reward;
use sar_adapt::learn::usermodel::UserModel;
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let dir = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("sar-adapt-fuzz-{}.toml", std::process::id()))
    })
}

fn printable_line<T>(r: Result<T, sar_adapt::assets::AssetError>) {
    if let Err(e) = r {
        let s = e.to_string();
        assert!(
            !s.chars().any(char::is_control),
            "not one printable line: {s:?}"
        );
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    if std::str::from_utf8(rest).is_err() {
        return;
    }
    let p = path();
    std::fs::write(p, rest).expect("write the fuzz input file");
    let source = Source::Path(p.clone());
    match pick % 5 {
        0 => printable_line(UserModel::load(&source)),
        1 => printable_line(Reward::load(&source)),
        2 => printable_line(EngagementParams::load(&source)),
        3 => printable_line(PersonalityProfile::load(&source)),
        _ => printable_line(Recipe::load(&source)),
    }
});
