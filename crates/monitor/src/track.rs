//! Objects tracked over frames on one side: each blob is assigned to the nearest predicted
//! track front (within a gate), and a track's front position and relative velocity are the
//! least-squares line through its last measurements (time, front x) — explainable, no tuning
//! beyond the window.

use crate::detect::Blob;

/// Measurements a track's line is fitted over.
pub const WINDOW: usize = 12;
/// Hits before a track is confirmed (at 30 fps: 100 ms).
pub const CONFIRM_HITS: u32 = 3;
/// Hits before a track's speed is trusted for a closing warning (at 30 fps: 267 ms): the line
/// through fewer points scatters by several m/s.
pub const SPEED_HITS: u32 = 8;
/// A track not seen for this long is dropped (s).
pub const DROP_AFTER_S: f64 = 0.25;
/// Association gate on the front position (m), plus the prediction's own travel.
pub const GATE_M: f64 = 2.0;

/// A tracked object.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// Stable id on this side.
    pub id: u32,
    /// Last measurements (time s, front x m, rear x m, near y m), oldest first.
    history: std::collections::VecDeque<(f64, f64, f64, f64)>,
    /// Times seen.
    pub hits: u32,
    /// Last time seen (s).
    pub last_seen_s: f64,
}

/// A track's estimate at a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Front x (m).
    pub front_x_m: f64,
    /// Rear x of the latest blob (m).
    pub rear_x_m: f64,
    /// Nearest y of the latest blob (m).
    pub near_y_m: f64,
    /// Velocity along x relative to the ego (m/s).
    pub vx_mps: f64,
}

impl Track {
    /// Confirmed: seen at least [`CONFIRM_HITS`] times.
    pub fn confirmed(&self) -> bool {
        self.hits >= CONFIRM_HITS
    }

    /// Seen often enough for its speed to count ([`SPEED_HITS`]).
    pub fn speed_known(&self) -> bool {
        self.hits >= SPEED_HITS
    }

    /// The least-squares line's value and slope at `t_s`.
    pub fn estimate(&self, t_s: f64) -> Estimate {
        let n = self.history.len() as f64;
        let last = self.history.back().copied().unwrap_or((t_s, 0.0, 0.0, 0.0));
        let (mt, mx) = self.history.iter().fold((0.0, 0.0), |(a, b), h| (a + h.0 / n, b + h.1 / n));
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for h in &self.history {
            sxy += (h.0 - mt) * (h.1 - mx);
            sxx += (h.0 - mt) * (h.0 - mt);
        }
        let vx = if sxx > 1e-9 { sxy / sxx } else { 0.0 };
        Estimate { front_x_m: mx + vx * (t_s - mt), rear_x_m: last.2, near_y_m: last.3, vx_mps: vx }
    }
}

/// One side's tracks.
#[derive(Clone, Debug, Default)]
pub struct Tracker {
    tracks: Vec<Track>,
    next_id: u32,
}

impl Tracker {
    /// The live tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Forgets every track (after the side was unavailable: nothing seen then is carried over).
    pub fn reset(&mut self) {
        self.tracks.clear();
    }

    /// Assigns `blobs` seen at `t_s`, starts tracks for the rest, drops stale ones.
    pub fn update(&mut self, t_s: f64, blobs: &[Blob]) {
        let mut taken = vec![false; self.tracks.len()];
        let mut order: Vec<&Blob> = blobs.iter().collect();
        order.sort_by_key(|b| std::cmp::Reverse(b.cells));
        for b in order {
            let best = self
                .tracks
                .iter()
                .enumerate()
                .filter(|(k, _)| !taken[*k])
                .map(|(k, tr)| {
                    let e = tr.estimate(t_s);
                    let gate = GATE_M + (e.vx_mps * (t_s - tr.last_seen_s)).abs();
                    (k, (e.front_x_m - b.front_x_m).abs(), gate)
                })
                .filter(|(_, d, gate)| d <= gate)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let entry = (t_s, b.front_x_m, b.rear_x_m, b.near_y_m);
            match best {
                Some((k, _, _)) => {
                    taken[k] = true;
                    let tr = &mut self.tracks[k];
                    if tr.history.len() == WINDOW {
                        tr.history.pop_front();
                    }
                    tr.history.push_back(entry);
                    tr.hits += 1;
                    tr.last_seen_s = t_s;
                }
                None => {
                    self.next_id = self.next_id.wrapping_add(1);
                    self.tracks.push(Track {
                        id: self.next_id,
                        history: [entry].into_iter().collect(),
                        hits: 1,
                        last_seen_s: t_s,
                    });
                    taken.push(true);
                }
            }
        }
        self.tracks.retain(|t| t_s - t.last_seen_s <= DROP_AFTER_S);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(front: f64) -> Blob {
        Blob { front_x_m: front, rear_x_m: front - 3.0, near_y_m: 2.6, cells: 100, blind_cells: 0 }
    }

    #[test]
    fn a_steady_object_gets_its_speed_and_one_id() {
        let mut tr = Tracker::default();
        for k in 0..20 {
            let t = f64::from(k) / 30.0;
            tr.update(t, &[blob(-12.0 + 3.0 * t)]);
        }
        assert_eq!(tr.tracks().len(), 1);
        let e = tr.tracks()[0].estimate(19.0 / 30.0);
        // Exact line: slope and value to rounding.
        assert!((e.vx_mps - 3.0).abs() < 1e-9, "{e:?}");
        assert!((e.front_x_m - (-12.0 + 3.0 * 19.0 / 30.0)).abs() < 1e-9);
        assert!(tr.tracks()[0].confirmed());
    }

    #[test]
    fn far_blobs_start_new_tracks_and_stale_ones_go() {
        let mut tr = Tracker::default();
        tr.update(0.0, &[blob(-20.0), blob(-5.0)]);
        assert_eq!(tr.tracks().len(), 2);
        assert!(!tr.tracks()[0].confirmed());
        tr.update(0.1, &[blob(-5.1)]);
        tr.update(0.4, &[]);
        assert!(tr.tracks().is_empty());
    }
}
