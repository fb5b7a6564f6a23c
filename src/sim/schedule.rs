//! Time and scheduling of the simulated Pepper: simulated durations scaled
//! by the time scale, the agenda of timed jobs (speech ending, animations,
//! answers, frames) and running the ones that are due.

use super::*;

impl SimulatedPepper {
    pub(super) fn scaled(&self, s: f64) -> Duration {
        secs(s / self.scale)
    }

    pub(super) fn ts(&self, t: Duration) -> f64 {
        self.wall_base + t.as_secs_f64()
    }

    pub(super) fn schedule(&mut self, at: Duration, job: Job) -> Key {
        let key = (at, self.seq);
        self.seq += 1;
        self.agenda.insert(key, job);
        key
    }

    pub(super) fn advance(&mut self, now: Duration, out: &mut Vec<ShimMessage>) {
        // Time never runs backwards, whatever the caller passes.
        self.clock = self.clock.max(now);
        if !self.started {
            self.started = true;
            let t = self.clock;
            self.event(
                out,
                t,
                "PeoplePerception/JustArrived".into(),
                Value::from(PERSON_ID),
            );
            self.event(
                out,
                t,
                "PeoplePerception/PeopleList".into(),
                Value::Array(vec![Value::from(PERSON_ID)]),
            );
            self.schedule(t, Job::Frame { n: 0 });
        }
        while let Some((&key, _)) = self.agenda.first_key_value() {
            if key.0 > self.clock {
                break;
            }
            let Some(job) = self.agenda.remove(&key) else {
                break;
            };
            self.run_job(key, job, out);
        }
    }

    pub(super) fn run_job(&mut self, key: Key, job: Job, out: &mut Vec<ShimMessage>) {
        let t = key.0;
        match job {
            Job::SpeechEnd => {
                if self.speaking.as_ref().and_then(|s| s.end) != Some(key) {
                    return;
                }
                if let Some(s) = self.speaking.take() {
                    if let Some(u) = s.logged.and_then(|i| self.utterances.get_mut(i)) {
                        u.completed = true;
                    }
                    self.reply(out, s.id, true, None, t.saturating_sub(s.received));
                    self.on_speech_done(t, &s);
                }
                self.start_next_speech(t);
            }
            Job::Done {
                id,
                received,
                fail: Some(code),
            } => {
                let e = format!("setVocabulary: the recogniser refused the vocabulary ({code})");
                self.fail(out, id, code, &e, t.saturating_sub(received));
            }
            Job::Done { id, received, .. } | Job::AnimationEnd { id, received } => {
                self.reply(out, id, true, None, t.saturating_sub(received));
            }
            Job::NaoqiDown => self.naoqi_down(t, out),
            Job::NaoqiUp => {
                self.down = false;
                self.naoqi += 1;
                info!("NAOqi {} is up (fault injected)", self.naoqi);
                self.transcript
                    .push(format!("  -- NAOqi {} is up", self.naoqi));
                out.push(Self::hello());
                self.event(
                    out,
                    t,
                    "PeoplePerception/PeopleList".into(),
                    Value::Array(vec![Value::from(PERSON_ID)]),
                );
            }
            Job::Speak {
                token,
                hyps,
                truth,
                again,
            } => {
                if token != self.token {
                    return;
                }
                self.speak(out, t, &hyps, truth);
                if !again {
                    self.schedule(
                        t + self.scaled(REACTION_WAIT_S),
                        Job::Speak {
                            token,
                            hyps,
                            truth,
                            again: true,
                        },
                    );
                }
            }
            Job::Frame { n } => self.frame(t, n, out),
        }
    }
}
