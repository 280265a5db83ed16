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
    /// value as its computation time (eq. 15). Default 0. With
    /// `computation_time = random` it is unused (the bounds are the model's).
    pub planner_latency: f64,
    /// Lockstep only: how each MPC run's simulated computation time is
    /// chosen. Default `fixed` (every run `planner_latency`).
    pub computation_time: ComputationTime,
    /// Controller rate, Hz: the controller computes a torque at the first
    /// plant step of each of its periods and the torque is held on the other
    /// steps ([`Schedule::controller_computes_at`]); it still answers every
    /// joint state. Default (null): every step (1/dt, 1 kHz).
    pub controller_hz: Option<f64>,
    /// Which measured EE states the controller publishes. Default
    /// `every_step` (1 kHz); `when_used`: only those the selector or the
    /// planner acts on ([`Schedule::publishes_ee_state`]), 320 per second
    /// with the paper's rates, which saves their messages' CPU (docs/performance.md).
    pub ee_state: EeStateRate,
}

/// Which measured EE states the controller publishes ([`Timing::ee_state`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EeStateRate {
    /// One per plant step: what observers and recordings see at 1 kHz.
    #[default]
    EveryStep,
    /// Only the EE state of a step whose window holds a selector tick or a
    /// planner instant (and the first): the ones those peers act on. In
    /// lockstep the run is the same bit for bit. On the wall clock their
    /// timers keep their own phase, so the newest EE state they hold at a
    /// tick is up to one selector period old (3.1 ms at 320 Hz, against
    /// one plant step), plus the transport.
    WhenUsed,
}

/// How the lockstep planner's computation time of each run is modelled
/// (the `t_ct` of eq. 15, measured, and when the selector sees the horizon).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ComputationTime {
    /// Every run takes `planner_latency` (reproducible bit for bit; the
    /// moving-average estimate equals the measurement after the first runs).
    #[default]
    Fixed,
    /// A seeded pseudo-random sequence in `[min, max]` s, a pure function of
    /// the seed and the run's index (same seed, same run, bit for bit): a
    /// smooth trend — value noise with a knot every `trend_runs` runs,
    /// smoothstep between knots — making 80 % of the range, plus 20 %
    /// uniform jitter per run. `trend_runs = 1` is independent uniform
    /// draws. Every value is rounded to whole microseconds.
    Random {
        seed: u64,
        min: f64,
        max: f64,
        #[serde(default = "default_trend_runs")]
        trend_runs: u32,
    },
}

fn default_trend_runs() -> u32 {
    25
}

/// SplitMix64 (Steele, Lea & Flood 2014): one 64-bit output per input, a
/// bijective mix; a pure function, so the sequence needs no state.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in `[0, 1)` for `(seed, stream, i)`.
fn unit(seed: u64, stream: u64, i: u64) -> f64 {
    let h = splitmix64(splitmix64(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03)) ^ i);
    (h >> 11) as f64 / (1u64 << 53) as f64
}

impl ComputationTime {
    /// The computation time of run `j` (the `j`-th MPC instant), s, before
    /// rounding; `fixed` returns `latency`.
    pub fn value(&self, latency: f64, j: u64) -> f64 {
        match *self {
            ComputationTime::Fixed => latency,
            ComputationTime::Random {
                seed,
                min,
                max,
                trend_runs,
            } => {
                let m = u64::from(trend_runs.max(1));
                let (knot, frac) = (j / m, (j % m) as f64 / m as f64);
                let s = frac * frac * (3.0 - 2.0 * frac);
                let trend = unit(seed, 1, knot) * (1.0 - s) + unit(seed, 1, knot + 1) * s;
                let v = if m == 1 {
                    unit(seed, 2, j)
                } else {
                    0.8 * trend + 0.2 * unit(seed, 2, j)
                };
                min + (max - min) * v
            }
        }
    }

    /// The longest computation time any run can have, s.
    pub fn bound(&self, latency: f64) -> f64 {
        match *self {
            ComputationTime::Fixed => latency,
            ComputationTime::Random { max, .. } => max,
        }
    }

