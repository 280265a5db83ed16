//! The zenoh side of dtp: the four peers (`dtp planner|selector|controller|sim`)
//! as thin shells around their pure peer machines.
//!
//! - [`session`]: zenoh session flags as zenoh's own examples have them;
//! - [`link`]: typed publishing, decoding, liveliness, queries;
//! - [`shell`]: the one loop that feeds a machine (messages, queries, timer
//!   ticks on the wall clock) and performs its actions, the machine behind
//!   a gate (`dtp_runtime::gate`);
//! - [`arm`]: one arm's four shells in one process on one session;
//! - [`planner`], [`selector`], [`controller`], [`sim`]: each peer's flags
//!   and glue;
//! - [`observe`]: an observer session recording a run's traffic.
//!
//! Two clocks ([`TimeMode`]): `wall` (real time, `t = unix_time − epoch`,
//! hosts assumed synchronised) and `sim` (lockstep with the simulator: every
//! peer takes `t` from the messages, see `dtp_interfaces::schedule`).

pub mod arm;
pub mod controller;
pub mod link;
pub mod observe;
pub mod planner;
pub mod secure;
pub mod selector;
pub mod session;
pub mod shell;
pub mod sim;

/// The zenoh crate these peers are built with, for tests and tools that
/// hold sessions of their own.
pub use zenoh;

use std::path::PathBuf;

use dtp_interfaces::Keys;
pub use dtp_interfaces::TimeMode;
use dtp_params::Params;

/// Why a peer could not start or had to stop. [`PeerError::exit_code`] is 2
/// for bad input (flags, parameters, configuration), 1 for runtime failures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PeerError {
    #[error(transparent)]
    Keys(#[from] dtp_interfaces::KeyError),
    #[error(transparent)]
    Params(#[from] dtp_params::ParamsError),
    #[error(transparent)]
    Build(#[from] dtp_params::machines::BuildError),
    #[error("{flag}: {reason}")]
    Flag { flag: String, reason: String },
    #[error("cannot open the zenoh session: {0}")]
    Open(zenoh::Error),
    #[error("cannot declare {what} on {key}: {source}")]
    Declare {
        what: &'static str,
        key: String,
        source: zenoh::Error,
    },
    #[error("get {key}: {source}")]
    Query { key: String, source: zenoh::Error },
    #[error("cannot encode the query: {0}")]
    Encode(#[from] dtp_interfaces::CodecError),
    #[error("internal state poisoned by a panic")]
    Poisoned,
    #[error("cannot start the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
}

impl PeerError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            PeerError::Keys(_)
            | PeerError::Params(_)
            | PeerError::Build(_)
            | PeerError::Flag { .. }
            | PeerError::Open(_) => 2,
            _ => 1,
        }
    }

    pub(crate) fn flag(flag: impl Into<String>, reason: impl std::fmt::Display) -> Self {
        PeerError::Flag {
            flag: flag.into(),
            reason: reason.to_string(),
        }
    }
}

/// The names every key is built from: `<prefix>/<robot>/…`.
#[derive(Debug, Clone, clap::Args)]
pub struct KeyArgs {
    /// First chunk(s) of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Robot name, second chunk of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_ROBOT)]
    pub robot: String,
}

impl KeyArgs {
    pub fn keys(&self) -> Result<Keys, dtp_interfaces::keys::KeyError> {
        Keys::new(&self.prefix, &self.robot)
    }
}

/// Flags shared by the four peers.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[command(flatten)]
    pub zenoh: session::ZenohArgs,
    #[command(flatten)]
    pub names: KeyArgs,
    /// Component parameters (toml or json5, by extension): sections
    /// `timing`, `planner`, `selector`, `controller`, `sim`, `robot`, `goals`,
    /// `disturbances`; every field has a default.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Clock: `wall` (real time) or `sim` (lockstep with the simulator).
    #[arg(long, default_value = "wall", value_parser = parse_time)]
    pub time: TimeMode,
    /// Wall-clock mode: active time is `unix_time − epoch` seconds.
    #[arg(long, default_value_t = 0.0)]
    pub epoch: f64,
    /// Exit cleanly when standard input closes (used by `dtp up`, so peers
    /// never outlive it).
    #[arg(long)]
    pub exit_on_stdin_close: bool,
}

fn parse_time(s: &str) -> Result<TimeMode, String> {
    s.parse()
}

impl PeerArgs {
    /// The common start of every peer: logging, keys and parameters.
    pub fn start(&self) -> Result<(Keys, Params), PeerError> {
        init_log();
        if !self.epoch.is_finite() {
            return Err(PeerError::flag("--epoch", "must be finite"));
        }
        let keys = self.names.keys()?;
        let params = Params::load_or_default(self.params.as_deref())?;
        Ok((keys, params))
    }

    /// The shell's clock for these flags.
    pub fn clock(&self) -> shell::Clock {
        shell::Clock::new(self.time, self.epoch)
    }

    /// Opens the session and runs `machine` in the shell loop until stopped
    /// (stdin closed with `--exit-on-stdin-close`, or the machine exits).
    pub fn serve<M: dtp_interfaces::Machine + 'static>(
        &self,
        keys: &Keys,
        machine: M,
        opts: &shell::Options,
    ) -> Result<i32, PeerError> {
        let session = self.zenoh.open()?;
        let stop = shell::Stop::new(self.exit_on_stdin_close);
        shell::run(machine, &session, keys, self.clock(), &stop, opts)
    }
}

/// Initialises logging once: `RUST_LOG` if set, else errors only from zenoh
/// and warnings from dtp (malformed messages are logged, not fatal).
pub fn init_log() {
    zenoh::init_log_from_env_or("error,dtp=warn,dtp_peer=warn");
}

/// Exit code of a peer's `run`: 0, or the error's code after one line
/// `dtp <peer>: <error>` on standard error.
pub fn exit(peer: &str, r: Result<i32, PeerError>) -> i32 {
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("dtp {peer}: {e}");
            e.exit_code()
        }
    }
}

/// Wall-clock active time: `unix_time − epoch`, seconds.
pub fn wall_now(epoch: f64) -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
        - epoch
}
