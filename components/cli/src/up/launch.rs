//! Launching: the four peers as child processes of this executable on
//! loopback, each in its own process group, with explicit
//! `tcp/127.0.0.1:PORT` endpoints (a full mesh) and multicast scouting off.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use dtp_peer::session::ZenohArgs;

/// The peers in start order.
pub const PEERS: [&str; 4] = dtp_interfaces::PeerId::NAMES;
const SIM: &str = dtp_interfaces::PeerId::Sim.name();

/// `n` free loopback TCP ports (bound, then released for the peers to
/// bind), below the kernel's ephemeral range: a port the kernel hands out
/// (`bind(0)`) can be taken as the source port of some other peer's
/// outgoing connection before ours binds it, which made one of six `dtp up`
/// started together fail with "address in use". Each call starts at a
/// different place in the range (pid and clock), so concurrent runs rarely
/// try the same ports; one that is taken is skipped.
pub fn free_ports(n: usize) -> Vec<u16> {
    let ephemeral_lo = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u32>().ok())
        .unwrap_or(32_768);
    let (lo, hi) = (10_000u32, ephemeral_lo.clamp(10_000 + 1_000, 65_536));
    let span = hi - lo;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let seed = std::process::id().wrapping_mul(2_654_435_761) ^ nanos;
    let mut listeners = Vec::with_capacity(n);
    let mut k = 0;
    while listeners.len() < n && k < span {
        let port = lo + seed.wrapping_add(k) % span;
        k += 1;
        if let Ok(port) = u16::try_from(port) {
            if let Ok(l) = std::net::TcpListener::bind(("127.0.0.1", port)) {
                listeners.push(l);
            }
        }
    }
    if listeners.len() < n {
        // No room below the ephemeral range: let the kernel choose.
        listeners.extend(
            (listeners.len()..n).filter_map(|_| std::net::TcpListener::bind("127.0.0.1:0").ok()),
        );
    }
    listeners
        .iter()
        .filter_map(|l| l.local_addr().ok().map(|a| a.port()))
        .collect()
}

/// A spawned peer process.
pub struct PeerProc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

impl PeerProc {
    /// Spawns `exe <name> <args…> --exit-on-stdin-close`, stdout and stderr to `log`.
    pub fn spawn(exe: &Path, name: &str, args: &[String], log: &Path) -> anyhow::Result<Self> {
        Self::spawn_program(exe, &[name.to_string()], name, args, log)
    }

    /// Spawns `program <pre…> <args…> --exit-on-stdin-close` as peer `name`.
    pub fn spawn_program(
        program: &Path,
        pre: &[String],
        name: &str,
        args: &[String],
        log: &Path,
    ) -> anyhow::Result<Self> {
        let f = std::fs::File::create(log).with_context(|| log.display().to_string())?;
        let f2 = f.try_clone()?;
        // Own process group: a Ctrl-C in the terminal reaches `dtp up`
        // only; when it dies the peers' stdin closes and each of them exits
        // cleanly (closing its zenoh session) instead of being killed.
        use std::os::unix::process::CommandExt;
        let child = Command::new(program)
            .args(pre)
            .args(args)
            .arg("--exit-on-stdin-close")
            .process_group(0)
            .stdin(Stdio::piped())
            .stdout(f)
            .stderr(f2)
            .spawn()
            .with_context(|| format!("cannot start {name} ({})", program.display()))?;
        Ok(PeerProc {
            name: name.to_string(),
            child,
            log: log.to_path_buf(),
        })
    }

    /// Exit status if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Last lines of its log.
    pub fn log_tail(&self, n: usize) -> String {
        let Ok(f) = std::fs::File::open(&self.log) else {
            return String::new();
        };
        let lines: Vec<String> = std::io::BufReader::new(f)
            .lines()
            .map_while(Result::ok)
            .collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }

    /// Closes its stdin (it exits cleanly), waits up to `grace`, then kills.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        drop(self.child.stdin.take());
        let start = Instant::now();
        while start.elapsed() < grace {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for PeerProc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits until every one of `names` has its liveliness token up on
/// `session`; fails when one of `procs` exits first (naming it, with the
/// tail of its log) or after `timeout`.
pub fn wait_alive(
    session: &dtp_peer::zenoh::Session,
    keys: &dtp_interfaces::Keys,
    names: &[&str],
    procs: &mut [PeerProc],
    timeout: Duration,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        let alive = dtp_peer::link::peers_alive(session, keys, Duration::from_millis(300));
        if names.iter().all(|p| alive.iter().any(|a| a == p)) {
            return Ok(());
        }
        if let Some((p, status)) = procs.iter_mut().find_map(|p| p.exited().map(|s| (&*p, s))) {
            anyhow::bail!("{} exited with {status}: {}", p.name, p.log_tail(5));
        }
        if Instant::now() > deadline {
            anyhow::bail!("not alive after {timeout:?}: {names:?} (alive: {alive:?})");
        }
    }
}

/// How the peers are launched.
pub struct Launch {
    pub exe: PathBuf,
    pub ports: Vec<u16>,
    pub params: PathBuf,
    pub lockstep: bool,
    pub epoch: f64,
    pub until: f64,
    pub prefix: String,
    pub robot: String,
    pub log_dir: PathBuf,
    /// Another simulator in place of `dtp sim`: program and its first
    /// arguments (e.g. `.venv/bin/python -m dtp_pysim`); it gets the flags
    /// of `dtp sim`.
    pub sim_program: Option<(PathBuf, Vec<String>)>,
}

/// Name of the one process of `dtp up --one-process` (`dtp arm`).
pub const ARM: &str = "arm";

impl Launch {
    /// Port of each participant: `ports[0..3]` the planner, selector and
    /// controller, `ports[3]` the observer (`dtp up` or a test), `ports[4]`
    /// the sim.
    pub fn port_of(&self, i: usize) -> u16 {
        if PEERS[i] == SIM {
            self.ports[4]
        } else {
            self.ports[i]
        }
    }