    fn validate(&self) -> Result<(), TimingError> {
        if let ComputationTime::Random {
            min,
            max,
            trend_runs,
            ..
        } = *self
        {
            let field = "timing.computation_time";
            if !(min.is_finite() && max.is_finite() && min >= 0.0 && max >= min) {
                return Err(TimingError {
                    field,
                    reason: format!("random needs 0 <= min <= max, finite (got {min}, {max})"),
                });
            }
            if trend_runs == 0 {
                return Err(TimingError {
                    field,
                    reason: "random: trend_runs must be >= 1".into(),
                });
            }
        }
        Ok(())
    }
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            dt: 0.001,
            selector_hz: 320.0,
            planner_hz: 5.0,
            planner_latency: 0.0,
            computation_time: ComputationTime::Fixed,
            controller_hz: None,
            ee_state: EeStateRate::EveryStep,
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
        self.computation_time.validate()?;
        if let Some(hz) = self.controller_hz {
            if !(hz.is_finite() && hz > 0.0) {
                return bad(
                    "timing.controller_hz",
                    format!("must be a finite number > 0 or null (got {hz})"),
                );
            }
            if hz * self.dt > 1.0 + 1e-9 {
                return bad(
                    "timing.controller_hz",
                    format!("{hz} Hz is faster than the simulator step 1/dt"),
                );
            }
            let period = 1e6 / hz;
            if (period - period.round()).abs() > 1e-6 {
                return bad(
                    "timing.controller_hz",
                    format!("the period 1/{hz} s must be a whole number of microseconds"),
                );
            }
        }
        if let Err(p_us) = Schedule::new(self).one_run_in_flight() {
            let (field, what) = match self.computation_time {
                ComputationTime::Fixed => ("timing.planner_latency", "the latency"),
                _ => ("timing.computation_time", "max"),
            };
            return bad(
                field,
                format!(
                    "{} s at {} Hz: the horizon of the run at {} s would reach the selector after \
                     the next run starts (one run in flight at a time; shorten {what})",
                    self.computation_time.bound(self.planner_latency),
                    self.planner_hz,
                    secs(p_us)
                ),
            );
        }
        Ok(())
    }
}

/// How far a time may be from the grid point it stands for, s: times
/// travel as JSON decimals and come back within rounding of their instant.
pub const GRID_TOL: f64 = 1e-9;

