//! The wall-clock machines in virtual time: the four peer machines built
//! for `TimeMode::Wall` (their watchdogs, holds and polls, as `dtp up
//! --realtime` runs them), driven in one thread by a virtual clock that
//! plays the shells' part — timers, deliveries with a latency, polls with
//! their timeouts — and injects what an overloaded host does to them: late
//! deliveries and stalls, of one machine or of all at once.
//!
//! A run is deterministic for its [`Conditions`] (a seed), so a fault seen
//! once on a loaded machine can be replayed and tested exactly: the test
//! names the seed. Nothing here reads a clock or does I/O.
//!
//! What it models, as the shells do it (`dtp_peer::shell`):
//! - each machine's timer ticks every [`Machine::tick_period`]; a tick more
//!   than one period late is followed at once by one more and the period
//!   restarts from there (the shell's "skip ticks");
//! - a published message reaches every other subscriber of its topic after
//!   a latency; a poll's query reaches the serving machine, its answer comes
//!   back, and `Polled` follows the last answer or the poll's timeout;
//! - a stalled machine (its thread not scheduled) handles nothing until the
//!   stall ends, then everything that arrived meanwhile in arrival order;
//! - the planner's run takes `planner_compute` s: its horizon is out then,
//!   and `after_tick` sees that time.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};

use dtp_interfaces::{Action, Event, Machine, Query, QueryId, Service, TimeMode};
use dtp_sim::peer::SimPeerConfig;

use crate::machines;
use crate::params::Params;
use crate::recording::{trace_from_realtime, Recording};
use crate::report::Trace;
use crate::runner::{answer_now, subscribers, RunError};
use crate::spec::Scenario;

/// What the host does to the machines; all times in seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    /// Seeds the latencies and stalls.
    pub seed: u64,
    /// Each delivery (message, query, answer) takes a latency drawn
    /// uniformly from this range.
    pub latency: [f64; 2],
    /// Stalls of one machine (drawn at random) per second, and the longest
    /// (each lasts uniformly up to it).
    pub stall_rate: f64,
    pub stall_max: f64,
    /// Stalls of every machine at once (the whole host) per second, and the
    /// longest.
    pub host_stall_rate: f64,
    pub host_stall_max: f64,
    /// Time one MPC run takes, from its tick's polls being over to its
    /// horizon being out.
    pub planner_compute: f64,
    /// Probability that a published message does not reach a subscriber
    /// (a congested link dropping it; the wall-clock peers publish with
    /// congestion control `drop`).
    pub drop: f64,
}

impl Default for Conditions {
    /// An unloaded host: 50–200 µs per delivery, no stalls, 1 ms per run.
    fn default() -> Self {
        Conditions {
            seed: 1,
            latency: [50e-6, 200e-6],
            stall_rate: 0.0,
            stall_max: 0.0,
            host_stall_rate: 0.0,
            host_stall_max: 0.0,
            planner_compute: 1e-3,
            drop: 0.0,
        }
    }
}

/// Time in the event queue: integer nanoseconds (exact ordering).
type Ns = u64;

fn ns(t: f64) -> Ns {
    (t.max(0.0) * 1e9).round() as Ns
}

fn s(t: Ns) -> f64 {
    t as f64 * 1e-9
}

/// What happens to a node at a time.
#[derive(Debug)]
enum Due {
    Event(Event),
    /// The node's timer.
    Tick,
    /// An answer to poll `u64` (`None`: answered empty).
    Answer(u64, Option<dtp_interfaces::Reply>),
    /// Poll `u64`'s timeout.
    PollTimeout(u64),
}

/// A poll in flight: who asked what, and the answers still to come.
struct OpenPoll {
    asker: usize,
    service: Service,
    waiting: usize,
}

/// A stall: of one node (`None`: all), from, to.
type Stall = (Option<usize>, Ns, Ns);

