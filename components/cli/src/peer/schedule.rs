//! The lockstep schedule: which peers act at simulator step `n` (t = n·dt).
//!
//! A rate `f` acts at step `n` when `⌊n·f·dt⌋` increases (and at `n = 0`),
//! so 320 Hz at dt = 1 ms acts at steps 0, 4, 7, 10, 13, 16, 19, 22, 25, 29, …
//! (periods of 3 or 4 ms averaging 3.125 ms) and 5 Hz every 200 steps.
//! Per step the order is: sim publishes joint state n → controller publishes
//! the measured EE state n → planner (if due) plans on it with the lock state
//! of the last selector step before n → selector (if due) adopts the
//! horizons due by n and steps → controller steps with the newest reference
//! and publishes torque n → sim steps.

use super::params::Timing;

/// Converts between steps and times and says who is due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    pub dt: f64,
    selector_per_step: f64,
    planner_per_step: f64,
    /// Steps between a planner run and the selector seeing its result.
    pub planner_latency_steps: u64,
}

fn due(n: u64, per_step: f64) -> bool {
    // A small epsilon keeps exact multiples (n·f·dt integral) on time.
    let count = |n: u64| (n as f64 * per_step + 1e-9).floor() as u64;
    n == 0 || count(n) > count(n - 1)
}

impl Schedule {
    pub fn new(t: &Timing) -> Self {
        Schedule {
            dt: t.dt,
            selector_per_step: t.selector_hz * t.dt,
            planner_per_step: t.planner_hz * t.dt,
            planner_latency_steps: (t.planner_latency / t.dt - 1e-9).ceil().max(0.0) as u64,
        }
    }

    /// Time of step `n`.
    pub fn time(&self, n: u64) -> f64 {
        n as f64 * self.dt
    }

    /// Step of time `t` (nearest; negative times are step 0).
    pub fn step(&self, t: f64) -> u64 {
        if t.is_finite() && t > 0.0 {
            (t / self.dt).round() as u64
        } else {
            0
        }
    }

    pub fn selector_due(&self, n: u64) -> bool {
        due(n, self.selector_per_step)
    }

    pub fn planner_due(&self, n: u64) -> bool {
        due(n, self.planner_per_step)
    }

    /// The last selector step strictly before `n`.
    pub fn last_selector_before(&self, n: u64) -> Option<u64> {
        (0..n).rev().find(|&m| self.selector_due(m))
    }

    /// The newest planner step whose result the selector must have at
    /// selector step `s`.
    pub fn planner_needed_by(&self, s: u64) -> Option<u64> {
        let last = s.checked_sub(self.planner_latency_steps)?;
        (0..=last).rev().find(|&p| self.planner_due(p))
    }

    /// Simulated computation time of one planner run.
    pub fn planner_latency(&self) -> f64 {
        self.planner_latency_steps as f64 * self.dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_of_the_paper() {
        let s = Schedule::new(&Timing::default());
        let sel: Vec<u64> = (0..30).filter(|&n| s.selector_due(n)).collect();
        assert_eq!(sel, vec![0, 4, 7, 10, 13, 16, 19, 22, 25, 29]);
        // Exactly 320 selector and 5 planner steps per simulated second.
        assert_eq!((0..1000).filter(|&n| s.selector_due(n)).count(), 320);
        assert_eq!((0..1000).filter(|&n| s.planner_due(n)).count(), 5);
        assert!(s.planner_due(0) && s.planner_due(200) && !s.planner_due(199));
        assert_eq!(s.last_selector_before(4), Some(0));
        assert_eq!(s.last_selector_before(0), None);
        assert_eq!(s.planner_needed_by(399), Some(200));
    }

    #[test]
    fn latency_in_steps() {
        let t = Timing {
            planner_latency: 0.02,
            ..Timing::default()
        };
        let s = Schedule::new(&t);
        assert_eq!(s.planner_latency_steps, 20);
        assert_eq!(s.planner_needed_by(19), None);
        assert_eq!(s.planner_needed_by(219), Some(0));
        assert_eq!(s.planner_needed_by(220), Some(200));
        assert_eq!(s.step(s.time(12345)), 12345);
    }
}
