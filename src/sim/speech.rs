//! The robot side of the simulated Pepper: one reply per command, the
//! speech queue (one utterance at a time, as in ALTextToSpeech), `stop_all`,
//! and NAOqi going down (every command answered `naoqi_down`).

use super::*;

impl SimulatedPepper {
    pub(super) fn reply(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        ok: bool,
        error: Option<String>,
        elapsed: Duration,
    ) {
        self.counters.replies += 1;
        let code = if ok { None } else { Some("failed".to_string()) };
        out.push(ShimMessage::Reply {
            id,
            ok,
            error,
            code,
            elapsed_ms: ms(elapsed),
            missing: Vec::new(),
        });
    }

    /// A reply with `ok = false` and a protocol-2 `code`.
    pub(super) fn fail(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        code: &str,
        error: &str,
        elapsed: Duration,
    ) {
        self.counters.replies += 1;
        if code == "naoqi_down" {
            self.counters.naoqi_down += 1;
        }
        out.push(ShimMessage::Reply {
            id,
            ok: false,
            error: Some(error.to_string()),
            code: Some(code.to_string()),
            elapsed_ms: ms(elapsed),
            missing: Vec::new(),
        });
    }

    /// The injected outage begins: everything in flight fails, not executed.
    pub(super) fn naoqi_down(&mut self, t: Duration, out: &mut Vec<ShimMessage>) {
        self.down = true;
        self.counters.outages += 1;
        info!("NAOqi {} goes down (fault injected)", self.naoqi);
        self.transcript
            .push(format!("  -- NAOqi {} goes down", self.naoqi));
        if let Some(s) = self.speaking.take() {
            if let Some(k) = s.end {
                self.agenda.remove(&k);
            }
            self.fail(
                out,
                s.id,
                "naoqi_down",
                "NAOqi connection lost",
                t.saturating_sub(s.received),
            );
        }
        while let Some(s) = self.queue.pop_front() {
            self.fail(
                out,
                s.id,
                "naoqi_down",
                "NAOqi connection lost",
                t.saturating_sub(s.received),
            );
        }
        let keys: Vec<Key> = self
            .agenda
            .iter()
            .filter(|(_, j)| {
                matches!(
                    j,
                    Job::AnimationEnd { .. } | Job::Done { .. } | Job::Speak { .. }
                )
            })
            .map(|(k, _)| *k)
            .collect();
        for k in keys {
            match self.agenda.remove(&k) {
                Some(Job::AnimationEnd { id, received }) | Some(Job::Done { id, received, .. }) => {
                    self.fail(
                        out,
                        id,
                        "naoqi_down",
                        "NAOqi connection lost",
                        t.saturating_sub(received),
                    );
                }
                _ => {}
            }
        }
        self.last_animation = None;
        // What the person says now is not heard; they answer the question again.
        self.token += 1;
        let down = self.faults.outage.as_ref().map(|o| o.down_s).unwrap_or(3.0);
        self.schedule(t + self.scaled(down), Job::NaoqiUp);
    }

    pub(super) fn reply_failed(
        &mut self,
        out: &mut Vec<ShimMessage>,
        id: u64,
        error: String,
        elapsed: Duration,
    ) {
        self.fail(out, id, "failed", &error, elapsed);
    }

    pub(super) fn event(
        &mut self,
        out: &mut Vec<ShimMessage>,
        t: Duration,
        key: String,
        value: Value,
    ) {
        self.counters.events += 1;
        out.push(ShimMessage::Event {
            key,
            value,
            ts: self.ts(t),
        });
    }

    pub(super) fn start_next_speech(&mut self, t: Duration) {
        if self.speaking.is_some() {
            return;
        }
        let Some(mut s) = self.queue.pop_front() else {
            return;
        };
        let d = say_seconds(&s.text, s.speed);
        s.end = Some(self.schedule(t + self.scaled(d), Job::SpeechEnd));
        let stage = s.meta.as_ref().map(|m| m.stage.clone()).unwrap_or_default();
        s.logged = Some(self.utterances.len());
        self.utterances.push(Utterance {
            naoqi: self.naoqi,
            stage: stage.clone(),
            question: s.meta.as_ref().and_then(|m| m.question),
            text: spoken_text(&s.text),
            completed: false,
        });
        let n = {
            let c = self.stage_counts.entry(stage.clone()).or_insert(0);
            *c += 1;
            *c
        };
        if let Some(o) = self.faults.outage.clone() {
            if !self.outage_done && o.stage == stage && o.nth == n {
                self.outage_done = true;
                self.schedule(t + self.scaled(d * o.after), Job::NaoqiDown);
            }
        }
        let anim = s
            .animation
            .as_ref()
            .map(|a| format!(" ({a})"))
            .unwrap_or_default();
        let text = spoken_text(&s.text);
        let stage = s.meta.as_ref().map(|m| m.stage.as_str()).unwrap_or("-");
        info!("Pepper says ({stage}): \"{text}\"");
        self.transcript.push(format!(
            "  Pepper [vol {} spd {} pitch {}]{anim}: \"{}\"",
            s.volume,
            s.speed,
            s.pitch,
            short(&text, 72)
        ));
        self.speaking = Some(s);
    }

    pub(super) fn stop_all(&mut self, id: u64, t: Duration, out: &mut Vec<ShimMessage>) {
        if let Some(s) = self.speaking.take() {
            if let Some(k) = s.end {
                self.agenda.remove(&k);
            }
            self.transcript
                .push("  Pepper (stops speaking)".to_string());
            self.reply(out, s.id, true, None, t.saturating_sub(s.received));
        }
        while let Some(s) = self.queue.pop_front() {
            self.reply(
                out,
                s.id,
                false,
                Some("stopped".into()),
                t.saturating_sub(s.received),
            );
        }
        let anims: Vec<Key> = self
            .agenda
            .iter()
            .filter(|(_, j)| matches!(j, Job::AnimationEnd { .. }))
            .map(|(k, _)| *k)
            .collect();
        for k in anims {
            if let Some(Job::AnimationEnd { id, received }) = self.agenda.remove(&k) {
                self.reply(out, id, true, None, t.saturating_sub(received));
            }
        }
        self.last_animation = None;
        // The person does not answer a robot that went quiet mid-sentence.
        self.token += 1;
        self.reply(out, id, true, None, Duration::ZERO);
    }
}
