//! `netns_relay LISTEN=CONNECT[@DELAY_MS] …`: runs the proxies of
//! `dtp_system_tests::proxy` in this process (started inside a network
//! namespace with `ip netns exec`), e.g.
//! `unix:/tmp/x.sock=tcp:10.99.1.1:7450` or
//! `tcp:127.0.0.1:7460=unix:/tmp/x.sock@2`. Prints `ready` once every
//! endpoint listens; exits when its standard input closes.

use std::io::{Read, Write};
use std::time::Duration;

use dtp_system_tests::proxy::{Endpoint, Proxy};

fn parse(spec: &str) -> Result<(Endpoint, Endpoint, Duration), String> {
    let (pair, delay) = match spec.rsplit_once('@') {
        Some((p, d)) => {
            let ms: f64 = d.parse().map_err(|e| format!("{spec:?}: delay: {e}"))?;
            (p, Duration::from_secs_f64(ms / 1e3))
        }
        None => (spec, Duration::ZERO),
    };
    let (l, c) = pair
        .split_once('=')
        .ok_or_else(|| format!("{spec:?}: expected LISTEN=CONNECT[@DELAY_MS]"))?;
    Ok((Endpoint::parse(l)?, Endpoint::parse(c)?, delay))
}

fn main() {
    let mut proxies = Vec::new();
    for spec in std::env::args().skip(1) {
        let started = parse(&spec)
            .and_then(|(l, c, d)| Proxy::start(&l, c, d).map_err(|e| format!("{spec:?}: {e}")));
        match started {
            Ok(p) => proxies.push(p),
            Err(e) => {
                eprintln!("netns_relay: {e}");
                std::process::exit(2);
            }
        }
    }
    println!("ready");
    let _ = std::io::stdout().flush();
    // Until the test closes our stdin (or dies).
    let mut sink = [0u8; 64];
    while matches!(std::io::stdin().read(&mut sink), Ok(n) if n > 0) {}
    drop(proxies);
}