/// The machines on a virtual wall clock.
pub struct VirtualWall {
    nodes: Vec<Box<dyn Machine>>,
    subs: Vec<Vec<usize>>,
    queue: BinaryHeap<Reverse<(Ns, u64, usize)>>,
    due: HashMap<u64, Due>,
    seq: u64,
    /// Until when each node is stalled (or busy: the planner's runs).
    stalled_until: Vec<Ns>,
    /// Each node's next timer tick as scheduled.
    next_tick: Vec<Ns>,
    stalls: Vec<Stall>,
    next_stall: usize,
    /// Query id → poll id.
    queries: HashMap<QueryId, u64>,
    polls: HashMap<u64, OpenPoll>,
    next_id: u64,
    cond: Conditions,
    rng: u64,
    /// Index of the planner (its runs take `planner_compute`).
    planner: Option<usize>,
    /// Every message published.
    pub recording: Recording,
    /// Every log line: time, peer, text.
    pub log: Vec<(f64, &'static str, String)>,
    /// Stalls applied: node (`None`: all), start and end, s.
    pub stalls_applied: Vec<(Option<&'static str>, f64, f64)>,
}

impl VirtualWall {
    pub fn new(nodes: Vec<Box<dyn Machine>>, cond: Conditions) -> Self {
        let subs = subscribers(&nodes);
        let planner = nodes.iter().position(|n| n.name() == "planner");
        let n = nodes.len();
        VirtualWall {
            nodes,
            subs,
            queue: BinaryHeap::new(),
            due: HashMap::new(),
            seq: 0,
            stalled_until: vec![0; n],
            next_tick: vec![0; n],
            stalls: Vec::new(),
            next_stall: 0,
            queries: HashMap::new(),
            polls: HashMap::new(),
            next_id: 1,
            cond,
            rng: cond.seed ^ 0x5DEE_CE66_D1CE_4E5B,
            planner,
            recording: Recording::default(),
            log: Vec::new(),
            stalls_applied: Vec::new(),
        }
    }

    /// Uniform in [0, 1) (splitmix64).
    fn uniform(&mut self) -> f64 {
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    fn latency(&mut self) -> Ns {
        let [lo, hi] = self.cond.latency;
        ns(lo + (hi - lo) * self.uniform())
    }

    fn push(&mut self, t: Ns, node: usize, due: Due) {
        self.seq += 1;
        self.due.insert(self.seq, due);
        self.queue.push(Reverse((t, self.seq, node)));
    }

    fn new_id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    /// Runs the machines from `t = 0` until `stop` says so (asked at every
    /// event with the time, s, and the recording) or `until` s; the sim
    /// starts `sim_start` s after the others, as it waits for them.
    pub fn run(
        &mut self,
        until: f64,
        sim_start: f64,
        mut stop: impl FnMut(f64, &Recording) -> bool,
    ) {
        let end = ns(until);
        for i in 0..self.nodes.len() {
            let at = if self.nodes[i].name() == "sim" {
                ns(sim_start)
            } else {
                0
            };
            self.push(at, i, Due::Event(Event::Start));
            if let Some(p) = self.nodes[i].tick_period() {
                self.next_tick[i] = at + ns(p);
                self.push(at + ns(p), i, Due::Tick);
            }
        }
        self.draw_stalls(end);
        while let Some(Reverse((t, seq, i))) = self.queue.pop() {
            if t > end || stop(s(t), &self.recording) {
                break;
            }
            while let Some(&(who, from, to)) = self.stalls.get(self.next_stall) {
                if from > t {
                    break;
                }
                self.next_stall += 1;
                for (j, until) in self.stalled_until.iter_mut().enumerate() {
                    if who.is_none_or(|w| w == j) {
                        *until = (*until).max(to);
                    }
                }
                let name = who.map(|w| self.nodes[w].name());
                self.stalls_applied.push((name, s(from), s(to)));
            }
            if t < self.stalled_until[i] {
                // Handled once the stall is over, in arrival order.
                self.queue.push(Reverse((self.stalled_until[i], seq, i)));
                continue;
            }
            if let Some(due) = self.due.remove(&seq) {
                self.handle(t, i, due);
            }
        }
    }

    /// Draws the stalls of the run (Poisson arrivals at the given rates).
    fn draw_stalls(&mut self, end: Ns) {
        let n = self.nodes.len();
        let mut stalls = Vec::new();
        for (rate, max, host) in [
            (self.cond.stall_rate, self.cond.stall_max, false),
            (self.cond.host_stall_rate, self.cond.host_stall_max, true),
        ] {
            if rate <= 0.0 || max <= 0.0 {
                continue;
            }
            let mut t = 0.0;
            loop {
                t += -(1.0 - self.uniform()).ln() / rate;
                if ns(t) > end {
                    break;
                }
                let len = max * self.uniform();
                let who = (!host).then(|| ((self.uniform() * n as f64) as usize).min(n - 1));
                stalls.push((who, ns(t), ns(t + len)));
            }
        }
        stalls.sort_by_key(|s| s.1);
        self.stalls = stalls;
    }

    fn handle(&mut self, t: Ns, i: usize, due: Due) {
        match due {
            Due::Event(Event::Polled(service)) => self.polled(t, i, service),
            Due::Event(ev) => {
                let mut out = Vec::new();
                self.nodes[i].handle(s(t), ev, &mut out);
                self.perform(t, i, out);
            }
            Due::Tick => {
                let mut out = Vec::new();
                self.nodes[i].handle(s(t), Event::Tick, &mut out);
                self.perform(t, i, out);
                let mut out = Vec::new();
                self.nodes[i].after_tick(s(t), &mut out);
                self.perform(t, i, out);
                // The shell's pacing: one period on, or now when more than
                // one period late.
                let p = self.nodes[i].tick_period().map_or(0, ns);
                let mut next = self.next_tick[i] + p;
                if next < t && t - next > p {
                    next = t;
                }
                self.next_tick[i] = next;
                self.push(next.max(t), i, Due::Tick);
            }
            Due::Answer(poll, reply) => {
                let Some(p) = self.polls.get_mut(&poll) else {
                    return; // the poll timed out: a late answer is dropped
                };
                p.waiting = p.waiting.saturating_sub(1);
                let (done, service) = (p.waiting == 0, p.service);
                if let Some(r) = reply {
                    let mut out = Vec::new();
                    self.nodes[i].handle(s(t), Event::Answer(r), &mut out);
                    self.perform(t, i, out);
                }
                if done {
                    self.polls.remove(&poll);
                    self.polled(t, i, service);
                }
            }
            Due::PollTimeout(poll) => {
                if let Some(p) = self.polls.remove(&poll) {
                    self.polled(t, i, p.service);
                }
            }
        }
    }

    /// A poll is over: `Polled`, then `after_tick`. The planner's run takes
    /// `planner_compute`: its actions are out, and it handles anything
    /// else, only then.
    fn polled(&mut self, t: Ns, i: usize, service: Service) {
        let mut out = Vec::new();
        self.nodes[i].handle(s(t), Event::Polled(service), &mut out);
        let done = if Some(i) == self.planner {
            let done = t + ns(self.cond.planner_compute);
            self.stalled_until[i] = self.stalled_until[i].max(done);
            done
        } else {
            t
        };
        self.perform(done, i, out);
        let mut out = Vec::new();
        self.nodes[i].after_tick(s(done), &mut out);
        self.perform(done, i, out);
    }

    fn perform(&mut self, t: Ns, i: usize, out: Vec<Action>) {
        for a in out {
            match a {
                Action::Publish(m) => {
                    self.recording.record(&m);
                    let to: Vec<usize> = self.subs[m.topic().index()]
                        .iter()
                        .copied()
                        .filter(|&j| j != i)
                        .collect();
                    for j in to {
                        if self.cond.drop > 0.0 && self.uniform() < self.cond.drop {
                            continue;
                        }
                        let at = t + self.latency();
                        self.push(at, j, Due::Event(Event::Message(m.clone())));
                    }
                }
                Action::Poll { service, timeout } => {
                    let poll = self.new_id();
                    let servers: Vec<usize> = (0..self.nodes.len())
                        .filter(|&j| j != i && self.nodes[j].services().contains(&service))
                        .collect();
                    for &j in &servers {
                        let id = self.new_id();
                        self.queries.insert(id, poll);
                        let at = t + self.latency();
                        let query = Query::plain(service);
                        self.push(at, j, Due::Event(Event::Query { id, query }));
                    }
                    if servers.is_empty() {
                        let at = t + self.latency();
                        self.push(at, i, Due::Event(Event::Polled(service)));
                    } else {
                        self.polls.insert(
                            poll,
                            OpenPoll {
                                asker: i,
                                service,
                                waiting: servers.len(),
                            },
                        );
                        self.push(t + ns(timeout), i, Due::PollTimeout(poll));
                    }
                }
                Action::Ask(service) => {
                    // At start only: answered before the next event.
                    for j in 0..self.nodes.len() {
                        if j == i || !self.nodes[j].services().contains(&service) {
                            continue;
                        }
                        let id = self.new_id();
                        let (replies, rest) = answer_now(&mut *self.nodes[j], s(t), id, service);
                        self.perform(t, j, rest);
                        for r in replies {
                            let mut out = Vec::new();
                            self.nodes[i].handle(s(t), Event::Answer(r), &mut out);
                            self.perform(t, i, out);
                        }
                    }
                }
                Action::Reply { to, reply } => {
                    if let Some(poll) = self.queries.remove(&to) {
                        if let Some(asker) = self.polls.get(&poll).map(|p| p.asker) {
                            let at = t + self.latency();
                            self.push(at, asker, Due::Answer(poll, reply));
                        }
                    }
                }
                Action::Log { text, .. } => self.log.push((s(t), self.nodes[i].name(), text)),
                Action::Exit { .. } => {}
            }
        }
    }
}

/// The four machines on the wall-clock rules, with parameters `p`, the sim
/// running until `until`; in `dtp up`'s start order (planner, selector,
/// controller, sim).
pub fn wall_machines(p: &Params, until: f64) -> Result<Vec<Box<dyn Machine>>, RunError> {
    let wall = TimeMode::Wall;
    Ok(vec![
        Box::new(machines::planner(p, wall)?),
        Box::new(machines::selector(p, wall)?),
        Box::new(machines::controller(p, wall)?),
        Box::new(machines::sim(
            p,
            SimPeerConfig {
                mode: wall,
                until,
                ..SimPeerConfig::default()
            },
        )?),
    ])
}

/// A scenario's run on the virtual wall clock under `cond`, until the sim
/// reaches the scenario's run time (or twice that on the clock): its trace,
/// rebuilt as `dtp up --realtime` rebuilds it, and the runner (recording,
/// logs, stalls).
pub fn run(sc: &Scenario, cond: Conditions) -> Result<(Trace, VirtualWall), RunError> {
    run_with(sc, &sc.params(), cond)
}

/// [`run`] with other parameters than the scenario's (`dtp up --params`).
pub fn run_with(
    sc: &Scenario,
    p: &Params,
    cond: Conditions,
) -> Result<(Trace, VirtualWall), RunError> {
    sc.validate()?;
    let mut w = VirtualWall::new(wall_machines(p, sc.run_time)?, cond);
    let until = sc.run_time;
    w.run(2.0 * until + 1.0, 0.1, |_, rec| rec.last_t() >= until);
    let tr = trace_from_realtime(sc, &w.recording)?;
    Ok((tr, w))
}
