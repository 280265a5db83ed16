//! `dtp status`: the health of a running system — each peer's state (ok /
//! holding / stopped), its last fault and when, what it dropped and why —
//! from the peers' `…/health/<peer>` reports, and which peers are alive.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use dtp_interfaces::{Health, Msg, PeerState, Topic};
use dtp_peer::link::{peers_alive, subscribe};
use dtp_peer::session::ZenohArgs;
use dtp_peer::zenoh::sample::Locality;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// How long to listen for health reports, s (they come at 2 Hz).
    #[arg(long, default_value_t = 1.5, value_name = "S")]
    pub wait: f64,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
    /// Print JSON: `{"alive": [peers with a liveliness token], "health": {peer: Health}}`
    /// (the newest report of each peer heard, alive or not).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// One short line of the peers that are not ok, e.g.
/// `sim stopped (torque_timeout)`; empty when all are.
pub fn fault_line(health: &BTreeMap<String, Health>) -> String {
    health
        .values()
        .filter(|h| h.state != PeerState::Ok)
        .map(|h| {
            let kind = h
                .last_fault
                .as_ref()
                .and_then(|f| serde_json::to_value(f.kind).ok())
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default();
            let state = serde_json::to_value(h.state)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default();
            format!("{} {state} ({kind})", h.peer)
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The table `dtp status` prints.
pub fn table(health: &BTreeMap<String, Health>, alive: &[String]) -> String {
    let mut s = format!(
        "{:<11} {:<6} {:<8} {:<7} {:<40} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "peer",
        "alive",
        "state",
        "faults",
        "last fault",
        "malformed",
        "out_step",
        "out_order",
        "refused",
        "late"
    );
    let mut names: Vec<&String> = health.keys().collect();
    for a in alive {
        if !health.contains_key(a) {
            names.push(a);
        }
    }
    names.sort();
    names.dedup();
    for p in names {
        let live = if alive.contains(p) { "yes" } else { "no" };
        match health.get(p) {
            Some(h) => {
                let fault = h.last_fault.as_ref().map_or("-".to_string(), |f| {
                    format!(
                        "{} at {:.3} s",
                        serde_json::to_value(f.kind)
                            .ok()
                            .and_then(|v| v.as_str().map(str::to_string))
                            .unwrap_or_default(),
                        f.t
                    )
                });
                let state = serde_json::to_value(h.state)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                let d = h.dropped;
                s += &format!(
                    "{p:<11} {live:<6} {state:<8} {:<7} {fault:<40} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
                    h.faults, d.malformed, d.out_of_step, d.out_of_order, d.refused, h.deadlines_missed
                );
            }
            None => s += &format!("{p:<11} {live:<6} (no health report)\n"),
        }
    }
    s
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    let keys = match a.names.keys() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("dtp status: {e}");
            return 2;
        }
    };
    if !(a.wait.is_finite() && a.wait > 0.0) {
        eprintln!("dtp status: --wait: must be a finite number > 0");
        return 2;
    }
    let session = match a.zenoh.open() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("dtp status: {e}");
            return e.exit_code();
        }
    };
    let seen = std::sync::Arc::new(std::sync::Mutex::new(BTreeMap::<String, Health>::new()));
    let s2 = seen.clone();
    let sub = subscribe(&session, &keys, Topic::Health, Locality::Remote, move |m| {
        if let (Some(Msg::Health(h)), Ok(mut s)) = (m, s2.lock()) {
            s.insert(h.peer.clone(), h);
        }
    });
    if let Err(e) = sub {
        eprintln!("dtp status: {e}");
        return 1;
    }
    let start = Instant::now();
    let wait = Duration::from_secs_f64(a.wait);
    while start.elapsed() < wait {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Asked at the end: by then the session has met the peers its
    // endpoints lead to.
    let alive = peers_alive(&session, &keys, Duration::from_millis(500));
    let health = seen.lock().map(|s| s.clone()).unwrap_or_default();
    if a.json {
        let out = serde_json::json!({ "alive": alive, "health": health });
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    } else {
        print!("{}", table(&health, &alive));
    }
    i32::from(health.is_empty() && alive.is_empty())
}
