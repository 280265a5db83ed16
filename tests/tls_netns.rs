//! mTLS between two hosts: network namespaces joined by a veth pair
//! (10.99.0.1/24 and 10.99.0.2/24, only inside namespaces this test creates
//! and deletes). The certificates come from `deploy/certs/make-certs.sh`,
//! the configs are `deploy/zenoh/secure/multi-host/` with the test's
//! addresses and certificate folder. The planner runs on host A, the
//! selector, controller and sim on host B, every link is `tls/` with client
//! certificates and the access control takes the certificates' common names
//! as subjects.
//!
//! - the lockstep run completes with the same final state, bit for bit, as
//!   the plain run on loopback;
//! - a session whose certificate is not signed by the CA (same common name,
//!   another CA), or that has no certificate, or speaks plain TCP, is
//!   refused;
//! - the operator's certificate may ask the planner (and is answered); the
//!   observer's may not (no answer), during the run.
//!
//! It needs root, iproute2 and openssl, as CI has.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use dtp_interfaces::JointState;
use dtp_scenario::Scenario;

struct Netns {
    names: Vec<String>,
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Hosts A (10.99.0.1) and B (10.99.0.2) joined by a veth pair.
fn two_hosts() -> Result<(Netns, String, String), String> {
    let id = std::process::id() % 100_000;
    let (a, b) = (format!("dtsa{id}"), format!("dtsb{id}"));
    let (va, vb) = (format!("dsa{id}"), format!("dsb{id}"));
    let mut guard = Netns { names: Vec::new() };
    ip(&["netns", "add", &a])?;
    guard.names.push(a.clone());
    ip(&["netns", "add", &b])?;
    guard.names.push(b.clone());
    ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
    ip(&["link", "set", &va, "netns", &a])?;
    ip(&["link", "set", &vb, "netns", &b])?;
    ip(&["-n", &a, "addr", "add", "10.99.0.1/24", "dev", &va])?;
    ip(&["-n", &b, "addr", "add", "10.99.0.2/24", "dev", &vb])?;
    for (ns, dev) in [(&a, &va), (&b, &vb)] {
        ip(&["-n", ns, "link", "set", dev, "up"])?;
        ip(&["-n", ns, "link", "set", "lo", "up"])?;
    }
    Ok((guard, a, b))
}

struct Procs(Vec<(String, Child)>);

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `deploy/certs/make-certs.sh -o dir args…`.
fn make_certs(dir: &Path, args: &[&str]) {
    let out = Command::new("bash")
        .arg(repo().join("deploy/certs/make-certs.sh"))
        .arg("-o")
        .arg(dir)
        .args(args)
        .output()
        .expect("bash");
    assert!(
        out.status.success(),
        "make-certs.sh: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The shipped multi-host config of `name` with this test's addresses and
/// certificates (`certs` folder, `as_name`'s certificate).
fn config(dir: &Path, name: &str, certs: &Path, as_name: &str, tag: &str) -> PathBuf {
    let src = repo().join(format!("deploy/zenoh/secure/multi-host/{name}.json5"));
    let text = std::fs::read_to_string(&src).unwrap();
    assert!(text.contains("10.0.0.") && text.contains("deploy/certs/out/"));
    let text = text
        .replace("10.0.0.1", "10.99.0.1")
        .replace("10.0.0.2", "10.99.0.2")
        .replace("deploy/certs/out/", &format!("{}/", certs.display()))
        .replace(&format!("/{name}.pem"), &format!("/{as_name}.pem"))
        .replace(&format!("/{name}.key"), &format!("/{as_name}.key"));
    let path = dir.join(format!("{tag}.json5"));
    std::fs::write(&path, text).unwrap();
    path
}

/// The planner's endpoint on host A.
const PLANNER: &str = "tls/10.99.0.1:7447";

/// The endpoints of the peers on host B (selector, controller, sim), as
/// `deploy/zenoh/secure/multi-host/` has them.
const HOST_B_PEERS: [&str; 3] = [
    "tls/10.99.0.2:7448",
    "tls/10.99.0.2:7449",
    "tls/10.99.0.2:7450",
];

/// Runs `dtp <args>` in namespace `ns`, at most 20 s (`None`: it did not
/// finish and was killed).
fn dtp_in(ns: &str, args: &[&OsStr]) -> Option<Output> {
    let mut child = Command::new("ip")
        .args(["netns", "exec", ns])
        .arg(harness::dtp_exe())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(child.wait_with_output().unwrap())
}

/// Runs `dtp goal <args>` in namespace `ns` as a client of `connect` with
/// the session config `config`.
fn goal(ns: &str, config: &Path, connect: &str, args: &[&str]) -> Output {
    let mut all: Vec<&OsStr> = vec!["goal".as_ref()];
    all.extend(args.iter().map(OsStr::new));
    all.extend(["--config".as_ref(), config.as_os_str()]);
    all.extend(["--mode", "client", "--connect", connect, "--timeout", "2"].map(OsStr::new));
    dtp_in(ns, &all).unwrap_or_else(|| panic!("dtp goal {args:?} did not finish in 20 s"))
}

/// `dtp status --json` as a peer of all four, with `config`'s credentials:
/// what a user would run to see where a stalled run stands.
fn status(ns: &str, config: &Path) -> String {
    let mut all: Vec<&OsStr> = ["status", "--json", "--wait", "2", "--config"]
        .map(OsStr::new)
        .to_vec();
    all.push(config.as_os_str());
    all.extend(["--mode", "peer", "--connect", PLANNER].map(OsStr::new));
    for e in HOST_B_PEERS {
        all.extend(["--connect", e].map(OsStr::new));
    }
    dtp_in(ns, &all).map_or_else(|| "dtp status did not finish in 20 s".into(), |o| text(&o))
}

fn text(o: &Output) -> String {
    format!(
        "status {}, stdout {:?}, stderr {:?}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn mtls_between_two_hosts() {
    let (_ns, a, b) = two_hosts().expect("network namespaces (needs root and iproute2)");
    let dir = harness::scratch("tls-netns");
    let certs = dir.join("certs");
    make_certs(
        &certs,
        &[
            "planner=10.99.0.1",
            "selector=10.99.0.2",
            "controller=10.99.0.2",
            "sim=10.99.0.2",
        ],
    );
    // Another CA and a certificate with the planner's name from it.
    let rogue = dir.join("rogue");
    make_certs(&rogue, &["planner=10.99.0.2"]);

    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.run_time = 4.0;
    let params = dir.join("params.json");
    std::fs::write(&params, serde_json::to_string(&sc.params()).unwrap()).unwrap();
    let exe = harness::dtp_exe();
    let spawn = |ns: &str, role: &str, extra: &[&str], stdout: bool| -> Child {
        let cfg = config(&dir, role, &certs, role, role);
        let f = std::fs::File::create(dir.join(format!("{role}.log"))).unwrap();
        Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(&exe)
            .arg(role)
            .arg("--config")
            .arg(&cfg)
            .args(["--time", "sim", "--params"])
            .arg(&params)
            .args(extra)
            // Logs that say where a run stands if it ever stalls.
            .env(
                "RUST_LOG",
                "error,zenoh_transport=warn,dtp=info,dtp_peer=info",
            )
            .stdin(Stdio::piped())
            .stdout(if stdout {
                Stdio::piped()
            } else {
                Stdio::from(f.try_clone().unwrap())
            })
            .stderr(Stdio::from(f))
            .spawn()
            .expect("spawn in namespace")
    };
    let mut procs = Procs(Vec::new());
    procs.0.push((
        "planner".into(),
        spawn(&a, "planner", &["--exit-on-stdin-close"], false),
    ));
    for role in ["selector", "controller"] {
        procs.0.push((
            role.into(),
            spawn(&b, role, &["--exit-on-stdin-close"], false),
        ));
    }

    // The operator (a client on host B) reaches the planner on host A once
    // it listens, and is answered.
    let operator = config(&dir, "operator", &certs, "operator", "operator");
    let start = Instant::now();
    loop {
        let o = goal(&b, &operator, PLANNER, &["--show", "--json"]);
        if o.status.success() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the operator never got an answer from the planner: {}",
            text(&o)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    // Refused: a certificate of another CA (with the planner's name), no
    // certificate at all, plain TCP.
    let forged = config(&dir, "operator", &rogue, "planner", "forged");
    let o = goal(&b, &forged, PLANNER, &["--show"]);
    assert_eq!(o.status.code(), Some(2), "forged certificate: {}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot open the zenoh session"));
    let bare_text = std::fs::read_to_string(&operator)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
        .collect::<Vec<_>>()
        .join("\n");
    let bare = dir.join("bare.json5");
    std::fs::write(&bare, bare_text).unwrap();
    let o = goal(&b, &bare, PLANNER, &["--show"]);
    assert_eq!(o.status.code(), Some(2), "no certificate: {}", text(&o));
    let o = goal(&b, &operator, "tcp/10.99.0.1:7447", &["--show"]);
    assert_eq!(o.status.code(), Some(2), "plain tcp: {}", text(&o));

    // The run; meanwhile the observer's certificate sends goals, which the
    // planner never sees (no answer: exit 1).
    procs.0.push((
        "sim".into(),
        spawn(&b, "sim", &["--until", "4", "--exit-at-until"], true),
    ));
    let observer = config(&dir, "observer", &certs, "observer", "observer");
    let start = Instant::now();
    let mut refused_goals = 0;
    let status = loop {
        if let Some(s) = procs.0[3].1.try_wait().unwrap() {
            break s;
        }
        for (name, c) in &mut procs.0[..3] {
            if let Some(s) = c.try_wait().unwrap() {
                let log =
                    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default();
                panic!("{name} exited with {s}:\n{log}");
            }
        }
        if start.elapsed() >= Duration::from_secs(180) {
            // Where each peer stands (it stalled twice under the full suite,
            // never alone): their health, as the observer reads it.
            panic!(
                "the run did not complete in 180 s; the peers' health: {}; logs in {}",
                status(&a, &observer),
                dir.display()
            );
        }
        // A few refused goals prove the point; a session per loop turn for
        // the whole run only loads the two hosts.
        if refused_goals >= 3 {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        let o = goal(
            &a,
            &observer,
            PLANNER,
            &["0.3", "0.3", "0.5", "--duration", "3"],
        );
        assert_eq!(o.status.code(), Some(1), "observer's goal: {}", text(&o));
        assert!(String::from_utf8_lossy(&o.stderr).contains("no planner answered"));
        refused_goals += 1;
    };
    let (_, sim) = procs.0.remove(3);
    let out = sim.wait_with_output().unwrap();
    assert!(status.success(), "sim: {status}");
    assert!(refused_goals >= 1);
    let last: JointState = serde_json::from_str(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .expect("final state"),
    )
    .unwrap();
    assert_eq!(last.seq, 4000);
    drop(procs);
    // EE states lost between the hosts (the planner bridges them, see
    // planner/src/peer.rs): said, so a difference below has its cause.
    let planner_log = std::fs::read_to_string(dir.join("planner.log")).unwrap_or_default();
    let lost: Vec<&str> = planner_log
        .lines()
        .filter(|l| l.contains("never arrived"))
        .collect();
    if !lost.is_empty() {
        eprintln!("EE states lost between the hosts:\n{}", lost.join("\n"));
    }

    // The same run on loopback, plain tcp, ends in the same state, bit for bit.
    let ldir = harness::scratch("tls-netns-loopback");
    let mut run = harness::Run::new(&sc, &ldir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(4.0, Duration::from_secs(120));
    let rec = run.finish_at(4.0);
    let here = rec.joints.get(&4000).expect("joint state 4000");
    assert_eq!(here.q, last.q, "lost on the way: {lost:?}");
    assert_eq!(here.qd, last.qd, "lost on the way: {lost:?}");
}
