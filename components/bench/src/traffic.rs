//! The arm's traffic through zenoh alone: the CPU floor under the CPU rows.
//!
//! Four processes (`dtp-bench --traffic-role <peer>`) and an observer
//! (`dtp-bench --traffic-observer`, which starts them, as `dtp up` starts
//! the peers) declare on their sessions what the four peers and `dtp up`
//! declare on the wall clock with the defaults, and send what the peers
//! send, when they send it, with payloads of the sizes the peers' messages
//! have, but do no work: no codec, no machine, no gate. So the CPU they take
//! is what the arm's message pattern costs in zenoh and the kernel on this
//! host, and the CPU rows' difference to it is dtp's own.
//!
//! The pattern: what each role subscribes and serves and its timer are its
//! machine's manifest on the wall clock with the default parameters; when
//! it puts what is written here:
//! - sim: a 1 ms timer (the shell's pacing: absolute deadlines, sleep) puts
//!   the joint state; subscribes the torque and the disturbance;
//! - controller: puts the torque and the EE state from its joint-state
//!   callback; a 25 ms watchdog timer; subscribes the reference and health;
//!   answers "newest EE state";
//! - selector: a 1/320 s timer puts the lock and the reference; subscribes
//!   horizon, planner status, EE state, active goal and health; answers
//!   "newest lock" and "active goal";
//! - planner: a 200 ms timer sends the two polls together and, once both
//!   answered, puts a horizon and its status; answers "goal" and "newest
//!   horizon";
//! - every peer puts its health at the first tick 0.5 s or more after the
//!   last (the planner's 5 Hz ticks: every 0.6 s) and holds a liveliness
//!   token;
//! - the observer subscribes what `dtp up`'s observer records
//!   ([`dtp_peer::observe::RECORDED`]) and counts it per topic.
//!
//! Every publisher is declared by [`dtp_peer::link::publisher`] as the
//! peers' are (express, dropping when congested as on the wall clock), the
//! sessions by [`ZenohArgs::loopback`] on `dtp up`'s full mesh, and the
//! zenoh runtimes are sized as in every `dtp` process.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use dtp_interfaces::{Keys, Manifest, PeerId, Service, TimeMode, Topic};
use dtp_peer::link::{publisher, ready_token};
use dtp_peer::observe::RECORDED;
use dtp_peer::session::ZenohArgs;
use dtp_peer::zenoh::sample::Locality;
use dtp_peer::zenoh::Wait;

use dtp::up::{free_ports, wait_alive, PeerProc, PEERS};

/// Payload sizes, bytes: the means of a `dtp up --realtime --scenario
/// interrupted --record` run of the arm (read from its MCAP file).
pub const SIZES: [(Topic, usize); 8] = [
    (Topic::JointState, 541),
    (Topic::Torque, 174),
    (Topic::EeState, 633),
    (Topic::Reference, 454),
    (Topic::Lock, 82),
    (Topic::Horizon, 2588),
    (Topic::PlannerStatus, 186),
    (Topic::Health, 300),
];

/// Health period of every peer, s (the default `health_period`).
const HEALTH_PERIOD: f64 = 0.5;

/// How long the planner's polls wait (the default `ee_timeout` and
/// `lock_timeout`).
const POLL_TIMEOUT: Duration = Duration::from_millis(50);

fn payload(t: Topic) -> Vec<u8> {
    let n = SIZES.iter().find(|(x, _)| *x == t).map_or(100, |(_, n)| *n);
    vec![b' '; n]
}

/// What one role does (module docs): its machine's manifest on the wall
/// clock with the default parameters (what it subscribes and serves, its
/// timer), and when it puts what.
struct Role {
    m: Manifest,
    /// Put at every tick.
    on_tick: &'static [Topic],
    /// Put from the callback of each message on this topic.
    reply_to: Option<(Topic, &'static [Topic])>,
    /// At every tick, polls these services together and puts `on_polled`
    /// once all answered.
    polls: &'static [Service],
    on_polled: &'static [Topic],
}

impl Role {
    fn name(&self) -> &'static str {
        self.m.peer.name()
    }

    /// Every topic it puts.
    fn publications(&self) -> impl Iterator<Item = Topic> + '_ {
        self.on_tick
            .iter()
            .chain(self.reply_to.iter().flat_map(|(_, o)| o.iter()))
            .chain(self.on_polled)
            .chain(&[Topic::Health])
            .copied()
    }

    /// Subscribed, nothing done.
    fn listens(&self) -> impl Iterator<Item = Topic> + '_ {
        let reply = self.reply_to.map(|(t, _)| t);
        self.m
            .subscribes
            .iter()
            .copied()
            .filter(move |t| Some(*t) != reply)
    }

    /// Queryables, each answered with the payload of the topic on the same
    /// key (a goal with a planner status's).
    fn services(&self) -> impl Iterator<Item = (Service, Topic)> + '_ {
        self.m.serves.iter().map(|s| {
            let t = Topic::ALL.into_iter().find(|t| t.name() == s.name());
            (*s, t.unwrap_or(Topic::PlannerStatus))
        })
    }

    /// Timer period, s.
    fn period(&self) -> f64 {
        self.m.tick_period.unwrap_or(1.0)
    }
}

