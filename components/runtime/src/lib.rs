//! The one runtime of dtp: a [`Driver`] runs any peer [`Machine`] over a
//! [`Transport`], and a [`Pacer`] paces its timer. Every way dtp runs a
//! machine — the zenoh shell (`dtp_peer::shell`), the in-process bus
//! (`dtp_scenario::runner`) and the virtual wall clock
//! (`dtp_scenario::wall`) — is a transport under this driver, so the rules
//! below are written once and one process and four processes agree by
//! construction:
//!
//! - **early buffering**: whatever arrives before the start barrier is
//!   kept, in arrival order, and handled right after it;
//! - **the start barrier**: [`Driver::start`] hands the machine
//!   `Event::Start` and returns its `Ask`s; the transport answers each
//!   ([`Driver::answer`]) and then calls [`Driver::open`]; an `Ask` at any
//!   other time is refused with a warning;
//! - **polls**: `Action::Poll` goes to [`Transport::request`]; its answers
//!   come back through [`Driver::answer`], its end through
//!   [`Driver::polled`];
//! - **own echoes**: a machine never hears its own messages (a shared
//!   session hears local publications): [`Driver::is_own_echo`];
//! - **the manifest**: a machine publishes only on the topics, and asks or
//!   polls only the services, its [`Manifest`] declares;
//! - **stamping**: after a tick's or a poll's actions are performed, the
//!   machine is told the transport's time then (`Machine::after_tick`: the
//!   planner's computation time, eq. 15);
//! - **tick skipping**: [`Pacer`].
//!
//! No zenoh, no clock reads, no I/O: time comes from [`Transport::now`].

pub mod gate;

use std::collections::VecDeque;

use dtp_interfaces::{
    Action, Event, Level, Machine, Manifest, Msg, QueryId, Reply, Service, Topic,
};

/// What carries a machine's actions, and its clock.
pub trait Transport {
    /// The time now, s, on the machine's clock: read when an event is
    /// handed to the machine, and again once a tick's actions are performed.
    fn now(&mut self) -> f64;
    /// Publishes `msg` (on one of the machine's publications).
    fn publish(&mut self, msg: Msg);
    /// Answers query `to` (`None`: the query ends without an answer).
    fn reply(&mut self, to: QueryId, reply: Option<Reply>);
    /// Sends a poll of `service`: its answers go to [`Driver::answer`], then
    /// [`Driver::polled`] once every answer is in or `timeout` s passed.
    fn request(&mut self, service: Service, timeout: f64);
    /// A log line of the machine `peer`.
    fn log(&mut self, peer: &'static str, level: Level, text: String);
    /// The machine is done (exit `code`, printing `output`).
    fn exit(&mut self, _code: i32, _output: Option<String>) {}
}

/// A machine and what its runtime keeps for it.
pub struct Driver<M> {
    machine: M,
    /// The machine's manifest, read once: it is fixed at construction.
    manifest: Manifest,
    /// Events that came before the start barrier (`None` once passed).
    early: Option<VecDeque<Event>>,
    /// The action buffer, reused.
    out: Vec<Action>,
    exit: Option<i32>,
}

impl<M: Machine> Driver<M> {
    pub fn new(machine: M) -> Self {
        Driver {
            manifest: machine.manifest(),
            machine,
            early: Some(VecDeque::new()),
            out: Vec::with_capacity(64),
            exit: None,
        }
    }

    pub fn machine(&self) -> &M {
        &self.machine
    }

    /// The code of the machine's `Exit`, once it asked for one.
    pub fn exited(&self) -> Option<i32> {
        self.exit
    }

    /// Whether the start barrier is passed.
    pub fn is_open(&self) -> bool {
        self.early.is_none()
    }

    /// Whether `m`, heard by this machine, is its own publication: a topic
    /// has one publisher, so any message on a topic the machine publishes
    /// is its own, except health, which every peer publishes under its name.
    pub fn is_own_echo(&self, m: &Msg) -> bool {
        match m {
            Msg::Health(h) => h.peer == self.manifest.peer.name(),
            m => self.manifest.publishes.contains(&m.topic()),
        }
    }

    /// An event from the transport: a message, a query, or a malformed
    /// payload. Own echoes are dropped; before the start barrier the event
    /// is kept, in arrival order.
    pub fn input(&mut self, ev: Event, io: &mut impl Transport) {
        if let Event::Message(m) = &ev {
            if self.is_own_echo(m) {
                return;
            }
        }
        match &mut self.early {
            Some(early) => early.push_back(ev),
            None => self.run(ev, io),
        }
    }

    /// `Event::Start`: performs its actions but its `Ask`s, which it
    /// returns, in order, for the transport to answer before [`Driver::open`].
    pub fn start(&mut self, io: &mut impl Transport) -> Vec<Service> {
        let now = io.now();
        let mut out = std::mem::take(&mut self.out);
        self.machine.handle(now, Event::Start, &mut out);
        let mut asks = Vec::new();
        let (declared, name) = (self.manifest.asks, self.manifest.peer.name());
        out.retain(|a| match a {
            Action::Ask(s) => {
                asks.push(*s);
                false
            }
            _ => true,
        });
        asks.retain(|s| {
            let ok = declared.contains(s);
            if !ok {
                io.log(
                    name,
                    Level::Warn,
                    format!("ask for {s:?} ignored (not in its manifest)"),
                );
            }
            ok
        });
        self.perform(&mut out, io);
        self.out = out;
        asks
    }

