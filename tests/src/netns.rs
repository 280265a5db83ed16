//! Two "hosts" for the network-fault tests: network namespaces joined by a
//! veth pair (10.99.1.1/24 and 10.99.1.2/24, only inside the namespaces
//! created here), each with an nftables table whose *input* hook carries the
//! faults (on the output hook the sender would get EPERM instead of a lost
//! packet). The namespaces are deleted on drop, also when a test panics.
//! Needs root, iproute2 and nftables.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// Host addresses, inside the namespaces only.
pub const ADDR: [&str; 2] = ["10.99.1.1", "10.99.1.2"];

const TABLE: &str = "dtpnet";

/// Hosts A (`ADDR[0]`) and B (`ADDR[1]`).
pub struct Hosts {
    /// Namespace names.
    pub ns: [String; 2],
    /// The veth end inside each namespace.
    pub dev: [String; 2],
    created: Vec<String>,
}

fn run(cmd: &mut Command, what: &str) -> Result<(), String> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("{what}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{what}: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    run(
        Command::new("ip").args(args),
        &format!("ip {}", args.join(" ")),
    )
}

/// Distinct names for the hosts of every test in one process.
static COUNT: AtomicU32 = AtomicU32::new(0);

impl Hosts {
    /// Creates both namespaces, the veth pair, the addresses and an empty
    /// nftables input chain in each. `tag`: up to 3 characters naming the
    /// test (interface names have at most 15).
    pub fn new(tag: &str) -> Result<Hosts, String> {
        run(
            Command::new("nft").arg("--version"),
            "nft --version (install nftables)",
        )?;
        let id = format!(
            "{}{}",
            std::process::id() % 100_000,
            COUNT.fetch_add(1, Ordering::Relaxed)
        );
        let ns = [format!("{tag}a{id}"), format!("{tag}b{id}")];
        let dev = [format!("{tag}va{id}"), format!("{tag}vb{id}")];
        let mut h = Hosts {
            ns: ns.clone(),
            dev: dev.clone(),
            created: Vec::new(),
        };
        for n in &ns {
            ip(&["netns", "add", n])?;
            h.created.push(n.clone());
        }
        ip(&[
            "link", "add", &dev[0], "type", "veth", "peer", "name", &dev[1],
        ])?;
        for i in 0..2 {
            ip(&["link", "set", &dev[i], "netns", &ns[i]])?;
            ip(&[
                "-n",
                &ns[i],
                "addr",
                "add",
                &format!("{}/24", ADDR[i]),
                "dev",
                &dev[i],
            ])?;
            ip(&["-n", &ns[i], "link", "set", &dev[i], "up"])?;
            ip(&["-n", &ns[i], "link", "set", "lo", "up"])?;
            h.nft(i, &format!("add table inet {TABLE}"))?;
            h.nft(
                i,
                &format!(
                    "add chain inet {TABLE} input {{ type filter hook input priority 0; policy accept; }}"
                ),
            )?;
        }
        Ok(h)
    }

    /// A command to run inside host `i`'s namespace.
    pub fn exec(&self, i: usize, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns[i]]).arg(program);
        c
    }

    /// One nft command inside host `i`.
    pub fn nft(&self, i: usize, cmd: &str) -> Result<(), String> {
        run(
            Command::new("ip")
                .args(["netns", "exec", &self.ns[i], "nft"])
                .arg(cmd),
            &format!("nft {cmd} (in {})", self.ns[i]),
        )
    }

    /// Drops every packet arriving over the veth, on both hosts (a
    /// partition; loopback traffic inside each host still flows).
    pub fn cut(&self) -> Result<(), String> {
        for i in 0..2 {
            self.nft(
                i,
                &format!(
                    "add rule inet {TABLE} input iifname \"{}\" drop",
                    self.dev[i]
                ),
            )?;
        }
        Ok(())
    }

    /// Drops `per_mille` ‰ of the TCP segments arriving over the veth, at
    /// random, on both hosts (so in each direction).
    pub fn loss(&self, per_mille: u32) -> Result<(), String> {
        for i in 0..2 {
            self.nft(
                i,
                &format!(
                    "add rule inet {TABLE} input iifname \"{}\" meta l4proto tcp numgen random mod 1000 < {per_mille} drop",
                    self.dev[i]
                ),
            )?;
        }
        Ok(())
    }

    /// Removes every fault rule.
    pub fn heal(&self) -> Result<(), String> {
        for i in 0..2 {
            self.nft(i, &format!("flush chain inet {TABLE} input"))?;
        }
        Ok(())
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Deleting a namespace removes its veth end, the pair and its rules.
        for n in &self.created {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}
