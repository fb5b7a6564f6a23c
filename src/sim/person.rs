//! The simulated person: what a spoken utterance means to them (a
//! question begins, feedback moves the hidden engagement level) and the
//! answers they give, drawn from the user model.

use super::*;

impl SimulatedPepper {
    /// A `say` arrived: the person's context changes now (not when it is spoken).
    pub(super) fn on_say_received(&mut self, meta: Option<&Meta>) {
        // Whatever the robot says next, an answer not yet given is dropped.
        self.token += 1;
        let Some(meta) = meta else { return };
        match meta.stage.as_str() {
            "question" => match meta.question {
                Some(q) => self.begin_question(q as usize),
                None => {
                    self.counters.unexpected += 1;
                    warn!("a question without `meta.question`");
                }
            },
            "feedback" => {
                self.active = None;
                self.on_feedback(meta);
            }
            "resumed" => {}
            st if st.starts_with("calibration/") => self.active = None,
            "greeting" => {
                if self.greeted {
                    self.session += 1;
                    self.hidden = level(self.compiled.initial(&mut self.rng));
                }
                self.greeted = true;
                self.active = None;
            }
            _ => self.active = None,
        }
    }

    pub(super) fn begin_question(&mut self, q: usize) {
        if let Some(a) = &self.active {
            if a.question == q {
                if let Some(tr) = self.truths.get_mut(a.truth) {
                    tr.attempts += 1;
                }
                self.transcript.push(format!("  -- q{} asked again", q + 1));
                return;
            }
        }
        let l = self.hidden;
        self.noise = Rng::stream(
            self.seed,
            NOISE_STREAM ^ (u64::from(self.session) << 16 | q as u64 & 0xffff),
        );
        let i = self.compiled.observe(l.index(), &mut self.rng);
        let obs = Observation::from_index(i).unwrap_or(Observation {
            gaze: Gaze::Robot,
            smile: Smile::None,
            answer: Answer::Right,
        });
        let truth = Truth {
            session: self.session,
            question: q,
            hidden: l,
            gaze: obs.gaze,
            smile: obs.smile,
            right: obs.answer == Answer::Right,
            action_after: None,
            attempts: 1,
            answered: false,
        };
        self.transcript.push(format!(
            "  -- q{}: user {} (gaze {}, smile {}, will answer {})",
            q + 1,
            truth.hidden,
            truth.gaze,
            truth.smile,
            if truth.right { "right" } else { "wrong" }
        ));
        self.truths.push(truth);
        self.active = Some(Active {
            question: q,
            truth: self.truths.len() - 1,
        });
    }

    pub(super) fn on_feedback(&mut self, meta: &Meta) {
        let Some(action) = meta.action.as_deref().and_then(Action::from_label) else {
            self.counters.unexpected += 1;
            warn!("feedback without a known `meta.action` ({:?})", meta.action);
            return;
        };
        let q = meta.question.map(|q| q as usize);
        let session = self.session;
        if let Some(tr) =
            self.truths.iter_mut().rev().find(|tr| {
                tr.session == session && Some(tr.question) == q && tr.action_after.is_none()
            })
        {
            tr.action_after = Some(action);
        }
        let before = self.hidden;
        self.hidden = level(self.compiled.transition(
            before.index(),
            action.index(),
            &mut self.rng,
        ));
        self.transcript
            .push(format!("  -- {action}: user {before} -> {}", self.hidden));
    }

    /// An utterance was spoken to its end.
    pub(super) fn on_speech_done(&mut self, t: Duration, s: &Speech) {
        let Some(meta) = &s.meta else { return };
        match meta.stage.as_str() {
            "question" => {
                let Some(a) = self.active.clone() else { return };
                if meta.question.map(|q| q as usize) != Some(a.question) {
                    return;
                }
                let l = self
                    .truths
                    .get(a.truth)
                    .map(|tr| tr.hidden)
                    .unwrap_or(self.hidden);
                if self.rng.chance(self.model.response.silent.get(l)) {
                    self.counters.silences += 1;
                    info!("user stays silent");
                    self.transcript.push("  User  : (silence)".to_string());
                    return;
                }
                let mean = self.model.response.delay_s.get(l).max(0.0);
                let u1 = self.rng.f64();
                let u2 = self.rng.f64();
                let d = -(mean / 2.0) * ((1.0 - u1).ln() + (1.0 - u2).ln());
                let d = d.clamp(MIN_DELAY_S, (MAX_DELAY_FACTOR * mean).max(MIN_DELAY_S));
                let right = self.truths.get(a.truth).map(|tr| tr.right).unwrap_or(true);
                let hyps =
                    self.answer_hypotheses(meta.recipe.as_deref(), a.question, right, s.language);
                let token = self.token;
                self.schedule(
                    t + self.scaled(d),
                    Job::Speak {
                        token,
                        hyps,
                        truth: Some(a.truth),
                        again: false,
                    },
                );
            }
            "ready" => {
                let yes = match s.language {
                    Language::It => "sì",
                    Language::En => "yes",
                };
                let conf = self.confidence();
                let d = 0.8 + 1.2 * self.rng.f64();
                let token = self.token;
                self.schedule(
                    t + self.scaled(d),
                    Job::Speak {
                        token,
                        hyps: vec![(yes.to_string(), conf)],
                        truth: None,
                        again: false,
                    },
                );
            }
            "goodbye" => self.counters.goodbyes += 1,
            st if st.starts_with("calibration/") => {
                // The person follows the prompt; the closing words end it.
                let target = st.trim_start_matches("calibration/");
                self.calibration = match target {
                    "intro" => Some(Gaze::Robot),
                    t => Gaze::from_label(t),
                };
                if target == "thanks" {
                    self.counters.goodbyes += 1;
                }
            }
            _ => {}
        }
    }

