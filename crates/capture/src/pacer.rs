//! Keeps a source at its frame rate without drift: frame `n` is due at `start + n·period`.

use std::time::{Duration, Instant};

/// Deadline keeper for a fixed frame rate.
#[derive(Clone, Debug)]
pub struct Pacer {
    start: Instant,
    period: Duration,
    n: u64,
}

impl Pacer {
    /// A pacer at `fps` frames per second (`fps` in (0, 1000]; validated by the sources).
    pub fn new(fps: f64) -> Self {
        Pacer { start: Instant::now(), period: Duration::from_secs_f64(1.0 / fps), n: 0 }
    }

    /// Sleeps until the next frame is due and returns the instant it woke. When the caller fell
    /// behind by more than a frame, the schedule skips ahead instead of bursting to catch up.
    pub fn wait(&mut self) -> Instant {
        let due = self.start + self.period.mul_f64(self.n as f64);
        let now = Instant::now();
        if now > due + self.period {
            self.n = ((now - self.start).as_secs_f64() / self.period.as_secs_f64()).floor() as u64;
        } else if now < due {
            std::thread::sleep(due - now);
        }
        self.n += 1;
        Instant::now()
    }

    /// The frame period.
    pub fn period(&self) -> Duration {
        self.period
    }
}
