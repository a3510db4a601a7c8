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
    /// A pacer at `fps` frames per second (`fps` in (0, 1000]; validated by the sources), its
    /// frames due from now.
    pub fn new(fps: f64) -> Self {
        Pacer { start: Instant::now(), period: Duration::from_secs_f64(1.0 / fps), n: 0 }
    }

    /// A pacer whose frames fall on a grid shared by the whole process: due at `epoch + phase +
    /// k·period` for the process's first pacer instant `epoch`, so that two sources of the same
    /// rate keep a fixed phase between them however far apart they were opened (`phase` below
    /// the period; validated by the sources). The first frame comes at once when the grid began
    /// more than a period ago (a late schedule skips ahead), the rest on the grid.
    pub fn on_grid(fps: f64, phase: Duration) -> Self {
        static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
        let epoch = *EPOCH.get_or_init(Instant::now);
        Pacer { start: epoch + phase, period: Duration::from_secs_f64(1.0 / fps), n: 0 }
    }

    /// When the next frame is due.
    pub fn due(&self) -> Instant {
        self.start + self.period.mul_f64(self.n as f64)
    }

    /// Sleeps until the next frame is due and returns the instant it woke. When the caller fell
    /// behind by more than a frame, the schedule skips ahead instead of bursting to catch up.
    pub fn wait(&mut self) -> Instant {
        let due = self.due();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Where `t` falls in the period after `origin` (ns).
    fn offset(t: Instant, origin: Instant, period: Duration) -> u128 {
        (t - origin).as_nanos() % period.as_nanos()
    }

    /// Two grid pacers of one rate, the second made later and with a phase: after their first
    /// (skip-ahead) frame, every frame of the first is on the grid and the second's are `phase`
    /// after them, however far apart they were made. Tolerance 1 µs: `due` multiplies the period
    /// in f64 (a few ns at these counts); waking late does not move the grid.
    #[test]
    fn grid_pacers_keep_their_phase() {
        let mut a = Pacer::on_grid(200.0, Duration::ZERO);
        let origin = a.start;
        std::thread::sleep(Duration::from_millis(12));
        let mut b = Pacer::on_grid(200.0, Duration::from_micros(1700));
        let period = a.period();
        assert_eq!(period, Duration::from_millis(5));
        let near = |got: u128, want: u128| {
            let d = got.abs_diff(want);
            d.min(period.as_nanos() - d) <= 1_000
        };
        for _ in 0..4 {
            a.wait();
            b.wait();
            let (da, db) = (a.due(), b.due());
            assert!(near(offset(da, origin, period), 0), "{:?}", offset(da, origin, period));
            assert!(near(offset(db, origin, period), 1_700_000), "{:?}", offset(db, origin, period));
        }
    }

    /// A plain pacer counts from its own start.
    #[test]
    fn a_plain_pacer_starts_now() {
        let before = Instant::now();
        let p = Pacer::new(30.0);
        assert!(p.due() >= before && p.due() <= Instant::now());
    }
}
