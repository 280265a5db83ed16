//! Zenoh as a transport of the one runtime (`dtp_runtime::Driver`): the
//! loop of every peer, which feeds its [`Machine`] from zenoh and performs
//! its actions on zenoh. Nothing here decides anything about planning,
//! selecting, controlling or simulating; the rules every transport shares
//! (early buffering, the start barrier, own echoes, tick pacing) are the
//! driver's.
//!
//! Start-up, in order: publishers; subscribers and queryables (events that
//! arrive before the machine has started are kept, in order); the liveliness
//! token `…/ready/<peer>`; for a peer with `wait_for`, the wait until those
//! peers are alive and linked; then `Event::Start`, whose `Ask`s are answered
//! by `get`s on the services (before any other event is delivered); then the
//! kept events. After that, messages and queries are handled in zenoh's
//! callbacks (the fastest path: no thread hop on the 1 kHz loop), timer
//! ticks in this thread, with absolute deadlines, and `Poll`s in a poller
//! thread of their own (the `get`s of the polls queued together go out
//! together; their answers, then `Event::Polled`, are handled as they come
//! back). Every event is handled, and its actions performed in order, before
//! the next one, by one thread at a time: the machine sits behind a gate
//! ([`dtp_runtime::gate`]), where an event that comes meanwhile waits for the
//! holder, so a callback never blocks on a machine and peers sharing one
//! session (`dtp arm`) hand messages to each other without deadlock.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

use dtp_interfaces::{
    codec, Event, Goal, Keys, Level, Machine, Msg, Query, QueryId, Reply, Service, Topic,
};
use dtp_runtime::gate::{Gated, Inputs};
use dtp_runtime::{ns, Driver, Pacer, Transport};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Locality;
use zenoh::Wait;

use crate::link::{decode_sample, peers_alive, publisher, put, ready_token};
use crate::{PeerError, TimeMode};

/// The shell's clock (`now` of every event): the active wall clock in real
/// time, a monotonic clock from start-up in lockstep (timers only).
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    mode: TimeMode,
    epoch: f64,
    origin: Instant,
}

impl Clock {
    pub fn new(mode: TimeMode, epoch: f64) -> Self {
        Clock {
            mode,
            epoch,
            origin: Instant::now(),
        }
    }

    pub fn now(&self) -> f64 {
        match self.mode {
            TimeMode::Wall => crate::wall_now(self.epoch),
            TimeMode::Sim => self.origin.elapsed().as_secs_f64(),
        }
    }
}

/// Set when the peer must stop (stdin closed, or the machine exited).
#[derive(Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    /// A stop flag; with `exit_on_stdin_close` it is set when standard
    /// input closes (`dtp up` holds its peers' stdin).
    pub fn new(exit_on_stdin_close: bool) -> Self {
        let s = Stop::default();
        if exit_on_stdin_close {
            let s2 = s.clone();
            std::thread::spawn(move || {
                use std::io::Read;
                let mut buf = [0u8; 64];
                let mut stdin = std::io::stdin();
                while matches!(stdin.read(&mut buf), Ok(n) if n > 0) {}
                s2.set();
            });
        }
        s
    }
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// How a shell runs besides its machine.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Peers whose liveliness tokens must be up (and linked) before
    /// `Event::Start` (the lockstep sim waits for everyone it steps with);
    /// `a+b` names peers that share one session (one `dtp arm`: one link).
    pub wait_for: Vec<String>,
    /// How long `Ask`s wait for answers.
    pub ask_timeout: Option<Duration>,
    /// Before its `Ask`s, wait up to this long for this peer's liveliness
    /// token (the one that answers them): a restarted selector under
    /// `--secure` is dialled by the planner, which takes a moment to find
    /// it back, and a query before that finds no one.
    pub ask_owner: Option<(&'static str, Duration)>,
    /// The other peers on this zenoh session (`dtp arm`): this one hears
    /// their publications (a subscriber takes local samples too, never its
    /// own health), and needs no link to those of them it waits for.
    pub shared_with: Vec<String>,
    /// Told once its publishers, subscribers, queryables and liveliness
    /// token are declared (`dtp arm` starts the next shell then: zenoh
    /// 1.10 logged "Declare keyexpr interest with unknown scope" for
    /// declarations made on one session from several threads at once).
    pub declared: Option<std::sync::mpsc::SyncSender<()>>,
}

