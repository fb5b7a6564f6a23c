//! Loop statistics, measured rather than assumed: tick lateness (jitter)
//! against the fixed schedule and the work time of each tick, as
//! percentiles over the current reporting period and since start. Fixed
//! memory: a ring of the last samples per period.

use std::time::Duration;

const RING: usize = 8192;

/// Percentiles of one quantity.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub samples: u64,
}

/// A fixed-size sample ring.
pub struct Ring {
    buf: Vec<f64>,
    next: usize,
    filled: usize,
    count: u64,
    max: f64,
}

impl Default for Ring {
    fn default() -> Self {
        Ring {
            buf: vec![0.0; RING],
            next: 0,
            filled: 0,
            count: 0,
            max: 0.0,
        }
    }
}

impl Ring {
    pub fn add(&mut self, ms: f64) {
        self.buf[self.next] = ms;
        self.next = (self.next + 1) % RING;
        self.filled = (self.filled + 1).min(RING);
        self.count += 1;
        self.max = self.max.max(ms);
    }

    pub fn percentiles(&self) -> Percentiles {
        let mut v: Vec<f64> = self.buf[..self.filled].to_vec();
        v.sort_by(|a, b| a.total_cmp(b));
        let at = |q: f64| {
            if v.is_empty() {
                0.0
            } else {
                v[((v.len() - 1) as f64 * q).round() as usize]
            }
        };
        Percentiles {
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: self.max,
            samples: self.count,
        }
    }

    pub fn reset(&mut self) {
        self.next = 0;
        self.filled = 0;
        self.count = 0;
        self.max = 0.0;
    }
}

/// Jitter and work time, per period and overall.
#[derive(Default)]
pub struct LoopStats {
    pub jitter: Ring,
    pub work: Ring,
    pub jitter_all: Ring,
    pub work_all: Ring,
    pub ticks: u64,
    pub missed: u64,
}

impl LoopStats {
    pub fn record(&mut self, lateness: Duration, work: Duration, period: Duration) {
        let (j, w) = (lateness.as_secs_f64() * 1e3, work.as_secs_f64() * 1e3);
        self.jitter.add(j);
        self.work.add(w);
        self.jitter_all.add(j);
        self.work_all.add(w);
        self.ticks += 1;
        if lateness >= period {
            self.missed += (lateness.as_nanos() / period.as_nanos().max(1)) as u64;
        }
    }

    /// One log line for the current period, then starts a new one.
    pub fn period_line(&mut self) -> String {
        let (j, w) = (self.jitter.percentiles(), self.work.percentiles());
        self.jitter.reset();
        self.work.reset();
        format!(
            "loop: {} ticks, jitter p50 {:.3} ms p99 {:.3} ms max {:.3} ms, work p50 {:.3} ms p99 {:.3} ms max {:.3} ms, missed ticks {}",
            j.samples, j.p50_ms, j.p99_ms, j.max_ms, w.p50_ms, w.p99_ms, w.max_ms, self.missed
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_known_samples() {
        let mut r = Ring::default();
        for i in 1..=100 {
            r.add(i as f64);
        }
        let p = r.percentiles();
        assert_eq!(p.max_ms, 100.0);
        assert!((p.p50_ms - 50.0).abs() <= 1.0);
        assert!((p.p99_ms - 99.0).abs() <= 1.0);
        for _ in 0..20_000 {
            r.add(1.0);
        }
        assert_eq!(
            r.percentiles().p99_ms,
            1.0,
            "ring keeps only recent samples"
        );
    }
}
