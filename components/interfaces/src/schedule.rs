//! Time: the two clocks the peers can follow ([`TimeMode`]), the rates
//! ([`Timing`]) and **the one lockstep schedule** ([`Schedule`]) that every
//! peer machine, the in-process runner (which is those machines wired
//! together) and `dtp up`'s trace rebuilding use.
//!
//! Lockstep time is kept in whole microseconds so runs are reproducible bit
//! for bit. The selector ticks at multiples of its period, the planner at
//! multiples of its period, the simulator steps every `dt`; a horizon
//! computed at `P` is seen by the selector from `P + planner_latency` on.
//!
//! The simulator's step `k` (time `k·dt`) produces joint state `k`; its
//! measured EE state `k` is what the selector and the planner see at every
//! instant of the *window* `W_k = (k·dt, (k+1)·dt]` (and at 0 for `k = 0`),
//! because at each instant the selector and the planner act before the plant
//! steps. So, per step:
//! 1. the sim publishes joint state `k`;
//! 2. the controller steps with the reference of the last selector tick
//!    `≤ k·dt` and publishes torque `k`, then EE state `k` (for `k = 0` the EE
//!    state is measured and published first: the selector needs it at `t = 0`);
//! 3. on EE state `k` the selector runs its ticks in `W_k` (each after the
//!    planner outcomes released by then) and the planner its runs in `W_k`
//!    (each with the lock state of the last selector tick at or before it);
//! 4. the sim steps on torque `k`.
//!
//! A planner instant that is not also a selector tick reads the lock state
//! of the last tick before it (with the paper's rates every MPC instant is a
//! selector tick: 0.2 s is 64 periods of 1/320 s; at 50 Hz they are not:
//! 20 ms is 6.4 periods).
//!
//! **Invariants for any planner rate up to the selector's.** (i) A run at
//! `P` waits only for the lock state of tick `last_selector_tick(P) ≤ P`,
//! and a tick `s` waits only for runs `P` with `P + latency ≤ s` and, without
//! latency, `P < s` ([`Schedule::planner_needed_by`]): nobody waits for
//! something that waits for it, whether or not `P` is a tick. (ii) At most
//! one run is in flight: [`Timing::validate`] requires `planner_latency`
//! shorter than the planner period, so the horizon of the run at `P` is out
//! before the run at `P + period` starts (the first tick at or after its
//! release can still come later when `P` is not a tick; the selector then
//! adopts both in run order, [`Schedule::planner_needed_by`] naming the
//! newest). A run therefore always plans from the horizon it published last,
//! and the locked time the selector reports is on that horizon or on the one
//! before it, never older (the planner counts `t_cum` only on its newest, as
//! eq. (16)–(17) read).
//!
//! Precisely, (ii) is [`Schedule::one_run_in_flight`]: the first tick that
//! adopts the horizon of the run at `P` is at or before the tick whose lock
//! state the run at `P + period` reads. With instants on ticks (e.g. 5 Hz or
//! 320 Hz with the 320 Hz selector) that is `latency ≤ period`; at 50 Hz,
//! where the last tick before the next run is 17.5–20 ms after a run,
//! `latency ≤ 17.5 ms`.

use serde::{Deserialize, Serialize};

/// Which clock the peers follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TimeMode {
    /// Wall clock, real-time pacing: `t = unix_time − epoch` (hosts assumed
    /// synchronised).
    #[default]
    Wall,
    /// Simulated time in lockstep with the simulator's steps.
    Sim,
}

impl TimeMode {
    pub fn as_str(self) -> &'static str {
        match self {
            TimeMode::Wall => "wall",
            TimeMode::Sim => "sim",
        }
    }

    pub fn lockstep(self) -> bool {
        self == TimeMode::Sim
    }
}

impl std::str::FromStr for TimeMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "wall" => Ok(TimeMode::Wall),
            "sim" => Ok(TimeMode::Sim),
            _ => Err(format!("{s:?} is not a clock (wall or sim)")),
        }
    }
}

/// Rates and lockstep timing, shared by every peer so their schedules agree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timing {
    /// Simulator (and controller) step, s. Default 0.001 (1 kHz). Must equal `sim.dt`.
    pub dt: f64,
    /// Target-selector rate, Hz. Default 320 (paper, Sec. V).
    pub selector_hz: f64,
    /// MPC rate f_MPC, Hz. Default 5 (paper, Sec. V).
    pub planner_hz: f64,
    /// Lockstep only: simulated computation time of one MPC run, s. The
    /// horizon of a run at `t` reaches the selector at the first selector
    /// tick at or after `t + planner_latency`, and the planner records this
    /// value as its computation time (eq. 15). Default 0.
    pub planner_latency: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            dt: 0.001,
            selector_hz: 320.0,
            planner_hz: 5.0,
            planner_latency: 0.0,
        }
    }
}

/// A bad rate; `field` names it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
#[error("{field}: {reason}")]
pub struct TimingError {
    pub field: &'static str,
    pub reason: String,
}

