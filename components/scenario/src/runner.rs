//! The in-process runner: the peer machines wired together in one process
//! through an in-memory bus, in simulated-time lockstep. It is the same
//! machines `dtp up` runs as four zenoh peers, fed the same messages, so a
//! run here and a distributed lockstep run agree by construction (bit for
//! bit: `tests/zenoh_loopback.rs`).
//!
//! The bus is a transport of the one runtime (`dtp_runtime::Driver`): it
//! delivers every published message, in publication order, to every machine
//! subscribed to its topic, answers asks and polls at once from the machines
//! serving them, and records the traffic; the trace is rebuilt from that
//! recording exactly as `dtp up` rebuilds it from its observer's.

use std::collections::VecDeque;

use dtp_interfaces::{
    Event, Level, Machine, Msg, QueryId, Reply, Schedule, Service, TimeMode, Topic,
};
use dtp_runtime::{Driver, Transport};
use dtp_sim::peer::SimPeerConfig;

use crate::point_mass::{PointMass, PointMassMachine};
use crate::recording::{trace_from_lockstep, TraceError};
use crate::report::Trace;
use crate::spec::{PlantKind, Scenario, ScenarioError};
use dtp_interfaces::Recording;
use dtp_params::machines::{self, BuildError};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    #[error("scenario: {0}")]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error("trace: {0}")]
    Trace(#[from] TraceError),
}

/// A log line of a machine.
#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    pub peer: &'static str,
    pub level: Level,
    pub text: String,
}

/// Machines wired together in memory, each under its [`Driver`].
pub struct Bus {
    nodes: Vec<Driver<Box<dyn Machine>>>,
    /// Subscribers of each topic (by [`Topic::index`]), in node order.
    subs: Vec<Vec<usize>>,
    /// Published messages, in publication order.
    queue: VecDeque<Msg>,
    /// Every message published.
    pub recording: Recording,
    /// Every log line, in order.
    pub log: Vec<LogLine>,
    next_query: u64,
}

/// The bus as one machine's transport: publications queue up, polls wait
/// in `requests` until the machine's event is done (then they are answered
/// at once); simulated time comes from the messages, so the clock is 0.
struct BusIo<'a> {
    queue: &'a mut VecDeque<Msg>,
    recording: &'a mut Recording,
    log: &'a mut Vec<LogLine>,
    requests: Vec<Service>,
}

impl Transport for BusIo<'_> {
    fn now(&mut self) -> f64 {
        0.0
    }
    fn publish(&mut self, msg: Msg) {
        self.recording.record(&msg);
        self.queue.push_back(msg);
    }
    /// Queries are answered through `Driver::answer_now` alone.
    fn reply(&mut self, _to: QueryId, _reply: Option<Reply>) {}
    fn request(&mut self, service: Service, _timeout: f64) {
        self.requests.push(service);
    }
    fn log(&mut self, peer: &'static str, level: Level, text: String) {
        self.log.push(LogLine { peer, level, text });
    }
}

impl<'a> BusIo<'a> {
    fn new(
        queue: &'a mut VecDeque<Msg>,
        recording: &'a mut Recording,
        log: &'a mut Vec<LogLine>,
    ) -> Self {
        BusIo {
            queue,
            recording,
            log,
            requests: Vec::new(),
        }
    }
}

impl Bus {
    pub fn new(nodes: Vec<Box<dyn Machine>>) -> Self {
        Bus {
            subs: subscribers(&nodes),
            nodes: nodes.into_iter().map(Driver::new).collect(),
            queue: VecDeque::new(),
            recording: Recording::default(),
            log: Vec::new(),
            next_query: 1,
        }
    }

    /// Runs `f` on node `i`'s driver with the bus as its transport, then
    /// answers the polls it sent (at once: their answers, then `Polled`).
    fn with(&mut self, i: usize, f: impl FnOnce(&mut Driver<Box<dyn Machine>>, &mut BusIo)) {
        let mut io = BusIo::new(&mut self.queue, &mut self.recording, &mut self.log);
        f(&mut self.nodes[i], &mut io);
        let requests = io.requests;
        self.serve(i, requests);
    }

    /// Answers node `i`'s polls: their answers, then `Polled`.
    fn serve(&mut self, i: usize, requests: Vec<Service>) {
        for service in requests {
            self.answer(i, service);
            self.with(i, |d, io| d.polled(service, io));
        }
    }

