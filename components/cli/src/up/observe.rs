//! Observing: `dtp up`'s own zenoh session records the traffic of the four
//! peers it launched, shows progress, and notices a dead or stalled peer.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use dtp_interfaces::Recording;
use dtp_interfaces::{EeState, Keys};
use dtp_params::Params;
use dtp_peer::observe::{wait_then_announce_linked, Observer, STATUS_ONLY};
use dtp_peer::session::ZenohArgs;

use super::launch::{free_ports, Launch, PeerProc, PEERS};
use super::secure::SecureRun;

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
    /// Also record every key into an MCAP file.
    pub record: Option<RunRecord>,
    /// `--secure`: authenticated sessions and access control (see
    /// [`super::secure`]); `Some(None)` generates the credentials,
    /// `Some(Some(file))` reads them.
    pub secure: Option<Option<PathBuf>>,
    /// Set by Ctrl-C / SIGTERM: stop the peers, close the recording.
    pub interrupt: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// The four peers in one process on one session (`dtp arm`), not four.
    pub one_process: bool,
    /// What the observer subscribes to.
    pub watch: Watch,
}

/// What `dtp up`'s observer subscribes to (`--watch`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Watch {
    /// Every topic a trace is rebuilt from (the 1 kHz joint and EE states
    /// among them): the summary, the trace and the plots.
    #[default]
    Everything,
    /// The planner's status and horizons and the peers' health only (wall
    /// clock): the arm as it runs with nothing watching its 1 kHz streams;
    /// `status.json` instead of the summary and trace.
    Status,
}

/// `dtp up --record`: where, and the scenario to store with the traffic.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub path: PathBuf,
    pub scenario: dtp_scenario::Scenario,
}

/// Outcome of [`run_peers`].
pub struct RunOutcome {
    pub recording: Recording,
    /// Wall time of the run, s.
    pub wall_seconds: f64,
    /// What the recording kept (with `RunOptions::record`).
    pub record_stats: Option<dtp_record::Stats>,
    /// With `Watch::Status`: the controller's last answer to "newest EE
    /// state", asked twice a second (`None` if it never answered).
    pub final_ee: Option<EeState>,
}

/// The first peer that has exited, with its status and last log lines.
fn exited(procs: &mut [PeerProc]) -> Option<String> {
    procs.iter_mut().find_map(|p| {
        p.exited().map(|s| {
            format!(
                "peer {} exited early with {s}; last log lines:\n{}",
                p.name,
                p.log_tail(10)
            )
        })
    })
}

