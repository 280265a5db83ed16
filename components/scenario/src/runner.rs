//! The in-process runner: the peer machines wired together in one process
//! through an in-memory bus, in simulated-time lockstep. It is the same
//! machines `dtp up` runs as four zenoh peers, fed the same messages, so a
//! run here and a distributed lockstep run agree by construction (bit for
//! bit: `tests/zenoh_loopback.rs`).
//!
//! The bus delivers every published message, in publication order, to every
//! machine subscribed to its topic, answers `Ask`s from the machine serving
//! the query, and records the traffic; the trace is rebuilt from that
//! recording exactly as `dtp up` rebuilds it from its observer's.

use std::collections::VecDeque;

use dtp_interfaces::{Action, Event, Level, Machine, Msg, Reply, Schedule, TimeMode, Topic};
use dtp_sim::peer::SimPeerConfig;

use crate::machines::{self, BuildError};
use crate::point_mass::{PointMass, PointMassMachine};
use crate::recording::{trace_from_lockstep, Recording, TraceError};
use crate::report::Trace;
use crate::spec::{PlantKind, Scenario, ScenarioError};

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

/// Machines wired together in memory.
pub struct Bus {
    nodes: Vec<Box<dyn Machine>>,
    /// Subscribers of each topic (by [`Topic::index`]), in node order.
    subs: Vec<Vec<usize>>,
    /// Published messages and who published them.
    queue: VecDeque<(usize, Msg)>,
    /// Every message published.
    pub recording: Recording,
    /// Every log line, in order.
    pub log: Vec<LogLine>,
    next_query: u64,
    /// Emptied action buffers, reused (a delivery inside a delivery takes
    /// another), and the recipients of the message being delivered.
    spare: Vec<Vec<Action>>,
    to: Vec<usize>,
}

impl Bus {
    pub fn new(nodes: Vec<Box<dyn Machine>>) -> Self {
        Bus {
            subs: subscribers(&nodes),
            nodes,
            queue: VecDeque::new(),
            recording: Recording::default(),
            log: Vec::new(),
            next_query: 1,
            spare: Vec::new(),
            to: Vec::new(),
        }
    }

    /// Delivers `ev` to node `i` and performs its actions.
    fn deliver(&mut self, i: usize, ev: Event) {
        let mut out = self.spare.pop().unwrap_or_default();
        self.nodes[i].handle(0.0, ev, &mut out);
        self.perform(i, &mut out);
        self.spare.push(out);
    }

    fn perform(&mut self, i: usize, out: &mut Vec<Action>) {
        for a in out.drain(..) {
            match a {
                Action::Publish(m) => {
                    self.recording.record(&m);
                    self.queue.push_back((i, m));
                }
                // Answered at once here (no machine polls in lockstep, but a
                // poll would end with its `Polled`).
                Action::Ask(service) | Action::Poll { service, .. } => {
                    for reply in self.ask(i, service) {
                        self.deliver(i, Event::Answer(reply));
                    }
                    if matches!(a, Action::Poll { .. }) {
                        self.deliver(i, Event::Polled(service));
                    }
                }
                Action::Log { level, text } => self.log.push(LogLine {
                    peer: self.nodes[i].name(),
                    level,
                    text,
                }),
                // Queries only come from Ask here; nobody exits in-process.
                Action::Reply { .. } | Action::Exit { .. } => {}
            }
        }
    }

    /// The answers of every node serving `service` (other than `asker`).
    fn ask(&mut self, asker: usize, service: dtp_interfaces::Service) -> Vec<Reply> {
        let mut replies = Vec::new();
        for j in 0..self.nodes.len() {
            if j == asker || !self.nodes[j].services().contains(&service) {
                continue;
            }
            let id = self.next_query;
            self.next_query += 1;
            let (reply, mut rest) = answer_now(&mut *self.nodes[j], 0.0, id, service);
            replies.extend(reply);
            self.perform(j, &mut rest);
        }
        replies
    }

    /// Starts every node in order, then delivers messages until none is
    /// left; `on_joint` sees the time of every joint state.
    pub fn run(&mut self, mut on_joint: impl FnMut(f64)) {
        for i in 0..self.nodes.len() {
            self.deliver(i, Event::Start);
        }
        while let Some((from, m)) = self.queue.pop_front() {
            if let Msg::JointState(js) = &m {
                on_joint(js.t);
            }
            // As on zenoh: a machine never hears its own messages.
            let mut to = std::mem::take(&mut self.to);
            to.clear();
            to.extend(self.subs[m.topic().index()].iter().filter(|j| **j != from));
            // Copies for all but the last recipient, which takes the message.
            if let Some((&last, rest)) = to.split_last() {
                for &j in rest {
                    self.deliver(j, Event::Message(m.clone()));
                }
                self.deliver(last, Event::Message(m));
            }
            self.to = to;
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

/// Query `id` for `service` handled by `node` at `t`: its replies to it,
/// and the other actions it took meanwhile (for the caller to perform).
pub(crate) fn answer_now(
    node: &mut dyn Machine,
    t: f64,
    id: u64,
    service: dtp_interfaces::Service,
) -> (Vec<Reply>, Vec<Action>) {
    let mut out = Vec::new();
    let query = dtp_interfaces::Query::plain(service);
    node.handle(t, Event::Query { id, query }, &mut out);
    let mut replies = Vec::new();
    let mut rest = Vec::with_capacity(out.len());
    for a in out {
        match a {
            Action::Reply { to, reply } if to == id => replies.extend(reply),
            other => rest.push(other),
        }
    }
    (replies, rest)
}

/// The machines of a scenario on `plant`, in `dtp up`'s start order.
pub fn scenario_machines(
    sc: &Scenario,
    plant: PlantKind,
) -> Result<Vec<Box<dyn Machine>>, RunError> {
    let p = sc.params();
    let lockstep = TimeMode::Sim;
    let mut nodes: Vec<Box<dyn Machine>> = vec![
        Box::new(machines::planner(&p, lockstep)?),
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
