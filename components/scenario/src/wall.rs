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
//! Each machine runs under the one runtime's driver (`dtp_runtime`), as in
//! the zenoh shell; what this transport models is the host and the network:
//! - each machine's timer ticks every [`Machine::tick_period`], paced by
//!   the runtime's [`Pacer`] as the shell paces it;
//! - a published message reaches every other subscriber of its topic after
//!   a latency (more on a slow [`Link`], unless lost); a poll's query reaches the serving machine, its answer comes
//!   back, and `Polled` follows the last answer or the poll's timeout;
//! - a stalled machine (its thread not scheduled) handles nothing until the
//!   stall ends, then everything that arrived meanwhile in arrival order;
//! - the planner's run takes `planner_compute` s: its horizon is out then,
//!   and `after_tick` sees that time.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};

use dtp_interfaces::{Event, Machine, Msg, PeerId, Query, QueryId, Recording, Service, TimeMode};
use dtp_runtime::{ns, Driver, Pacer, Transport};
use dtp_sim::peer::SimPeerConfig;

use crate::recording::trace_from_realtime;
use crate::report::Trace;
use crate::runner::{subscribers, RunError};
use crate::spec::Scenario;
use dtp_params::machines;
use dtp_params::Params;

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
    /// A slow or lossy link between two machines.
    pub link: Option<Link>,
}

/// Extra one-way delay, and loss, on the deliveries between two machines
/// (both ways; a proxy or a bad cable between their hosts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    /// The two machines' names.
    pub between: [&'static str; 2],
    /// Added to every delivery's latency, s.
    pub delay: f64,
    /// Probability that a published message is lost.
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
            link: None,
        }
    }
}

/// Time in the event queue: integer nanoseconds (exact ordering).
type Ns = u64;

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

/// The network and the host: the event queue, deliveries with their
/// latencies and drops, polls in flight.
struct Net {
    queue: BinaryHeap<Reverse<(Ns, u64, usize)>>,
    due: HashMap<u64, Due>,
    seq: u64,
    /// Subscribers of each topic, and the services of each node.
    subs: Vec<Vec<usize>>,
    services: Vec<&'static [Service]>,
    /// Query id → poll id.
    queries: HashMap<QueryId, u64>,
    polls: HashMap<u64, OpenPoll>,
    next_id: u64,
    cond: Conditions,
    rng: u64,
    /// Each node's machine name.
    names: Vec<&'static str>,
}

impl Net {
    /// Uniform in [0, 1) (splitmix64).
    fn uniform(&mut self) -> f64 {
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The latency of one delivery from node `a` to node `b`.
    fn latency(&mut self, a: usize, b: usize) -> Ns {
        let [lo, hi] = self.cond.latency;
        ns(lo + (hi - lo) * self.uniform() + self.link(a, b).map_or(0.0, |l| l.delay))
    }

    /// Whether a message from `a` to `b` is lost.
    fn lost(&mut self, a: usize, b: usize) -> bool {
        let p = self.cond.drop.max(self.link(a, b).map_or(0.0, |l| l.drop));
        p > 0.0 && self.uniform() < p
    }

    /// The link between nodes `a` and `b`, if it is the conditions' one.
    fn link(&self, a: usize, b: usize) -> Option<Link> {
        self.cond.link.filter(|l| {
            let [x, y] = l.between;
            let (na, nb) = (self.names[a], self.names[b]);
            (na == x && nb == y) || (na == y && nb == x)
        })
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
}

/// The virtual wall clock as node `node`'s transport: the event is handled
/// at `now`, its actions performed at `then` (later for the planner's run).
struct WallIo<'a> {
    net: &'a mut Net,
    recording: &'a mut Recording,
    log: &'a mut Vec<(f64, &'static str, String)>,
    node: usize,
    now: Ns,
    then: Ns,
}