impl Timing {
    /// Checks the rates; the error names the bad field.
    pub fn validate(&self) -> Result<(), TimingError> {
        let bad = |field, reason: String| Err(TimingError { field, reason });
        for (field, v) in [
            ("timing.dt", self.dt),
            ("timing.selector_hz", self.selector_hz),
            ("timing.planner_hz", self.planner_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("must be a finite number > 0 (got {v})"));
            }
        }
        for (field, hz) in [
            ("timing.selector_hz", self.selector_hz),
            ("timing.planner_hz", self.planner_hz),
        ] {
            if hz * self.dt > 1.0 + 1e-9 {
                return bad(
                    field,
                    format!("{hz} Hz is faster than the simulator step 1/dt"),
                );
            }
        }
        if self.planner_hz > self.selector_hz * (1.0 + 1e-9) {
            return bad(
                "timing.planner_hz",
                format!(
                    "{} Hz is faster than the selector ({} Hz): horizons would be computed that no tick uses",
                    self.planner_hz, self.selector_hz
                ),
            );
        }
        if !(self.planner_latency.is_finite() && self.planner_latency >= 0.0) {
            return bad(
                "timing.planner_latency",
                format!(
                    "must be a finite number >= 0 (got {})",
                    self.planner_latency
                ),
            );
        }
        if let Err(p_us) = Schedule::new(self).one_run_in_flight() {
            return bad(
                "timing.planner_latency",
                format!(
                    "{} s at {} Hz: the horizon of the run at {} s would reach the selector after \
                     the next run starts (one run in flight at a time; shorten the latency)",
                    self.planner_latency,
                    self.planner_hz,
                    secs(p_us)
                ),
            );
        }
        Ok(())
    }
}

/// Microseconds of a time in seconds (0 for negative or non-finite times).
pub fn us(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e6).round() as u64
    } else {
        0
    }
}

/// Seconds of a time in microseconds.
pub fn secs(t_us: u64) -> f64 {
    t_us as f64 * 1e-6
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a.max(1)
    } else {
        gcd(b, a % b)
    }
}

/// Periods in microseconds and the instants of each peer (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    pub sim_us: u64,
    pub sel_us: u64,
    pub mpc_us: u64,
    pub delay_us: u64,
    /// The configured latency, s, as given (recorded as the computation
    /// time bit for bit).
    pub latency_s: f64,
}

/// Calls `f` with every multiple of `period` in `(lo_excl, hi_incl]` (and 0
/// first when `with_zero`), in order.
fn multiples_in(period: u64, lo_excl: u64, hi_incl: u64, with_zero: bool, mut f: impl FnMut(u64)) {
    if with_zero {
        f(0);
    }
    let mut m = (lo_excl / period + 1) * period;
    while m <= hi_incl {
        f(m);
        m += period;
    }
}

