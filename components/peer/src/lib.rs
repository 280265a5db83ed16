//! The four zenoh peers (`dtp planner|selector|controller|sim`) and the tools
//! around them (`dtp goal`, `dtp up`, `dtp interfaces`, `dtp bench-loop`).
//!
//! Each peer is a thin shell around a transport-free core: parse flags, load
//! the typed parameter file ([`params`]), open a zenoh session
//! ([`session`]), declare publishers/subscribers on the keys of
//! [`dtp_interfaces::Keys`], decode, call the core, encode, publish.
//!
//! Two time modes ([`TimeMode`]):
//! - `wall` (real time): every peer reads the wall clock, `t = unix_time −
//!   epoch` (hosts assumed synchronised); the sim steps every `dt`, the
//!   selector ticks at `selector_hz`, the planner at `planner_hz` in its own
//!   thread, so a slow solve never stalls the selector or the controller.
//! - `sim` (lockstep, the default of `dtp up`): the sim publishes joint state
//!   `n` at `t = n·dt` and steps only when the torque answering `n` arrives;
//!   the controller, selector and planner each wait for the inputs the
//!   [`schedule`] says are due at `n`. Every peer takes `t` from the messages,
//!   so a distributed run is reproducible and runs as fast as the peers can.

pub mod bench;
pub mod controller;
pub mod describe;
pub mod link;
pub mod params;
pub mod planner;
pub mod schedule;
pub mod selector;
pub mod session;
pub mod sim;

/// The zenoh crate these peers are built with, for tests and tools that
/// hold sessions of their own.
pub use zenoh;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use dtp_interfaces::Keys;

/// Which clock the peers follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TimeMode {
    /// Wall clock, real-time pacing.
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
}

/// Flags shared by the four peers.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[command(flatten)]
    pub zenoh: session::ZenohArgs,
    /// First chunk(s) of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Robot name, second chunk of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// Component parameters (toml or json5, by extension): sections
    /// `timing`, `planner`, `selector`, `controller`, `sim`, `robot`, `goals`,
    /// `disturbances`; every field has a default.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Clock: `wall` (real time) or `sim` (lockstep with the simulator).
    #[arg(long, value_enum, default_value = "wall")]
    pub time: TimeMode,
    /// Wall-clock mode: active time is `unix_time − epoch` seconds.
    #[arg(long, default_value_t = 0.0)]
    pub epoch: f64,
    /// Exit cleanly when standard input closes (used by `dtp up`, so peers
    /// never outlive it).
    #[arg(long)]
    pub exit_on_stdin_close: bool,
}

impl PeerArgs {
    /// Validated keys, or a one-line error naming the field.
    pub fn keys(&self) -> Result<Keys, String> {
        Keys::new(&self.prefix, &self.robot).map_err(|e| e.to_string())
    }

    /// The common start of every peer: logging, keys and parameters. A bad
    /// flag or parameter file is `Err(2)` after one line naming it.
    pub fn start(&self, peer: &str) -> Result<(Keys, params::Params), i32> {
        init_log();
        let keys = self.keys().map_err(|e| bad_input(peer, e))?;
        let params = params::Params::load_or_default(self.params.as_deref())
            .map_err(|e| bad_input(peer, e))?;
        Ok((keys, params))
    }
}

/// Initialises logging once: `RUST_LOG` if set, else errors only from zenoh
/// and warnings from dtp (malformed messages are logged, not fatal).
pub fn init_log() {
    zenoh::init_log_from_env_or("error,dtp=warn");
}

/// Set when the peer must stop (stdin closed, or the core failed).
#[derive(Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    pub fn new(exit_on_stdin_close: bool) -> Self {
        let s = Stop::default();
        if exit_on_stdin_close {
            let s2 = s.clone();
            std::thread::spawn(move || {
                use std::io::Read;
                let mut buf = [0u8; 64];
                let mut stdin = std::io::stdin();
                while matches!(stdin.read(&mut buf), Ok(n) if n > 0) {}
                s2.set();
            });
        }
        s
    }
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    /// Blocks until stopped.
    pub fn wait(&self) {
        while !self.is_set() {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Exit code 2 with one line naming the bad input.
pub(crate) fn bad_input(peer: &str, msg: impl std::fmt::Display) -> i32 {
    eprintln!("dtp {peer}: {msg}");
    2
}

/// Exit code 1 with the runtime failure.
pub(crate) fn failure(peer: &str, msg: impl std::fmt::Display) -> i32 {
    eprintln!("dtp {peer}: {msg}");
    1
}

/// Wall-clock active time: `unix_time − epoch`, seconds.
pub fn wall_now(epoch: f64) -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
        - epoch
}

/// Calls `f` every `period` (absolute deadlines, so no drift) until stopped.
/// A late tick runs at once; ticks more than one period late are skipped.
pub fn pace(period: Duration, stop: &Stop, mut f: impl FnMut()) {
    let mut next = std::time::Instant::now();
    while !stop.is_set() {
        f();
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > period {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser, Subcommand};

    #[derive(Parser)]
    struct Cli {
        #[command(subcommand)]
        c: C,
    }

    #[derive(Subcommand)]
    enum C {
        Planner(super::planner::Args),
        Selector(super::selector::Args),
        Controller(super::controller::Args),
        Sim(super::sim::Args),
        Goal(crate::goal::Args),
        Up(crate::up::Args),
        Interfaces(super::describe::Args),
        BenchLoop(super::bench::Args),
    }

    /// clap's own consistency checks (duplicate flags, bad defaults), which
    /// release builds do not run by themselves.
    #[test]
    fn flags_are_consistent() {
        Cli::command().debug_assert();
    }

    /// `ZenohArgs::to_flags` gives back the same settings when parsed.
    #[test]
    fn zenoh_flags_round_trip() {
        let z = super::session::ZenohArgs::loopback(Some(7447), &[7448, 7449]);
        let mut argv = vec!["x".to_string(), "controller".into()];
        argv.extend(z.to_flags());
        let Ok(Cli {
            c: C::Controller(a),
        }) = Cli::try_parse_from(argv)
        else {
            panic!("parse")
        };
        assert_eq!(a.peer.zenoh.to_flags(), z.to_flags());
        let cfg = a.peer.zenoh.config().expect("config");
        let text = format!("{cfg}");
        assert!(text.contains("tcp/127.0.0.1:7448"), "{text}");
    }
}