/// Everything that reaches the machine from zenoh, in arrival order.
enum Input {
    /// A message (or a sample that did not decode).
    Event(Event),
    /// A query on one of its services, with the zenoh query to reply on.
    Query(zenoh::query::Query, Query),
}

/// The machine behind its gate ([`dtp_runtime::gate`]).
type Shared<M> = Gated<Core<M>>;

/// The machine under its driver, and zenoh as its transport.
struct Core<M> {
    driver: Driver<M>,
    io: ZenohIo,
}

/// What the driver's actions need: the publishers, the queries waiting for
/// a reply, the clock, the poller.
struct ZenohIo {
    publishers: HashMap<Topic, zenoh::pubsub::Publisher<'static>>,
    queries: HashMap<QueryId, zenoh::query::Query>,
    next_query: QueryId,
    clock: Clock,
    /// To the poller thread: the polls to send.
    polls: mpsc::Sender<(Service, Duration)>,
}

impl Transport for ZenohIo {
    fn now(&mut self) -> f64 {
        self.clock.now()
    }
    fn publish(&mut self, m: Msg) {
        if let Some(p) = self.publishers.get(&m.topic()) {
            put(p, &m);
        }
    }
    fn reply(&mut self, to: QueryId, reply: Option<Reply>) {
        if let (Some(q), Some(r)) = (self.queries.remove(&to), reply) {
            send_reply(&q, &r);
        }
    }
    fn request(&mut self, service: Service, timeout: f64) {
        let t = Duration::from_secs_f64(timeout.clamp(0.0, 60.0));
        if self.polls.send((service, t)).is_err() {
            tracing::warn!("poll of {service:?} after the poller ended")
        }
    }
    fn log(&mut self, peer: &'static str, level: Level, text: String) {
        match level {
            Level::Info => tracing::info!("{peer}: {text}"),
            Level::Warn => tracing::warn!("{peer}: {text}"),
        }
    }
    fn exit(&mut self, _code: i32, output: Option<String>) {
        if let Some(line) = output {
            println!("{line}");
        }
    }
}

impl<M: Machine> Inputs for Core<M> {
    type Input = Input;
    fn input(&mut self, input: Input) {
        match input {
            Input::Event(e) => self.driver.input(e, &mut self.io),
            Input::Query(q, query) => {
                let id = self.io.next_query;
                self.io.next_query += 1;
                self.io.queries.insert(id, q);
                self.driver.input(Event::Query { id, query }, &mut self.io);
            }
        }
    }
}

fn send_reply(q: &zenoh::query::Query, r: &Reply) {
    let bytes = match r {
        Reply::Goal(m) => codec::encode(m),
        Reply::Horizon(m) => codec::encode(m),
        Reply::Lock(m) => codec::encode(m),
        Reply::ActiveGoal(m) => codec::encode(m),
        Reply::Ee(m) => codec::encode(m),
    };
    match bytes {
        Ok(b) => {
            if let Err(e) = q
                .reply(q.key_expr().clone(), b)
                .encoding(Encoding::APPLICATION_JSON)
                .wait()
            {
                tracing::warn!("reply on {} failed: {e}", q.key_expr());
            }
        }
        Err(e) => tracing::warn!("not replying with an invalid message: {e}"),
    }
}

/// The query a sample on a service's key carries.
fn parse_query(service: Service, q: &zenoh::query::Query) -> Query {
    match (service, q.payload()) {
        (Service::Goal, Some(p)) => {
            Query::SubmitGoal(codec::decode::<Goal>(&p.to_bytes()).map_err(|e| e.to_string()))
        }
        (s, _) => Query::plain(s),
    }
}

/// The replies of a `get` in flight.
type Replies = zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>;

