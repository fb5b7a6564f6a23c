//! The languages a session is spoken in, and [`PerLang`], one value per
//! language, which every file that holds words (recipes, personalities,
//! the calibration script) uses so that a file missing a language is
//! refused on load.

use serde::{Deserialize, Serialize};

/// A language the robot speaks in a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Language {
    It,
    En,
}

impl Language {
    /// Every language, in file order.
    pub const ALL: &'static [Language] = &[Language::It, Language::En];

    /// The name `ALTextToSpeech.setLanguage` and
    /// `ALSpeechRecognition.setLanguage` expect.
    pub fn naoqi_name(self) -> &'static str {
        match self {
            Language::It => "Italian",
            Language::En => "English",
        }
    }

    /// The code used in files, configs and phrase ids: `it` or `en`.
    pub fn code(self) -> &'static str {
        match self {
            Language::It => "it",
            Language::En => "en",
        }
    }

    /// Parses a code (`it`, `en`) or a NAOqi name, case-insensitively.
    pub fn from_code(s: &str) -> Option<Language> {
        Language::ALL
            .iter()
            .copied()
            .find(|l| l.code().eq_ignore_ascii_case(s) || l.naoqi_name().eq_ignore_ascii_case(s))
    }
}

impl std::fmt::Display for Language {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.code())
    }
}

/// One value per language; both are required in every file.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerLang<T> {
    pub it: T,
    pub en: T,
}

impl<T> PerLang<T> {
    /// The value for `lang`.
    pub fn get(&self, lang: Language) -> &T {
        match lang {
            Language::It => &self.it,
            Language::En => &self.en,
        }
    }
}

impl<T: Default> Default for PerLang<T> {
    fn default() -> Self {
        PerLang {
            it: T::default(),
            en: T::default(),
        }
    }
}