    pub(super) fn confidence(&mut self) -> f64 {
        self.rng
            .normal(self.model.response.asr_confidence, 0.1)
            .clamp(0.05, 0.99)
    }

    pub(super) fn recipe(&mut self, id: &str) -> Option<&Recipe> {
        if !self.recipes.contains_key(id) {
            if self.recipes.len() >= MAX_RECIPES {
                return None;
            }
            let r = match Recipe::resolve(id) {
                Ok(r) => Some(r),
                Err(e) => {
                    warn!(
                        "cannot load recipe `{}` to know the answers: {e}",
                        short(id, 64)
                    );
                    None
                }
            };
            self.recipes.insert(id.to_string(), r);
        }
        self.recipes.get(id).and_then(|r| r.as_ref())
    }

    pub(super) fn pick<'a>(&mut self, v: &'a [String]) -> Option<&'a String> {
        if v.is_empty() {
            return None;
        }
        v.get(self.rng.below(v.len().min(u32::MAX as usize) as u32) as usize)
    }

    /// The recognised hypotheses for an answer to question `q`, best first.
    pub(super) fn answer_hypotheses(
        &mut self,
        recipe: Option<&str>,
        q: usize,
        right: bool,
        lang: Language,
    ) -> Vec<(String, f64)> {
        let vocab: BTreeSet<String> = self
            .vocabulary
            .iter()
            .map(|w| words::normalize(w))
            .collect();
        let question = recipe
            .and_then(|id| self.recipe(id))
            .and_then(|r| r.questions.get(q))
            .cloned();
        let phrase = match &question {
            Some(question) => {
                let n = question.choices.len();
                let option = if right || n < 2 {
                    question.correct
                } else {
                    let k = self.rng.below((n - 1) as u32) as usize;
                    if k >= question.correct {
                        k + 1
                    } else {
                        k
                    }
                };
                let phrases = question.option_phrases(option, lang);
                let heard: Vec<String> = phrases
                    .iter()
                    .filter(|p| vocab.contains(&words::normalize(p)))
                    .cloned()
                    .collect();
                let pool = if heard.is_empty() { phrases } else { heard };
                self.pick(&pool).cloned()
            }
            None => {
                self.counters.unexpected += 1;
                let v = self.vocabulary.clone();
                self.pick(&v).cloned()
            }
        };
        let phrase = phrase.unwrap_or_else(|| match lang {
            Language::It => "non lo so".to_string(),
            Language::En => "I don't know".to_string(),
        });
        let conf = self.confidence();
        let mut hyps = vec![(phrase.clone(), conf)];
        if self.rng.chance(0.3) {
            let others: Vec<String> = self
                .vocabulary
                .iter()
                .filter(|w| **w != phrase)
                .cloned()
                .collect();
            if let Some(w) = self.pick(&others).cloned() {
                let c = conf * (0.4 + 0.4 * self.rng.f64());
                hyps.push((w, c));
            }
        }
        hyps
    }

    pub(super) fn speak(
        &mut self,
        out: &mut Vec<ShimMessage>,
        t: Duration,
        hyps: &[(String, f64)],
        truth: Option<usize>,
    ) {
        if self.down {
            return;
        }
        let mut value = Vec::with_capacity(hyps.len() * 2);
        for (p, c) in hyps {
            let p = if self.word_spotting {
                format!("<...> {p} <...>")
            } else {
                p.clone()
            };
            value.push(Value::from(p));
            value.push(Value::from(*c));
        }
        if let Some((p, c)) = hyps.first() {
            info!("user says \"{p}\" (conf {c:.2})");
            self.transcript
                .push(format!("  User  : \"{}\" (conf {c:.2})", short(p, 60)));
        }
        if let Some(tr) = truth.and_then(|i| self.truths.get_mut(i)) {
            tr.answered = true;
        }
        self.counters.answers += 1;
        self.event(out, t, "WordRecognized".into(), Value::Array(value));
    }
}