/// Sends one `get` on a service (`None` if zenoh refused it). A `poll`
/// (the loop's, on the wall clock) is express and dropped rather than
/// queued on a congested link, and so is its reply, which takes the
/// query's congestion control: the answering peer (the controller) never
/// blocks in its callback on a cut link.
fn send_get(
    session: &zenoh::Session,
    keys: &Keys,
    s: Service,
    timeout: Duration,
    poll: bool,
) -> Option<Replies> {
    let get = session.get(s.key(keys)).timeout(timeout);
    let get = if poll {
        get.congestion_control(CongestionControl::Drop)
            .express(true)
    } else {
        get
    };
    get.wait().ok()
}

/// The decoded answers of a `get`, once it is over.
fn answers(s: Service, replies: Replies) -> Vec<Reply> {
    let topic = match s {
        Service::NewestHorizon => Topic::Horizon,
        Service::NewestLock => Topic::Lock,
        Service::ActiveGoal => Topic::GoalActive,
        Service::NewestEe => Topic::EeState,
        Service::Goal => return Vec::new(), // never asked by a machine
    };
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        let Ok(sample) = r.result() else { continue };
        match decode_sample(topic, sample) {
            Some(Msg::Horizon(h)) => out.push(Reply::Horizon(h)),
            Some(Msg::Lock(l)) => out.push(Reply::Lock(l)),
            Some(Msg::GoalActive(g)) => out.push(Reply::ActiveGoal(g)),
            Some(Msg::EeState(e)) => out.push(Reply::Ee(e)),
            _ => {}
        }
    }
    out
}

/// One `get` on a service: its decoded answers.
fn ask(session: &zenoh::Session, keys: &Keys, s: Service, timeout: Duration) -> Vec<Reply> {
    send_get(session, keys, s, timeout, false).map_or_else(Vec::new, |r| answers(s, r))
}

/// The poller thread: sends the queued polls' `get`s together, then hands
/// each one's answers and its `Event::Polled` to the machine, in order. It
/// holds the core weakly: once the shell is done, the core (and with it the
/// polls' sender) goes, and so does this thread, with its session handle.
fn poller<M: Machine + 'static>(
    session: zenoh::Session,
    keys: Keys,
    shared: Weak<Shared<M>>,
    polls: mpsc::Receiver<(Service, Duration)>,
) {
    while let Ok(first) = polls.recv() {
        let queued = std::iter::once(first).chain(polls.try_iter());
        let sent: Vec<(Service, Option<Replies>)> = queued
            .map(|(s, t)| (s, send_get(&session, &keys, s, t, true)))
            .collect();
        for (s, replies) in sent {
            let got = replies.map_or_else(Vec::new, |r| answers(s, r));
            let Some(strong) = shared.upgrade() else {
                return;
            };
            let handled = strong.exclusive(|c| {
                for reply in got {
                    c.driver.answer(reply, &mut c.io);
                }
                c.driver.polled(s, &mut c.io);
            });
            if handled.is_none() {
                return;
            }
        }
    }
}

