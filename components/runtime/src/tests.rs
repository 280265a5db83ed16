#![allow(clippy::unwrap_used)]

use super::*;
use dtp_interfaces::{Clock, Drops, Health, LockState, Manifest, PeerId, PeerState, Query};

/// A machine that keeps every event it gets (its kind and `now`) and
/// answers as told.
struct Echo {
    seen: Vec<(&'static str, f64)>,
    stamps: Vec<f64>,
}

fn kind(e: &Event) -> &'static str {
    match e {
        Event::Start => "start",
        Event::Message(_) => "message",
        Event::Query { .. } => "query",
        Event::Answer(_) => "answer",
        Event::Polled(_) => "polled",
        Event::Tick => "tick",
        Event::Malformed(_) => "malformed",
    }
}

impl Machine for Echo {
    fn manifest(&self) -> Manifest {
        Manifest {
            peer: PeerId::Selector,
            subscribes: &[Topic::Clock, Topic::Lock, Topic::Health],
            publishes: &[Topic::Lock, Topic::Health],
            serves: &[],
            asks: &[Service::NewestHorizon, Service::NewestEe],
            tick_period: Some(0.01),
        }
    }
    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        self.seen.push((kind(&event), now));
        match event {
            Event::Start => {
                out.push(Action::info("started"));
                out.push(Action::Ask(Service::NewestHorizon));
                out.push(Action::Publish(Msg::Clock(Clock { t: 0.0 }))); // not its own
            }
            Event::Query { id, .. } => out.push(Action::Reply {
                to: id,
                reply: Some(Reply::Lock(LockState::default())),
            }),
            Event::Tick => out.push(Action::Poll {
                service: Service::NewestEe,
                timeout: 0.1,
            }),
            Event::Polled(_) => {
                out.push(Action::Ask(Service::NewestLock));
                out.push(Action::Poll {
                    service: Service::Goal, // not in its manifest
                    timeout: 0.1,
                });
            }
            _ => {}
        }
    }
    fn after_tick(&mut self, now: f64, _out: &mut Vec<Action>) {
        self.stamps.push(now);
    }
}

#[derive(Default)]
struct Io {
    t: f64,
    published: Vec<Msg>,
    replies: Vec<(QueryId, Option<Reply>)>,
    requests: Vec<Service>,
    logs: Vec<String>,
}

impl Transport for Io {
    fn now(&mut self) -> f64 {
        self.t += 1.0;
        self.t
    }
    fn publish(&mut self, msg: Msg) {
        self.published.push(msg);
    }
    fn reply(&mut self, to: QueryId, reply: Option<Reply>) {
        self.replies.push((to, reply));
    }
    fn request(&mut self, service: Service, _timeout: f64) {
        self.requests.push(service);
    }
    fn log(&mut self, peer: &'static str, _level: Level, text: String) {
        self.logs.push(format!("{peer}: {text}"));
    }
}

fn driver() -> Driver<Echo> {
    Driver::new(Echo {
        seen: Vec::new(),
        stamps: Vec::new(),
    })
}

fn health(peer: &str) -> Msg {
    Msg::Health(Health {
        t: 0.0,
        peer: peer.into(),
        state: PeerState::Ok,
        last_fault: None,
        faults: 0,
        dropped: Drops::default(),
        deadlines_missed: 0,
    })
}

#[test]
fn events_before_the_barrier_wait_in_order_and_asks_come_first() {
    let (mut d, mut io) = (driver(), Io::default());
    d.input(Event::Message(Msg::Clock(Clock { t: 1.0 })), &mut io);
    d.input(
        Event::Query {
            id: 7,
            query: Query::NewestLock,
        },
        &mut io,
    );
    assert!(d.machine().seen.is_empty() && !d.is_open());
    let asks = d.start(&mut io);
    assert_eq!(asks, vec![Service::NewestHorizon]);
    // The start's other actions are performed; a publication outside the
    // machine's own is refused.
    assert_eq!(io.logs[0], "selector: started");
    assert!(
        io.logs[1].contains("no publisher for Clock"),
        "{:?}",
        io.logs
    );
    assert!(io.published.is_empty());
    d.answer(Reply::Lock(LockState::default()), &mut io);
    d.open(&mut io);
    assert!(d.is_open());
    let kinds: Vec<&str> = d.machine().seen.iter().map(|s| s.0).collect();
    assert_eq!(kinds, ["start", "answer", "message", "query"]);
    assert_eq!(io.replies.len(), 1);
    assert_eq!(io.replies[0].0, 7);
}

#[test]
fn a_machine_never_hears_itself() {
    let (mut d, mut io) = (driver(), Io::default());
    d.start(&mut io);
    d.open(&mut io);
    let n = d.machine().seen.len();
    d.input(Event::Message(health("selector")), &mut io);
    d.input(Event::Message(Msg::Lock(LockState::default())), &mut io);
    assert_eq!(
        d.machine().seen.len(),
        n,
        "its own health and lock are dropped"
    );
    d.input(Event::Message(health("planner")), &mut io);
    d.input(Event::Message(Msg::Clock(Clock { t: 2.0 })), &mut io);
    assert_eq!(d.machine().seen.len(), n + 2);
}

#[test]
fn ticks_and_polls_are_stamped_after_their_actions_and_asks_outside_start_or_manifest_refused() {
    let (mut d, mut io) = (driver(), Io::default());
    d.start(&mut io);
    d.open(&mut io);
    d.tick(&mut io);
    assert_eq!(io.requests, vec![Service::NewestEe]);
    // Handled at one reading of the clock, stamped at the next.
    let handled = d.machine().seen.last().unwrap().1;
    assert_eq!(d.machine().stamps, vec![handled + 1.0]);
    d.polled(Service::NewestEe, &mut io);
    assert_eq!(d.machine().stamps.len(), 2);
    let n = io.logs.len();
    assert!(
        io.logs[n - 2].contains("outside start ignored"),
        "{:?}",
        io.logs
    );
    assert!(
        io.logs[n - 1].contains("poll of Goal ignored"),
        "{:?}",
        io.logs
    );
    assert!(io.requests.len() == 1, "an Ask is not a request");
}

#[test]
fn the_pacer_skips_ticks_more_than_a_period_late() {
    let mut p = Pacer::new(100, 10);
    assert_eq!(p.due(), 100);
    assert_eq!(p.ticked(101), 110); // on time
    assert_eq!(p.ticked(125), 125); // 5 late: at once, the grid kept
    assert_eq!(p.ticked(125), 130);
    assert_eq!(p.ticked(160), 160); // 20 late: at once, the grid restarts
    assert_eq!(p.ticked(160), 170);
    assert_eq!(ns(0.001), 1_000_000);
}
