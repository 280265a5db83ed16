//! `dtp up`: the four peers as separate processes on loopback, one scenario,
//! the summary and plots from the traffic.
//!
//! Spawns `dtp planner|selector|controller|sim` (this executable) in zenoh
//! peer mode with explicit `tcp/127.0.0.1:PORT` endpoints and multicast
//! scouting off (a full mesh: each peer listens on its own port and connects
//! to the ports of the peers started before it), subscribes to the traffic
//! itself, and stops every peer by closing its standard input when the
//! scenario ends (or when `dtp up` itself is interrupted: the peers run in
//! their own process group and exit when their stdin closes). A peer that exits early is reported by name and exit
//! status. By default it runs in simulated-time lockstep, so the outcome is
//! the in-process `dtp scenario` outcome; `--realtime` runs on the wall clock.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::{EeState, Horizon, JointState, Keys, LockState, PlannerStatus, Reference};

use dtp_planner::PlanStatus;

use crate::peer::link::subscribe_state;
use crate::peer::params::{Params, RobotSpec, ScheduledGoal, Timing};
use crate::peer::schedule::{secs, us};
use crate::peer::session::ZenohArgs;
use crate::scenario::{HorizonRecord, PlanRun, PlantKind, Scenario, Trace, TraceRow};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario: a built-in name (free, interrupted, quicker) or a file.
    #[arg(long, default_value = "interrupted")]
    pub scenario: String,
    /// Simulator peer: `rust` (`dtp sim`) or `python` (the Pinocchio
    /// simulator of components/pysim, `PYTHON -m dtp_pysim`).
    #[arg(long, value_parser = ["rust", "python"], default_value = "rust")]
    pub sim: String,
    /// Python for `--sim python` (default: `.venv/bin/python` of the
    /// working directory or of the repository).
    #[arg(long, value_name = "PATH")]
    pub python: Option<PathBuf>,
    /// Planning scheme; overrides the scenario's.
    #[arg(long, value_enum)]
    pub scheme: Option<crate::scenario::SchemeArg>,
    /// Directory for the summary, the plots, the parameters and the peer logs.
    #[arg(long, default_value = "out/up")]
    pub out: PathBuf,
    /// Run on the wall clock instead of simulated-time lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// First of five loopback ports: planner, selector, controller, this
    /// observer, sim (0 = pick free ports).
    #[arg(long, default_value_t = 0)]
    pub base_port: u16,
    /// First chunk(s) of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Robot name, second chunk of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// Give up when simulated time stops advancing for this long, s.
    #[arg(long, default_value_t = 30.0)]
    pub stall_timeout: f64,
    /// No progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Peer parameters to use instead of the scenario's (advanced).
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// End of the run, s of simulated time (default: the scenario's `run_time`).
    #[arg(long)]
    pub until: Option<f64>,
    /// Do not write PNG plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// The peers in start order.
pub const PEERS: [&str; 4] = ["planner", "selector", "controller", "sim"];