    /// Flags of peer `i` of [`PEERS`]: listen on its own port and connect to
    /// every other participant's (a full mesh that forms whatever the start
    /// order: unreachable endpoints are retried in the background).
    pub fn args(&self, i: usize) -> Vec<String> {
        let own = self.port_of(i);
        let listen = Some(own);
        let others: Vec<u16> = self.ports.iter().copied().filter(|p| *p != own).collect();
        let connect = &others[..];
        let z = ZenohArgs::loopback(listen, connect);
        self.args_with(i, z)
    }

    /// Flags of peer `i` with its zenoh session given by a config file
    /// (`dtp up --secure`: endpoints, credentials and access control are
    /// in it).
    pub fn args_with_config(&self, i: usize, config: &Path) -> Vec<String> {
        let z = ZenohArgs {
            config: Some(config.to_path_buf()),
            ..Default::default()
        };
        self.args_with(i, z)
    }

    /// Flags of `dtp arm` (`dtp up --one-process`): the four peers' session
    /// listens on the planner's port and dials the observer's.
    pub fn arm_args(&self) -> Vec<String> {
        let z = ZenohArgs::loopback(Some(self.ports[0]), &[self.ports[3]]);
        self.args_for(SIM, z)
    }

    /// Spawns `dtp arm`, its log `arm.log`.
    pub fn spawn_arm(&self) -> anyhow::Result<PeerProc> {
        PeerProc::spawn(
            &self.exe,
            ARM,
            &self.arm_args(),
            &self.log_dir.join(format!("{ARM}.log")),
        )
    }

    fn args_with(&self, i: usize, z: ZenohArgs) -> Vec<String> {
        self.args_for(PEERS[i], z)
    }

    /// Flags of peer `name` (`sim` also for `dtp arm`, which takes its flags).
    fn args_for(&self, name: &str, z: ZenohArgs) -> Vec<String> {
        let mut v = z.to_flags();
        v.extend([
            "--params".into(),
            self.params.display().to_string(),
            "--time".into(),
            if self.lockstep { "sim" } else { "wall" }.into(),
            "--epoch".into(),
            format!("{}", self.epoch),
            "--prefix".into(),
            self.prefix.clone(),
            "--robot".into(),
            self.robot.clone(),
        ]);
        if name == SIM {
            v.extend([
                "--wait-for".into(),
                "controller,selector,planner,up".into(),
                "--until".into(),
                format!("{}", self.until),
            ]);
        }
        v
    }

    pub fn spawn(&self, i: usize) -> anyhow::Result<PeerProc> {
        self.spawn_with_config(i, None)
    }

    /// [`Launch::spawn`], with the zenoh session of [`Launch::args_with_config`]
    /// when `config` is given.
    pub fn spawn_with_config(&self, i: usize, config: Option<&Path>) -> anyhow::Result<PeerProc> {
        let name = PEERS[i];
        let args = match config {
            Some(c) => self.args_with_config(i, c),
            None => self.args(i),
        };
        if name == SIM {
            if let Some((program, pre)) = &self.sim_program {
                return PeerProc::spawn_program(
                    program,
                    pre,
                    name,
                    &args,
                    &self.log_dir.join("sim.log"),
                );
            }
        }
        PeerProc::spawn(
            &self.exe,
            name,
            &args,
            &self.log_dir.join(format!("{name}.log")),
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Distinct, bindable, and never in the kernel's ephemeral range (where
    /// an outgoing connection may take them first).
    #[test]
    fn free_ports_are_distinct_bindable_and_below_the_ephemeral_range() {
        let lo = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse::<u16>().ok())
            .unwrap_or(32_768);
        let ports = free_ports(5);
        assert_eq!(ports.len(), 5);
        let distinct: std::collections::BTreeSet<u16> = ports.iter().copied().collect();
        assert_eq!(distinct.len(), 5, "{ports:?}");
        assert!(ports.iter().all(|p| (10_000..lo).contains(p)), "{ports:?}");
        let held: Vec<_> = ports
            .iter()
            .map(|p| std::net::TcpListener::bind(("127.0.0.1", *p)).unwrap())
            .collect();
        // While they are held, the next call picks others.
        let more = free_ports(5);
        assert!(
            more.iter().all(|p| !ports.contains(p)),
            "{ports:?} {more:?}"
        );
        drop(held);
    }
}
