//! Two hosts: network namespaces joined by a veth pair (10.99.0.1/24 and
//! 10.99.0.2/24, only inside namespaces this test creates and deletes). The
//! planner runs on host A, the selector, controller and sim on host B, with
//! explicit tcp endpoints. The scenario completes, and the final joint state
//! equals the one of the same run on loopback (lockstep is deterministic
//! whatever the topology). It needs root and iproute2, as CI has.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::process::{Child, Command, Stdio};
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

/// Creates hosts A and B joined by a veth pair.
fn two_hosts() -> Result<(Netns, String, String), String> {
    let id = std::process::id() % 100_000;
    let (a, b) = (format!("dtpa{id}"), format!("dtpb{id}"));
    let (va, vb) = (format!("dva{id}"), format!("dvb{id}"));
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

#[test]
fn planner_on_another_host() {
    // Root and iproute2 are part of the test machine (tests/run_all.sh).
    let (_ns, a, b) = two_hosts().expect("network namespaces (needs root and iproute2)");
    let dir = harness::scratch("multihost");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 3.0;
    let params = dir.join("params.json");
    std::fs::write(&params, serde_json::to_string(&sc.params()).unwrap()).unwrap();
    let exe = harness::dtp_exe();
    let common = |role: &str| -> Vec<String> {
        let mut v: Vec<String> = vec![role.into(), "--mode".into(), "peer".into()];
        v.extend(["--no-multicast-scouting", "--time", "sim", "--params"].map(String::from));
        v.push(params.display().to_string());
        v
    };
    let ep = |h: u8, port: u16| format!("tcp/10.99.0.{h}:{port}");
    let spawn = |ns: &str, args: Vec<String>, log: &str, stdout: bool| -> Child {
        let f = std::fs::File::create(dir.join(log)).unwrap();
        Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(&exe)
            .args(&args)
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
    let mut pl = common("planner");
    pl.extend([
        "--listen".into(),
        ep(1, 7447),
        "--exit-on-stdin-close".into(),
    ]);
    procs
        .0
        .push(("planner".into(), spawn(&a, pl, "planner.log", false)));
    let mut se = common("selector");
    se.extend([
        "--listen".into(),
        ep(2, 7448),
        "--connect".into(),
        ep(1, 7447),
    ]);
    se.push("--exit-on-stdin-close".into());
    procs
        .0
        .push(("selector".into(), spawn(&b, se, "selector.log", false)));
    let mut co = common("controller");
    co.extend([
        "--listen".into(),
        ep(2, 7449),
        "--connect".into(),
        ep(1, 7447),
    ]);
    co.extend([
        "--connect".into(),
        ep(2, 7448),
        "--exit-on-stdin-close".into(),
    ]);
    procs
        .0
        .push(("controller".into(), spawn(&b, co, "controller.log", false)));
    let mut si = common("sim");
    for p in [ep(1, 7447), ep(2, 7448), ep(2, 7449)] {
        si.extend(["--connect".into(), p]);
    }
    si.extend(["--until".into(), "3".into(), "--exit-at-until".into()]);
    procs.0.push(("sim".into(), spawn(&b, si, "sim.log", true)));

    let start = Instant::now();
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
        if start.elapsed() > Duration::from_secs(180) {
            panic!(
                "the run did not complete in 180 s; logs in {}",
                dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (_, sim) = procs.0.remove(3);
    let out = sim.wait_with_output().unwrap();
    assert!(status.success(), "sim: {status}");
    let text = String::from_utf8_lossy(&out.stdout);
    let last: JointState = serde_json::from_str(text.lines().last().expect("final state")).unwrap();
    assert_eq!(last.seq, 3000);
    assert!((last.t - 3.0).abs() < 1e-12);
    drop(procs);

    // The same run on loopback ends in the same state, bit for bit.
    let ldir = harness::scratch("multihost-loopback");
    let mut run = harness::Run::new(&sc, &ldir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(3.0, Duration::from_secs(120));
    let rec = run.finish_at(3.0);
    let here = rec.joints.get(&3000).expect("joint state 3000");
    assert_eq!(here.q, last.q);
    assert_eq!(here.qd, last.qd);
}
