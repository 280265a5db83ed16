//! The 1 kHz loop over zenoh (`dtp-bench loop`'s measurement: this process
//! plays the sim, the controller, selector and planner are live peer
//! processes) against its transport floor: a bare zenoh ping-pong, paced the
//! same way, with the same payload sizes, between this process and one echo
//! process, both sessions configured as the peers' (`ZenohArgs::loopback`:
//! peer mode, tcp on 127.0.0.1, multicast scouting off; publishers declared
//! as `dtp_peer::link::publisher` declares them). The echo answers from its
//! subscriber callback, the fastest way zenoh offers.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use dtp_peer::session::ZenohArgs;
use serde_json::json;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use super::stats::Row;
use crate::bench_loop;
use dtp::up::{free_ports, PeerProc};

const PING: &str = "dtp/bench/ping";
const PONG: &str = "dtp/bench/pong";

fn publisher(
    s: &zenoh::Session,
    key: &'static str,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    s.declare_publisher(key)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring a publisher on {key}: {e}"))
}

/// The echo process (`dtp-bench --echo-listen PORT --echo-reply-bytes N`):
/// answers every ping with N bytes until its stdin closes.
pub fn echo(listen: u16, reply_bytes: usize) -> anyhow::Result<()> {
    let s = ZenohArgs::loopback(Some(listen), &[]).open()?;
    let pong = publisher(&s, PONG)?;
    let reply = vec![b' '; reply_bytes];
    let _sub = s
        .declare_subscriber(PING)
        .callback(move |_| {
            let _ = pong.put(reply.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the ping subscriber: {e}"))?;
    // Until `dtp-bench` closes our stdin.
    let mut sink = Vec::new();
    let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
    Ok(())
}

/// Round trips of the ping-pong: 1 kHz pacing, `seconds` after a 0.5 s
/// warm-up, a miss when the answer is not back before the next ping is due.
fn ping_pong(
    out: &std::path::Path,
    seconds: f64,
    ping_bytes: usize,
    pong_bytes: usize,
) -> anyhow::Result<(Vec<f64>, usize, usize)> {
    let ports = free_ports(2);
    if ports.len() != 2 {
        bail!("cannot find free loopback ports");
    }
    let exe = std::env::current_exe()?;
    let args: Vec<String> = vec![
        "--echo-listen".into(),
        ports[0].to_string(),
        "--echo-reply-bytes".into(),
        pong_bytes.to_string(),
    ];
    let mut echo = PeerProc::spawn_program(&exe, &[], "echo", &args, &out.join("echo.log"))?;
    let s = ZenohArgs::loopback(Some(ports[1]), &ports[..1]).open()?;
    let ping = publisher(&s, PING)?;
    let (tx, rx) = mpsc::channel::<Instant>();
    let _sub = s
        .declare_subscriber(PONG)
        .callback(move |_| {
            let _ = tx.send(Instant::now());
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the pong subscriber: {e}"))?;
    let payload = vec![b' '; ping_bytes];
    // Until the echo answers.
    let ready = Instant::now() + Duration::from_secs(20);
    loop {
        let _ = ping.put(payload.clone()).wait();
        if rx.recv_timeout(Duration::from_millis(50)).is_ok() {
            break;
        }
        if let Some(st) = echo.exited() {
            bail!("the echo process exited with {st}: {}", echo.log_tail(5));
        }
        if Instant::now() > ready {
            bail!("no answer from the echo process after 20 s");
        }
    }
    while rx.try_recv().is_ok() {}
    let dt = Duration::from_millis(1);
    let warmup = 500u32;
    let total = warmup + (seconds * 1000.0) as u32;
    let mut rtts = Vec::with_capacity(total as usize);
    let mut missed = 0;
    let start = Instant::now();
    for k in 0..total {
        let due = start + dt * k;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let sent = Instant::now();
        let _ = ping.put(payload.clone()).wait();
        let next_due = due + dt;
        match rx.recv_timeout(
            (next_due + Duration::from_millis(20)).saturating_duration_since(Instant::now()),
        ) {
            Ok(at) if k >= warmup => {
                rtts.push((at - sent).as_secs_f64() * 1e6);
                if at > next_due {
                    missed += 1;
                }
            }
            Ok(_) => {}
            Err(_) if k >= warmup => missed += 1,
            Err(_) => {}
        }
        // A late answer of an earlier ping must not count for the next one.
        while rx.try_recv().is_ok() {}
    }
    echo.stop(Duration::from_secs(2));
    Ok((rtts, missed, (total - warmup) as usize))
}

/// The loop row and the ping-pong row.
pub fn rows(out: &std::path::Path, seconds: f64) -> Vec<Row> {
    let what_loop =
        "1 kHz loop sim -> controller -> sim over zenoh, planner/selector/controller peers live";
    let what_pp = "bare zenoh ping-pong, same payload sizes and pacing, two processes";
    let lp = bench_loop::bench(&bench_loop::Args {
        seconds,
        controller_only: false,
        json: None,
        out: out.join("loop"),
    });
    let mut rows = Vec::new();
    let sizes = match &lp {
        Ok(s) => {
            rows.push(
                Row::new("loop.rtt", "loop", what_loop)
                    .samples(s.rtts_us.clone())
                    .vs("loop.pingpong")
                    .extra(json!({
                        "steps": s.steps, "missed": s.missed, "missed_share": s.missed_share,
                        "payload_bytes": s.payload_bytes,
                    })),
            );
            Some(s.payload_bytes)
        }
        Err(e) => {
            rows.push(Row::new("loop.rtt", "loop", what_loop).skip(format!("failed: {e:#}")));
            None
        }
    };
    // Without the loop's sizes, those of a joint state and a torque command
    // of the shipped arm as measured before.
    let [ping_b, pong_b] = sizes.unwrap_or([400, 150]);
    let pp = std::fs::create_dir_all(out)
        .context("bench output folder")
        .and_then(|_| ping_pong(out, seconds, ping_b, pong_b));
    rows.push(match pp {
        Ok((rtts, missed, steps)) => Row::new("loop.pingpong", "loop", what_pp)
            .samples(rtts)
            .extra(json!({
                "steps": steps, "missed": missed, "missed_share": missed as f64 / steps.max(1) as f64,
                "payload_bytes": [ping_b, pong_b],
            })),
        Err(e) => Row::new("loop.pingpong", "loop", what_pp).skip(format!("failed: {e:#}")),
    });
    rows
}