/// Free loopback TCP ports (bound then released; good enough on one host).
pub fn free_ports(n: usize) -> Vec<u16> {
    let listeners: Vec<_> = (0..n)
        .filter_map(|_| std::net::TcpListener::bind("127.0.0.1:0").ok())
        .collect();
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
    pub fn spawn(exe: &Path, name: &str, args: &[String], log: &Path) -> Result<Self, String> {
        Self::spawn_program(exe, &[name.to_string()], name, args, log)
    }

    /// Spawns `program <pre…> <args…> --exit-on-stdin-close` as peer `name`.
    pub fn spawn_program(
        program: &Path,
        pre: &[String],
        name: &str,
        args: &[String],
        log: &Path,
    ) -> Result<Self, String> {
        let f = std::fs::File::create(log).map_err(|e| format!("{}: {e}", log.display()))?;
        let f2 = f.try_clone().map_err(|e| e.to_string())?;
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
            .map_err(|e| format!("cannot start {name} ({}): {e}", program.display()))?;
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

/// Everything observed on the keys during a run.
#[derive(Debug, Default, Clone)]
pub struct Recording {
    /// Joint states by seq.
    pub joints: BTreeMap<u64, JointState>,
    pub ee: Vec<EeState>,
    pub references: Vec<Reference>,
    pub locks: Vec<LockState>,
    pub horizons: Vec<Horizon>,
    pub statuses: Vec<PlannerStatus>,
}

impl Recording {
    pub fn last_t(&self) -> f64 {
        self.joints.values().next_back().map_or(0.0, |j| j.t)
    }
}

/// The shared recording and the subscribers filling it (keep them alive).
pub type Recorder = (Arc<Mutex<Recording>>, Vec<zenoh::pubsub::Subscriber<()>>);

/// Subscribes `session` to the keys a run is summarised from.
pub fn record(session: &zenoh::Session, keys: &Keys) -> Result<Recorder, String> {
    let rec = Arc::new(Mutex::new(Recording::default()));
    let subs = vec![
        subscribe_state::<JointState, _>(session, keys.joint_state(), &rec, |r, m| {
            r.joints.insert(m.seq, m);
        })?,
        subscribe_state::<EeState, _>(session, keys.ee_state(), &rec, |r, m| r.ee.push(m))?,
        subscribe_state::<Reference, _>(session, keys.reference(), &rec, |r, m| {
            r.references.push(m)
        })?,
        subscribe_state::<LockState, _>(session, keys.lock(), &rec, |r, m| r.locks.push(m))?,
        subscribe_state::<Horizon, _>(session, keys.horizon(), &rec, |r, m| r.horizons.push(m))?,
        subscribe_state::<PlannerStatus, _>(session, keys.planner_status(), &rec, |r, m| {
            r.statuses.push(m)
        })?,
    ];
    Ok((rec, subs))
}

/// Waits until the four peers are alive and directly linked to `session`,
/// then declares the observer's liveliness token `…/ready/up`.
pub fn observer_ready(
    session: &zenoh::Session,
    keys: &Keys,
    procs: &mut [PeerProc],
    timeout: Duration,
) -> Result<zenoh::liveliness::LivelinessToken, String> {
    use zenoh::Wait;
    let start = Instant::now();
    loop {
        if let Some((n, s, log)) = procs
            .iter_mut()
            .find_map(|p| p.exited().map(|s| (p.name.clone(), s, p.log_tail(10))))
        {
            return Err(format!("peer {n} exited early with {s}:\n{log}"));
        }
        let alive = crate::peer::link::peers_alive(session, keys, Duration::from_millis(300));
        let linked = session.info().peers_zid().wait().count();
        if PEERS.iter().all(|p| alive.iter().any(|a| a == p)) && linked >= PEERS.len() {
            break;
        }
        if start.elapsed() > timeout {
            return Err(format!(
                "peers not ready after {timeout:?} (alive: {alive:?}, linked: {linked})"
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    crate::peer::link::ready_token(session, keys, "up")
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

impl Launch {
    /// Port of each participant: `ports[0..3]` the planner, selector and
    /// controller, `ports[3]` the observer (`dtp up` or a test), `ports[4]`
    /// the sim.
    fn port_of(&self, i: usize) -> u16 {
        if PEERS[i] == "sim" {
            self.ports[4]
        } else {
            self.ports[i]
        }
    }

    /// Flags of peer `i` of [`PEERS`]: listen on its own port and connect to
    /// every other participant's (a full mesh that forms whatever the start
    /// order: unreachable endpoints are retried in the background).
    pub fn args(&self, i: usize) -> Vec<String> {
        let name = PEERS[i];
        let own = self.port_of(i);
        let listen = Some(own);
        let others: Vec<u16> = self.ports.iter().copied().filter(|p| *p != own).collect();
        let connect = &others[..];
        let z = ZenohArgs::loopback(listen, connect);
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
        if name == "sim" {
            v.extend([
                "--wait-for".into(),
                "controller,selector,planner,up".into(),
                "--until".into(),
                format!("{}", self.until),
            ]);
        }
        v
    }

    pub fn spawn(&self, i: usize) -> Result<PeerProc, String> {
        let name = PEERS[i];
        if name == "sim" {
            if let Some((program, pre)) = &self.sim_program {
                return PeerProc::spawn_program(
                    program,
                    pre,
                    name,
                    &self.args(i),
                    &self.log_dir.join("sim.log"),
                );
            }
        }
        PeerProc::spawn(
            &self.exe,
            name,
            &self.args(i),
            &self.log_dir.join(format!("{name}.log")),
        )
    }
}

/// Outcome of [`run_peers`].
pub struct RunOutcome {
    pub recording: Recording,
    /// Wall time of the run, s.
    pub wall_seconds: f64,
}

/// How [`run_peers`] runs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// End: simulated time (lockstep) or wall seconds (real time).
    pub until: f64,
    /// Parameters, logs and outputs go here.
    pub out: PathBuf,
    pub lockstep: bool,
    /// First of five loopback ports, 0 = free ports.
    pub base_port: u16,
    pub prefix: String,
    pub robot: String,
    /// Give up when time stops advancing for this long, s.
    pub stall_timeout: f64,
    /// Print a progress line.
    pub progress: bool,
    /// See [`Launch::sim_program`].
    pub sim_program: Option<(PathBuf, Vec<String>)>,
}

/// Runs the four peers until simulated time `until` (lockstep) or for
/// `until` seconds of wall clock; a dead or stalled peer is an error naming it.
pub fn run_peers(params: &Params, o: &RunOptions) -> Result<RunOutcome, String> {
    let (until, out, lockstep, base_port) = (o.until, o.out.as_path(), o.lockstep, o.base_port);
    let keys_prefix = (o.prefix.as_str(), o.robot.as_str());
    let (stall_timeout, progress) = (o.stall_timeout, o.progress);
    let keys = Keys::new(keys_prefix.0, keys_prefix.1).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(out).map_err(|e| format!("--out {}: {e}", out.display()))?;
    let params_path = out.join("params.json");
    let text = serde_json::to_string_pretty(params).map_err(|e| e.to_string())?;
    std::fs::write(&params_path, text).map_err(|e| format!("{}: {e}", params_path.display()))?;
    let ports = if base_port == 0 {
        free_ports(5)
    } else {
        (0..5).map(|i| base_port + i).collect()
    };
    if ports.len() != 5 {
        return Err("cannot find free loopback ports".into());
    }
    let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
    let launch = Launch {
        exe,
        ports: ports.clone(),
        params: params_path,
        lockstep,
        epoch: crate::peer::wall_now(0.0),
        until,
        prefix: keys_prefix.0.into(),
        robot: keys_prefix.1.into(),
        log_dir: out.to_path_buf(),
        sim_program: o.sim_program.clone(),
    };
    // Our own session: an observer connected to every listening peer.
    let others: Vec<u16> = ports.iter().copied().filter(|p| *p != ports[3]).collect();
    let session = ZenohArgs::loopback(Some(ports[3]), &others).open()?;
    let (rec, _subs) = record(&session, &keys)?;
    if progress {
        eprintln!(
            "  endpoints: planner tcp/127.0.0.1:{}, selector :{}, controller :{}, sim :{}, dtp up :{}",
            ports[0], ports[1], ports[2], ports[4], ports[3]
        );
    }
    let mut procs = Vec::new();
    for i in 0..PEERS.len() {
        procs.push(launch.spawn(i)?);
    }
    // The sim starts once our token is up: declare it when every peer is
    // up and linked to us, so the observation starts at step 0.
    let _token = observer_ready(&session, &keys, &mut procs, Duration::from_secs(60))?;
    let start = Instant::now();
    let mut last_t = -1.0;
    let mut last_progress = Instant::now();
    let mut line_at = Instant::now();
    let result = loop {
        std::thread::sleep(Duration::from_millis(50));
        if let Some(p) = procs
            .iter_mut()
            .find_map(|p| p.exited().map(|s| (p.name.clone(), s, p.log_tail(10))))
        {
            break Err(format!(
                "peer {} exited early with {}; last log lines:\n{}",
                p.0, p.1, p.2
            ));
        }
        let t = rec.lock().map(|r| r.last_t()).unwrap_or(0.0);
        let now_t = if lockstep {
            t
        } else {
            start.elapsed().as_secs_f64()
        };
        if t > last_t {
            last_t = t;
            last_progress = Instant::now();
        } else if last_progress.elapsed().as_secs_f64() > stall_timeout {
            break Err(format!(
                "simulated time stalled at {t:.3} s for {stall_timeout} s (see the logs in {})",
                out.display()
            ));
        }
        if progress && line_at.elapsed() > Duration::from_millis(250) {
            line_at = Instant::now();
            eprint!(
                "\r  t = {now_t:6.2} / {until:.2} s   wall {:6.1} s ",
                start.elapsed().as_secs_f64()
            );
            let _ = std::io::stderr().flush();
        }
        if lockstep && t >= until - 1e-9 {
            break Ok(());
        }
        if !lockstep && now_t >= until {
            break Ok(());
        }
    };
    if progress {
        eprintln!();
    }
    let wall_seconds = start.elapsed().as_secs_f64();
    if result.is_ok() {
        // Messages of the last instants travel on other links than the
        // joint state that ended the run: let them arrive.
        std::thread::sleep(Duration::from_millis(300));
    }
    // Stop in reverse order: the plant first.
    let mut stopped = Vec::new();
    for p in procs.iter_mut().rev() {
        let s = p.stop(Duration::from_secs(3));
        stopped.push((p.name.clone(), s));
    }
    result?;
    for (name, s) in stopped {
        match s {
            Some(s) if s.success() => {}
            other => eprintln!("dtp up: {name} did not stop cleanly ({other:?})"),
        }
    }
    let recording = rec.lock().map(|r| r.clone()).unwrap_or_default();
    Ok(RunOutcome {
        recording,
        wall_seconds,
    })
}

/// Peer parameters reproducing the in-process runner on the arm plant:
/// same configs, rates, planner delay, goal (relative to the first measured
/// position) and disturbances.
pub fn params_from_scenario(sc: &Scenario) -> Params {
    let dt = 1.0 / sc.rates.sim_hz;
    Params {
        timing: Timing {
            dt,
            selector_hz: sc.rates.selector_hz,
            planner_hz: sc.rates.mpc_hz,
            planner_latency: sc.planner_delay,
        },
        planner: sc.effective_planner(),
        selector: sc.effective_selector(),
        controller: dtp_controller::ControllerConfig::default(),
        sim: dtp_sim::SimConfig {
            dt,
            ..dtp_sim::SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
        },
        robot: RobotSpec::default(),
        goals: vec![ScheduledGoal {
            t: sc.goal_time,
            target: sc.target_offset,
            duration: sc.duration,
            relative: true,
        }],
        disturbances: sc.disturbances.clone(),
    }
}

/// The runner's [`Trace`] rebuilt from the traffic of a lockstep run: one
/// row per selector tick up to `run_time` with the EE state the selector saw
/// and the interaction force of the sim state at that instant, every MPC run
/// after the goal, every horizon with its release time.
pub fn trace_from_recording(
    sc: &Scenario,
    params: &Params,
    rec: &Recording,
) -> Result<Trace, String> {
    let sched = params.schedule();
    let end_us = us(sc.run_time);
    let mut ee_by_k: BTreeMap<u64, EeState> = BTreeMap::new();
    for e in &rec.ee {
        ee_by_k.entry(sched.step_of(e.t)).or_insert(*e);
    }
    let start = ee_by_k
        .get(&0)
        .map(|e| e.position)
        .ok_or("no EE state at t = 0 was recorded")?;
    let target = [
        start[0] + sc.target_offset[0],
        start[1] + sc.target_offset[1],
        start[2] + sc.target_offset[2],
    ];
    let mut tr = Trace::new(sc, PlantKind::Arm, start, target);
    let mut refs: BTreeMap<u64, Reference> = BTreeMap::new();
    for r in &rec.references {
        refs.entry(us(r.t)).or_insert(*r);
    }
    for (&s, r) in refs.range(..=end_us) {
        let k = sched.window_of(s);
        let ee = ee_by_k
            .get(&k)
            .ok_or_else(|| format!("EE state {k} (for the tick at {s} us) was not recorded"))?;
        let j = if s == 0 { 0 } else { s.div_ceil(sched.sim_us) };
        let force = rec
            .joints
            .get(&j)
            .map(|js| js.interaction_force)
            .ok_or_else(|| format!("joint state {j} was not recorded"))?;
        tr.rows.push(TraceRow::new(r, ee, force));
    }
    let mut statuses: BTreeMap<u64, &PlannerStatus> = BTreeMap::new();
    for st in &rec.statuses {
        statuses.entry(us(st.t)).or_insert(st);
    }
    let horizons: BTreeMap<u64, &Horizon> = rec.horizons.iter().map(|h| (h.id, h)).collect();
    for (&p, st) in statuses.range(..=end_us) {
        if st.status == "no_goal" || st.status == "missed" {
            continue; // not runs: before the first goal, or before a restart
        }
        let status: PlanStatus = serde_json::from_value(serde_json::Value::from(st.status.clone()))
            .map_err(|e| format!("planner status {:?}: {e}", st.status))?;
        let solved = !matches!(status, PlanStatus::Idle | PlanStatus::Finishing);
        tr.runs.push(PlanRun {
            t: st.t,
            status,
            locked: st.locked,
            estimated_ct: st.estimated_ct,
            measured_ct: solved.then_some(st.computation_time),
            t_cum_used: st.t_cum_used,
        });
        if st.horizon_id != 0 {
            let release = sched.release_us(p);
            if release <= end_us {
                let h = horizons
                    .get(&st.horizon_id)
                    .ok_or_else(|| format!("horizon {} was not recorded", st.horizon_id))?;
                tr.horizons.push(HorizonRecord {
                    t_release: secs(release),
                    horizon: (*h).clone(),
                });
            }
        }
    }
    Ok(tr)
}

/// The trace of a real-time run: one row per reference received, with the
/// newest EE state and joint state at or before it; horizons released when
/// their run's computation ended.
pub fn trace_from_realtime(sc: &Scenario, rec: &Recording) -> Result<Trace, String> {
    let mut ee: Vec<EeState> = rec.ee.clone();
    ee.sort_by(|a, b| a.t.total_cmp(&b.t));
    let first = ee.first().ok_or("no EE state was recorded")?;
    let start = first.position;
    let target = [
        start[0] + sc.target_offset[0],
        start[1] + sc.target_offset[1],
        start[2] + sc.target_offset[2],
    ];
    let mut tr = Trace::new(sc, PlantKind::Arm, start, target);
    let joints: Vec<&JointState> = rec.joints.values().collect();
    let mut refs: Vec<Reference> = rec.references.clone();
    refs.sort_by(|a, b| a.t.total_cmp(&b.t));
    let (mut i, mut j) = (0, 0);
    for r in &refs {
        while i + 1 < ee.len() && ee[i + 1].t <= r.t {
            i += 1;
        }
        while j + 1 < joints.len() && joints[j + 1].t <= r.t {
            j += 1;
        }
        let force = joints.get(j).map_or([0.0; 3], |js| js.interaction_force);
        tr.rows.push(TraceRow::new(r, &ee[i], force));
    }
    let horizons: BTreeMap<u64, &Horizon> = rec.horizons.iter().map(|h| (h.id, h)).collect();
    for st in &rec.statuses {
        let Ok(status) =
            serde_json::from_value::<PlanStatus>(serde_json::Value::from(st.status.clone()))
        else {
            continue; // no_goal
        };
        let solved = !matches!(status, PlanStatus::Idle | PlanStatus::Finishing);
        tr.runs.push(PlanRun {
            t: st.t,
            status,
            locked: st.locked,
            estimated_ct: st.estimated_ct,
            measured_ct: solved.then_some(st.computation_time),
            t_cum_used: st.t_cum_used,
        });
        if let Some(h) = horizons.get(&st.horizon_id) {
            tr.horizons.push(HorizonRecord {
                t_release: st.t + st.computation_time,
                horizon: (*h).clone(),
            });
        }
    }
    Ok(tr)
}

pub fn run(a: Args) -> i32 {
    crate::peer::init_log();
    let bad = |m: String| {
        eprintln!("dtp up: {m}");
        2
    };
    let mut sc = match Scenario::load(&a.scenario) {
        Ok(s) => s,
        Err(e) => return bad(format!("--scenario: {e}")),
    };
    if let Some(s) = a.scheme {
        sc.scheme = match s {
            crate::scenario::SchemeArg::Proposed => dtp_planner::Scheme::Proposed,
            crate::scenario::SchemeArg::Baseline => dtp_planner::Scheme::Baseline,
        };
    }
    if let Some(u) = a.until {
        sc.run_time = u;
        if let Err(e) = sc.validate() {
            return bad(format!("--until: {e}"));
        }
    }
    let params = match &a.params {
        Some(p) => match Params::load(p) {
            Ok(p) => p,
            Err(e) => return bad(e),
        },
        None => params_from_scenario(&sc),
    };
    if let Err(e) = params.validate() {
        return bad(format!("scenario parameters: {e}"));
    }
    if let Err(e) = Keys::new(&a.prefix, &a.robot) {
        return bad(e.to_string());
    }
    if !a.quiet {
        eprintln!(
            "dtp up: scenario {} ({:?} scheme), 4 peers on tcp/127.0.0.1, {} s {}",
            sc.name,
            sc.scheme,
            sc.run_time,
            if a.realtime {
                "on the wall clock"
            } else {
                "simulated, lockstep"
            }
        );
    }
    let sim_program =
        if a.sim == "python" {
            let python = a.python.clone().or_else(|| {
                let local = PathBuf::from(".venv/bin/python");
                let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
                [local, repo].into_iter().find(|p| p.exists())
            });
            match python {
                Some(p) if p.exists() => Some((p, vec!["-m".to_string(), "dtp_pysim".to_string()])),
                _ => return bad(
                    "--sim python: no .venv/bin/python (run tests/run_all.sh, or pass --python)"
                        .into(),
                ),
            }
        } else {
            None
        };
    let opts = RunOptions {
        sim_program,
        until: sc.run_time,
        out: a.out.clone(),
        lockstep: !a.realtime,
        base_port: a.base_port,
        prefix: a.prefix.clone(),
        robot: a.robot.clone(),
        stall_timeout: a.stall_timeout,
        progress: !a.quiet,
    };
    let outcome = match run_peers(&params, &opts) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("dtp up: {e}");
            return 1;
        }
    };
    if !a.quiet {
        eprintln!(
            "  done: {} s in {:.2} s wall; {} joint states, {} references, {} horizons observed",
            sc.run_time,
            outcome.wall_seconds,
            outcome.recording.joints.len(),
            outcome.recording.references.len(),
            outcome.recording.horizons.len()
        );
    }
    let trace = if a.realtime {
        trace_from_realtime(&sc, &outcome.recording)
    } else {
        trace_from_recording(&sc, &params, &outcome.recording)
    };
    let trace = match trace {
        Ok(t) => t,
        Err(e) => {
            eprintln!("dtp up: {e}");
            return 1;
        }
    };
    match crate::scenario::report(&a.out, &trace, !a.no_plots) {
        Ok(summary) => {
            match serde_json::to_string_pretty(&summary) {
                Ok(s) => println!("{s}"),
                Err(e) => eprintln!("dtp up: {e}"),
            }
            if !a.quiet {
                eprintln!("  wrote {}", a.out.display());
            }
            0
        }
        Err(e) => {
            eprintln!("dtp up: {e}");
            1
        }
    }
}