fn role(name: &str) -> Option<Role> {
    let peer = PeerId::from_name(name)?;
    let m = dtp_params::machines::manifests(&dtp_params::Params::default(), TimeMode::Wall)
        .ok()?
        .into_iter()
        .find(|m| m.peer == peer)?;
    let none: &[Topic] = &[];
    Some(match peer {
        PeerId::Sim => Role {
            m,
            on_tick: &[Topic::JointState],
            reply_to: None,
            polls: &[],
            on_polled: none,
        },
        PeerId::Controller => Role {
            m,
            on_tick: none,
            reply_to: Some((Topic::JointState, &[Topic::Torque, Topic::EeState])),
            polls: &[],
            on_polled: none,
        },
        PeerId::Selector => Role {
            m,
            on_tick: &[Topic::Lock, Topic::Reference],
            reply_to: None,
            polls: &[],
            on_polled: none,
        },
        PeerId::Planner => Role {
            m,
            on_tick: none,
            reply_to: None,
            polls: &[Service::NewestEe, Service::NewestLock],
            on_polled: &[Topic::Horizon, Topic::PlannerStatus],
        },
    })
}

/// The sessions' ports: `ports[i]` is `PEERS[i]`'s, `ports[4]` the observer's.
fn session(own: usize, ports: &[u16]) -> anyhow::Result<dtp_peer::zenoh::Session> {
    let others: Vec<u16> = ports
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != own)
        .map(|(_, p)| *p)
        .collect();
    Ok(ZenohArgs::loopback(Some(ports[own]), &others).open()?)
}