impl Schedule {
    pub fn new(t: &Timing) -> Self {
        Schedule {
            sim_us: us(t.dt).max(1),
            sel_us: ((1e6 / t.selector_hz).round() as u64).max(1),
            mpc_us: ((1e6 / t.planner_hz).round() as u64).max(1),
            delay_us: us(t.planner_latency),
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

    /// Start of window `k`, µs.
    pub fn window_start(&self, k: u64) -> u64 {
        k * self.sim_us
    }

    /// Calls `f` with each selector tick of the window of EE state `k`, in order.
    pub fn each_selector_tick(&self, k: u64, f: impl FnMut(u64)) {
        let lo = k * self.sim_us;
        multiples_in(self.sel_us, lo, lo + self.sim_us, k == 0, f)
    }

    /// Calls `f` with each planner instant of the window of EE state `k`, in order.
    pub fn each_planner_instant(&self, k: u64, f: impl FnMut(u64)) {
        let lo = k * self.sim_us;
        multiples_in(self.mpc_us, lo, lo + self.sim_us, k == 0, f)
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

    /// The selector tick whose reference the controller uses at step `k`.
    pub fn reference_tick_of_step(&self, k: u64) -> u64 {
        self.last_selector_tick(k * self.sim_us)
    }

    /// The newest planner instant whose outcome the selector has at tick
    /// `s_us`: released (`P + delay ≤ s`), and from an earlier instant
    /// (`P < s`) when there is no delay.
    pub fn planner_needed_by(&self, s_us: u64) -> Option<u64> {
        let last = s_us.checked_sub(self.delay_us)?;
        let last = if self.delay_us == 0 {
            last.checked_sub(1)?
        } else {
            last
        };
        Some(last / self.mpc_us * self.mpc_us)
    }

    /// When the computation of the horizon of the run at `p_us` ends
    /// (`p + planner_latency`); the selector adopts it at its first tick from
    /// then on ([`Schedule::planner_needed_by`]).
    pub fn release_us(&self, p_us: u64) -> u64 {
        p_us + self.delay_us
    }

    /// Whether every run's horizon is adopted by the selector at or before
    /// the tick whose lock state the next run reads (module docs, (ii));
    /// `Err` with the first run instant (µs) for which it is not. Checked
    /// over one common period of the two grids (capped at 10⁶ instants).
    pub fn one_run_in_flight(&self) -> Result<(), u64> {
        let g = gcd(self.mpc_us, self.sel_us);
        let instants = (self.sel_us / g).min(1_000_000);
        for j in 0..instants {
            let p = j * self.mpc_us;
            // First tick s with planner_needed_by(s) >= p.
            let r = self.release_us(p);
            let mut s = r.div_ceil(self.sel_us) * self.sel_us;
            if self.delay_us == 0 && s <= p {
                s += self.sel_us;
            }
            if s > self.last_selector_tick(p + self.mpc_us) {
                return Err(p);
            }
        }
        Ok(())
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

    fn paper() -> Schedule {
        Schedule::new(&Timing {
            planner_latency: 0.015,
            ..Timing::default()
        })
    }

    fn ticks(s: &Schedule, k: u64) -> Vec<u64> {
        let mut v = Vec::new();
        s.each_selector_tick(k, |t| v.push(t));
        v
    }

    #[test]
    fn windows_cover_every_instant_once() {
        let s = paper();
        assert_eq!(
            (s.sim_us, s.sel_us, s.mpc_us, s.delay_us),
            (1000, 3125, 200_000, 15_000)
        );
        let mut all = Vec::new();
        let mut runs = Vec::new();
        for k in 0..2000 {
            for t in ticks(&s, k) {
                assert_eq!(s.window_of(t), k);
                all.push(t);
            }
            s.each_planner_instant(k, |p| runs.push(p));
        }
        // Every multiple of the period up to 2 s, in order, exactly once.
        let expect: Vec<u64> = (0..=640).map(|j| j * 3125).collect();
        assert_eq!(all, expect);
        assert_eq!(runs, (0..=10).map(|j| j * 200_000).collect::<Vec<_>>());
        assert_eq!(ticks(&s, 0), vec![0]);
        assert_eq!(ticks(&s, 3), vec![3125]);
    }

    #[test]
    fn planner_outcomes_needed_and_released() {
        let s = paper();
        assert_eq!(s.planner_needed_by(12_500), None);
        assert_eq!(s.planner_needed_by(15_625), Some(0));
        assert_eq!(s.planner_needed_by(212_500), Some(0));
        assert_eq!(s.planner_needed_by(215_625), Some(200_000));
        assert_eq!(s.release_us(200_000), 215_000);
        // The first tick at or after the release is the first that needs it.
        for p in (0..5_000_000).step_by(200_000) {
            let r = s.release_us(p).div_ceil(s.sel_us) * s.sel_us;
            assert!(s.planner_needed_by(r).is_some_and(|n| n >= p));
            assert!(s.planner_needed_by(r - s.sel_us).is_none_or(|n| n < p));
        }
        assert_eq!(s.last_selector_tick(200_000), 200_000);
        assert_eq!(s.last_selector_tick(201_000), 200_000);
        let z = Schedule::new(&Timing::default());
        // Without latency a horizon is seen from the next tick on.
        assert_eq!(z.planner_needed_by(0), None);
        assert_eq!(z.planner_needed_by(200_000), Some(0));
        assert_eq!(z.planner_needed_by(203_125), Some(200_000));
        // The µs -> s conversion round-trips through us().
        for t in (0..2_000_000u64).step_by(125) {
            assert_eq!(us(secs(t)), t);
        }
    }

    #[test]
    fn timing_validation_names_the_field() {
        Timing::default().validate().unwrap();
        let e = Timing {
            selector_hz: -1.0,
            ..Timing::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "timing.selector_hz");
        let e = Timing {
            planner_hz: 2000.0,
            ..Timing::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "timing.planner_hz");
        assert_eq!("sim".parse::<TimeMode>(), Ok(TimeMode::Sim));
        // Faster than the selector: refused.
        let e = Timing {
            planner_hz: 400.0,
            ..Timing::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(e.field, "timing.planner_hz");
        // One run in flight: the latency must let the next run see the horizon.
        let at = |planner_hz, planner_latency| Timing {
            planner_hz,
            planner_latency,
            ..Timing::default()
        };
        for (hz, lat, ok) in [
            (5.0, 0.015, true),
            (5.0, 0.2, true),
            (5.0, 0.2001, false),
            (50.0, 0.015, true),
            (50.0, 0.0175, true),
            (50.0, 0.018, false),
            (320.0, 0.0, true),
            (320.0, 0.002, true),
            (320.0, 0.003125, true),
            (320.0, 0.0032, false),
            (320.0, 0.015, false),
        ] {
            let r = at(hz, lat).validate();
            assert_eq!(r.is_ok(), ok, "{hz} Hz, {lat} s: {r:?}");
            if let Err(e) = r {
                assert_eq!(e.field, "timing.planner_latency");
            }
        }
        assert!("lockstep".parse::<TimeMode>().is_err());
    }
}