/// Writes `params.json` (and the robot's URDF) to `o.out`, runs the four
/// peers until simulated time `until` (lockstep) or for `until` seconds of
/// wall clock, and returns what the observer recorded; a dead or stalled
/// peer is an error naming it.
pub fn run_peers(params: &Params, o: &RunOptions) -> anyhow::Result<RunOutcome> {
    let keys = Keys::new(&o.prefix, &o.robot)?;
    if o.one_process && (o.secure.is_some() || o.sim_program.is_some()) {
        bail!("one process runs the Rust peers, without --secure");
    }
    let status_only = o.watch == Watch::Status;
    if status_only && (o.lockstep || o.record.is_some()) {
        bail!("--watch status is for the wall clock, without --record");
    }
    let out = o.out.as_path();
    std::fs::create_dir_all(out).with_context(|| format!("--out {}", out.display()))?;
    // The run is self-contained: its parameters and its URDF next to its
    // outputs (the peers, whatever their language, read both from here).
    let mut params = params.clone();
    let dof = params.robot.load()?.dof();
    params.sim = params.sim_config(dof);
    if params.robot.urdf.is_none() {
        let urdf = out.join("robot.urdf");
        std::fs::write(&urdf, params.robot.urdf_text()?)
            .with_context(|| urdf.display().to_string())?;
        params.robot.urdf = Some(urdf.canonicalize().unwrap_or(urdf));
    }
    let params_path = out.join("params.json");
    std::fs::write(&params_path, serde_json::to_string_pretty(&params)?)
        .with_context(|| params_path.display().to_string())?;
    let ports = if o.base_port == 0 {
        free_ports(5)
    } else {
        (0..5).map(|i| o.base_port + i).collect()
    };
    if ports.len() != 5 {
        bail!("cannot find free loopback ports");
    }
    let launch = Launch {
        exe: std::env::current_exe().context("current_exe")?,
        ports: ports.clone(),
        params: params_path,
        lockstep: o.lockstep,
        epoch: dtp_peer::wall_now(0.0),
        until: o.until,
        prefix: o.prefix.clone(),
        robot: o.robot.clone(),
        log_dir: out.to_path_buf(),
        sim_program: o.sim_program.clone(),
    };
    // Secure: every session's config (credentials, access control) in
    // OUT/secure/; our session is the observer user and listens on nothing.
    let secure = match &o.secure {
        Some(given) => {
            let port_of = |name: &str| {
                let i = PEERS.iter().position(|p| *p == name);
                i.map_or(0, |i| launch.port_of(i))
            };
            Some(SecureRun::prepare(out, &keys, port_of, given.as_deref())?)
        }
        None => None,
    };
    // Our own session: an observer connected to every listening peer.
    let session = match &secure {
        Some(s) => ZenohArgs {
            config: Some(s.observer.clone()),
            ..Default::default()
        }
        .open()?,
        None => {
            let others: Vec<u16> = ports.iter().copied().filter(|p| *p != ports[3]).collect();
            ZenohArgs::loopback(Some(ports[3]), &others).open()?
        }
    };
    let observer = if status_only {
        Observer::with_topics(&session, &keys, &STATUS_ONLY)?
    } else {
        Observer::new(&session, &keys)?
    };
    // Subscribed before any peer starts, so the file starts at step 0.
    let recorder = match &o.record {
        Some(r) => {
            let time = if o.lockstep {
                dtp_interfaces::TimeMode::Sim
            } else {
                dtp_interfaces::TimeMode::Wall
            };
            let info = crate::record_cmd::run_info(
                &o.prefix,
                &o.robot,
                keys.all(),
                Some(r.scenario.clone()),
                Some(params.clone()),
                Some(time),
                "dtp up",
            )?;
            Some(
                dtp_record::Recorder::start(
                    &session,
                    &r.path,
                    &info,
                    &dtp_record::WriteOptions::default(),
                    dtp_record::recorder::DEFAULT_QUEUE,
                )
                .with_context(|| r.path.display().to_string())?,
            )
        }
        None => None,
    };
    if o.progress && o.one_process {
        eprintln!(
            "  endpoints: the four peers (dtp arm) tcp/127.0.0.1:{}, dtp up :{}",
            ports[0], ports[3]
        );
    } else if o.progress {
        eprintln!(
            "  endpoints: planner tcp/127.0.0.1:{}, selector :{}, controller :{}, sim :{}, dtp up :{}",
            ports[0],
            ports[1],
            ports[2],
            ports[4],
            if secure.is_some() { "none (dials)".to_string() } else { ports[3].to_string() }
        );
        if let Some(s) = &secure {
            eprintln!(
                "  secure: usrpwd + access control; credentials and configs (mode 0600) in {}",
                s.dir.display()
            );
        }
    }
    let mut procs = Vec::new();
    if o.one_process {
        procs.push(launch.spawn_arm()?);
    } else {
        for (i, name) in PEERS.iter().enumerate() {
            let config = secure.as_ref().and_then(|s| s.peers.get(name));
            procs.push(launch.spawn_with_config(i, config.map(PathBuf::as_path))?);
        }
    }
    // The sim starts once our token is up: declare it when every peer is
    // up and linked to us, so the observation starts at step 0.
    let mut early = None;
    let token = wait_then_announce_linked(
        &session,
        &keys,
        &PEERS,
        procs.len(),
        "up",
        Duration::from_secs(60),
        || {
            early = exited(&mut procs);
            early.is_none()
        },
    );
    if let Some(e) = early {
        bail!(e);
    }
    let _token = token?;
    // The plant's simulated time, as far as the observer sees it.
    let progress_t = || {
        if status_only {
            observer.sim_health_t()
        } else {
            observer.last_t()
        }
    };
    let start = Instant::now();
    let mut last_t = -1.0;
    let mut last_progress = Instant::now();
    let mut line_at = Instant::now();
    // Watching the status only, the arm's pose is asked of the controller
    // (its newest EE state, which it answers while joint states come) twice
    // a second; the last answer is the run's final pose (the sim stops
    // stepping at `until`, the controller answering 50 ms later).
    let mut final_ee = None;
    let mut asked_at = Instant::now();
    let result = loop {
        std::thread::sleep(Duration::from_millis(50));
        if status_only && asked_at.elapsed() >= Duration::from_millis(500) {
            asked_at = Instant::now();
            let answer = dtp_peer::link::query::<EeState, EeState>(
                &session,
                &keys.ee_state(),
                None,
                Duration::from_millis(200),
            );
            if let Some(e) = answer.ok().and_then(|v| v.into_iter().next()) {
                final_ee = Some(e);
            }
        }
        // Ctrl-C / SIGTERM: stop the peers (in process groups of their own,
        // they did not get it) and close the recording, below.
        if o.interrupt
            .as_ref()
            .is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst))
        {
            break Err(anyhow::anyhow!(
                "interrupted at t = {:.3} s{}",
                progress_t(),
                if o.record.is_some() {
                    " (the recording is closed: `dtp report` makes the report of what ran)"
                } else {
                    ""
                }
            ));
        }
        if let Some(e) = exited(&mut procs) {
            break Err(anyhow::anyhow!(e));
        }
        let t = progress_t();
        let now_t = if o.lockstep {
            t
        } else {
            start.elapsed().as_secs_f64()
        };
        if t > last_t {
            last_t = t;
            last_progress = Instant::now();
        } else if last_progress.elapsed().as_secs_f64() > o.stall_timeout {
            break Err(anyhow::anyhow!(
                "simulated time stalled at {t:.3} s for {} s (see the logs in {})",
                o.stall_timeout,
                out.display()
            ));
        }
        if o.progress && line_at.elapsed() > Duration::from_millis(250) {
            line_at = Instant::now();
            let faults = observer
                .recording
                .lock()
                .map(|r| crate::status::fault_line(&r.health))
                .unwrap_or_default();
            eprint!(
                "\r  t = {now_t:6.2} / {:.2} s   wall {:6.1} s   {faults:<40}",
                o.until,
                start.elapsed().as_secs_f64()
            );
            let _ = std::io::stderr().flush();
        }
        if (o.lockstep && t >= o.until - 1e-9) || (!o.lockstep && now_t >= o.until) {
            break Ok(());
        }
    };
    if o.progress {
        eprintln!();
    }
    let wall_seconds = start.elapsed().as_secs_f64();
    if result.is_ok() {
        // Messages of the last instants travel on other links than the
        // joint state that ended the run: wait for them (lockstep), or a
        // moment (wall clock, where nothing marks the last one).
        if o.lockstep {
            let sched = dtp_interfaces::Schedule::new(&params.timing);
            let since = Instant::now();
            while since.elapsed() < Duration::from_secs(5)
                && !observer
                    .recording
                    .lock()
                    .is_ok_and(|r| r.complete_until(&sched, o.until))
            {
                std::thread::sleep(Duration::from_millis(10));
            }
        } else {
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    // Stop in reverse order: the plant first.
    let mut stopped = Vec::new();
    for p in procs.iter_mut().rev() {
        let s = p.stop(Duration::from_secs(3));
        stopped.push((p.name.clone(), s));
    }
    // Everything the peers sent has arrived by now: close the file.
    let record_stats = match recorder {
        Some(r) => Some(r.stop()?),
        None => None,
    };
    result?;
    for (name, s) in stopped {
        match s {
            Some(s) if s.success() => {}
            other => eprintln!("dtp up: {name} did not stop cleanly ({other:?})"),
        }
    }
    Ok(RunOutcome {
        recording: observer.snapshot(),
        wall_seconds,
        record_stats,
        final_ee,
    })
}