/// The instant `t` in µs if it is on the grid of `period_us` (a multiple
/// of it, within [`GRID_TOL`]); `None` off the grid or before 0.
pub fn tick_at(t: f64, period_us: u64) -> Option<u64> {
    let t_us = us(t);
    ((t - secs(t_us)).abs() <= GRID_TOL && t >= 0.0 && t_us.is_multiple_of(period_us))
        .then_some(t_us)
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
    /// The fixed latency, or the longest computation time of the model, µs.
    pub delay_us: u64,
    /// The configured latency, s, as given (recorded as the computation
    /// time bit for bit).
    pub latency_s: f64,
    pub computation_time: ComputationTime,
    /// Controller period, µs (`sim_us` when it runs every step).
    pub ctl_us: u64,
    /// Which EE states the controller publishes.
    pub ee_state: EeStateRate,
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
            delay_us: us(t.computation_time.bound(t.planner_latency)),
            latency_s: t.planner_latency,
            computation_time: t.computation_time,
            ctl_us: t
                .controller_hz
                .map_or(us(t.dt).max(1), |hz| ((1e6 / hz).round() as u64).max(1)),
            ee_state: t.ee_state,
        }
    }

    /// Whether the controller publishes the EE state measured at `t_us`
    /// when the one before was measured at `prev_us` (`None`: the first of
    /// its stream): always with [`EeStateRate::EveryStep`]; with
    /// [`EeStateRate::WhenUsed`] when `(prev + dt, t + dt]` holds a selector
    /// tick or a planner instant (the first state and a stream's restart
    /// always). In lockstep `prev = t − dt`, so that is the state's window
    /// `(t, t + dt]` (the instants that act on it before the plant steps
    /// again; module docs); on the wall clock, where steps come late or
    /// early, consecutive states' intervals leave no instant uncovered.
    pub fn publishes_ee_state(&self, prev_us: Option<u64>, t_us: u64) -> bool {
        match (self.ee_state, prev_us) {
            (EeStateRate::EveryStep, _) => true,
            (EeStateRate::WhenUsed, Some(p)) if p < t_us => {
                self.instant_in(p + self.sim_us, t_us + self.sim_us)
            }
            (EeStateRate::WhenUsed, _) => true,
        }
    }

    /// Whether a selector tick or a planner instant lies in `(lo, hi]`.
    fn instant_in(&self, lo: u64, hi: u64) -> bool {
        let holds = |period: u64| (lo / period + 1) * period <= hi;
        holds(self.sel_us) || holds(self.mpc_us)
    }

    /// Lockstep: whether EE state `k` is published (the previous being
    /// `k − 1`).
    pub fn publishes_step(&self, k: u64) -> bool {
        k == 0 || self.publishes_ee_state(Some(self.window_start(k - 1)), self.window_start(k))
    }

    /// The lockstep EE state that follows EE state `k`: `k + 1`, or with
    /// [`EeStateRate::WhenUsed`] the next one published (at most a selector
    /// period on).
    pub fn next_ee_state_after(&self, k: u64) -> u64 {
        let mut j = k + 1;
        while !self.publishes_step(j) {
            j += 1;
        }
        j
    }

    /// Whether the controller computes a torque at step `k` (else it holds
    /// its last one): one of its ticks `j·ctl_us` lies in the step's
    /// interval `[k·dt, (k+1)·dt)`, so the torque of the tick is computed
    /// from the latest joint state and applied for that step, then held.
    /// Every step at the default rate; at 320 Hz on 1 kHz steps 0, 3, 6, 9,
    /// 12, 15, 18, 21, 25, … (3 or 4 ms apart, 320 per second).
    pub fn controller_computes_at(&self, k: u64) -> bool {
        if self.ctl_us == self.sim_us {
            return true;
        }
        let lo = k * self.sim_us;
        // The first tick at or after lo is before the next step.
        lo.div_ceil(self.ctl_us) * self.ctl_us < lo + self.sim_us
    }

    /// The index of the MPC run at `p_us`.
    fn run_index(&self, p_us: u64) -> u64 {
        p_us / self.mpc_us
    }

    /// Simulated computation time of the run at `p_us`, µs.
    pub fn run_delay_us(&self, p_us: u64) -> u64 {
        match self.computation_time {
            ComputationTime::Fixed => self.delay_us,
            model => us(model.value(self.latency_s, self.run_index(p_us))),
        }
    }

    /// Simulated computation time of the run at `p_us`, s: what the planner
    /// records and reports for it (eq. 15's measurement). `fixed`: the
    /// configured latency as given.
    pub fn run_latency(&self, p_us: u64) -> f64 {
        match self.computation_time {
            ComputationTime::Fixed => self.latency_s,
            _ => secs(self.run_delay_us(p_us)),
        }
    }

    pub fn dt(&self) -> f64 {
        secs(self.sim_us)
    }

    /// The step `k` whose time `t` is (`t = k·dt` within [`GRID_TOL`]);
    /// `None` off the grid or before 0: the one test of a joint or EE
    /// state's time in lockstep.
    pub fn step_at(&self, t: f64) -> Option<u64> {
        let k = self.step_of(t);
        ((t - k as f64 * self.dt()).abs() <= GRID_TOL && t >= 0.0).then_some(k)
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
        self.each_planner_instant_in(k, k + 1, f)
    }

    /// Calls `f` with each planner instant of the windows `from..to` (of EE
    /// states `from` to `to − 1`), in order.
    pub fn each_planner_instant_in(&self, from: u64, to: u64, f: impl FnMut(u64)) {
        if from < to {
            multiples_in(
                self.mpc_us,
                from * self.sim_us,
                to * self.sim_us,
                from == 0,
                f,
            )
        }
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
        if self.computation_time != ComputationTime::Fixed {
            // The newest instant P ≤ s released by s (P < s without delay);
            // with one run in flight (every delay ≤ the period) the one
            // before it is released by then.
            let p = s_us / self.mpc_us * self.mpc_us;
            let d = self.run_delay_us(p);
            if p + d <= s_us && (d > 0 || p < s_us) {
                return Some(p);
            }
            return p.checked_sub(self.mpc_us);
        }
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
        p_us + self.run_delay_us(p_us)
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
            // First tick s with planner_needed_by(s) >= p, for the
            // longest computation time the model allows.
            let r = p + self.delay_us;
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

    /// Simulated computation time of one planner run with the `fixed`
    /// model, s (see [`Schedule::run_latency`] for any model).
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
        // Over a run of windows: the same instants; the one at 1 s belongs
        // to the window of EE state 999, (0.999, 1] s.
        let between = |from, to| {
            let mut v = Vec::new();
            s.each_planner_instant_in(from, to, |p| v.push(p));
            v
        };
        assert_eq!(between(0, 2000), runs);
        assert_eq!(
            between(0, 1000),
            (0..=5).map(|j| j * 200_000).collect::<Vec<_>>()
        );
        assert_eq!(
            between(1000, 2000),
            (6..=10).map(|j| j * 200_000).collect::<Vec<_>>()
        );
        assert_eq!(between(999, 1000), vec![1_000_000]);
        assert!(between(5, 5).is_empty() && between(1, 199).is_empty());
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

    fn random(seed: u64) -> Timing {
        Timing {
            planner_latency: 0.015,
            computation_time: ComputationTime::Random {
                seed,
                min: 0.004,
                max: 0.02,
                trend_runs: 8,
            },
            ..Timing::default()
        }
    }

    /// The random model: a pure function of the seed and the run (same seed,
    /// same values), within its bounds, whole microseconds, not constant;
    /// the selector's rule agrees with a brute-force search over the runs.
    #[test]
    fn random_computation_times_are_seeded_bounded_and_released_in_order() {
        let t = random(7);
        t.validate().unwrap();
        let (a, b, c) = (
            Schedule::new(&t),
            Schedule::new(&t),
            Schedule::new(&random(8)),
        );
        let runs: Vec<u64> = (0..200).map(|j| j * a.mpc_us).collect();
        let va: Vec<u64> = runs.iter().map(|&p| a.run_delay_us(p)).collect();
        let vb: Vec<u64> = runs.iter().map(|&p| b.run_delay_us(p)).collect();
        let vc: Vec<u64> = runs.iter().map(|&p| c.run_delay_us(p)).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
        assert!(va.iter().all(|&d| (4_000..=20_000).contains(&d)), "{va:?}");
        let (lo, hi) = (va.iter().min().unwrap(), va.iter().max().unwrap());
        assert!(hi - lo > 8_000, "the sequence spans the range: {lo}..{hi}");
        for &p in &runs {
            assert_eq!(us(a.run_latency(p)), a.run_delay_us(p));
            assert_eq!(a.release_us(p), p + a.run_delay_us(p));
        }
        // planner_needed_by(s): the newest run released by s.
        for s_us in (0..40_000_000u64).step_by(a.sel_us as usize) {
            let want = runs
                .iter()
                .copied()
                .filter(|&p| a.release_us(p) <= s_us && p < s_us)
                .max();
            assert_eq!(a.planner_needed_by(s_us), want, "tick {s_us}");
        }
        // Neighbouring runs are correlated (a trend), unlike independent draws.
        let step: f64 = va
            .windows(2)
            .map(|w| w[0].abs_diff(w[1]) as f64)
            .sum::<f64>()
            / 199.0;
        let iid = Schedule::new(&Timing {
            computation_time: ComputationTime::Random {
                seed: 7,
                min: 0.004,
                max: 0.02,
                trend_runs: 1,
            },
            ..t.clone()
        });
        let vi: Vec<u64> = runs.iter().map(|&p| iid.run_delay_us(p)).collect();
        let step_iid: f64 = vi
            .windows(2)
            .map(|w| w[0].abs_diff(w[1]) as f64)
            .sum::<f64>()
            / 199.0;
        assert!(step < 0.5 * step_iid, "{step} vs {step_iid}");
        // Fixed: the configured latency, as before.
        let f = paper();
        assert_eq!(f.run_latency(200_000), 0.015);
        assert_eq!(f.release_us(200_000), 215_000);
    }

    #[test]
    fn computation_time_and_controller_rate_are_validated() {
        let bad = |t: Timing| t.validate().unwrap_err().field;
        let mut t = random(1);
        t.computation_time = ComputationTime::Random {
            seed: 1,
            min: 0.02,
            max: 0.01,
            trend_runs: 8,
        };
        assert_eq!(bad(t), "timing.computation_time");
        // max must let one run be in flight at a time (320 Hz: 3.125 ms).
        let t = Timing {
            planner_hz: 320.0,
            ..random(1)
        };
        assert_eq!(bad(t), "timing.computation_time");
        for hz in [0.0, -1.0, f64::NAN, 2000.0, 300.0] {
            let t = Timing {
                controller_hz: Some(hz),
                ..Timing::default()
            };
            assert_eq!(bad(t), "timing.controller_hz", "{hz}");
        }
        let t: Timing = serde_json::from_str(
            r#"{"computation_time": {"kind": "random", "seed": 3, "min": 0.001, "max": 0.02}}"#,
        )
        .unwrap();
        assert_eq!(
            t.computation_time,
            ComputationTime::Random {
                seed: 3,
                min: 0.001,
                max: 0.02,
                trend_runs: 25
            }
        );
        assert!(serde_json::from_str::<Timing>(
            r#"{"computation_time": {"kind": "random", "seed": 3, "min": 0, "max": 0.02, "mean": 1}}"#
        )
        .is_err());
    }

    /// `when_used`: exactly the windows the selector or the planner acts in
    /// (counted by their own instants, [`Schedule::each_selector_tick`] and
    /// [`Schedule::each_planner_instant`]), for instants on the ticks (5 Hz)
    /// and off them (50 Hz), and every state by default.
    #[test]
    fn ee_states_when_used_are_those_of_the_selectors_and_planners_windows() {
        // 50 Hz: 50 instants a second, 20 of them in a tick's window
        // (20 000·j mod 3 125 < 1 000 for j ≡ 0, 3 mod 5): 320 + 30.
        for (planner_hz, per_second) in [(5.0, 320), (50.0, 350)] {
            let t = Timing {
                planner_hz,
                ee_state: EeStateRate::WhenUsed,
                ..Timing::default()
            };
            let s = Schedule::new(&t);
            let every = Schedule::new(&Timing {
                planner_hz,
                ..Timing::default()
            });
            let mut published = 0;
            for k in 0..3000u64 {
                let mut used = false;
                s.each_selector_tick(k, |_| used = true);
                s.each_planner_instant(k, |_| used = true);
                let (prev, t_us) = (
                    k.checked_sub(1).map(|j| s.window_start(j)),
                    s.window_start(k),
                );
                assert_eq!(
                    s.publishes_ee_state(prev, t_us),
                    used,
                    "{planner_hz} Hz, k = {k}"
                );
                assert!(every.publishes_ee_state(prev, t_us));
                published += usize::from(used);
            }
            // Window 0 holds t = 0 and the tick at 0 (k = 0 counts once).
            assert_eq!(published, 3 * per_second + 1, "{planner_hz} Hz");
        }
        // On the wall clock: the interval (prev + dt, t + dt] of each state,
        // so that a late step hides no tick.
        let s = Schedule::new(&Timing {
            ee_state: EeStateRate::WhenUsed,
            ..Timing::default()
        });
        assert!(s.publishes_ee_state(Some(2_124), 3_124)); // 3125 in (3124, 4124]
        assert!(!s.publishes_ee_state(Some(3_125), 4_125)); // next tick 6250
        assert!(s.publishes_ee_state(Some(2_000), 4_200)); // late: 3125 in (3000, 5200]
        assert!(!s.publishes_ee_state(Some(4_200), 5_200)); // (5200, 6200]
        assert!(s.publishes_ee_state(Some(5_200), 5_300)); // early: 6250 in (6200, 6300]
        assert!(s.publishes_ee_state(None, 5_300)); // the first of a stream
        assert!(s.publishes_ee_state(Some(9_000), 5_300)); // a restarted one
                                                           // The lockstep successor of each published state is the next one.
        let pub_k: Vec<u64> = (0..2000).filter(|&k| s.publishes_step(k)).collect();
        for w in pub_k.windows(2) {
            assert_eq!(s.next_ee_state_after(w[0]), w[1]);
        }
        assert_eq!(pub_k[..4], [0, 3, 6, 9]);
        let every = Schedule::new(&Timing::default());
        assert!((0..100).all(|k| every.next_ee_state_after(k) == k + 1));
        let t: Timing = serde_json::from_str(r#"{"ee_state": "when_used"}"#).unwrap();
        assert_eq!(t.ee_state, EeStateRate::WhenUsed);
        assert!(serde_json::from_str::<Timing>(r#"{"ee_state": "sometimes"}"#).is_err());
    }

    /// 320 Hz on the 1 kHz plant: 320 computing steps per second, each the
    /// step whose interval holds a tick; every step at the default rate.
    #[test]
    fn the_controller_computes_once_per_its_period() {
        let every = Schedule::new(&Timing::default());
        assert!((0..5000).all(|k| every.controller_computes_at(k)));
        let s = Schedule::new(&Timing {
            controller_hz: Some(320.0),
            ..Timing::default()
        });
        let steps: Vec<u64> = (0..1000).filter(|&k| s.controller_computes_at(k)).collect();
        assert_eq!(steps.len(), 320);
        assert_eq!(&steps[..9], &[0, 3, 6, 9, 12, 15, 18, 21, 25]);
        for j in 0..320u64 {
            let tick = j * 3125;
            assert_eq!(steps[j as usize], tick / 1000, "tick {tick}");
        }
    }
}