impl Transport for WallIo<'_> {
    /// `now` at the first reading (the event), `then` after.
    fn now(&mut self) -> f64 {
        let t = self.now;
        self.now = self.then;
        s(t)
    }
    fn publish(&mut self, m: Msg) {
        self.recording.record(&m);
        // Not back to the sender's own session (zenoh's `Locality::Remote`).
        let to = std::mem::take(&mut self.net.subs[m.topic().index()]);
        for &j in to.iter().filter(|&&j| j != self.node) {
            if self.net.lost(self.node, j) {
                continue;
            }
            let at = self.then + self.net.latency(self.node, j);
            self.net.push(at, j, Due::Event(Event::Message(m.clone())));
        }
        self.net.subs[m.topic().index()] = to;
    }
    fn reply(&mut self, to: QueryId, reply: Option<dtp_interfaces::Reply>) {
        if let Some(poll) = self.net.queries.remove(&to) {
            if let Some(asker) = self.net.polls.get(&poll).map(|p| p.asker) {
                let at = self.then + self.net.latency(self.node, asker);
                self.net.push(at, asker, Due::Answer(poll, reply));
            }
        }
    }
    fn request(&mut self, service: Service, timeout: f64) {
        let (i, t) = (self.node, self.then);
        let net = &mut *self.net;
        let poll = net.new_id();
        let servers: Vec<usize> = (0..net.services.len())
            .filter(|&j| j != i && net.services[j].contains(&service))
            .collect();
        for &j in &servers {
            let id = net.new_id();
            net.queries.insert(id, poll);
            let at = t + net.latency(i, j);
            let query = Query::plain(service);
            net.push(at, j, Due::Event(Event::Query { id, query }));
        }
        if servers.is_empty() {
            let at = t + net.latency(i, i);
            net.push(at, i, Due::Event(Event::Polled(service)));
        } else {
            net.polls.insert(
                poll,
                OpenPoll {
                    asker: i,
                    service,
                    waiting: servers.len(),
                },
            );
            net.push(t + ns(timeout), i, Due::PollTimeout(poll));
        }
    }
    fn log(&mut self, peer: &'static str, _level: dtp_interfaces::Level, text: String) {
        self.log.push((s(self.then), peer, text));
    }
}

