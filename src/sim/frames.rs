//! The NAOqi-shaped perception frames of the simulated Pepper: face
//! detections, people lists, head and eye angles, smiles, as ALMemory
//! would publish them for the person in front of the robot.

use super::*;

impl SimulatedPepper {
    pub(super) fn in_dropout(&mut self, t: Duration) -> bool {
        if let Some(u) = self.dropout_until {
            if t < u {
                return true;
            }
            self.dropout_until = None;
        }
        if self.noise.chance(DROPOUT_START) {
            let d = 0.35 + 0.3 * self.noise.f64();
            self.dropout_until = Some(t + self.scaled(d));
            return true;
        }
        false
    }

    pub(super) fn frame(&mut self, t: Duration, n: u64, out: &mut Vec<ShimMessage>) {
        if self.clock.saturating_sub(t) > MAX_LAG {
            let now = self.clock;
            self.schedule(now, Job::Frame { n });
            return;
        }
        if self.down {
            // No NAOqi, no ALMemory.
            let step = self.scaled(FRAME_S).max(MIN_FRAME);
            self.schedule(t + step, Job::Frame { n: n + 1 });
            return;
        }
        let lost = self.in_dropout(t);
        if n.is_multiple_of(2) {
            let v = if lost {
                Value::Array(Vec::new())
            } else {
                self.face_value(self.ts(t))
            };
            self.event(out, t, "FaceDetected".into(), v);
        }
        if n.is_multiple_of(PEOPLE_EVERY) {
            self.event(
                out,
                t,
                "PeoplePerception/PeopleList".into(),
                Value::Array(vec![Value::from(PERSON_ID)]),
            );
        }
        let shown = self
            .active
            .as_ref()
            .and_then(|a| self.truths.get(a.truth))
            .map(|tr| (tr.gaze, tr.smile, true))
            .or(self.calibration.map(|g| (g, Smile::None, false)));
        if let (Some((gaze, smile, glances)), false) = (shown, lost) {
            let g = if !glances || self.noise.chance(SHOWN_SHARE) {
                gaze
            } else {
                Gaze::ALL[self.noise.below(Gaze::COUNT as u32) as usize % Gaze::COUNT]
            };
            let (head, eyes) = gaze_reading(&mut self.noise, g, self.signs);
            self.event(
                out,
                t,
                person_key("HeadAngles"),
                Value::Array(head.iter().map(|v| Value::from(*v)).collect()),
            );
            let (yaw, pitch) = (eyes[0], eyes[1]);
            let score = if g == Gaze::Robot {
                self.noise.normal(0.85, 0.07)
            } else {
                self.noise.normal(0.15, 0.08)
            };
            let score = score.clamp(0.0, 1.0);
            self.event(
                out,
                t,
                person_key("GazeDirection"),
                Value::Array(vec![yaw.into(), pitch.into()]),
            );
            self.event(
                out,
                t,
                person_key("IsLookingAtRobot"),
                Value::from(score >= 0.7),
            );
            self.event(
                out,
                t,
                person_key("LookingAtRobotScore"),
                Value::from(score),
            );
            if n % 2 == 1 {
                let s = if self.noise.chance(0.9) {
                    smile
                } else {
                    lower(smile)
                };
                let degree = self
                    .noise
                    .normal(smile_center(s), SMILE_NOISE_SD)
                    .clamp(0.0, 1.0);
                let confidence = if self.noise.chance(0.08) {
                    0.1 + 0.25 * self.noise.f64()
                } else {
                    self.noise.normal(0.8, 0.06).clamp(0.0, 1.0)
                };
                self.event(
                    out,
                    t,
                    person_key("SmileProperties"),
                    Value::Array(vec![degree.into(), confidence.into()]),
                );
            }
        }
        let jitter = 0.9 + 0.2 * self.noise.f64();
        let step = self.scaled(FRAME_S * jitter).max(MIN_FRAME);
        self.schedule(t + step, Job::Frame { n: n + 1 });
    }

    /// A plausible `FaceDetected` value with one face (NAOqi layout).
    pub(super) fn face_value(&mut self, ts: f64) -> Value {
        let sec = ts.floor();
        let usec = ((ts - sec) * 1e6).clamp(0.0, 999_999.0) as i64;
        let alpha = self.noise.normal(0.0, 0.03);
        let beta = self.noise.normal(-0.05, 0.03);
        let size = self.noise.normal(0.2, 0.01).clamp(0.05, 0.5);
        let pts = |k: usize, x: f64, y: f64| -> Value {
            Value::Array(
                (0..k)
                    .map(|i| {
                        Value::from(if i % 2 == 0 {
                            x + 0.01 * i as f64
                        } else {
                            y - 0.005 * i as f64
                        })
                    })
                    .collect(),
            )
        };
        let shape = Value::Array(vec![
            Value::from(0),
            alpha.into(),
            beta.into(),
            size.into(),
            size.into(),
        ]);
        let extra = Value::Array(vec![
            Value::from(3),
            Value::from(0.0),
            Value::from(""),
            pts(8, alpha + 0.04, beta - 0.03),
            pts(8, alpha - 0.04, beta - 0.03),
            pts(6, alpha + 0.05, beta - 0.05),
            pts(6, alpha - 0.05, beta - 0.05),
            pts(6, alpha, beta),
            pts(8, alpha, beta + 0.04),
        ]);
        let face = Value::Array(vec![shape, extra]);
        let reco = Value::Array(vec![Value::from(0), Value::Array(Vec::new())]);
        let pose = |z: f64| {
            Value::Array(
                [0.05, 0.0, z, 0.0, 0.12, 0.0]
                    .iter()
                    .map(|v| Value::from(*v))
                    .collect(),
            )
        };
        Value::Array(vec![
            Value::Array(vec![Value::from(sec as i64), Value::from(usec)]),
            Value::Array(vec![face, reco]),
            pose(0.45),
            pose(1.12),
            Value::from(0),
        ])
    }
}
