//! `dtp-bench loop`: latency of the 1 kHz loop over zenoh, with the peers
//! running. This process plays the simulator (the `dtp-sim` core, paced on
//! the wall clock every `dt`); the controller, selector and planner run as
//! separate `dtp` processes in real-time mode on loopback, with a goal so the
//! arm moves and the planner solves at 5 Hz. For each step it measures the
//! round trip joint state → controller → torque, and counts a deadline miss
//! when the torque is not back before the next step is due.

use dtp_interfaces::PeerId;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use dtp_interfaces::{Keys, Msg, Topic, TorqueCommand};
use dtp_params::Params;
use dtp_peer::link::{publisher, put, subscribe};
use dtp_peer::session::ZenohArgs;
use dtp_peer::zenoh::sample::Locality;
use dtp_planner::peer::ScheduledGoal;
use dtp_sim::Sim;

use dtp::up::{free_ports, wait_alive, PeerProc};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Measured duration, s (after a 0.5 s warm-up).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Only the controller (no selector and planner processes).
    #[arg(long)]
    pub controller_only: bool,
    /// Write the result as JSON to this file too.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Directory for the peers' parameters and logs.
    #[arg(long, default_value = "out/bench-loop")]
    pub out: std::path::PathBuf,
}

/// Result of a run, µs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoopStats {
    pub steps: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub missed: usize,
    pub missed_share: f64,
    pub peers: Vec<String>,
    /// Every round trip measured, µs (for the bench table).
    #[serde(skip)]
    pub rtts_us: Vec<f64>,
    /// Sizes of the joint state and torque payloads, bytes.
    pub payload_bytes: [usize; 2],
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        eprintln!("dtp-bench loop: --seconds: must be a finite number > 0");
        return 2;
    }
    match bench(&a) {
        Ok(s) => {
            println!(
                "loop sim -> controller -> sim over zenoh, {} steps at 1 kHz with {}:\n  round trip p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us\n  deadlines missed {} ({:.3} %)",
                s.steps,
                s.peers.join(", "),
                s.p50_us,
                s.p99_us,
                s.p999_us,
                s.max_us,
                s.missed,
                100.0 * s.missed_share
            );
            if let Some(p) = &a.json {
                let _ = std::fs::write(p, serde_json::to_string_pretty(&s).unwrap_or_default());
            }
            0
        }
        Err(e) => {
            eprintln!("dtp-bench loop: {e:#}");
            1
        }
    }
}

/// Runs the loop (see the module docs); the peers are stopped before it returns.
pub fn bench(a: &Args) -> anyhow::Result<LoopStats> {
    let keys = Keys::default();
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let mut params = Params::default();
    params.goals.push(ScheduledGoal {
        t: 0.0,
        target: [0.2, -0.2, 0.05],
        duration: Some((a.seconds * 0.8).max(2.0)),
        orientation: None,
        relative: true,
    });
    let params_path = a.out.join("params.json");
    std::fs::write(&params_path, serde_json::to_string_pretty(&params)?)?;
    let peers: Vec<&str> = if a.controller_only {
        vec![PeerId::Controller.name()]
    } else {
        [PeerId::Planner, PeerId::Selector, PeerId::Controller]
            .map(PeerId::name)
            .to_vec()
    };
    let ports = free_ports(peers.len() + 1);
    let exe = crate::dtp_exe()?;
    let epoch = dtp_peer::wall_now(0.0);
    let mut procs = Vec::new();
    for (i, name) in peers.iter().enumerate() {
        let mut args = ZenohArgs::loopback(Some(ports[i]), &ports[..i]).to_flags();
        args.extend([
            "--params".into(),
            params_path.display().to_string(),
            "--time".into(),
            "wall".into(),
            "--epoch".into(),
            format!("{epoch}"),
        ]);
        procs.push(PeerProc::spawn(
            &exe,
            name,
            &args,
            &a.out.join(format!("{name}.log")),
        )?);
    }
    let me = peers.len();
    let session = ZenohArgs::loopback(Some(ports[me]), &ports[..me]).open()?;
    wait_alive(&session, &keys, &peers, &mut procs, Duration::from_secs(20))?;
    let model = params.robot.load()?;
    let dof = model.dof();
    let mut sim = Sim::new(&params.sim_config(dof), model)?;
    let js_out = publisher(
        &session,
        &keys,
        Topic::JointState,
        PeerId::Sim.name(),
        false,
    )?;
    let (tx, rx) = mpsc::channel::<(TorqueCommand, Instant)>();
    let _sub = subscribe(&session, &keys, Topic::Torque, Locality::Remote, move |m| {
        if let Some(Msg::Torque(m)) = m {
            let _ = tx.send((m, Instant::now()));
        }
    })?;

    let dt = Duration::from_secs_f64(params.timing.dt);
    let warmup = (0.5 / params.timing.dt) as u64;
    let total = warmup + (a.seconds / params.timing.dt) as u64;
    let mut rtts = Vec::with_capacity(total as usize);
    let mut missed = 0usize;
    let mut tau = vec![0.0; dof];
    let mut payload_bytes = [0, 0];
    let offset = dtp_peer::wall_now(epoch) - sim.state().t;
    let start = Instant::now();
    for k in 0..total {
        let due = start + dt * k as u32;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let mut js = sim.state().clone();
        js.t += offset;
        let sent = Instant::now();
        let seq = js.seq;
        let js = Msg::JointState(js);
        if k == warmup {
            payload_bytes[0] = js.encode().map_or(0, |b| b.len());
        }
        put(&js_out, &js);
        let next_due = due + dt;
        let mut answered = false;
        loop {
            let now = Instant::now();
            // Wait for the answer until the next step is due (a miss), and
            // then a little longer so a late answer is still measured.
            let limit = next_due + Duration::from_millis(20);
            if now >= limit {
                break;
            }
            match rx.recv_timeout(limit - now) {
                Ok((cmd, at)) if cmd.seq == seq => {
                    if k == warmup {
                        payload_bytes[1] = Msg::Torque(cmd.clone()).encode().map_or(0, |b| b.len());
                    }
                    if k >= warmup {
                        rtts.push((at - sent).as_secs_f64() * 1e6);
                        if at > next_due {
                            missed += 1;
                        }
                    }
                    tau.copy_from_slice(&cmd.tau);
                    answered = true;
                    break;
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
        if !answered && k >= warmup {
            missed += 1;
        }
        sim.step(&tau).context("sim step")?;
        if let Some(p) = procs
            .iter_mut()
            .find_map(|p| p.exited().map(|s| (p.name.clone(), s)))
        {
            bail!("peer {} exited with {}", p.0, p.1);
        }
    }
    for p in procs.iter_mut() {
        p.stop(Duration::from_secs(2));
    }
    let steps = (total - warmup) as usize;
    rtts.sort_by(f64::total_cmp);
    Ok(LoopStats {
        steps,
        p50_us: percentile(&rtts, 0.5),
        p99_us: percentile(&rtts, 0.99),
        p999_us: percentile(&rtts, 0.999),
        max_us: rtts.last().copied().unwrap_or(f64::NAN),
        missed,
        missed_share: missed as f64 / steps.max(1) as f64,
        peers: peers.iter().map(|s| s.to_string()).collect(),
        rtts_us: rtts,
        payload_bytes,
    })
}
