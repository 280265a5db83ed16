//! The lockstep schedule, identical to the in-process runner's
//! (`scenario::runner`): time in whole microseconds; the selector ticks at
//! multiples of its period, the planner at multiples of its period, the
//! simulator steps every `dt`; a horizon computed at `P` is handed to the
//! selector at `P + planner_latency`.
//!
//! The simulator's step `k` (time `k·dt`) produces joint state `k`; its
//! measured EE state `k` is what the selector and the planner see at every
//! instant of the *window* `W_k = (k·dt, (k+1)·dt]` (and at 0 for `k = 0`),
//! because at each instant the selector and the planner act before the plant
//! steps. So, per step:
//! 1. sim publishes joint state `k`;
//! 2. controller steps with the reference of the last selector tick `≤ k·dt`
//!    and publishes torque `k`, then EE state `k` (for `k = 0` the EE state is
//!    measured and published first: the selector needs it at `t = 0`);
//! 3. on EE state `k` the selector runs its ticks in `W_k` (each after the
//!    planner outcomes released by then) and the planner its runs in `W_k`
//!    (each with the lock state of the last selector tick at or before it);
//! 4. sim steps on torque `k`.
//!
//! One case is not reproduced exactly: the runner's planner reads the lock
//! state after the horizons released at its instant were adopted even when
//! no selector tick falls on that instant, while here the planner gets the
//! lock state published at the last tick. With the paper's rates every MPC
//! instant is a selector tick (0.2 s is 64 periods of 1/320 s), so runs
//! match bit for bit; with rates where it is not, a horizon released between
//! a tick and the next MPC run is seen by that run one tick late.

use super::params::Timing;

/// Microseconds of a time in seconds.
pub fn us(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e6).round() as u64
    } else {
        0
    }
}

/// Seconds of a time in microseconds (the runner's conversion, bit for bit).
pub fn secs(t_us: u64) -> f64 {
    t_us as f64 * 1e-6
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Periods in microseconds and the instants of each peer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    pub sim_us: u64,
    pub sel_us: u64,
    pub mpc_us: u64,
    pub delay_us: u64,
    /// Granularity of the runner's loop (gcd of every period).
    pub tick_us: u64,
    /// The configured latency, s, as given (recorded as the computation
    /// time bit for bit, as the runner does).
    pub latency_s: f64,
}

fn multiples_in(period: u64, lo_excl: u64, hi_incl: u64, with_zero: bool) -> Vec<u64> {
    let mut v = Vec::new();
    if with_zero {
        v.push(0);
    }
    let mut m = (lo_excl / period + 1) * period;
    while m <= hi_incl {
        v.push(m);
        m += period;
    }
    v
}

impl Schedule {
    pub fn new(t: &Timing) -> Self {
        let sim_us = us(t.dt).max(1);
        let sel_us = ((1e6 / t.selector_hz).round() as u64).max(1);
        let mpc_us = ((1e6 / t.planner_hz).round() as u64).max(1);
        let delay_us = us(t.planner_latency);
        let mut tick_us = gcd(gcd(sim_us, sel_us), mpc_us);
        if delay_us > 0 {
            tick_us = gcd(tick_us, delay_us);
        }
        Schedule {
            sim_us,
            sel_us,
            mpc_us,
            delay_us,
            tick_us,
            latency_s: t.planner_latency,
        }
    }

    pub fn dt(&self) -> f64 {
        secs(self.sim_us)
    }

    /// Step index of a joint/EE state time `t = k·dt`.
    pub fn step_of(&self, t: f64) -> u64 {
        if t.is_finite() && t > 0.0 {
            (t / self.dt()).round() as u64
        } else {
            0
        }
    }

    /// Selector ticks in the window of EE state `k`.
    pub fn selector_ticks(&self, k: u64) -> Vec<u64> {
        multiples_in(self.sel_us, k * self.sim_us, (k + 1) * self.sim_us, k == 0)
    }

    /// Planner instants in the window of EE state `k`.
    pub fn planner_instants(&self, k: u64) -> Vec<u64> {
        multiples_in(self.mpc_us, k * self.sim_us, (k + 1) * self.sim_us, k == 0)
    }

    /// The window `k` an instant belongs to.
    pub fn window_of(&self, t_us: u64) -> u64 {
        if t_us == 0 {
            0
        } else {
            t_us.div_ceil(self.sim_us) - 1
        }
    }

    /// The last selector tick at or before `t_us`.
    pub fn last_selector_tick(&self, t_us: u64) -> u64 {
        t_us / self.sel_us * self.sel_us
    }

    /// The newest planner instant whose outcome the selector has at tick
    /// `s_us`: released (`P + delay ≤ s`) in an earlier loop instant (`P < s`).
    pub fn planner_needed_by(&self, s_us: u64) -> Option<u64> {
        let last = s_us.checked_sub(self.delay_us)?;
        let last = if self.delay_us == 0 {
            last.checked_sub(1)?
        } else {
            last
        };
        Some(last / self.mpc_us * self.mpc_us)
    }

    /// When the runner hands the horizon computed at `p_us` to the selector.
    pub fn release_us(&self, p_us: u64) -> u64 {
        if self.delay_us > 0 {
            p_us + self.delay_us
        } else {
            p_us + self.tick_us
        }
    }

    /// Simulated computation time of one planner run, s.
    pub fn planner_latency(&self) -> f64 {
        self.latency_s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_instant_once() {
        let s = Schedule::new(&Timing {
            planner_latency: 0.015,
            ..Timing::default()
        });
        assert_eq!(
            (s.sim_us, s.sel_us, s.mpc_us, s.delay_us, s.tick_us),
            (1000, 3125, 200_000, 15_000, 125)
        );
        let mut ticks = Vec::new();
        let mut runs = Vec::new();
        for k in 0..2000 {
            for t in s.selector_ticks(k) {
                assert_eq!(s.window_of(t), k);
                ticks.push(t);
            }
            runs.extend(s.planner_instants(k));
        }
        // Every multiple of the period up to 2 s, in order, exactly once.
        let expect: Vec<u64> = (0..=640).map(|j| j * 3125).collect();
        assert_eq!(ticks, expect);
        assert_eq!(runs, (0..=10).map(|j| j * 200_000).collect::<Vec<_>>());
        assert_eq!(s.selector_ticks(0), vec![0]);
        assert_eq!(s.selector_ticks(3), vec![3125]);
    }

    #[test]
    fn planner_outcomes_needed() {
        let s = Schedule::new(&Timing {
            planner_latency: 0.015,
            ..Timing::default()
        });
        assert_eq!(s.planner_needed_by(12_500), None);
        assert_eq!(s.planner_needed_by(15_625), Some(0));
        assert_eq!(s.planner_needed_by(212_500), Some(0));
        assert_eq!(s.planner_needed_by(215_625), Some(200_000));
        assert_eq!(s.release_us(200_000), 215_000);
        assert_eq!(s.last_selector_tick(200_000), 200_000);
        assert_eq!(s.last_selector_tick(201_000), 200_000);
        let z = Schedule::new(&Timing::default());
        // Without latency a horizon is seen from the next instant on.
        assert_eq!(z.planner_needed_by(0), None);
        assert_eq!(z.planner_needed_by(200_000), Some(0));
        assert_eq!(z.planner_needed_by(203_125), Some(200_000));
        // The runner's conversion (t_us as f64 * 1e-6, not always the
        // nearest double to the decimal) round-trips through us().
        for t in (0..2_000_000u64).step_by(125) {
            assert_eq!(us(secs(t)), t);
        }
    }
}
