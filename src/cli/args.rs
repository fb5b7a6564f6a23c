//! Argument types shared by the subcommands: the choices as clap value
//! enums (so `--help` lists them and a wrong one is refused with the valid
//! names), names of shipped data files or paths (refused at parse time,
//! listing the shipped names, when neither exists), and numbers with the
//! range each option really accepts (a negative number is read as a
//! number, and refused with that range rather than the type's).

use clap::ValueEnum;
use std::fmt::Display;
use std::str::FromStr;

/// The robot's personality (`session.personality`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Personality {
    Extrovert,
    Introvert,
}

/// The user profile (`session.profile`): which Q-table decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Profile {
    Healthy,
    Mci,
}

/// The session's language (`session.language`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Language {
    It,
    En,
}

/// How much the daemon logs (`daemon.log_level`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogLevel {
    Error,
    Warn,
    Info,
    Debug,
    Trace,
}

/// The config's spelling of a value enum: its name on the command line.
pub fn label<T: ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// The shipped names of data files under `assets/<dir>/`, sorted.
pub fn shipped(dir: &str) -> Vec<&'static str> {
    let prefix = format!("assets/{dir}/");
    let mut names: Vec<&'static str> = crate::assets::BUILTIN
        .iter()
        .filter_map(|(name, _)| name.strip_prefix(prefix.as_str())?.strip_suffix(".toml"))
        .filter(|n| !n.contains('/'))
        .collect();
    names.sort_unstable();
    names
}

/// The baseline policies `--policy` takes besides a Q-table file.
pub const BASELINES: &[&str] = &[
    "random",
    "enthusiastic",
    "neutral",
    "stimulating",
    "rule",
    "stimulate-low",
];

/// A shipped name from `names` or an existing path; otherwise an error
/// that lists the names (a path that exists but does not load is left
/// to the loader, which says what is wrong with it).
fn name_or_file(s: &str, what: &str, names: &[&str]) -> Result<String, String> {
    if names.contains(&s) || std::fs::symlink_metadata(s).is_ok() {
        return Ok(s.to_string());
    }
    Err(format!(
        "no {what} `{s}` and no such file; shipped: {} (or give a file's path)",
        names.join(", ")
    ))
}

/// `--user-model`: `healthy`, `mci` or a user-model file.
pub fn user_model(s: &str) -> Result<String, String> {
    name_or_file(s, "shipped user model", &shipped("user-models"))
}

/// `--recipe`: a shipped recipe id or a recipe file.
pub fn recipe(s: &str) -> Result<String, String> {
    name_or_file(
        s,
        "shipped recipe",
        &crate::game::recipe::Recipe::builtin_ids(),
    )
}

/// `--policy`: a baseline or a Q-table file.
pub fn policy(s: &str) -> Result<String, String> {
    name_or_file(s, "baseline policy", BASELINES)
}

/// An integer option in `lo..=hi`; the error says that range.
pub fn int_in<T>(lo: T, hi: T) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: FromStr + PartialOrd + Display + Copy + Send + Sync + 'static,
{
    move |s: &str| {
        let v: Option<T> = s.trim().parse().ok();
        match v {
            Some(v) if v >= lo && v <= hi => Ok(v),
            _ => Err(format!("must be a whole number between {lo} and {hi}")),
        }
    }
}

/// A finite number option in `[lo, hi]`, or `(lo, hi]` when `lo_open`;
/// the error says that range.
pub fn float_in(
    lo: f64,
    hi: f64,
    lo_open: bool,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let v: Option<f64> = s.trim().parse().ok();
        match v {
            Some(v) if v.is_finite() && v <= hi && (v > lo || (!lo_open && v == lo)) => Ok(v),
            _ => Err(format!(
                "must be a number in {}{lo}, {hi}]",
                if lo_open { "(" } else { "[" }
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_say_the_real_range() {
        let p = int_in(1u32, 1000);
        assert_eq!(p("7"), Ok(7));
        assert_eq!(
            p("-5").unwrap_err(),
            "must be a whole number between 1 and 1000"
        );
        assert!(p("0").is_err() && p("1001").is_err() && p("x").is_err());
        let f = float_in(0.0, 1.0, true);
        assert_eq!(f("1"), Ok(1.0));
        assert_eq!(f("0").unwrap_err(), "must be a number in (0, 1]");
        assert!(f("NaN").is_err() && f("inf").is_err());
        assert_eq!(float_in(0.0, 1.0, false)("0"), Ok(0.0));
    }

    #[test]
    fn names_or_files_list_the_shipped_names() {
        assert_eq!(shipped("user-models"), vec!["healthy", "mci"]);
        assert!(user_model("mci").is_ok());
        let e = user_model("elderly").unwrap_err();
        assert!(e.contains("healthy, mci"), "{e}");
        let e = recipe("nope").unwrap_err();
        assert!(
            e.contains("pasta-al-pomodoro") && e.contains("tiramisu"),
            "{e}"
        );
        let e = policy("bogus").unwrap_err();
        assert!(e.contains("stimulate-low"), "{e}");
        assert!(policy("/").is_ok());
        for b in BASELINES {
            assert!(crate::learn::policy::Policy::baseline(b).is_some(), "{b}");
        }
    }

    #[test]
    fn value_enums_spell_the_config_values() {
        assert_eq!(label(&Personality::Introvert), "introvert");
        assert_eq!(label(&Profile::Mci), "mci");
        assert_eq!(label(&Language::It), "it");
        assert_eq!(label(&LogLevel::Debug), "debug");
    }
}
