//! Zenoh session flags as zenoh's own examples have them, and opening.

use std::path::PathBuf;

use zenoh::Wait;

use crate::PeerError;

/// Zenoh session configuration: a json5 file (`--config` or `ZENOH_CONFIG`)
/// and the usual overrides.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh configuration file (json5); default `$ZENOH_CONFIG`, else zenoh's defaults.
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Session mode: peer, client or router.
    #[arg(long, value_parser = ["peer", "client", "router"])]
    pub mode: Option<String>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'e', long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'l', long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Disable multicast scouting (needed on loopback).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// Any other setting, `KEY:VALUE` with a json5 value, e.g.
    /// `--cfg scouting/gossip/enabled:false` (repeatable).
    #[arg(long, value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
}

impl ZenohArgs {
    /// Loopback peer settings used by `dtp up` and the tests.
    pub fn loopback(listen: Option<u16>, connect: &[u16]) -> Self {
        ZenohArgs {
            mode: Some("peer".into()),
            listen: listen
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .into_iter()
                .collect(),
            connect: connect
                .iter()
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .collect(),
            no_multicast_scouting: true,
            ..Default::default()
        }
    }

    /// The same settings as command-line flags.
    pub fn to_flags(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = &self.config {
            v.push("--config".into());
            v.push(c.display().to_string());
        }
        if let Some(m) = &self.mode {
            v.push("--mode".into());
            v.push(m.clone());
        }
        for e in &self.connect {
            v.push("--connect".into());
            v.push(e.clone());
        }
        for e in &self.listen {
            v.push("--listen".into());
            v.push(e.clone());
        }
        if self.no_multicast_scouting {
            v.push("--no-multicast-scouting".into());
        }
        for c in &self.cfg {
            v.push("--cfg".into());
            v.push(c.clone());
        }
        v
    }

    /// Builds the zenoh configuration; the error names the bad setting.
    pub fn config(&self) -> Result<zenoh::Config, PeerError> {
        let path = self
            .config
            .clone()
            .or_else(|| std::env::var_os("ZENOH_CONFIG").map(PathBuf::from));
        let mut c = match &path {
            Some(p) => zenoh::Config::from_file(p)
                .map_err(|e| PeerError::flag(format!("--config {}", p.display()), e))?,
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, flag: &str, key: &str, value: &str| {
            c.insert_json5(key, value)
                .map_err(|e| PeerError::flag(flag, e))
        };
        if let Some(m) = &self.mode {
            set(&mut c, "--mode", "mode", &json(m))?;
        }
        if !self.connect.is_empty() {
            set(
                &mut c,
                "--connect",
                "connect/endpoints",
                &json(&self.connect),
            )?;
        }
        if !self.listen.is_empty() {
            set(&mut c, "--listen", "listen/endpoints", &json(&self.listen))?;
        }
        if self.no_multicast_scouting {
            set(
                &mut c,
                "--no-multicast-scouting",
                "scouting/multicast/enabled",
                "false",
            )?;
        }
        for kv in &self.cfg {
            let (k, v) = kv
                .split_once(':')
                .ok_or_else(|| PeerError::flag(format!("--cfg {kv:?}"), "expected KEY:VALUE"))?;
            set(&mut c, &format!("--cfg {k}"), k, v)?;
        }
        Ok(c)
    }

    /// Opens the session.
    pub fn open(&self) -> Result<zenoh::Session, PeerError> {
        let c = self.config()?;
        zenoh::open(c).wait().map_err(PeerError::Open)
    }
}

/// zenoh's tokio runtimes when the user has not sized them: the receiving
/// (`rx`, two workers by default) and accepting (`acc`) runtimes handed over
/// to the one `app` worker, as zenoh's own `ZENOH_RUNTIME` example does.
/// Two rx workers and an acceptor waking each other cost thread switches
/// per message at 1 kHz; one worker that reads every link cost `dtp up`'s
/// observer about 40 % less CPU here (docs/performance.md). `tx` keeps its
/// own worker: zenoh warns that receiving on it deadlocks, and a blocking
/// put (lockstep) made from a callback waits for it to drain the queue.
pub const ZENOH_RUNTIME_DEFAULT: &str = "(rx: (handover: app), acc: (handover: app))";

/// Sets `ZENOH_RUNTIME` to [`ZENOH_RUNTIME_DEFAULT`] unless it is set (the
/// user's sizing wins). Call it first thing in `main`, before any thread
/// starts or a session opens: zenoh reads the variable once, and child
/// processes (`dtp up`'s peers) inherit it.
pub fn size_zenoh_runtime() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT);
    }
}

/// Pins the calling thread, and so every thread and process it starts
/// afterwards (they inherit the affinity), to CPU `cpu`. `dtp up --cpu`
/// calls it before it launches its peers: one arm's peers then hand each
/// message over on one core instead of waking a thread on the other, which
/// on this 2-core VM cost a fifth to a third of their CPU (docs/performance.md).
/// Peers started by hand get the same with `taskset -c CPU dtp …`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids()
        .ok_or_else(|| "the CPUs this process may use cannot be read".to_string())?;
    let id = ids.iter().find(|c| c.id == cpu).copied().ok_or_else(|| {
        let list: Vec<String> = ids.iter().map(|c| c.id.to_string()).collect();
        format!(
            "CPU {cpu} is not one this process may use ({})",
            list.join(", ")
        )
    })?;
    if core_affinity::set_for_current(id) {
        Ok(())
    } else {
        Err(format!("could not pin to CPU {cpu}"))
    }
}

/// JSON text of a flag value (a string or a list of strings never fails).
fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}