    /// Asks every node serving `service` (other than `asker`) and hands the
    /// answers to `asker`.
    fn answer(&mut self, asker: usize, service: Service) {
        for j in 0..self.nodes.len() {
            if j == asker || !self.nodes[j].machine().services().contains(&service) {
                continue;
            }
            let id = self.next_query;
            self.next_query += 1;
            let mut replies = Vec::new();
            self.with(j, |d, io| replies = d.answer_now(id, service, io));
            for reply in replies {
                self.with(asker, |d, io| d.answer(reply, io));
            }
        }
    }

    /// Starts every node in order (each start's asks answered, then its
    /// barrier opened), then delivers messages until none is left;
    /// `on_joint` sees the time of every joint state. The bus never ticks:
    /// in lockstep a machine's timer only reports health and resends what
    /// a lost message would need, so the zenoh peers, which tick, equal
    /// this bus bit for bit (`tests/zenoh_loopback.rs`).
    pub fn run(&mut self, mut on_joint: impl FnMut(f64)) {
        for i in 0..self.nodes.len() {
            let mut asks = Vec::new();
            self.with(i, |d, io| asks = d.start(io));
            for service in asks {
                self.answer(i, service);
            }
            self.with(i, |d, io| d.open(io));
        }
        while let Some(m) = self.queue.pop_front() {
            if let Msg::JointState(js) = &m {
                on_joint(js.t);
            }
            // Copies for all but the last recipient, which takes the message
            // (the drivers drop their own echoes).
            let topic = m.topic().index();
            let to = std::mem::take(&mut self.subs[topic]);
            if let Some((&last, rest)) = to.split_last() {
                for &j in rest {
                    self.with(j, |d, io| d.input(Event::Message(m.clone()), io));
                }
                self.with(last, |d, io| d.input(Event::Message(m), io));
            }
            self.subs[topic] = to;
        }
    }
}

/// Subscribers of each topic (by [`Topic::index`]), in node order.
pub(crate) fn subscribers(nodes: &[Box<dyn Machine>]) -> Vec<Vec<usize>> {
    let mut subs = vec![Vec::new(); Topic::ALL.len()];
    for (i, n) in nodes.iter().enumerate() {
        for t in n.subscriptions() {
            subs[t.index()].push(i);
        }
    }
    subs
}

/// The machines of a scenario on `plant`, in `dtp up`'s start order.
pub fn scenario_machines(
    sc: &Scenario,
    plant: PlantKind,
) -> Result<Vec<Box<dyn Machine>>, RunError> {
    let p = sc.params();
    let lockstep = TimeMode::Sim;
    let planner = match plant {
        PlantKind::Arm => machines::planner(&p, lockstep)?,
        PlantKind::PointMass => machines::planner_without_arm(&p, lockstep)?,
    };
    let mut nodes: Vec<Box<dyn Machine>> = vec![
        Box::new(planner),
        Box::new(machines::selector(&p, lockstep)?),
    ];
    match plant {
        PlantKind::Arm => {
            nodes.push(Box::new(machines::controller(&p, lockstep)?));
            nodes.push(Box::new(machines::sim(
                &p,
                SimPeerConfig {
                    mode: lockstep,
                    until: sc.run_time,
                    ..SimPeerConfig::default()
                },
            )?));
        }
        PlantKind::PointMass => {
            let pm = PointMass::new(sc.point_mass, p.timing.dt, [0.0; 3], &sc.disturbances);
            nodes.push(Box::new(PointMassMachine::new(pm, &p.timing, sc.run_time)));
        }
    }
    Ok(nodes)
}

/// Runs a scenario in simulated time. `progress` is called about once per
/// simulated second with the current time.
pub fn run(
    sc: &Scenario,
    plant: PlantKind,
    mut progress: impl FnMut(f64),
) -> Result<Trace, RunError> {
    sc.validate()?;
    let mut bus = Bus::new(scenario_machines(sc, plant)?);
    let mut next = 0.0;
    bus.run(|t| {
        if t >= next {
            progress(t);
            next += 1.0;
        }
    });
    let sched = Schedule::new(&sc.params().timing);
    Ok(trace_from_lockstep(sc, plant, &sched, &bus.recording)?)
}