fn wait_for_peers(session: &zenoh::Session, keys: &Keys, opts: &Options, stop: &Stop) {
    // An entry is one session: `planner+selector+controller` is one
    // `dtp arm`, and needs one link; the peers on this session none.
    let names: Vec<&str> = opts.wait_for.iter().flat_map(|e| e.split('+')).collect();
    let remote = opts
        .wait_for
        .iter()
        .filter(|e| {
            e.split('+')
                .any(|p| !opts.shared_with.iter().any(|s| s == p))
        })
        .count();
    let mut last_log = Instant::now();
    while !stop.is_set() {
        let alive = peers_alive(session, keys, Duration::from_millis(500));
        let missing: Vec<&str> = names
            .iter()
            .copied()
            .filter(|p| !alive.iter().any(|a| a == p))
            .collect();
        // Direct links too, so the first message finds every subscriber (a
        // lost one is re-sent anyway); behind a router, the router is the
        // one link that matters.
        let linked = session.info().peers_zid().wait().count();
        let routed = session.info().routers_zid().wait().count() > 0;
        if missing.is_empty() && (routed || linked >= remote) {
            return;
        }
        if last_log.elapsed() > Duration::from_secs(2) {
            tracing::warn!("waiting for {missing:?}");
            last_log = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs `machine` on `session` until `stop` is set or the machine exits;
/// returns the exit code (0 when stopped).
pub fn run<M: Machine + 'static>(
    machine: M,
    session: &zenoh::Session,
    keys: &Keys,
    clock: Clock,
    stop: &Stop,
    opts: &Options,
) -> Result<i32, PeerError> {
    let name = machine.name();
    let mut publishers = HashMap::new();
    for &t in machine.publications() {
        let droppable = machine.drop_when_congested();
        publishers.insert(t, publisher(session, keys, t, name, droppable)?);
    }
    let subscriptions = machine.subscriptions();
    let services = machine.services();
    let period = machine.tick_period();
    let (polls, polled) = mpsc::channel();
    let shared = Arc::new(Gated::new(
        Core {
            driver: Driver::new(machine),
            io: ZenohIo {
                publishers,
                queries: HashMap::new(),
                next_query: 1,
                clock,
                polls,
            },
        },
        64,
    ));
    // A subscriber hears local publications too on a shared session (the
    // driver drops the machine's own).
    let local = if opts.shared_with.is_empty() {
        Locality::Remote
    } else {
        Locality::Any
    };
    let mut subscribers = Vec::new();
    for &topic in subscriptions {
        let sh = shared.clone();
        subscribers.push(crate::link::subscribe(
            session,
            keys,
            topic,
            local,
            move |m| {
                sh.deliver(Input::Event(match m {
                    Some(m) => Event::Message(m),
                    None => Event::Malformed(topic),
                }))
            },
        )?);
    }
    let mut queryables = Vec::new();
    for &service in services {
        let sh = shared.clone();
        let key = service.key(keys);
        let q = session
            .declare_queryable(key.clone())
            .callback(move |q| {
                let query = parse_query(service, &q);
                sh.deliver(Input::Query(q, query));
            })
            .wait()
            .map_err(|source| PeerError::Declare {
                what: "a queryable",
                key,
                source,
            })?;
        queryables.push(q);
    }
    let _token = ready_token(session, keys, name)?;
    if let Some(d) = &opts.declared {
        let _ = d.send(());
    }
    if !opts.wait_for.is_empty() {
        wait_for_peers(session, keys, opts, stop);
    }
    // The start barrier: the machine's asks are answered before anything
    // else reaches it (what came meanwhile waits in the driver).
    let asks = shared
        .exclusive(|c| c.driver.start(&mut c.io))
        .ok_or_else(poisoned)?;
    let timeout = opts.ask_timeout.unwrap_or(Duration::from_millis(500));
    if let (Some((owner, wait)), false) = (opts.ask_owner, asks.is_empty()) {
        let since = Instant::now();
        while since.elapsed() < wait
            && !stop.is_set()
            && !peers_alive(session, keys, Duration::from_millis(200))
                .iter()
                .any(|p| p == owner)
        {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    for s in asks {
        for reply in ask(session, keys, s, timeout) {
            shared
                .exclusive(|c| c.driver.answer(reply, &mut c.io))
                .ok_or_else(poisoned)?;
        }
    }
    shared
        .exclusive(|c| c.driver.open(&mut c.io))
        .ok_or_else(poisoned)?;
    {
        let (session, keys, weak) = (session.clone(), keys.clone(), Arc::downgrade(&shared));
        std::thread::Builder::new()
            .name(format!("{name}-poller"))
            .spawn(move || poller(session, keys, weak, polled))
            .map_err(|e| PeerError::Thread("poller", e))?;
    }
    let exited = || shared.peek(|c| c.driver.exited()).flatten();
    match period {
        Some(p) => {
            let origin = Instant::now();
            let elapsed = || origin.elapsed().as_nanos() as u64;
            let mut pacer = Pacer::new(elapsed(), ns(p));
            while !stop.is_set() {
                shared.exclusive(|c| c.driver.tick(&mut c.io));
                if let Some(code) = exited() {
                    return Ok(code);
                }
                let now = elapsed();
                let next = pacer.ticked(now);
                if next > now {
                    std::thread::sleep(Duration::from_nanos(next - now));
                }
            }
        }
        None => {
            while !stop.is_set() {
                if let Some(code) = exited() {
                    return Ok(code);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    drop((subscribers, queryables));
    Ok(0)
}

fn poisoned() -> PeerError {
    PeerError::Poisoned
}