    /// Query `id` for `service`, answered now (an in-process transport's
    /// ask): the replies to it; the machine's other actions go to `io`. A
    /// machine not yet started keeps the query and answers nothing now.
    pub fn answer_now(
        &mut self,
        id: QueryId,
        service: Service,
        io: &mut impl Transport,
    ) -> Vec<Reply> {
        let mut capture = Capture {
            inner: io,
            id,
            replies: Vec::new(),
        };
        let query = dtp_interfaces::Query::plain(service);
        self.input(Event::Query { id, query }, &mut capture);
        capture.replies
    }

    /// An answer to one of the start's asks or to a poll.
    pub fn answer(&mut self, reply: Reply, io: &mut impl Transport) {
        self.run(Event::Answer(reply), io);
    }

    /// The start barrier: the events kept until now are handled, in order.
    pub fn open(&mut self, io: &mut impl Transport) {
        if let Some(early) = self.early.take() {
            for ev in early {
                self.run(ev, io);
            }
        }
    }

    /// The timer: `Event::Tick`, then the stamp.
    pub fn tick(&mut self, io: &mut impl Transport) {
        self.stamped(Event::Tick, io);
    }

    /// A poll is over: `Event::Polled`, then the stamp.
    pub fn polled(&mut self, service: Service, io: &mut impl Transport) {
        self.stamped(Event::Polled(service), io);
    }

    fn stamped(&mut self, ev: Event, io: &mut impl Transport) {
        self.run(ev, io);
        let now = io.now();
        let mut out = std::mem::take(&mut self.out);
        self.machine.after_tick(now, &mut out);
        self.perform(&mut out, io);
        self.out = out;
    }

    fn run(&mut self, ev: Event, io: &mut impl Transport) {
        let now = io.now();
        let mut out = std::mem::take(&mut self.out);
        self.machine.handle(now, ev, &mut out);
        self.perform(&mut out, io);
        self.out = out;
    }

    /// Performs and drains `out`, in order.
    fn perform(&mut self, out: &mut Vec<Action>, io: &mut impl Transport) {
        let name = self.manifest.peer.name();
        for a in out.drain(..) {
            match a {
                Action::Publish(m) if self.publishes(m.topic()) => io.publish(m),
                Action::Publish(m) => io.log(
                    name,
                    Level::Warn,
                    format!("no publisher for {:?} (not in its publications)", m.topic()),
                ),
                Action::Reply { to, reply } => io.reply(to, reply),
                Action::Ask(s) => io.log(
                    name,
                    Level::Warn,
                    format!("ask for {s:?} outside start ignored"),
                ),
                Action::Poll { service, timeout } if self.asks(service) => {
                    io.request(service, timeout)
                }
                Action::Poll { service, .. } => io.log(
                    name,
                    Level::Warn,
                    format!("poll of {service:?} ignored (not in its manifest)"),
                ),
                Action::Log { level, text } => io.log(name, level, text),
                Action::Exit { code, output } => {
                    self.exit = Some(code);
                    io.exit(code, output);
                }
            }
        }
    }

    fn publishes(&self, t: Topic) -> bool {
        self.manifest.publishes.contains(&t)
    }

    fn asks(&self, s: Service) -> bool {
        self.manifest.asks.contains(&s)
    }
}

/// A transport that keeps the replies to one query and passes the rest on.
struct Capture<'a, T> {
    inner: &'a mut T,
    id: QueryId,
    replies: Vec<Reply>,
}

impl<T: Transport> Transport for Capture<'_, T> {
    fn now(&mut self) -> f64 {
        self.inner.now()
    }
    fn publish(&mut self, msg: Msg) {
        self.inner.publish(msg)
    }
    fn reply(&mut self, to: QueryId, reply: Option<Reply>) {
        if to == self.id {
            self.replies.extend(reply);
        } else {
            self.inner.reply(to, reply)
        }
    }
    fn request(&mut self, service: Service, timeout: f64) {
        self.inner.request(service, timeout)
    }
    fn log(&mut self, peer: &'static str, level: Level, text: String) {
        self.inner.log(peer, level, text)
    }
    fn exit(&mut self, code: i32, output: Option<String>) {
        self.inner.exit(code, output)
    }
}

/// A machine's timer: absolute deadlines, one period apart; a tick more
/// than one period late is followed at once by the next, and the period
/// restarts from there (ticks are skipped, never bunched up). Integer
/// nanoseconds on any clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pacer {
    period: u64,
    next: u64,
}

impl Pacer {
    /// The first tick is due at `start`.
    pub fn new(start: u64, period: u64) -> Self {
        Pacer {
            period,
            next: start,
        }
    }

    /// When the next tick is due.
    pub fn due(&self) -> u64 {
        self.next
    }

    /// A tick was handled at `now`: when the next one is due (never before
    /// `now`).
    pub fn ticked(&mut self, now: u64) -> u64 {
        self.next += self.period;
        if now > self.next && now - self.next > self.period {
            self.next = now;
        }
        self.next.max(now)
    }
}

/// Seconds to the [`Pacer`]'s nanoseconds.
pub fn ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

#[cfg(test)]
mod tests;
