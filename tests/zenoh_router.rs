//! The router deployment: a zenoh session in router mode (no zenohd needed)
//! and the four peers in client mode attached to it, as
//! deploy/zenoh/router/*.json5 describe. The scenario completes through the
//! router with the same final state as on the peer-to-peer mesh.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::path::Path;
use std::time::{Duration, Instant};

use dtp::up::{free_ports, PeerProc};
use dtp_interfaces::Keys;
use dtp_params::Params;
use dtp_peer::observe::Observer;
use dtp_peer::session::ZenohArgs;
use dtp_scenario::Scenario;

#[test]
fn deploy_configs_parse() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
    let mut n = 0;
    for sub in ["single-host", "multi-host", "router"] {
        for e in std::fs::read_dir(root.join(sub)).expect("deploy/zenoh") {
            let p = e.unwrap().path();
            let z = ZenohArgs {
                config: Some(p.clone()),
                ..Default::default()
            };
            z.config()
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert_eq!(n, 10);
    let params = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/params/interrupted.json");
    let p = Params::load(&params).expect("deploy params");
    assert_eq!(p, Scenario::builtin("interrupted").unwrap().params());
}

#[test]
fn peers_as_clients_of_a_router() {
    let dir = harness::scratch("router");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 2.0;
    let params = dir.join("params.json");
    std::fs::write(&params, serde_json::to_string(&sc.params()).unwrap()).unwrap();
    let port = free_ports(1)[0];
    let router = ZenohArgs {
        mode: Some("router".into()),
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        no_multicast_scouting: true,
        ..Default::default()
    }
    .open()
    .expect("router session");
    let keys = Keys::default();
    let observer = Observer::new(&router, &keys).expect("subscribers");
    let rec = observer.recording.clone();
    let exe = harness::dtp_exe();
    let mut procs = Vec::new();
    for name in ["sim", "controller", "selector", "planner"] {
        let mut args = vec![
            "--mode".to_string(),
            "client".into(),
            "--connect".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting".into(),
            "--time".into(),
            "sim".into(),
            "--params".into(),
            params.display().to_string(),
        ];
        if name == "sim" {
            args.extend(["--until".into(), "2".into()]);
        }
        procs.push(PeerProc::spawn(&exe, name, &args, &dir.join(format!("{name}.log"))).unwrap());
    }
    let sched = dtp_interfaces::Schedule::new(&sc.params().timing);
    let start = Instant::now();
    while !rec.lock().unwrap().complete_until(&sched, 2.0) {
        for p in procs.iter_mut() {
            if let Some(s) = p.exited() {
                panic!("{} exited with {s}:\n{}", p.name, p.log_tail(20));
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "stuck at {} s",
            rec.lock().unwrap().last_t()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    for p in procs.iter_mut() {
        p.stop(Duration::from_secs(3));
    }
    let via_router = rec
        .lock()
        .unwrap()
        .joints
        .get(&2000)
        .cloned()
        .expect("state 2000");

    let ldir = harness::scratch("router-mesh");
    let mut run = harness::Run::new(&sc, &ldir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(2.0, Duration::from_secs(120));
    let mesh = run.finish_at(2.0);
    assert_eq!(mesh.joints.get(&2000).map(|j| &j.q), Some(&via_router.q));
}