/// The machines on a virtual wall clock, each under its [`Driver`].
pub struct VirtualWall {
    nodes: Vec<Driver<Box<dyn Machine>>>,
    /// Each node's timer.
    pacers: Vec<Option<Pacer>>,
    net: Net,
    /// Until when each node is stalled (or busy: the planner's runs).
    stalled_until: Vec<Ns>,
    stalls: Vec<Stall>,
    next_stall: usize,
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
        let planner = nodes
            .iter()
            .position(|n| n.manifest().peer == PeerId::Planner);
        let n = nodes.len();
        VirtualWall {
            net: Net {
                queue: BinaryHeap::new(),
                due: HashMap::new(),
                seq: 0,
                subs: subscribers(&nodes),
                services: nodes.iter().map(|n| n.services()).collect(),
                queries: HashMap::new(),
                polls: HashMap::new(),
                next_id: 1,
                cond,
                rng: cond.seed ^ 0x5DEE_CE66_D1CE_4E5B,
                names: nodes.iter().map(|n| n.name()).collect(),
            },
            nodes: nodes.into_iter().map(Driver::new).collect(),
            pacers: vec![None; n],
            stalled_until: vec![0; n],
            stalls: Vec::new(),
            next_stall: 0,
            planner,
            recording: Recording::default(),
            log: Vec::new(),
            stalls_applied: Vec::new(),
        }
    }

    /// Runs `f` on node `i`'s driver, handled at `now`, its actions
    /// performed at `then`.
    fn with<R>(
        &mut self,
        i: usize,
        now: Ns,
        then: Ns,
        f: impl FnOnce(&mut Driver<Box<dyn Machine>>, &mut WallIo) -> R,
    ) -> R {
        let mut io = WallIo {
            net: &mut self.net,
            recording: &mut self.recording,
            log: &mut self.log,
            node: i,
            now,
            then,
        };
        f(&mut self.nodes[i], &mut io)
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
            let at = if self.nodes[i].machine().manifest().peer == PeerId::Sim {
                ns(sim_start)
            } else {
                0
            };
            self.net.push(at, i, Due::Event(Event::Start));
            if let Some(p) = self.nodes[i].machine().tick_period() {
                // The first tick right after the start, as in the shell.
                let pacer = Pacer::new(at, ns(p));
                self.net.push(pacer.due(), i, Due::Tick);
                self.pacers[i] = Some(pacer);
            }
        }
        self.draw_stalls(end);
        while let Some(Reverse((t, seq, i))) = self.net.queue.pop() {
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
                let name = who.map(|w| self.nodes[w].machine().name());
                self.stalls_applied.push((name, s(from), s(to)));
            }
            if t < self.stalled_until[i] {
                // Handled once the stall is over, in arrival order.
                self.net
                    .queue
                    .push(Reverse((self.stalled_until[i], seq, i)));
                continue;
            }
            if let Some(due) = self.net.due.remove(&seq) {
                self.handle(t, i, due);
            }
        }
    }

    /// Draws the stalls of the run (Poisson arrivals at the given rates).
    fn draw_stalls(&mut self, end: Ns) {
        let n = self.nodes.len();
        let cond = self.net.cond;
        let mut stalls = Vec::new();
        for (rate, max, host) in [
            (cond.stall_rate, cond.stall_max, false),
            (cond.host_stall_rate, cond.host_stall_max, true),
        ] {
            if rate <= 0.0 || max <= 0.0 {
                continue;
            }
            let mut t = 0.0;
            loop {
                t += -(1.0 - self.net.uniform()).ln() / rate;
                if ns(t) > end {
                    break;
                }
                let len = max * self.net.uniform();
                let who = (!host).then(|| ((self.net.uniform() * n as f64) as usize).min(n - 1));
                stalls.push((who, ns(t), ns(t + len)));
            }
        }
        stalls.sort_by_key(|s| s.1);
        self.stalls = stalls;
    }

    fn handle(&mut self, t: Ns, i: usize, due: Due) {
        match due {
            Due::Event(Event::Polled(service)) => self.polled(t, i, service),
            Due::Event(Event::Start) => {
                let asks = self.with(i, t, t, |d, io| d.start(io));
                // Answered before anything else reaches the machine.
                for service in asks {
                    for j in 0..self.nodes.len() {
                        if j == i || !self.nodes[j].machine().services().contains(&service) {
                            continue;
                        }
                        let id = self.net.new_id();
                        let replies = self.with(j, t, t, |d, io| d.answer_now(id, service, io));
                        for r in replies {
                            self.with(i, t, t, |d, io| d.answer(r, io));
                        }
                    }
                }
                self.with(i, t, t, |d, io| d.open(io));
            }
            Due::Event(ev) => self.with(i, t, t, |d, io| d.input(ev, io)),
            Due::Tick => {
                self.with(i, t, t, |d, io| d.tick(io));
                if let Some(pacer) = &mut self.pacers[i] {
                    let next = pacer.ticked(t);
                    self.net.push(next, i, Due::Tick);
                }
            }
            Due::Answer(poll, reply) => {
                let Some(p) = self.net.polls.get_mut(&poll) else {
                    return; // the poll timed out: a late answer is dropped
                };
                p.waiting = p.waiting.saturating_sub(1);
                let (done, service) = (p.waiting == 0, p.service);
                if let Some(r) = reply {
                    self.with(i, t, t, |d, io| d.answer(r, io));
                }
                if done {
                    self.net.polls.remove(&poll);
                    self.polled(t, i, service);
                }
            }
            Due::PollTimeout(poll) => {
                if let Some(p) = self.net.polls.remove(&poll) {
                    self.polled(t, i, p.service);
                }
            }
        }
    }

    /// A poll is over: `Polled`, then the stamp. The planner's run takes
    /// `planner_compute`: its actions are out, and it handles anything
    /// else, only then.
    fn polled(&mut self, t: Ns, i: usize, service: Service) {
        let done = if Some(i) == self.planner {
            let done = t + ns(self.net.cond.planner_compute);
            self.stalled_until[i] = self.stalled_until[i].max(done);
            done
        } else {
            t
        };
        self.with(i, t, done, |d, io| d.polled(service, io));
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
