//! `dtp arm`: one arm's peers (all four, or those of `--peers`) in one
//! process, on one zenoh session.
//!
//! The same machines and the same shells as `dtp planner|selector|
//! controller|sim`, each in a thread of its own, under the same keys and
//! liveliness tokens, so every message is still on the network for a zenoh
//! CLI, `dtp up`'s observer, a recorder, or a peer on another host. What
//! changes: a message from one of them to another is handed over inside
//! the `put` (zenoh calls a subscriber on the same session in the
//! publishing thread; each machine sits behind its gate (`dtp_runtime::gate`)), so the
//! 1 kHz loop costs no thread wake-up and no loopback send between them.
//! What it gives up: they fail together (no killing one peer alone), and
//! they share one zenoh user, so `--secure`'s per-peer access rules do not
//! apply between them. Each machine's watchdogs still guard against the
//! others' silence, and the planner still solves in its own thread, so a
//! slow MPC run never stalls the loop.
//!
//! Start-up: the shells one after the other, each once the one before has
//! declared its keys and liveliness token (zenoh 1.10 logged errors for
//! declarations made on one session from several threads at once); the sim
//! last, which starts stepping once the others here are up (and the peers of
//! `--wait-for` elsewhere, which must be linked as for `dtp sim`).

use dtp_interfaces::PeerId;
use std::sync::Mutex;

use dtp_interfaces::{Keys, Machine};

use crate::shell::{self, Clock, Options, Stop};
use crate::sim::SimFlags;
use crate::{exit, PeerArgs, PeerError};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
    #[command(flatten)]
    pub sim: SimFlags,
    /// The peers to run here, comma separated (the others run elsewhere:
    /// e.g. `planner,selector,controller` next to a robot's own driver).
    #[arg(long, value_delimiter = ',', default_value = "planner,selector,controller,sim",
          value_parser = PeerId::NAMES)]
    pub peers: Vec<String>,
}

pub fn run(a: Args) -> i32 {
    exit("arm", serve(&a))
}

fn serve(a: &Args) -> Result<i32, PeerError> {
    let (keys, params) = a.peer.start()?;
    let here: Vec<&'static str> = PeerId::NAMES
        .into_iter()
        .filter(|p| a.peers.iter().any(|q| q == p))
        .collect();
    let time = a.peer.time;
    let has = |p: &str| here.contains(&p);
    // Every machine is built before any thread starts: a bad parameter is an
    // error, not three peers running without the fourth.
    let planner = has(PeerId::Planner.name())
        .then(|| dtp_params::machines::planner(&params, time))
        .transpose()?;
    let selector = has(PeerId::Selector.name())
        .then(|| dtp_params::machines::selector(&params, time))
        .transpose()?;
    let controller = has(PeerId::Controller.name())
        .then(|| dtp_params::machines::controller(&params, time))
        .transpose()?;
    let sim = match has(PeerId::Sim.name()) {
        true => {
            // The sim waits for the others here too (no link needed).
            let (sim, mut opts) = a.sim.machine(&params, time)?;
            for q in here.iter().filter(|q| **q != PeerId::Sim.name()) {
                if !opts.wait_for.iter().any(|w| w == q) {
                    opts.wait_for.push(q.to_string());
                }
            }
            Some((sim, opts))
        }
        false => None,
    };
    let env = Env {
        session: a.peer.zenoh.open()?,
        keys,
        clock: a.peer.clock(),
        stop: Stop::new(a.peer.exit_on_stdin_close),
        here: here.clone(),
        first: Mutex::new(None),
    };
    std::thread::scope(|s| {
        let started = (|| {
            if let Some(m) = planner {
                env.start(s, m, Options::default())?;
            }
            if let Some(m) = selector {
                env.start(s, m, crate::selector::options())?;
            }
            if let Some(m) = controller {
                env.start(s, m, Options::default())?;
            }
            if let Some((m, opts)) = sim {
                env.start(s, m, opts)?;
            }
            Ok::<(), PeerError>(())
        })();
        if started.is_err() {
            env.stop.set(); // the threads already started end too
        }
        started
    })?;
    let r = env.first.lock().map_err(|_| PeerError::Poisoned)?.take();
    r.unwrap_or(Ok(0))
}

/// What the shells share.
struct Env {
    session: zenoh::Session,
    keys: Keys,
    clock: Clock,
    stop: Stop,
    /// The peers in this process.
    here: Vec<&'static str>,
    /// How the first shell to end ended (an error, or the sim's
    /// `--exit-at-until`): it stops the others.
    first: Mutex<Option<Result<i32, PeerError>>>,
}

impl Env {
    /// Runs `machine`'s shell in a thread of `s`, told of the others here.
    fn start<'s, M: Machine + 'static>(
        &'s self,
        s: &'s std::thread::Scope<'s, '_>,
        machine: M,
        opts: Options,
    ) -> Result<(), PeerError> {
        let name = machine.name();
        // One shell declares at a time (see `Options::declared`).
        let (declared, done) = std::sync::mpsc::sync_channel(1);
        let opts = Options {
            declared: Some(declared),
            shared_with: self
                .here
                .iter()
                .filter(|p| **p != name)
                .map(|p| p.to_string())
                .collect(),
            ..opts
        };
        std::thread::Builder::new()
            .name(name.into())
            .spawn_scoped(s, move || {
                let r = shell::run(
                    machine,
                    &self.session,
                    &self.keys,
                    self.clock,
                    &self.stop,
                    &opts,
                );
                if let Ok(mut f) = self.first.lock() {
                    f.get_or_insert(r);
                }
                self.stop.set();
            })
            .map_err(|e| PeerError::Thread("peer", e))?;
        // Declared, or its thread ended (an error, reported by `first`).
        let _ = done.recv();
        Ok(())
    }
}