/// One peer's traffic (`dtp-bench --traffic-role NAME --traffic-ports …`),
/// until its stdin closes.
pub fn peer(name: &str, ports: &[u16]) -> anyhow::Result<()> {
    let r = role(name).with_context(|| format!("no traffic role {name:?}"))?;
    let i = PEERS
        .iter()
        .position(|p| *p == name)
        .context("not a peer")?;
    if ports.len() != PEERS.len() + 1 {
        bail!(
            "--traffic-ports: {} ports, not {}",
            ports.len(),
            PEERS.len() + 1
        );
    }
    let keys = Keys::default();
    let s = session(i, ports)?;
    let mut pubs = BTreeMap::new();
    for t in r.publications() {
        pubs.insert(t, (publisher(&s, &keys, t, r.name(), true)?, payload(t)));
    }
    let pubs = Arc::new(pubs);
    let put =
        move |pubs: &BTreeMap<Topic, (dtp_peer::zenoh::pubsub::Publisher<'static>, Vec<u8>)>,
              t: &Topic| {
            if let Some((p, b)) = pubs.get(t) {
                let _ = p.put(b.clone()).wait();
            }
        };
    let mut subs = Vec::new();
    for t in r.listens() {
        subs.push(
            s.declare_subscriber(t.key(&keys))
                .allowed_origin(Locality::Remote)
                .callback(|_| {})
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?,
        );
    }
    if let Some((t, out)) = r.reply_to {
        let pubs = pubs.clone();
        subs.push(
            s.declare_subscriber(t.key(&keys))
                .allowed_origin(Locality::Remote)
                .callback(move |_| out.iter().for_each(|o| put(&pubs, o)))
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?,
        );
    }
    let mut queryables = Vec::new();
    for (svc, t) in r.services() {
        let key = svc.key(&keys);
        let bytes = payload(t);
        queryables.push(
            s.declare_queryable(key.clone())
                .callback(move |q| {
                    let _ = q.reply(key.clone(), bytes.clone()).wait();
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring a queryable: {e}"))?,
        );
    }
    let _token = ready_token(&s, &keys, r.name())?;
    let stop = dtp_peer::shell::Stop::new(true);
    let period = Duration::from_secs_f64(r.period());
    let health_every = (HEALTH_PERIOD / r.period() - 1e-9).ceil().max(1.0) as u64;
    let (tx, rx) = mpsc::channel::<()>();
    let mut next = Instant::now();
    let mut k: u64 = 0;
    while !stop.is_set() {
        r.on_tick.iter().for_each(|t| put(&pubs, t));
        if !r.polls.is_empty() {
            for svc in r.polls {
                let tx = tx.clone();
                let _ = s
                    .get(svc.key(&keys))
                    .timeout(POLL_TIMEOUT)
                    .callback(move |_| {
                        let _ = tx.send(());
                    })
                    .wait();
            }
            let answered = (0..r.polls.len())
                .filter(|_| rx.recv_timeout(POLL_TIMEOUT * 2).is_ok())
                .count();
            if answered == r.polls.len() {
                r.on_polled.iter().for_each(|t| put(&pubs, t));
            }
        }
        if k.is_multiple_of(health_every) {
            put(&pubs, &Topic::Health);
        }
        k += 1;
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > period {
            next = now;
        }
    }
    drop((subs, queryables));
    Ok(())
}

/// The observer (`dtp-bench --traffic-observer --traffic-seconds S`): starts
/// the four roles on a full mesh, waits until they are alive, counts what it
/// receives for `seconds`, stops them and writes the rates per topic
/// (messages a second) to `out/traffic.json`.
pub fn observer(out: &Path, seconds: f64) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let ports = free_ports(PEERS.len() + 1);
    let exe = std::env::current_exe()?;
    let list = ports
        .iter()
        .map(u16::to_string)
        .collect::<Vec<_>>()
        .join(",");
    let mut procs = Vec::new();
    for p in PEERS {
        procs.push(PeerProc::spawn_program(
            &exe,
            &[],
            p,
            &[
                "--traffic-role".into(),
                p.to_string(),
                "--traffic-ports".into(),
                list.clone(),
            ],
            &out.join(format!("{p}.log")),
        )?);
    }
    let keys = Keys::default();
    let s = session(PEERS.len(), &ports)?;
    let counts: Arc<Vec<AtomicU64>> =
        Arc::new(RECORDED.iter().map(|_| AtomicU64::new(0)).collect());
    let mut subs = Vec::new();
    for (j, t) in RECORDED.iter().enumerate() {
        let c = counts.clone();
        subs.push(
            s.declare_subscriber(t.key(&keys))
                .allowed_origin(Locality::Remote)
                .callback(move |_| {
                    c[j].fetch_add(1, Ordering::Relaxed);
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?,
        );
    }
    wait_alive(&s, &keys, &PEERS, &mut procs, Duration::from_secs(20))?;
    let before: Vec<u64> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    let start = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let span = start.elapsed().as_secs_f64();
    let rates: serde_json::Map<String, serde_json::Value> = RECORDED
        .iter()
        .zip(counts.iter().zip(before))
        .map(|(t, (c, b))| {
            (
                dtp_interfaces::Msg::type_name(*t).to_string(),
                serde_json::json!((c.load(Ordering::Relaxed) - b) as f64 / span),
            )
        })
        .collect();
    for p in procs.iter_mut() {
        p.stop(Duration::from_secs(2));
    }
    drop(subs);
    std::fs::write(
        out.join("traffic.json"),
        serde_json::to_string_pretty(&serde_json::json!({ "per_second": rates, "seconds": span }))?,
    )?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use std::collections::BTreeSet;

    use dtp_interfaces::{Action, Event, Machine};
    use dtp_params::machines;
    use dtp_params::Params;

    use super::*;

    /// The twin puts what the peers' machines publish on the wall clock
    /// with the default parameters (what it leaves out is sent on events
    /// only or in lockstep only), and polls what they ask.
    #[test]
    fn each_role_puts_and_polls_as_its_machine_does() {
        let p = Params::default();
        let wall = TimeMode::Wall;
        for m in machines::manifests(&p, wall).unwrap() {
            let r = role(m.peer.name()).unwrap();
            let twin_pubs: BTreeSet<Topic> = r.publications().collect();
            let pubs: BTreeSet<Topic> = m.publishes.iter().copied().collect();
            let event_only: BTreeSet<Topic> = pubs.difference(&twin_pubs).copied().collect();
            assert!(
                twin_pubs.is_subset(&pubs),
                "{}: {twin_pubs:?} vs {pubs:?}",
                m.peer
            );
            assert!(
                event_only
                    .iter()
                    .all(|t| matches!(t, Topic::GoalActive | Topic::Clock)),
                "{}: not sent by the twin: {event_only:?}",
                m.peer
            );
            assert!(r.polls.iter().all(|s| m.asks.contains(s)), "{}", m.peer);
            if let Some((t, _)) = r.reply_to {
                assert!(m.subscribes.contains(&t), "{}", m.peer);
            }
        }
        for period in [
            p.safety.planner.health_period,
            p.safety.selector.health_period,
            p.safety.controller.health_period,
            p.safety.sim.health_period,
        ] {
            assert_eq!(period, HEALTH_PERIOD);
        }
        // The planner's machine polls, at a tick on the wall clock, what
        // the twin's planner polls.
        let mut planner = machines::planner(&p, wall).unwrap();
        let mut out = Vec::new();
        planner.handle(0.0, Event::Start, &mut out);
        out.clear();
        planner.handle(0.2, Event::Tick, &mut out);
        let polls: Vec<Service> = out
            .iter()
            .filter_map(|a| match a {
                Action::Poll { service, timeout } => {
                    assert!((timeout - POLL_TIMEOUT.as_secs_f64()).abs() < 1e-12);
                    Some(*service)
                }
                _ => None,
            })
            .collect();
        assert_eq!(polls, role("planner").unwrap().polls);
    }
}
